"""The ground truth in the Gaussian field's format (jaxemg.trials.static_cues): the grounded scene
stays put, O_t is every surface near the target, P_t the scene's feature PCA, r_t static."""
import mujoco
import numpy as np
import pytest

from jaxemg.grounding import cues as GC
from jaxemg.policy.dataset import CUE_FIELDS
from jaxemg.sim import expert as E
from jaxemg.sim import oracle_cues as SC
from jaxemg.sim import task_scene as TS
from jaxemg.sim import task_views as TV
from jaxemg.sim.render import arm_camera_pose, wrist_camera_K, wrist_camera_poses
from jaxemg.trials import field_cues as FC
from jaxemg.trials import rollout as R
from jaxemg.trials import static_cues as SO
from jaxemg.trials.static_cues import StaticOracleCueSource

H, W = 24, 32


@pytest.fixture(scope="module")
def scene_state():
    scene = TS.build_task_scene("banana_to_bowl", 0)
    d = mujoco.MjData(scene.model)
    scene.reset(d)
    return scene, d, d.qpos[scene.arm_qpos].copy()


def _reference_views(scene, d, q):
    with TV.TaskViewRenderer(scene, W, H) as r:
        r.sync(d)
        return r.render([(wrist_camera_K(W, H), arm_camera_pose(q, scene.base_pos, scene.base_quat))])


@pytest.mark.slow
def test_static_cues_follow_the_fields_definitions(scene_state):
    scene, d, q0 = scene_state
    src = StaticOracleCueSource(scene, d, q0, (H, W))
    k = src.picks[0]
    c = src.render(q0, k)
    # H_t: the target's pixels of the robot-free view; they include the live mask's (the robot can
    # only hide pixels) and the target is in the first view
    with SC.SegmentationCues(scene, H, W) as seg:
        live, _, _ = seg.render(d, k)
    assert live.sum() > 5 and np.all(c["heatmap"][live > 0] == 1.0)
    # O_t and alpha: a per-pixel loop over an independent render of the same state
    views = _reference_views(scene, d, q0)
    masks, pts = np.asarray(views.masks)[0], np.asarray(views.points)[0]
    p = scene.object_center(d, k)
    occ = np.zeros((H, W), np.float32)
    for i in range(H):
        for j in range(W):
            if masks[i, j] >= 0 and masks[i, j] != k + 1 and np.linalg.norm(pts[i, j] - p) <= 0.20:
                occ[i, j] = 1.0
    np.testing.assert_array_equal(c["occupancy"], occ)
    assert 0 < occ.sum() < (masks >= 0).sum()                  # near surfaces only, not the whole table
    np.testing.assert_array_equal(c["alpha"], (masks >= 0).astype(np.float32))
    # P_t: the field's PCA (semantic_pca) of the per-pixel CLIP vectors of the first view and of
    # the ring of look-at views of the target, each pixel one row
    ring = wrist_camera_poses(p, SO.RING_VIEWS, azimuth_span_deg=SO.RING_SPAN_DEG)
    with TV.TaskViewRenderer(scene, W, H) as r:
        r.sync(d)
        ring_views = r.render([(wrist_camera_K(W, H), T) for T in ring])
    clip, _ = src.oracle.segment_vectors(views)
    segs = src.oracle.segments(views)[0]
    rows = np.concatenate([segs.reshape(-1), src.oracle.segments(ring_views).reshape(-1)])
    rows = rows[rows >= 0]
    ref = np.asarray(GC.semantic_pca(clip[rows], np.ones(len(rows), np.float32)))[:int((segs >= 0).sum())]
    surf = segs >= 0
    np.testing.assert_allclose(c["pca"][surf], ref, atol=0.02)
    assert np.abs(src.colours[0] - src.colours[k + 1]).max() > 0.2      # table and banana differ
    # r_t: the grounded position in the footprint frame, h* stand on a 0.30 m table
    np.testing.assert_allclose(c["pose"], SC.target_pose(scene, p)[0], atol=1e-6)
    with pytest.raises(ValueError, match="not a pick object"):
        src.render(q0, len(scene.objects) - 1 if len(scene.objects) > 1 else 99)
    src.close()


