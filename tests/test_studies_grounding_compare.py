"""studies/grounding_compare.py: pairing by seed, failures, sign / McNemar tests, bootstrap."""
import json

import numpy as np
import pytest
from scipy import stats

from studies import grounding_compare as GC


def _write(path, recs):
    with open(path, "w") as f:
        for r in recs:
            f.write(json.dumps(r) + "\n")


def _rec(seed, err, mode="active", setting="clutter", status="found", success=None):
    return {"seed": seed, "mode": mode, "setting": setting, "status": status, "error_m": err,
            "success": (status == "found" and err < 0.05) if success is None else success,
            "false_detection": False}


@pytest.mark.parametrize("wins,losses", [(0, 0), (3, 0), (12, 14), (25, 17), (40, 2)])
def test_sign_test_matches_scipy_binomtest(wins, losses):
    p = GC.sign_test(wins, losses)
    ref = 1.0 if wins + losses == 0 else stats.binomtest(wins, wins + losses, 0.5).pvalue
    assert p == pytest.approx(ref, rel=1e-12, abs=1e-15)


def test_compare_pairs_by_seed_counts_failures_and_shifts(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.uniform(0.002, 0.03, size=30)
    f = tmp_path / "runs.jsonl"
    recs = [_rec(s, float(base[s])) for s in range(30)]
    # "other": every error 5 mm larger, except seed 3 (not found) and seed 7 (missing);
    # seed 40 only in other (unpaired); another setting and mode are filtered out.
    recs += [_rec(s, float(base[s]) + 0.005, mode="random") for s in range(30) if s not in (3, 7)]
    recs += [_rec(3, None, mode="random", status="not found", success=False), _rec(40, 0.01, mode="random")]
    recs += [_rec(s, 0.5, mode="random", setting="single") for s in range(30)]
    _write(f, recs)
    runs = [GC.load_run(f"a={f}@active", "clutter"), GC.load_run(f"r={f}@random", "clutter")]
    assert len(runs[0][1]) == 30 and len(runs[1][1]) == 30          # 28 shifted + seed 3 + seed 40
    out = GC.compare(runs, fail_error=1.0, resamples=500)
    p = out["paired"][0]
    assert p["seeds"] == 29                                          # 0-29 without 7
    assert (p["wins"], p["ties"], p["losses"]) == (29, 0, 0)
    assert p["success_only_reference"] == 1 and p["success_only_other"] == 0   # seed 3
    # difference of the paired medians (not the median of the differences)
    seeds = [s for s in range(30) if s != 7]
    a = np.array([base[s] for s in seeds])
    b = np.array([1.0 if s == 3 else base[s] + 0.005 for s in seeds])
    assert p["median_diff_cm"] == pytest.approx(100 * (np.median(a) - np.median(b)), rel=1e-12)
    lo, hi = p["median_diff_ci_cm"]
    assert lo <= p["median_diff_cm"] <= hi < 0
    assert p["mean_diff_cm"] == pytest.approx(100 * (28 * -0.005 + (base[3] - 1.0)) / 29, rel=1e-9)
    s_other = out["summary"][1]
    assert s_other["median_cm"] == pytest.approx(100 * np.median([trial_e for trial_e in
                                                 [base[s] + 0.005 for s in range(30) if s not in (3, 7)] + [1.0, 0.01]]))


def test_identical_runs_tie_everywhere(tmp_path):
    f = tmp_path / "a.jsonl"
    _write(f, [_rec(s, 0.01 + 0.001 * s) for s in range(10)])
    out = GC.compare([GC.load_run(f"a={f}", None), GC.load_run(f"b={f}", None)], resamples=200)
    p = out["paired"][0]
    assert (p["wins"], p["ties"], p["losses"]) == (0, 10, 0) and p["sign_p"] == 1.0
    assert p["median_diff_cm"] == 0.0 and p["median_diff_ci_cm"] == [0.0, 0.0]


def test_load_run_errors_name_the_problem(tmp_path):
    f = tmp_path / "dup.jsonl"
    _write(f, [_rec(1, 0.01, mode="active"), _rec(1, 0.02, mode="random")])
    with pytest.raises(ValueError, match="seed 1 appears twice"):
        GC.load_run(f"x={f}", None)
    with pytest.raises(ValueError, match="no records"):
        GC.load_run(f"x={f}@single", None)
    with pytest.raises(FileNotFoundError, match="no such file"):
        GC.load_run(f"x={tmp_path / 'missing.jsonl'}", None)
    with pytest.raises(ValueError, match="NAME=FILE"):
        GC.load_run(str(f), None)
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"seed": 1}\nnot json\n')
    with pytest.raises(ValueError, match="bad.jsonl:2 is not JSON"):
        GC.load_run(f"x={bad}", None)
