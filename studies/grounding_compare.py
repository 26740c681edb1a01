"""Paired comparison of grounding runs (records of studies/grounding.py or grounding_offline.py).

Each ``RUN`` is ``NAME=FILE.jsonl[@MODE]``: the records of FILE (one JSON object per line, as
``--jsonl`` writes them) whose ``mode`` is MODE (all modes if omitted) and whose ``setting`` is
``--setting``. The first run is the reference. Per run: median / 90th percentile / mean error
(cm; a trial without a found position counts as ``--fail-error``), success with its 95 % Wilson
interval. Per other run, over the seeds both runs hold (paired by seed):

- wins / ties / losses of the reference on the error (|difference| < 1 mm is a tie) and the
  two-sided sign-test p-value of wins vs losses;
- the differences of the median and of the mean error (median(reference) - median(other) over
  the paired seeds, cm; likewise the mean) with 95 % paired-bootstrap intervals
  (``--resamples`` resamples of the seeds);
- success: the discordant pairs (reference only / other only) and the exact two-sided McNemar
  p-value.

A negative difference means the reference has the smaller error. Example (views, clutter):

  python studies/grounding_compare.py active=runs/g.jsonl@active random=runs/g.jsonl@random \\
      single=docs/data/grounding_cpu_offline_modes_d552ead.jsonl@single --setting clutter
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from bench._common import table  # noqa: E402
from jaxemg.stats import sign_test, wilson  # noqa: E402


def load_run(spec: str, setting: str | None) -> tuple[str, dict[int, dict]]:
    """"NAME=FILE[@MODE]" -> (NAME, {seed: record}); a seed seen twice is an error (ambiguous)."""
    name, sep, rest = spec.partition("=")
    if not sep or not name or not rest:
        raise ValueError(f"run: expected NAME=FILE.jsonl[@MODE], got {spec!r}")
    path, _, mode = rest.partition("@")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"run {name}: no such file {path!r}")
    recs: dict[int, dict] = {}
    with open(path) as f:
        for i, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                r = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"run {name}: {path}:{i} is not JSON ({e})") from e
            if (mode and r.get("mode") != mode) or (setting and r.get("setting") != setting):
                continue
            s = int(r["seed"])
            if s in recs:
                raise ValueError(f"run {name}: seed {s} appears twice in {path} (mode {mode or 'any'}, "
                                 f"setting {setting or 'any'}); name a mode or a setting")
            recs[s] = r
    if not recs:
        raise ValueError(f"run {name}: no records in {path} for mode {mode or 'any'}, setting {setting or 'any'}")
    return name, recs


def trial_error(r: dict, fail_error: float) -> float:
    """Position error, m; ``fail_error`` when the trial found no position (or has no finite error)."""
    e = r.get("error_m")
    if r.get("status") != "found" or e is None or not math.isfinite(float(e)):
        return fail_error
    return float(e)


def paired_bootstrap(a: np.ndarray, b: np.ndarray, stat, resamples: int, seed: int = 0):
    """(stat(a) - stat(b), (2.5 %, 97.5 %) interval) over ``resamples`` paired resamples."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a), size=(resamples, len(a)))
    d = stat(a[idx], axis=1) - stat(b[idx], axis=1)
    return float(stat(a) - stat(b)), (float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5)))


