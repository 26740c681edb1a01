"""studies/vla_paired.py: per-method rates and the paired McNemar counts over shared scenes."""
import json
import os
import subprocess
import sys

import numpy as np

from jaxemg.stats import sign_test

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from studies import vla_paired as VP  # noqa: E402


def _trials(rng, methods=("a", "b", "c"), seeds=range(30)):
    return [{"task": task, "method": m, "seed": s, "success": bool(rng.random() < p),
             "false_grasp": bool(rng.random() < 0.2)}
            for task in ("t1", "t2") for m, p in zip(methods, (0.3, 0.6, 0.9)) for s in seeds
            if not (m == "c" and s % 7 == 0)]      # c misses some scenes: pairs use the shared ones


def test_counts_match_a_brute_force_pairing():
    trials = _trials(np.random.default_rng(0))
    res = VP.paired(trials)
    for task in ("t1", "t2"):
        assert [p["a"] + p["b"] for p in res[task]["pairs"]] == ["ab", "ac", "bc"]
        for p in res[task]["pairs"]:
            A = {t["seed"]: t for t in trials if t["task"] == task and t["method"] == p["a"]}
            B = {t["seed"]: t for t in trials if t["task"] == task and t["method"] == p["b"]}
            shared = set(A) & set(B)
            assert p["n"] == len(shared)
            for key in ("success", "false_grasp"):
                only_a = sum(A[s][key] and not B[s][key] for s in shared)
                only_b = sum(B[s][key] and not A[s][key] for s in shared)
                assert (p[key]["only_a"], p[key]["only_b"]) == (only_a, only_b)
                assert p[key]["mcnemar_p"] == sign_test(only_a, only_b)
        m = res[task]["methods"]["c"]["success"]
        assert m["n"] == 30 - 5 and m["k"] == sum(t["success"] for t in trials
                                                   if t["task"] == task and t["method"] == "c")


def test_reference_puts_it_first_and_the_cli_reports_bad_input(tmp_path):
    trials = _trials(np.random.default_rng(1))
    res = VP.paired(trials, reference="c")
    assert [(p["a"], p["b"]) for p in res["t1"]["pairs"]] == [("c", "a"), ("c", "b")]
    f = tmp_path / "t.json"
    f.write_text(json.dumps({"trials": trials}))
    run = lambda *a: subprocess.run([sys.executable, os.path.join(ROOT, "studies", "vla_paired.py"), *a],  # noqa: E731
                                    capture_output=True, text=True)
    ok = run(str(f), "--json", str(tmp_path / "o.json"))
    assert ok.returncode == 0 and "McNemar" in ok.stdout and (tmp_path / "o.json").exists()
    bad = run(str(f), "--reference", "zz")
    assert bad.returncode == 2 and "'zz'" in bad.stderr
    missing = run(str(tmp_path / "nope.json"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr
