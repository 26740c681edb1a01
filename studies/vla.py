"""Closed-loop evaluation of VLA policy methods (issue 7 item 5): trials per method and task.

Each method is a trained policy run directory (``train.py --config configs/policy_cpu.py ...``;
stage 2 runs read scene cues, by default the simulation's ground truth: see below); every
method runs the same scene seeds ``--seed0 ..``. Prints the table (success, collision-free,
false-grasp and missed-grasp rates with 95 % Wilson intervals, the median gripper-close offset,
time to success, chunk latency; definitions in jaxemg/trials/rollout.py) and writes
``--json`` (trials + summary), ``--jsonl`` (one line per trial as it finishes; rerunning with
the same file resumes) and ``--plot`` (success bars with error bars).

  PYTHONPATH=. MUJOCO_GL=egl python studies/vla.py \\
      --method none=runs/s2_none --method last5=runs/s2_last5 --method all=runs/s2_all \\
      --tasks cluttered_banana_to_bowl --trials 50 --json vla.json --plot vla.png

``--method hold`` adds the do-nothing baseline (arm holds its start pose). ``--workers N`` runs the
trials in N processes (``jaxemg.trials.parallel``; the same trials, in the same order).

Cues of the stage-2 methods (``jaxemg.trials.rollout.CUE_SOURCES``): ``--cues oracle`` (default,
ground-truth segmentation), ``gaussians`` (rendered from the semantic Gaussian field fitted at
the start of each trial from the first wrist view + 3 active views, the paper's) or
``gaussians_single`` (the field of the first view only: the single-view-semantics ablation) or
``oracle_static`` (the ground truth in the field's format, :mod:`jaxemg.trials.static_cues`);
``--ground-size HxW`` and ``--ground-iterations`` set the fit (``GaussianCueConfig``), and
``--ground-heatmap`` what H_t composites (default ``support``: binary, like the training masks). A method
overrides ``--cues`` with ``LABEL=RUN_DIR@CUES``, e.g. the paper's "late five" with full and
with single-view semantics on one table:

  PYTHONPATH=. MUJOCO_GL=egl python studies/vla.py --cues gaussians \\
      --method last5=runs/s2_last5 --method last5_single=runs/s2_last5@gaussians_single ...

A test-time channel ablation zeroes cue fields before the policy sees them,
``LABEL=RUN_DIR[@CUES]~FIELD,...`` (fields: heatmap, occupancy, pca, alpha, pose), e.g.
``--method noO=runs/s2_last5@gaussians~occupancy``.

Each trial records its cue source (``cues``) and grounding wall time (``ground_s``).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench._common import hw_size, machine, machine_line, write_trials  # noqa: E402
from jaxemg.parallel import cpu_pool  # noqa: E402
from jaxemg.trials import parallel as P  # noqa: E402
from jaxemg.trials import summary as EV  # noqa: E402
from jaxemg.trials import gaussian_cues as G  # noqa: E402
from jaxemg.trials import rollout as R  # noqa: E402
from jaxemg.sim import tasks as TK  # noqa: E402


def _spec(text: str) -> P.ActorSpec:
    """``LABEL=RUN_DIR[@CUES][~FIELD,...]`` or ``hold`` -> the method's ActorSpec (SystemExit naming
    a bad one)."""
    label, _, path = text.partition("=")
    if label == "hold" and not path:
        return P.ActorSpec(label)
    if not path:
        raise SystemExit(f"--method {text!r}: expected LABEL=RUN_DIR[@CUES][~FIELD,...] (or 'hold')")
    drop = ()
    head, tilde, tail = path.rpartition("~")
    if tilde and not os.path.isdir(path):
        try:
            drop = R.check_drop_cues(f for f in tail.split(",") if f)
        except ValueError as e:
            raise SystemExit(f"--method {text!r}: {e}") from None
        path = head
    cues = None
    head, at, tail = path.rpartition("@")
    if at and not os.path.isdir(path):
        if tail not in R.CUE_SOURCES:
            raise SystemExit(f"--method {text!r}: cues {tail!r} not one of {', '.join(R.CUE_SOURCES)}")
        path, cues = head, tail
    if not os.path.isdir(path):
        raise SystemExit(f"--method {text!r}: no run directory {path}")
    return P.ActorSpec(label, path, cues=cues, drop_cues=drop)



def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--method", action="append", required=True,
                   help="LABEL=RUN_DIR[@CUES] (repeat), or 'hold'")
    p.add_argument("--cues", default="oracle", choices=R.CUE_SOURCES, help="cue source of stage-2 methods")
    p.add_argument("--ground-size", type=hw_size, default=R.GaussianCueConfig().fit_size,
                   help="HxW of the grounding views (gaussians cues)")
    p.add_argument("--ground-iterations", type=int, default=R.GaussianCueConfig().iterations,
                   help="fit iterations of the Gaussian field (gaussians cues)")
    p.add_argument("--ground-heatmap", default=R.GaussianCueConfig().heatmap, choices=G.HEATMAPS,
                   help="H_t from the Gaussians: the support's indicator (as the training masks) or the soft relevance")
    p.add_argument("--tasks", default=",".join(TK.PAPER_TASKS), help=f"comma list of {', '.join(TK.TASKS)} (default: the paper's four)")
    p.add_argument("--trials", type=int, default=50, help="trials per method and task")
    p.add_argument("--seed0", type=int, default=10_000, help="first scene seed (keep clear of the demo seeds)")
    p.add_argument("--execute", type=int, default=R.RolloutConfig().execute, help="actions executed per chunk")
    p.add_argument("--time-budget", type=float, default=0.0, help="trial length, s (0 = per-task default)")
    p.add_argument("--workers", type=int, default=1, help="trials in N worker processes (spawned, JAX on the "
                   "CPU; each loads the methods itself; same trials as 1)")
    p.add_argument("--json", default=None)
    p.add_argument("--jsonl", default=None)
    p.add_argument("--plot", default=None)
    args = p.parse_args(argv)
    tasks = TK.task_names(args.tasks)
    specs = [_spec(s) for s in args.method]
    try:
        cfg = R.RolloutConfig(execute=args.execute, time_budget=args.time_budget, cues=args.cues,
                              gaussian=R.GaussianCueConfig(fit_size=args.ground_size,
                                                           iterations=args.ground_iterations,
                                                           heatmap=args.ground_heatmap)).validate()
    except ValueError as e:
        raise SystemExit(str(e)) from None
    if args.workers > 1:
        with cpu_pool(args.workers) as ex:
            trials = P.evaluate_specs(specs, tasks, args.trials, args.seed0, cfg, ex, args.workers, args.jsonl)
    else:
        trials = EV.evaluate_methods({s.label: s.build() for s in specs}, tasks, args.trials, args.seed0, cfg,
                                     args.jsonl)
    rows = EV.summarize(trials)
    mach = machine()
    print(machine_line(mach))
    print(EV.markdown(rows))
    blob = {"machine": mach, "rollout": dataclasses.asdict(cfg), "seed0": args.seed0, "trials_per_cell": args.trials,
            "methods": {s.label: "CheckpointActor" if s.run_dir else "HoldActor" for s in specs},
            "runs": {s.partition("=")[0]: s.partition("=")[2] for s in args.method},
            "cues": {s.label: next(d.get("cues", "") for d in trials if d["method"] == s.label) for s in specs},
            "summary": rows, "trials": trials}
    write_trials(blob, rows, args.json, args.plot, f"closed loop, {args.trials} trials per bar")
    return blob


if __name__ == "__main__":
    main()