def compare(runs: list[tuple[str, dict]], fail_error: float = 1.0, resamples: int = 5000,
            tie: float = 0.001) -> dict:
    """Summary per run and paired statistics of runs[0] against each other run (module docstring)."""
    summary = []
    for name, recs in runs:
        e = np.array([trial_error(r, fail_error) for r in recs.values()])
        k = sum(bool(r.get("success")) for r in recs.values())
        lo, hi = wilson(k, len(recs))
        summary.append({"run": name, "n": len(recs), "median_cm": 100 * float(np.median(e)),
                        "p90_cm": 100 * float(np.percentile(e, 90)), "mean_cm": 100 * float(np.mean(e)),
                        "success": k, "success_ci": [lo, hi],
                        "false_detections": sum(bool(r.get("false_detection")) for r in recs.values())})
    ref_name, ref = runs[0]
    paired = []
    for name, recs in runs[1:]:
        seeds = sorted(set(ref) & set(recs))
        if not seeds:
            raise ValueError(f"runs {ref_name} and {name} share no seeds")
        a = np.array([trial_error(ref[s], fail_error) for s in seeds])
        b = np.array([trial_error(recs[s], fail_error) for s in seeds])
        d = a - b
        wins, losses = int(np.sum(d < -tie)), int(np.sum(d > tie))
        med, med_ci = paired_bootstrap(a, b, np.median, resamples)
        mean, mean_ci = paired_bootstrap(a, b, np.mean, resamples)
        sa = np.array([bool(ref[s].get("success")) for s in seeds])
        sb = np.array([bool(recs[s].get("success")) for s in seeds])
        only_ref, only_other = int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
        paired.append({"reference": ref_name, "other": name, "seeds": len(seeds), "wins": wins,
                       "ties": len(seeds) - wins - losses, "losses": losses, "sign_p": sign_test(wins, losses),
                       "median_diff_cm": 100 * med, "median_diff_ci_cm": [100 * med_ci[0], 100 * med_ci[1]],
                       "mean_diff_cm": 100 * mean, "mean_diff_ci_cm": [100 * mean_ci[0], 100 * mean_ci[1]],
                       "success_only_reference": only_ref, "success_only_other": only_other,
                       "mcnemar_p": sign_test(only_ref, only_other)})
    return {"summary": summary, "paired": paired}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="NAME=FILE.jsonl[@MODE]", help="the first is the reference")
    ap.add_argument("--setting", default=None, help="keep only records of this setting (single, clutter, ...)")
    ap.add_argument("--fail-error", type=float, default=1.0, help="error of a trial with no found position, m")
    ap.add_argument("--resamples", type=int, default=5000)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if len(args.runs) < 2:
        ap.error("give at least two runs (the first is the reference)")
    if args.resamples < 100:
        ap.error("--resamples must be >= 100")
    try:
        runs = [load_run(s, args.setting) for s in args.runs]
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    out = compare(runs, args.fail_error, args.resamples)
    print(table(["run", "n", "median cm", "p90 cm", "mean cm", "success [95 % Wilson]", "false det."],
                [[s["run"], s["n"], f"{s['median_cm']:.2f}", f"{s['p90_cm']:.2f}", f"{s['mean_cm']:.2f}",
                  f"{s['success']}/{s['n']} [{100 * s['success_ci'][0]:.0f}, {100 * s['success_ci'][1]:.0f}] %",
                  s["false_detections"]] for s in out["summary"]]))
    print()
    print(table(["reference vs", "seeds", "wins/ties/losses", "sign p", "median diff cm [95 %]",
                 "mean diff cm [95 %]", "success only ref/other", "McNemar p"],
                [[p["other"], p["seeds"], f"{p['wins']}/{p['ties']}/{p['losses']}", f"{p['sign_p']:.3f}",
                  f"{p['median_diff_cm']:+.2f} [{p['median_diff_ci_cm'][0]:+.2f}, {p['median_diff_ci_cm'][1]:+.2f}]",
                  f"{p['mean_diff_cm']:+.2f} [{p['mean_diff_ci_cm'][0]:+.2f}, {p['mean_diff_ci_cm'][1]:+.2f}]",
                  f"{p['success_only_reference']}/{p['success_only_other']}", f"{p['mcnemar_p']:.3f}"]
                 for p in out["paired"]]))
    print(f"\nreference = {out['summary'][0]['run']}; a failure counts as {args.fail_error:g} m; "
          "negative differences: the reference has the smaller error")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), **out}, f, indent=1)
    return out


if __name__ == "__main__":
    main()
