"""The exported posture policy in the mobile scene (jaxemg.system.posture_driver): the export is
checked against the scene, the rule switch stands the crouching robot up next to the table and
holds it while the arm moves (and a table too high for that arm pose stops the arm), the policy
path runs on the tiny export; the scripted expert and the VLA's trial loop run in the mobile scene
with the base held (jaxemg.system.mobile_expert, mobile_trial)."""
import dataclasses

import mujoco
import numpy as np
import pytest

from jaxemg.export.manifest import Manifest
from jaxemg.sim.expert import ScriptedExpertConfig
from jaxemg.sim.mobile_scene import MobileSceneConfig, build_mobile_scene
from jaxemg.sim.tasks import HOME_Q, TaskSceneConfig
from jaxemg.system.mobile_expert import run_mobile_episode
from jaxemg.system.mobile_trial import run_mobile_trial
from jaxemg.trials import rollout as R
from jaxemg.system.posture_driver import PostureDriver, PostureExport, PostureMismatch


def _scene(height=0.60, mode="crouch"):
    return build_mobile_scene("banana_to_bowl", 7, MobileSceneConfig(
        scene=TaskSceneConfig(table_height=height, substeps=20), start_mode=mode))


def _at_layout_stance(ms) -> mujoco.MjData:
    """The robot moved from its start to the layout stance (origin, facing the table), at rest."""
    m, d = ms.model, mujoco.MjData(ms.model)
    ms.reset(d)
    d.qpos[0:2] = 0.0
    d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_forward(m, d)
    return d


@pytest.mark.slow
def test_a_mismatched_export_is_one_clear_error(export_dir):
    ms = _scene()
    m = Manifest.load(f"{export_dir}/deploy.json")
    PostureDriver(m, ms)                                                 # fits
    bad = dataclasses.replace(m, servos={**m.servos, "leg_kp": m.servos["leg_kp"] * 2})
    with pytest.raises(PostureMismatch, match="servos.leg_kp"):
        PostureDriver(bad, ms)
    bad = dataclasses.replace(m, model={**m.model, "ctrl": {**m.model["ctrl"], "arm": [13, 19]}})
    with pytest.raises(PostureMismatch, match="model.ctrl.arm"):
        PostureDriver(bad, ms)
    bad = dataclasses.replace(m, control={**m.control, "ctrl_dt": 0.021})
    with pytest.raises(PostureMismatch, match="control.ctrl_dt"):
        PostureDriver(bad, ms)


@pytest.mark.parametrize("height", [0.30, 0.60])
def test_rule_switch_stands_up_at_the_table_and_holds_under_the_moving_arm(export_dir, height):
    """HOME_Q puts the TCP at about 0.56 m, 0.28 m ahead: above a 0.30 m table, inside a 0.60 m one,
    whose top then stops the arm (the arm collides with the scene)."""
    ms = _scene(height)
    drv = PostureDriver.from_dir(export_dir, ms, method="rule_switch")
    assert drv.n_substeps == 12                                          # 50 Hz on 1/600 s physics
    d = _at_layout_stance(ms)
    drv.reset("crouch")
    target = ms.scene.object_center(d, 0)                                # the banana on the table
    assert target[2] > height
    stow = d.qpos[ms.scene.arm_qpos].copy()
    heights, steps = [], int(round(3.0 / drv.ctrl_dt))
    for k in range(steps):
        s = min(1.0, max(0.0, (k * drv.ctrl_dt - 1.0) / 1.0))            # from 1 s: arm to HOME_Q in 1 s
        arm = (1 - s) * stow + s * np.asarray(HOME_Q)
        out = drv.step(d, target, (0.0, 0.0, 0.0), arm)
        assert not drv.fallen(d)
        heights.append(d.qpos[2])
    stand = float(drv.manifest.modes["heights"][0])
    assert int(out.mode[0]) == 0 and float(out.blend[0]) == 0.0        # the rule said stand
    assert abs(np.mean(heights[-25:]) - stand) < 0.03                    # and the base stands
    arm_err = np.max(np.abs(d.qpos[ms.scene.arm_qpos] - np.asarray(HOME_Q)))
    assert arm_err < 0.01 if height < 0.5 else arm_err > 0.1
    assert np.hypot(d.qpos[0], d.qpos[1]) < 0.05                         # it stayed at its stance