def test_static_cues_do_not_follow_moving_objects(scene_state):
    scene, d0, q0 = scene_state
    d = mujoco.MjData(scene.model)
    d.qpos[:] = d0.qpos
    mujoco.mj_forward(scene.model, d)
    src = StaticOracleCueSource(scene, d, q0, (H, W))
    k = src.picks[0]
    before = src.render(q0, k)
    adr = scene.model.jnt_qposadr[scene.model.body_jntadr[scene.objects[k].body_id]]
    d.qpos[adr:adr + 3] += [0.0, 0.0, 0.15]                   # the banana lifted 15 cm
    mujoco.mj_forward(scene.model, d)
    with SC.SegmentationCues(scene, H, W) as seg:
        moved, _, _ = seg.render(d, k)
    after = src.render(q0, k)
    for name in before:
        np.testing.assert_array_equal(before[name], after[name])
    assert not np.array_equal(moved, before["heatmap"] > 0)   # the live mask did move
    src.close()


@pytest.mark.slow
def test_demo_field_arrays_from_the_static_source(tmp_path):
    ep = E.run_episode("banana_to_bowl", 0, E.ScriptedExpertConfig(image_size=(H, W)), max_steps=12)
    from jaxemg.sim import demos as DM

    path = DM.save_episode(tmp_path / "banana_to_bowl" / "ep000_seed0.npz", ep)
    info = FC.add_field_cues(path, source="oracle_static")
    back = DM.load_episode(path)
    assert info["source"] == "oracle_static" and back["meta"]["field_cues"]["source"] == "oracle_static"
    assert back["field_heatmap"].shape == (12, H, W) and back["field_pca"].shape == (12, H, W, 3)
    assert np.ptp(back["field_pose"], axis=0).max() == 0.0    # r_t is the grounded, static position
    assert FC.add_field_cues(path, source="oracle_static") == info          # already there: kept
    with pytest.raises(ValueError, match="source"):
        FC.episode_field_cues(back, source="lidar")


class _HoldWithCues:
    """Holds the arm's start pose and keeps the cue fields it is given."""

    needs_cues, cues, image_size, frames, label = True, "oracle_static", (H, W), 2, "hold_cues"

    def reset(self, scene):
        self.q, self.seen = None, []

    def act(self, obs):
        self.q = obs["proprio"][:6] if self.q is None else self.q
        self.seen.append(obs["cues"])
        return np.tile(np.r_[self.q, 1.0], (15, 1))


@pytest.mark.slow
def test_trials_take_oracle_static_cues():
    actor = _HoldWithCues()
    res, rec = R.run_trial(actor, "banana_to_bowl", 0, R.RolloutConfig(time_budget=0.6), record=True)
    assert res.cues == "oracle_static" and res.ground_status == "found" and len(actor.seen) >= 2
    assert sorted(actor.seen[0]) == sorted(CUE_FIELDS)
    np.testing.assert_array_equal(rec["cues"]["pose"][0], rec["cues"]["pose"][-1])
    assert actor.seen[0]["heatmap"].shape == (H, W) and actor.seen[0]["heatmap"].sum() > 0


def test_cue_agreement_scores():
    import os
    import sys

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from studies.cue_agreement import agreement

    rng = np.random.default_rng(0)
    a = {"heatmap": (rng.random((6, 8)) > 0.5).astype(np.float32), "occupancy": np.zeros((6, 8), np.float32),
         "alpha": np.ones((6, 8), np.float32), "pca": rng.random((6, 8, 3)).astype(np.float32),
         "pose": np.asarray([0.3, 0.1, 0.3, 0.0], np.float32)}
    same = agreement(a, a)
    assert same["heatmap"] == 1.0 and same["alpha"] == 1.0 and same["pca"] == 0.0 and same["pose_m"] == 0.0
    assert same["occupancy"] == 0.0                                   # both empty: no overlap to score
    b = {**a, "heatmap": 1.0 - a["heatmap"], "pca": a["pca"] + 0.1, "pose": a["pose"] + [0.03, 0.04, 0.0, 0.0]}
    other = agreement(a, b)
    assert other["heatmap"] == 0.0 and abs(other["pca"] - 0.1) < 1e-6 and abs(other["pose_m"] - 0.05) < 1e-6
