"""Gaussian-field cues of the closed-loop trials (jaxemg.trials.gaussian_cues, task_views).

One grounding in the whole file (a short gaussians_single trial, module fixture): tiny fit
views (48 x 64), 40 iterations."""
import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxemg.grounding import cues as GC
from jaxemg.policy import checkpoint as PC
from jaxemg.trials import gaussian_cues as G
from jaxemg.policy import model as M
from jaxemg.trials import rollout as R
from jaxemg.splat.fit import raster_for_size
from jaxemg.sim import oracle_cues as SC
from jaxemg.sim import task_views as TV
from jaxemg.sim import tasks as TK
from jaxemg.sim import task_scene as TS
from jaxemg.policy.config import tiny_config
from jaxemg.robot.arm_params import ARM
from jaxemg.sim.render import arm_camera_pose, wrist_camera_K
from jaxemg.splat.camera import make_camera

FIT = G.GaussianCueConfig(fit_size=(48, 64), iterations=40, clip_dim=128, dino_dim=32)
TASK, SEED = "banana_to_bowl", 0


def _reset(task=TASK, seed=SEED):
    scene = TS.build_task_scene(task, seed)
    d = mujoco.MjData(scene.model)
    scene.reset(d)
    return scene, d


def test_fk_camera_matches_the_wrist_cam_and_its_image(gl):
    scene, d = _reset()
    rng = np.random.default_rng(0)
    for q in [np.asarray(TK.HOME_Q)] + [np.asarray(TK.HOME_Q) + rng.uniform(-0.3, 0.3, 6) for _ in range(3)]:
        d.qpos[scene.arm_qpos] = q
        mujoco.mj_kinematics(scene.model, d)
        mujoco.mj_camlight(scene.model, d)
        T = arm_camera_pose(q, scene.base_pos, scene.base_quat)
        R_cw = d.cam_xmat[scene.wrist_camera].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])   # MuJoCo -> OpenCV axes
        np.testing.assert_allclose(T[:3, :3], R_cw.T, atol=1e-5)
        np.testing.assert_allclose(-T[:3, :3].T @ T[:3, 3], d.cam_xpos[scene.wrist_camera], atol=1e-5)
    # the grounding renderer at the FK pose (robot shown) sees the wrist camera's image
    H, W = 24, 32
    with mujoco.Renderer(scene.model, H, W) as rw:
        rw.update_scene(d, camera=scene.wrist_camera)
        rw.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0             # as the trials render it
        wrist = rw.render().astype(np.float32) / 255.0
    with TV.TaskViewRenderer(scene, W, H, TV.TaskViewConfig(show_robot=True)) as r:
        v = r.sync(d).render([(wrist_camera_K(W, H), T)])
    assert scene.model.cam_fovy[scene.wrist_camera] == pytest.approx(ARM.camera_fovy)
    assert np.abs(np.asarray(v.images[0]) - wrist).max() < 0.02


def test_task_view_scene_instances_state_and_robot_mask(gl):
    scene, d = _reset("cluttered_banana_to_bowl", 0)
    vs = TV.TaskViewScene(scene)
    names = [vs.class_names[c] for c in vs.class_ids]
    assert names == ["background"] + [o.class_name for o in scene.objects] + ["bowl"]
    for k, o in enumerate(scene.objects):
        assert set(vs.geom_instance[list(o.geom_ids)]) == {vs.object_instance(k)}
    table = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "table_top")
    assert vs.geom_instance[table] == 0 and vs.container_instance == len(scene.objects) + 1
    assert scene.model.geom_group[vs.robot_geoms].max() <= 2            # the physics model is untouched
    # the renderer follows the trial's state: a moved banana is seen where it is now
    d.qpos[scene.objects[0].qpos_adr] += 0.05
    mujoco.mj_kinematics(scene.model, d)
    T = arm_camera_pose(d.qpos[scene.arm_qpos], scene.base_pos, scene.base_quat)
    K = wrist_camera_K(32, 24)
    with TV.TaskViewRenderer(vs, 32, 24) as r:
        hidden = r.sync(d).render([(K, T)])
        np.testing.assert_allclose(r.data.xpos[scene.objects[0].body_id], d.xpos[scene.objects[0].body_id])
    with TV.TaskViewRenderer(scene, 32, 24, TV.TaskViewConfig(show_robot=True)) as r:
        shown = r.sync(d).render([(K, T)])
    near = lambda v: int(np.sum((np.asarray(v.depth) > 0) & (np.asarray(v.depth) < 0.12)))  # noqa: E731
    assert near(shown) > 50 and near(hidden) == 0                       # the fingers, in front of the lens


def test_bad_config_values():
    with pytest.raises(ValueError, match="iterations"):
        G.GaussianCueConfig(iterations=0).validate()
    with pytest.raises(ValueError, match="fit_size"):
        G.GaussianCueConfig(fit_size=(4, 64)).validate()
    with pytest.raises(ValueError, match="heatmap"):
        G.GaussianCueConfig(heatmap="soft").validate()
    with pytest.raises(ValueError, match="cues"):
        R.RolloutConfig(cues="gaussian").validate()
    scene, d = _reset()
    with pytest.raises(ValueError, match="view_mode"):
        G.GaussianCueSource(scene, d, d.qpos[scene.arm_qpos], (16, 16), "random", FIT)


