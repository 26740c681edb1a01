"""The whole system in one trial (jaxemg.system.loop): from the waypoint the grounding finds the
target and the container on the fitted field, the stance follows from them, the base is placed
there (or stays where it was) and held, and a manipulation policy runs its trial from there: the
scripted expert's actions from that stance, replayed through the loop, do the task. The tables'
command (evaluate.py --system) runs end to end here too, once: its one trial (the hold arm, the base
placed, the rule switch, the loop's default field fit and settle) is the placed trial the other
tests check and compare with. Every trial here grounds the same scene from the same settled state
at the waypoint (before the base modes differ), so the field is fitted once (``one_grounding``)."""
import dataclasses
import importlib.util
import json
import os

import numpy as np
import pytest

from vla_helpers import random_stage2_actor
from jaxemg.sim.mobile_scene import MobileSceneConfig
from jaxemg.system.loop import SystemConfig, run_system_trial
from jaxemg.system.mobile_expert import run_mobile_episode
from jaxemg.system.posture_driver import PostureExport
from jaxemg.system.stance_plan import plan_stance
from jaxemg.trials import rollout as R

pytestmark = pytest.mark.slow
TASK, SEED = "banana_to_bowl", 2          # a tuning seed


@pytest.fixture(scope="module", autouse=True)
def one_grounding():
    """The loop's cue source, memoized on everything it is built from (the scene's model and state,
    the first view's joints, image size, view mode, field config): the trials of this file fit the
    field once (~45 s of CPU each) and later ones take a copy of that source (their own base pose:
    ``move_base``). A trial whose grounding inputs differ fits its own. Yields the sources made."""
    import copy

    from jaxemg.system import loop

    made, real = {}, loop.GaussianCueSource

    def source(scene, data, q0, image_size, view_mode, config):
        m = scene.model
        key = (scene.task.name, scene.seed, repr(scene.config), m.geom_pos.tobytes(), m.geom_size.tobytes(),
               m.body_pos.tobytes(), data.qpos.tobytes(), data.qvel.tobytes(), data.ctrl.tobytes(),
               np.asarray(scene.base_pos, np.float64).tobytes(), np.asarray(scene.base_quat, np.float64).tobytes(),
               np.asarray(q0, np.float64).tobytes(), tuple(image_size), view_mode, config)
        if key not in made:
            made[key] = real(scene, data, q0, image_size, view_mode, config)
        src = copy.copy(made[key])
        src.scene = scene
        return src

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(loop, "GaussianCueSource", source)
        yield made


@pytest.fixture(scope="module")
def rule(export_dir):
    return PostureExport.load(export_dir, "rule_switch")


@pytest.fixture(scope="module")
def table(export_dir, tmp_path_factory):
    """evaluate.py --system configs/system_cpu.py --table blocks (one task: one trial, the hold
    arm, one tuning seed; the loop's default field fit and settle, so its trial is
    ``run_system_trial(HoldActor(), TASK, SEED, rule, SystemConfig(rollout=RolloutConfig(
    time_budget=0.5)))``) with the posture *run* (exported into OUT/posture_export): (return code,
    OUT)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("evaluate_cli", os.path.join(root, "evaluate.py"))
    evaluate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(evaluate)
    run = os.path.join(os.path.dirname(export_dir), "run")
    out = tmp_path_factory.mktemp("system_table") / "tables"
    cfg = os.path.join(root, "configs", "system_cpu.py")
    rc = evaluate.main(["--system", cfg, "--table", "blocks", "--posture", run, "--vla", "hold",
                        "--set", f"seed0={SEED}", "--set", f"block_tasks=({TASK},)",
                        "--set", "system.gaussian.fit_size=(48, 64)", "--set", "system.gaussian.iterations=60",
                        "--set", "system.settle=1.0", "--out", str(out)])
    return rc, out


@pytest.fixture(scope="module")
def placed(table):
    """The table command's one trial: the base placed at the stance, the arm held still."""
    rc, out = table
    assert rc == 0
    (trial,) = json.loads((out / "blocks.json").read_text())["trials"]
    return trial


def test_grounding_stance_and_placement(placed):
    out = placed
    assert out["target_found"] and out["target_error_m"] < 0.03
    assert out["container_status"] == "found" and out["container_error_m"] < 0.08
    # the stance from the grounded positions is close to the one from the true positions
    from jaxemg.sim.mobile_scene import build_mobile_scene
    import mujoco

    ms = build_mobile_scene(TASK, SEED, MobileSceneConfig())
    d = mujoco.MjData(ms.model)
    ms.reset(d)
    truth = plan_stance(ms.scene.object_center(d, 0), ms.scene.container.pos, out["at_waypoint"])
    assert np.hypot(*(np.asarray(out["stance"][:2]) - truth[:2])) < 0.05 and out["stance"][3] == truth[3]
    assert np.hypot(*(np.asarray(out["at_waypoint"][:2]) - ms.waypoint[:2])) < 0.03
    assert out["stance_error_m"] < 0.03 and not out["fell"]
    assert not out["success"] and out["failure"] == "missed grasp"          # the arm held still
    assert out["stage"] == "missed grasp" and out["posture_ms"] > 0
    assert set(out["timing"]) == {"navigate", "ground", "stance", "manipulate", "total"}
    assert out["timing"]["ground"] > 0 and out["ground_s"] > 0


