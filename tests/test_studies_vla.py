"""The issue-31 study scripts run end to end at toy size: demos generated in worker processes
(``jaxemg.sim.demos.generate`` through ``jaxemg.parallel.cpu_pool``), training in scan blocks,
closed-loop trials in the workers, one JSON whose numbers agree with its trial records (one worker
each: that N workers give the same demos and trials is tested in test_sim_tasks / below)."""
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
    # a 1-block width-32 expert and a 16-wide encoder: the script, not the network, is tested
    vla_privileged.main(["--demos", "2", "--steps", "4", "--block", "2", "--batch", "4", "--trials", "2",
                         "--expert", "32,1,4", "--hidden", "16", "--cond-dim", "16",
                         "--workers", "1", "--state", "gripper", "--actions", "relative", "--json", str(path)])
    out = json.loads(path.read_text())
    assert out["args"]["demos"] == 2 and len(out["trials"]) == 2
    assert {t["seed"] for t in out["trials"]} == {500, 501}
    _summary_matches_trials(out)


@pytest.mark.slow
def test_vla_image_runs_end_to_end(tmp_path, gl):
    path = tmp_path / "i.json"
    # a 1-block expert, one 8-channel conv stage, 12x16 wrist images (demos and trials rendered
    # at that size): the script, not the network, is tested
    vla_image.main(["--set", "policy.injector.injected=none", "--set", "policy.expert.depth=1",
                    "--set", "policy.obs.image_size=(12,16)", "--set", "policy.obs.channels=(8,)", "--demos", "2",
                    "--steps", "4", "--block", "2",
                    "--batch", "4", "--shift", "1", "--ema", "0.9", "--trials", "2", "--workers", "1",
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


@pytest.mark.slow
def test_vla_stage2_trains_on_the_device_path_and_freezes_stage1(tmp_path, gl):
    """studies/vla_stage2.py from a two-step stage-1 run of train()'s: a stage-2 run directory
    that restores, with every frozen stage-1 weight bitwise the stage-1 run's."""
    import dataclasses

    import jax
    import numpy as np
    from jaxemg.policy import checkpoint as PC
    from jaxemg.policy import model as M
    from jaxemg.policy import training as TR
    from jaxemg.rl.run_config import RunConfig
    from jaxemg.sim import demos as DM
    from jaxemg.sim import expert as E
    from studies import vla_stage2
    ep = E.run_episode("banana_to_bowl", 0, E.ScriptedExpertConfig(image_size=(24, 32), record_cues=True),
                       max_steps=30)
    DM.save_episode(tmp_path / "demos" / "banana_to_bowl" / "ep000_seed0.npz", ep)
    small = TR.cpu_policy()      # a 1-block expert (cheap compiles), so every block (block 0) is injected
    small = dataclasses.replace(small, expert=dataclasses.replace(small.expert, depth=1),
                                injector=dataclasses.replace(small.injector, injected="all"))
    cfg1 = TR.PolicyTrainConfig(run=RunConfig(name="s1", runs_dir=str(tmp_path), tensorboard=False),
                                policy=small, tasks=("banana_to_bowl",), demos_dir=str(tmp_path / "demos"),
                                stage1_demos=1, steps=2, batch_size=4)
    _, run1 = TR.train(cfg1, str(tmp_path / "s1"), progress=False)
    out = vla_stage2.main(["--set", f"demos_dir={tmp_path / 'demos'}", "--set", "stage=2", "--set", f"init_from={run1}",
                           "--set", "tasks=(banana_to_bowl,)", "--set", "stage2_demos=1", "--set", "steps=4",
                           "--set", "batch_size=4", "--set", "policy.injector.injected=all", "--block", "2",
                           "--run-dir", str(tmp_path / "s2")])
    assert [s for s, _ in out["losses"]] == [2, 4] and (tmp_path / "s2" / "config.json").exists()
    _, stage1, p1, _, _ = PC.restore(run1)
    pcfg, stage, p2, stats, _ = PC.restore(str(tmp_path / "s2"))
    assert (stage1, stage, pcfg.injector.injected) == (1, 2, "all") and stats.pose is not None
    lab = dict(jax.tree_util.tree_leaves_with_path(M.stage2_labels(p2)))
    flat1 = dict(jax.tree_util.tree_leaves_with_path(p1))
    kept = [np.array_equal(np.asarray(v), np.asarray(flat1[k]))
            for k, v in jax.tree_util.tree_leaves_with_path(p2) if lab[k] == "freeze"]
    assert kept and all(kept)      # the EMA of an unchanged leaf is that leaf (train_state.ema_update)


def test_vla_stage2_names_a_config_it_cannot_train(tmp_path):
    from studies import vla_stage2
    with pytest.raises(SystemExit, match="stage=2"):
        vla_stage2.main(["--run-dir", str(tmp_path / "s2")])                     # the config file's stage 1
    with pytest.raises(SystemExit, match="no_such_key"):
        vla_stage2.main(["--set", "no_such_key=1", "--run-dir", str(tmp_path / "s2")])
    with pytest.raises(SystemExit, match="error: .*nowhere"):
        vla_stage2.main(["--set", f"demos_dir={tmp_path}", "--set", "stage=2",
                         "--set", f"init_from={tmp_path / 'nowhere'}", "--run-dir", str(tmp_path / "s2")])
    assert not (tmp_path / "s2").exists()


def test_vla_method_specs_parse_cues_and_dropped_fields(tmp_path):
    from studies import vla
    run = tmp_path / "run"
    run.mkdir()
    s = vla._spec(f"g={run}@gaussians~occupancy,pca")
    assert (s.label, s.run_dir, s.cues, s.drop_cues) == ("g", str(run), "gaussians", ("occupancy", "pca"))
    s = vla._spec(f"o={run}~alpha")
    assert (s.run_dir, s.cues, s.drop_cues) == (str(run), None, ("alpha",))
    assert vla._spec(f"p={run}").drop_cues == ()
    with pytest.raises(SystemExit, match="depth"):
        vla._spec(f"b={run}~depth")
    with pytest.raises(SystemExit, match="no run directory"):
        vla._spec(f"b={tmp_path / 'none'}~pca")