@pytest.fixture(scope="module")
def trial(tmp_path_factory, gl):
    """A 0.3 s gaussians_single trial of a tiny stage-2 checkpoint (as test_trials_rollout).

    Its parameters are zeros of the stage-2 structure (M.param_shapes), not M.init_stage2's
    (tested in test_policy_model; here ~5 module inits to compile): the actions are the same
    either way, as the expert's zero-initialised final layer makes eps exactly 0 for both."""
    cfg = tiny_config()
    params = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), M.param_shapes(cfg, True))
    run = tmp_path_factory.mktemp("run")
    PC.save(run, 0, cfg, 2, params, M.identity_stats(cfg), {"step": 0})
    actor = R.CheckpointActor(str(run), cues="gaussians_single")
    rcfg = R.RolloutConfig(time_budget=0.3, cues="oracle", gaussian=FIT)     # the actor's cues win
    return R.run_trial(actor, TASK, SEED, rcfg, record=True)


@pytest.mark.slow
def test_gaussian_trial_records_the_grounding(trial):
    res, rec = trial
    assert res.cues == "gaussians_single" and res.ground_s > 0 and res.ground_status == "found", res
    assert res.chunks == 2 and res.wall_s > res.ground_s
    json.dumps(res.to_dict())
    src = rec["cue_source"]
    assert src.out.views.num_views == 1 and src.out.phrase == "banana"
    # the actor got the field's cues of the wrist camera now: step 0 = the reset state
    f0 = src.render(TK.HOME_Q, 0)
    for k, v in f0.items():
        np.testing.assert_allclose(rec["cues"][k][0], v, atol=1e-6)


@pytest.mark.slow
def test_cue_fields_have_the_oracle_layout(trial):
    _, rec = trial
    f = {k: v[0] for k, v in rec["cues"].items()}
    ref = SC.cue_fields(np.zeros((16, 16), np.uint8), np.zeros((16, 16), np.uint8), np.zeros((16, 16), np.uint8),
                        np.zeros(4, np.float32))
    assert set(f) == set(ref)
    for k in ref:
        assert f[k].shape == ref[k].shape and f[k].dtype == ref[k].dtype == np.float32, k
        assert np.all(np.isfinite(f[k])), k
    assert 0 <= f["alpha"].min() and f["alpha"].max() <= 1 + 1e-5 and f["alpha"].mean() > 0.5


@pytest.mark.slow
def test_heatmap_overlaps_the_true_target_mask(trial):
    _, rec = trial
    src = rec["cue_source"]
    scene, d = _reset()
    H, W = 48, 64
    q0 = d.qpos[scene.arm_qpos]
    f = src.render(q0, 0, size=(H, W))
    with TV.TaskViewRenderer(scene, W, H) as r:        # the unoccluded truth (robot hidden)
        v = r.sync(d).render([(wrist_camera_K(W, H), arm_camera_pose(q0, scene.base_pos, scene.base_quat))])
    gt = np.asarray(v.masks[0]) == TV.TaskViewScene(scene).object_instance(0)
    hm = f["heatmap"]
    pred = hm > 0.5
    iou = (pred & gt).sum() / (pred | gt).sum()
    assert gt.sum() > 40 and iou > 0.6, (iou, gt.sum(), pred.sum())   # measured 0.89
    # H_t (default heatmap="support") is near-binary, like the training masks: high on the banana,
    # near 0 elsewhere; the soft relevance of the same field sits at the softmax floor off the target
    assert src.config.heatmap == "support"
    assert hm[gt].mean() > 0.7 and hm[~gt].mean() < 0.05, (hm[gt].mean(), hm[~gt].mean())
    res = src.out.result
    soft = GC.cue_values_jit(src.gaussians, src.f_clip, res.relevance, res.support, res.position, pca=src.pca)
    cam = make_camera(wrist_camera_K(W, H), arm_camera_pose(q0, scene.base_pos, scene.base_quat), W, H)
    # arguments typed as src.render passes them (a float32 stance scalar, not a weak Python
    # float): the program src.render compiled above for this size
    hs = np.asarray(GC.render_cue_values_jit(src.gaussians, soft, jnp.asarray(res.position, jnp.float32),
                                             jnp.float32(0.0), src._base_pos32, src._base_quat32, cam,
                                             raster_for_size(W, H)).heatmap)
    assert hs[gt].mean() > 0.7 and 0.05 < hs[~gt].mean() < 0.3, (hs[gt].mean(), hs[~gt].mean())
    # r_t: the grounded banana in the base footprint frame, within 3 cm of the truth, standing
    truth = SC.target_pose(scene, scene.object_center(d, 0))[0]
    assert np.linalg.norm(f["pose"][:3] - truth[:3]) < 0.03 and f["pose"][3] == 0.0