def test_a_posture_controller_that_cannot_walk_stays_near_the_waypoint(rule, placed):
    """base "policy" with the rule switch (zero residuals: it never steps): the loop runs, the base
    stays within a few cm of the waypoint and the stance error says how far it is from (x*, y*)."""
    cfg = SystemConfig(base="policy", walk=1.0, rollout=R.RolloutConfig(time_budget=0.5))
    out = run_system_trial(R.HoldActor(), TASK, SEED, rule, cfg)
    assert np.hypot(*(np.asarray(out["settled"][:2]) - out["at_waypoint"][:2])) < 0.05
    assert abs(out["stance_error_m"] - np.hypot(*(np.asarray(out["stance"][:2]) - out["settled"][:2]))) < 1e-9
    assert out["stance_error_m"] > 0.1 and not out["fell"] and out["stage"] == "stance not reached"


def test_the_expert_s_actions_from_the_loop_s_stance_do_the_task_through_the_loop(rule, placed):
    ep, _ = run_mobile_episode(TASK, SEED, rule, pose=placed["stance"][:3],
                               config=dataclasses.replace(MobileSceneConfig(), start_mode="stand"))
    assert ep.success
    out = run_system_trial(R.ReplayActor(ep.actions), TASK, SEED, rule, SystemConfig())
    assert out["success"] and not out["fell"] and out["stage"] == "", out["failure"]


def test_without_base_repositioning_the_base_stays_at_the_waypoint(rule, placed, one_grounding):
    cfg = SystemConfig(base="none", rollout=R.RolloutConfig(time_budget=0.5))
    out = run_system_trial(R.HoldActor(), TASK, SEED, rule, cfg)
    assert len(one_grounding) == 1                    # grounded from the placed trial's very inputs
    assert np.hypot(*(np.asarray(out["settled"][:2]) - out["at_waypoint"][:2])) < 0.03
    assert np.hypot(*(np.asarray(out["settled"][:2]) - placed["settled"][:2])) > 0.1   # not at the stance
    np.testing.assert_allclose(out["stance"], placed["stance"], atol=1e-6)          # same grounding
    assert out["stage"] == "missed grasp"             # the retained stance is never "not reached"


def test_the_system_loop_runs_its_manipulation_through_the_deployed_step(rule, placed, one_grounding, tmp_path):
    """control "deployed" (tests/test_system_deployed_trial.py checks the deployed step itself): a
    stage-2 VLA of random weights (tests/vla_helpers.py, the loop's 24 x 32 cue images) runs the
    placed trial's manipulation through the deployed step at 50 Hz, on this file's grounding."""
    actor = random_stage2_actor(tmp_path / "vla", image_size=(24, 32))
    cfg = SystemConfig(control="deployed", rollout=R.RolloutConfig(time_budget=0.3))
    out = run_system_trial(actor, TASK, SEED, rule, cfg)
    assert len(one_grounding) == 1                    # the placed trial's grounding
    assert out["control"] == "deployed" and out["steps"] == 15 and out["chunks"] == 2      # 50 Hz ticks
    assert out["target_found"] and out["stance_error_m"] < 0.03 and not out["fell"]
    assert out["posture_ms"] > 0 and out["cues"] == "gaussians" and out["stage"] == "missed grasp"
    np.testing.assert_allclose(out["stance"], placed["stance"], atol=1e-6)
    with pytest.raises(ValueError, match="control 'deployed' needs a trained VLA run"):
        run_system_trial(R.HoldActor(), TASK, SEED, rule, cfg)
    with pytest.raises(ValueError, match="control must be one of"):
        run_system_trial(actor, TASK, SEED, rule, SystemConfig(control="robot"))


def test_a_table_command_end_to_end_from_a_posture_run(table, placed):
    """The table command of the ``table`` fixture (its trial: ``placed``, checked by
    test_grounding_stance_and_placement): the paper-style table, the runtime profile and the
    failure stages are written (the tables' rows and counts from many trials: test_system_tables.py)."""
    rc, out = table
    assert rc == 0 and (out / "posture_export" / "deploy.json").exists()
    blob = json.loads((out / "blocks.json").read_text())
    (row,) = blob["summary"]
    assert (row["method"], row["n"], row["success"]["k"]) == ("late-block", 1, 0)        # the arm held still
    assert row["stages"]["missed grasp"] == 1 and row["target_found"]["k"] == 1 and row["posture_ms"] > 0
    (trial,) = blob["trials"]
    assert trial["seed"] == SEED and trial["base"] == "placed" and trial["stance_error_m"] < 0.03 and not trial["fell"]
    assert blob["machine"]["commit"] and blob["left_out"] == ["blocks: no 'all-block' row (the config names no vla_all run)"]
    md = (out / "blocks.md").read_text()
    assert "| late-block | 0/1, 0 % [0, 79] |" in md and "Runtime profile" in md and (out / "blocks.png").exists()
    assert json.loads((out / "config.json").read_text())["config"]["posture"].endswith("posture_export")
