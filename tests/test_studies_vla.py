"""The issue-31 study scripts run end to end at toy size: demos generated in worker processes
(``jaxemg.sim.demos.generate`` through ``jaxemg.parallel.cpu_pool``), training in scan blocks,
closed-loop trials in the workers, one JSON whose numbers agree with its trial records."""
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from studies import vla_image, vla_privileged  # noqa: E402


def _summary_matches_trials(out: dict):
    (row,) = out["summary"]
    assert row["n"] == len(out["trials"]) and row["success"]["k"] == sum(bool(t["success"]) for t in out["trials"])


@pytest.mark.slow
def test_vla_privileged_runs_end_to_end(tmp_path):
    path = tmp_path / "p.json"
    vla_privileged.main(["--demos", "2", "--steps", "4", "--block", "2", "--batch", "4", "--trials", "2",
                         "--workers", "2", "--state", "gripper", "--actions", "relative", "--json", str(path)])
    out = json.loads(path.read_text())
    assert out["args"]["demos"] == 2 and len(out["trials"]) == 2
    assert {t["seed"] for t in out["trials"]} == {500, 501}
    _summary_matches_trials(out)


@pytest.mark.slow
def test_vla_image_runs_end_to_end(tmp_path, gl):
    path = tmp_path / "i.json"
    vla_image.main(["--set", "policy.injector.injected=none", "--set", "policy.expert.depth=2", "--demos", "2",
                    "--steps", "4", "--block", "2",
                    "--batch", "4", "--shift", "1", "--ema", "0.9", "--trials", "2", "--workers", "2",
                    "--run-dir", str(tmp_path / "run"), "--json", str(path)])
    out = json.loads(path.read_text())
    assert out["demo_samples"] > 0 and len(out["trials"]) == 2 and [s for s, _ in out["losses"]] == [2, 4]
    assert {t["seed"] for t in out["trials"]} == {500, 501}
    _summary_matches_trials(out)
    assert (tmp_path / "run" / "checkpoints").is_dir()


@pytest.mark.slow
def test_vla_trials_in_workers_equal_one_process(tmp_path, gl):
    from studies import vla
    common = ["--method", "hold", "--tasks", "banana_to_bowl", "--trials", "3", "--seed0", "4", "--time-budget", "0.5"]
    one = vla.main(common)
    par = vla.main(common + ["--workers", "2"])
    drop = ("act_ms", "wall_s", "ground_s")
    strip = lambda ts: [{k: v for k, v in t.items() if k not in drop} for t in ts]   # noqa: E731
    assert json.dumps(strip(par["trials"])) == json.dumps(strip(one["trials"]))
    assert [t["seed"] for t in par["trials"]] == [4, 5, 6] and par["cues"] == {"hold": ""}