def test_policy_path_runs_on_the_export(export_dir):
    ms = _scene(0.30, mode="stand")
    drv = PostureDriver.from_dir(export_dir, ms, method="policy")
    d = _at_layout_stance(ms)
    drv.reset()
    for _ in range(10):
        out = drv.step(d, ms.scene.object_center(d, 0), (0.0, 0.0, 0.0), d.qpos[ms.scene.arm_qpos].copy())
    assert np.all(np.isfinite(d.qpos)) and out.switch_prob is not None
    np.testing.assert_array_equal(d.ctrl[0:12], out.targets_mujoco[0])
    with pytest.raises(ValueError, match="finite"):
        drv.step(d, (np.nan, 0.0, 0.5), (0.0, 0.0, 0.0), d.qpos[ms.scene.arm_qpos])


@pytest.fixture(scope="module")
def rule_export(export_dir):
    return PostureExport.load(export_dir, "rule_switch")


@pytest.mark.parametrize("mode", ["stand", "crouch"])
def test_the_expert_grasps_in_the_mobile_scene_with_the_base_held(rule_export, mode):
    """The scripted expert picks and places the banana with the free base held by the rule switch
    at the layout stance (from crouch it stands up first), the arm colliding with the scene; the
    export is loaded once for both episodes."""
    ep, hold = run_mobile_episode("banana_to_bowl", 0, rule_export, config=MobileSceneConfig(start_mode=mode))
    assert ep.success and not hold.fell
    assert int(hold.last.mode[0]) == 0                                   # standing at the 0.30 m table


@pytest.mark.slow
def test_mobile_episode_records_wrist_images_and_cues_in_the_base_frame_where_it_stands(export_dir):
    """Images and ground-truth cues of a mobile episode: the cue's target pose is the first pick in
    the footprint frame of the base where it stands (placed 0.1 m aside, turned 0.2 rad), not of
    the scene's start pose."""
    pose = (0.0, 0.1, 0.2)
    cfg = dataclasses.replace(ScriptedExpertConfig(), image_size=(24, 32), record_cues=True)
    ep, hold = run_mobile_episode("banana_to_bowl", 1, export_dir, "rule_switch",
                                  MobileSceneConfig(start_mode="stand"), pose=pose, expert=cfg, settle=0.5)
    T = len(ep.actions)
    assert ep.images.shape == (T, 24, 32, 3) and ep.images.std() > 5      # a real picture
    assert ep.cues["target_mask"].shape[0] == T and ep.cues["target_mask"].any()
    ms = hold.driver.scene
    p0 = ep.object_poses[0][0]                                                  # the banana at the first step
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, p0[3:7].astype(np.float64))
    centre = p0[:3] + R.reshape(3, 3) @ ms.scene.objects[0].center_offset
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = centre[0] - pose[0], centre[1] - pose[1]
    # the base settles within a few mm and mrad of where it was placed
    np.testing.assert_allclose(ep.cues["target_pose"][0][:3], [c * dx + s * dy, -s * dx + c * dy, centre[2]], atol=0.01)
    assert np.hypot(*(ms.scene.base_pos[:2] - np.asarray(pose[:2]))) > 0.5   # the scene's own start is elsewhere


def test_a_replayed_expert_episode_is_a_successful_mobile_trial(rule_export):
    """The trial loop of the VLA (trials.rollout.run_in_scene) in the mobile scene: the expert's
    recorded actions, replayed open loop with the base settled and held the same way, redo the
    episode (same arm path, success) without a fall; holding the arm still fails the task."""
    cfg = MobileSceneConfig(start_mode="stand")
    ep, _ = run_mobile_episode("banana_to_bowl", 0, rule_export, config=cfg)
    res, base, rec = run_mobile_trial(R.ReplayActor(ep.actions), "banana_to_bowl", 0, rule_export, config=cfg,
                                      image_size=(12, 16), record=True)
    assert res.success and not res.collision and not base["fell"]
    n = min(len(rec["proprio"]), len(ep.proprio))
    err = np.abs(rec["proprio"][:n, :6] - ep.proprio[:n, :6]).max()
    assert err < 1e-6, err                                        # the same physics, step for step
    assert base["drift_m"] < 0.02                                 # the base stays where it settled
    np.testing.assert_allclose(base["settled"][:2], [0.0, 0.0], atol=0.02)
    held, base, _ = run_mobile_trial(R.HoldActor(), "banana_to_bowl", 0, rule_export, config=cfg,
                                     cfg=R.RolloutConfig(time_budget=1.0), image_size=(12, 16))
    assert not held.success and not base["fell"]
