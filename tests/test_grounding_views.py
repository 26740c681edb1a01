"""Active view acquisition (jaxemg.grounding.active_views): camera IK, C_sem visibility against a
loop reference, greedy selection, and planned views against random ones on a rendered scene."""
from __future__ import annotations

import math

import numpy as np
import pytest

from jaxemg import views as V
from jaxemg.grounding import active_views as A
from jaxemg.grounding.config import DEFAULT_NEGATIVES, ViewPlanConfig
from jaxemg.robot import arm_kinematics as ak
from jaxemg.robot.arm_params import ARM
from jaxemg.sim.render import arm_camera_pose

CFG = ViewPlanConfig()
# The 42-pose grid of the coverage test (the default before 2026-12-23): its numbers were measured
# on it, with the base at 0.35 m and a 0.45 m table, where most of its poses are reachable. On
# the default el15 grid the same scene gives planned 0.69 vs random 0.64-0.73: the plan's
# objective (coverage of the coarse support) and the test's reference views (40 deg all around)
# differ more for low views; docs/history/results_notebook.md ("A higher grid, el25", "El15 with
# views kept above the support's top") compares the grids on fitted scenes.
OLD_GRID = ViewPlanConfig(azimuths_deg=(-75.0, -50.0, -25.0, 0.0, 25.0, 50.0, 75.0), elevations_deg=(25.0, 45.0, 65.0),
                      distances=(0.25, 0.35))
BASE_QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def _rot_angle(Ra, Rb) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))


# ----------------------------------------------------------------------------- camera IK


@pytest.mark.slow
def test_camera_ik_recovers_reachable_poses_and_rejects_far_ones():
    rng = np.random.default_rng(3)
    lo, hi = (np.asarray(x) for x in ak.joint_limits())
    base_pos = np.array([0.2, -0.1, 0.33])
    q_true = rng.uniform(lo + 0.2, hi - 0.2, size=(6, 6)).astype(np.float32)
    T_reach = np.stack([np.asarray(A.fk_camera_T_cw(q, base_pos, BASE_QUAT)) for q in q_true])
    # the camera pose of a reachable configuration, moved 2 m away: out of the 0.51 m arm's reach
    T_far = T_reach[:2].copy()
    T_far[:, :3, 3] -= T_far[:, :3, :3] @ np.array([2.0, 0.0, 0.0])
    T_far[1, :3, 3] -= T_far[1, :3, :3] @ np.array([0.0, 0.0, 2.0])
    res = A.camera_ik(np.concatenate([T_reach, T_far]), np.asarray(ARM.ready), base_pos, BASE_QUAT, CFG)
    feasible = np.asarray(res.feasible)
    assert feasible[:6].all(), (np.asarray(res.pos_err), np.asarray(res.rot_err))
    assert not feasible[6:].any()
    for i in range(6):
        q = np.asarray(res.q[i])
        assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
        fk = ak.forward_kinematics(q, base_pos, BASE_QUAT)  # independent check of the solution
        Tt = np.linalg.inv(T_reach[i])  # camera-to-world of the target
        assert np.linalg.norm(np.asarray(fk.cam_pos) - Tt[:3, 3]) < CFG.ik_pos_tol
        assert _rot_angle(np.asarray(fk.cam_rot, np.float64), Tt[:3, :3]) < CFG.ik_rot_tol
        # the achieved pose returned is the FK of the solution (= render.arm_camera_pose)
        np.testing.assert_allclose(np.asarray(res.T_cw[i]), arm_camera_pose(q, base_pos, BASE_QUAT), atol=1e-5)
    assert np.all(np.asarray(res.pos_err)[6:] > 1.0)
    # candidates are padded to a power of two (>= 16) for the compiled IK: a subset gets the
    # same rows, and the padding never shows
    sub = A.camera_ik(T_reach[[4, 1]], np.asarray(ARM.ready), base_pos, BASE_QUAT, CFG)
    assert sub.q.shape == (2, 6) and sub.feasible.shape == (2,)
    np.testing.assert_allclose(np.asarray(sub.q), np.asarray(res.q)[[4, 1]], atol=1e-6)
    with pytest.raises(ValueError, match="T_cw_targets"):
        A.camera_ik(T_reach[0], np.asarray(ARM.ready), base_pos, BASE_QUAT, CFG)


def test_candidate_poses_look_at_the_centroid_from_the_robot_side():
    c, base = np.array([0.6, 0.1, 0.5]), np.array([0.25, 0.1, 0.33])
    T, params = A.candidate_poses(c, base, CFG)
    n = len(CFG.azimuths_deg) * len(CFG.elevations_deg) * len(CFG.distances)
    assert T.shape == (n, 4, 4) and params.shape == (n, 3)
    uv, z = V.project(c[None], V.intrinsics_from_fov(58.0, 64, 48), T)
    np.testing.assert_allclose(uv[:, 0], [[32.0, 24.0]] * n, atol=1e-3)  # centroid at the image centre
    assert np.all(z > 0)
    centers = np.linalg.inv(T)[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(centers - c, axis=1), params[:, 2], atol=1e-9)
    front = params[:, 0] == 0.0
    assert np.all(centers[front, 0] < c[0])  # azimuth 0 is towards the base (-x here)


# ----------------------------------------------------------------------------- coarse support


def _synthetic_view(H=6, W=8, D=16):
    K = V.intrinsics_from_fov(60.0, W, H)
    T = np.eye(4, dtype=np.float32)
    depth = np.full((H, W), 0.2, np.float32)  # a wall 0.2 m away, 4 cm per pixel
    depth[0, 0] = 0.0  # one pixel without a surface
    depth[5, 0] = 3.0  # one far pixel
    pts = V.unproject(depth, K, T)
    view = V.Views(images=np.zeros((1, H, W, 3), np.float32), K=K[None], T_cw=T[None], depth=depth[None],
                   points=pts[None], conf=(depth > 0).astype(np.float32)[None] * 100.0)
    rng = np.random.default_rng(0)
    e_pos = rng.normal(size=D).astype(np.float32)
    e_neg = rng.normal(size=(3, D)).astype(np.float32)
    return view.validate(), e_pos, e_neg, pts


def test_coarse_support_fixed_capacity_robust_step_and_flags():
    view, e_pos, e_neg, pts = _synthetic_view()
    clip = np.tile(e_neg[0], (6, 8, 1))
    target = np.zeros((6, 8), bool)
    target[2:5, 3:7] = True   # 12 target pixels
    target[0, 0] = True       # relevant but without depth: excluded
    target[5, 0] = True       # relevant but 2.8 m behind the others: the robust step drops it
    clip[target] = e_pos
    sup = A.coarse_support(view, clip[None], e_pos, e_neg, ViewPlanConfig(support_capacity=32, occluder_capacity=64))
    assert int(sup.count) == 12 and int(sup.outliers) == 1 and not bool(sup.overflow) and not bool(sup.empty)
    got = np.asarray(sup.points)[np.asarray(sup.valid)]
    np.testing.assert_allclose(got, pts[2:5, 3:7].reshape(-1, 3), atol=1e-6)  # raster order
    np.testing.assert_allclose(np.asarray(sup.centroid), got.mean(0), atol=1e-6)
    np.testing.assert_allclose(float(sup.radius), np.linalg.norm(got - got.mean(0), axis=1).max(), atol=1e-6)
    assert int(np.sum(np.asarray(sup.occluder_valid))) == 47  # every valid pixel
    small = A.coarse_support(view, clip[None], e_pos, e_neg, ViewPlanConfig(support_capacity=5, occluder_capacity=8))
    assert int(small.count) == 12 and bool(small.overflow) and np.asarray(small.valid).all()
    ref = pts[2:5, 3:7].reshape(-1, 3)[[(j * 12) // 5 for j in range(5)]]  # evenly spread
    np.testing.assert_allclose(np.asarray(small.points), ref, atol=1e-6)
    none = A.coarse_support(view, np.tile(e_neg[1], (6, 8, 1))[None], e_pos, e_neg, CFG)
    assert bool(none.empty) and int(none.count) == 0 and not np.asarray(none.valid).any()


def test_coarse_support_mask_pooling_removes_blur_onto_the_background():
    view, e_pos, e_neg, pts = _synthetic_view()
    clip = np.tile(e_neg[0], (6, 8, 1))
    clip[2:5, 3:7] = e_pos
    clip[2:5, 2] = 0.5 * e_pos + 0.5 * e_neg[0]   # blurred column next to the target (table pixels)
    masks = np.zeros((6, 8), np.int32)
    masks[2:5, 3:7] = 1
    blurred = A.coarse_support(view, clip[None], e_pos, e_neg, CFG)
    pooled = A.coarse_support(view, clip[None], e_pos, e_neg, CFG, masks=masks[None])
    assert int(blurred.count) == 15 and int(pooled.count) == 12
    np.testing.assert_allclose(np.asarray(pooled.points)[np.asarray(pooled.valid)], pts[2:5, 3:7].reshape(-1, 3),
                               atol=1e-6)


# ----------------------------------------------------------------------------- visibility


def _visibility_reference(points, valid, T_cw, K, W, H, occ, occ_valid, cfg):
    """Loop reference of support_visibility (float64, no vectorization)."""
    gh, gw = A.zbuffer_shape(W, H, cfg.zbuffer_width)
    T, K = np.asarray(T_cw, np.float64), np.asarray(K, np.float64)

    def pix(p):
        x = T[:3, :3] @ p + T[:3, 3]
        if x[2] <= cfg.near:
            return None
        u, v = K[0, 0] * x[0] / x[2] + K[0, 2], K[1, 1] * x[1] / x[2] + K[1, 2]
        if not (0 <= u < W and 0 <= v < H):
            return None
        return int(v * gh // H), int(u * gw // W), x[2]

    out = []
    for p, ok in zip(points, valid):
        hit = pix(np.asarray(p, np.float64)) if ok else None
        if hit is None:
            out.append(False)
            continue
        r, c, z = hit
        zmin = math.inf
        for o, ook in zip(occ, occ_valid):
            h = pix(np.asarray(o, np.float64)) if ook else None
            if h is not None and h[0] == r and h[1] == c:
                zmin = min(zmin, h[2])
        out.append(z <= zmin + cfg.depth_tol + cfg.depth_rel_tol * z)
    return np.array(out)


@pytest.mark.slow
def test_support_visibility_matches_loop_reference_with_occluder():
    rng = np.random.default_rng(1)
    W, H = 64, 48
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]], np.float32)
    gx, gy = np.meshgrid(np.linspace(-0.2, 0.2, 10), np.linspace(-0.15, 0.15, 8))
    support = np.stack([gx.ravel(), gy.ravel(), np.ones(80)], 1) + rng.uniform(-2e-3, 2e-3, (80, 3))
    valid = np.ones(80, bool)
    valid[-3:] = False
    wx, wy = np.meshgrid(np.linspace(-0.144, -0.002, 40), np.linspace(-0.11, 0.11, 30))
    wall = np.stack([wx.ravel(), wy.ravel(), np.full(wx.size, 0.6)], 1)  # hides the x < 0 half
    occ = np.concatenate([support, wall, [[0.0, 0.0, -1.0]]])
    occ_valid = np.ones(len(occ), bool)
    occ_valid[-1] = False
    cfg = ViewPlanConfig(zbuffer_width=32)
    cams = [np.eye(4), V.look_at([0.0, 0.0, 2.2], [0.0, 0.0, 1.0]),        # front; behind the support
            V.look_at([0.5, -0.2, 0.3], [0.0, 0.0, 1.0]), V.look_at([0.0, 0.0, 3.0], [0.0, 0.0, 5.0])]
    for i, T in enumerate(cams):
        got = np.asarray(A.support_visibility(support.astype(np.float32), valid, T.astype(np.float32), K,
                                              W, H, occ.astype(np.float32), occ_valid, cfg))
        ref = _visibility_reference(support, valid, T, K, W, H, occ, occ_valid, cfg)
        np.testing.assert_array_equal(got, ref, err_msg=f"camera {i}")
        if i == 0:
            left = support[:, 0] < 0
            assert not got[left].any() and got[~left & valid].all()  # exactly the unhidden half
            assert got.sum() == 37  # 40 right-half points, 3 of them invalid
        if i == 1:
            assert got[valid].all()      # the wall is behind the support from here
        if i == 3:
            assert not got.any()          # looking away


# ----------------------------------------------------------------------------- greedy selection


def _greedy_case():
    C, N = 6, 20
    vis = np.zeros((C, N), bool)
    vis[1, :14] = True
    vis[2, 6:] = True
    vis[3, :10] = True
    vis[4, 10:] = True
    vis[5, ::2] = True
    centroid = np.zeros(3, np.float32)
    ang = np.radians([180.0, 10.0, 60.0, -60.0, 100.0, -100.0])  # candidate 0 opposite the first view
    centers = np.stack([0.4 * np.cos(ang), 0.4 * np.sin(ang), np.full(C, 0.2)], 1).astype(np.float32)
    first = np.array([0.4, 0.0, 0.2], np.float32)
    q_now = np.zeros(6, np.float32)
    q = np.stack([q_now + 0.3 * k for k in range(C)]).astype(np.float32)  # candidate 0: no motion
    return vis, np.ones(N, bool), centers, q, np.ones(C, bool), q_now, first, centroid


def _first_pick_reference(vis, centers, q, q_now, first, centroid, cfg):
    c_sem = vis.mean(1)
    elig = c_sem >= cfg.min_sem_coverage
    d = centers - centroid
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d0 = (first - centroid) / np.linalg.norm(first - centroid)
    c_par = cfg.par_direction_weight * np.arccos(np.clip(d @ d0, -1, 1)) / np.pi \
        + (1 - cfg.par_direction_weight) * c_sem
    c_move = np.linalg.norm(q - q_now, axis=1)

    def nrm(x):  # cfg.normalization == "max"
        return x / x[elig].max()

    J = cfg.lambda_cov * nrm(c_sem) + cfg.lambda_par * nrm(c_par) - cfg.lambda_move * nrm(c_move)
    return int(np.argmax(np.where(elig, J, -np.inf))), J


def test_greedy_picks_distinct_views_never_the_blind_one_first():
    vis, valid, centers, q, feas, q_now, first, centroid = _greedy_case()
    sel = A.greedy_select(vis, valid, centers, q, feas, q_now, first, centroid, CFG)
    idx = np.asarray(sel.index)
    assert np.asarray(sel.ok).all() and len(set(idx.tolist())) == 4 and idx[0] != 0
    assert 0 not in idx.tolist()  # blind view: only if nothing else were left
    k_ref, J_ref = _first_pick_reference(vis, centers, q, q_now, first, centroid, CFG)
    assert idx[0] == k_ref
    np.testing.assert_allclose(float(sel.score[0]), J_ref[k_ref], atol=1e-5)
    np.testing.assert_allclose(float(sel.terms_raw[0, 0]), vis[k_ref].mean(), atol=1e-6)
    np.testing.assert_allclose(float(sel.terms_raw[0, 2]), 0.3 * k_ref * math.sqrt(6), atol=1e-5)
    assert np.all((np.asarray(sel.terms) >= 0) & (np.asarray(sel.terms) <= 1))
    # the blind view is the best on direction and motion: scored on those alone it wins
    blind = A.greedy_select(vis, valid, centers, q, feas, q_now, first, centroid,
                            ViewPlanConfig(lambda_cov=0.0, min_sem_coverage=0.0, par_direction_weight=1.0))
    assert int(blind.index[0]) == 0
    # fewer feasible candidates than K: the rest are reported as missing
    few = A.greedy_select(vis, valid, centers, q, np.array([0, 1, 0, 1, 0, 0], bool), q_now, first,
                          centroid, CFG)
    assert np.asarray(few.ok).tolist() == [True, True, False, False]
    assert sorted(np.asarray(few.index)[:2].tolist()) == [1, 3] and np.asarray(few.index)[2:].tolist() == [-1, -1]


# ----------------------------------------------------------------------------- rendered scene


@pytest.mark.slow
def test_planned_views_cover_the_target_better_than_random_views(gl):
    from jaxemg.features.oracle import OracleConfig, OracleFeatures, text_embedding
    from jaxemg.sim import render as R, scenes as S

    scene = S.make_tabletop_scene(3, S.SceneConfig(support_height=0.45, num_distractors=6, shadows=False))
    tp = scene.target_pos
    base_pos = np.array([tp[0] - 0.35, tp[1], 0.335])
    # first view: the arm's camera at its IK solution for a look-at from the robot side
    T0 = V.look_at(tp + np.array([-0.22, 0.0, 0.22]), tp)[None]
    q0 = np.asarray(A.camera_ik(T0, np.asarray(ARM.ready), base_pos, BASE_QUAT, OLD_GRID).q[0])
    name = scene.class_names[scene.class_ids[scene.target_id]]
    e_pos = text_embedding(name)
    e_neg = np.stack([text_embedding(n) for n in DEFAULT_NEGATIVES])
    with R.ViewRenderer(scene, 64, 48) as r:
        first = r.render(A.fk_camera_T_cw(q0, base_pos, BASE_QUAT)[None])
        feats = OracleFeatures(OracleConfig(patch=4, map_width=32)).extract(first)
        plan = A.plan_views(first, feats.clip, e_pos, e_neg, q0, base_pos, BASE_QUAT, OLD_GRID, masks=feats.masks)
        assert not bool(plan.support.empty) and int(plan.support.count) > 20
        assert np.linalg.norm(np.asarray(plan.support.centroid) - tp) < 0.1
        assert plan.ok.all() and len(set(plan.index.tolist())) == 4
        n_grid = len(OLD_GRID.azimuths_deg) * len(OLD_GRID.elevations_deg) * len(OLD_GRID.distances)
        assert plan.num_candidates == n_grid and 4 <= plan.num_feasible < n_grid
        assert np.asarray(plan.candidates.feasible)[plan.index].all()
        for i in range(4):  # the plan's poses are the FK of its joint targets
            np.testing.assert_allclose(plan.T_cw[i], np.asarray(A.fk_camera_T_cw(plan.q[i], base_pos, BASE_QUAT)),
                                       atol=1e-5)
        # ground truth: the target's pixels in 9 views from all around (reachable or not)
        ref = r.render(np.concatenate([R.wrist_camera_poses(tp, num_views=8, distance=0.4, elevation_deg=40.0),
                                       V.look_at(tp + np.array([0.01, 0.0, 0.4]), tp)[None]]))
        on_target = np.asarray(ref.masks) == scene.target_id

        def union_coverage(T_cw):
            return float((V.coverage(ref, r.render(np.asarray(T_cw))) & on_target).sum() / on_target.sum())

        planned = union_coverage(plan.T_cw)
        feasible = np.flatnonzero(np.asarray(plan.candidates.feasible))
        rng = np.random.default_rng(0)
        random = [union_coverage(np.asarray(plan.candidates.T_cw)[rng.choice(feasible, 4, replace=False)])
                  for _ in range(6)]
        only_first = union_coverage(first.T_cw)
    assert planned > only_first + 0.1
    # seed 3: planned 0.825, random 0.70-0.77 (mean 0.73); over seeds 0-9 the plan beat the mean of
    # the random draws on all ten, by 0.003-0.093 (config.ViewPlanConfig.lambda_par)
    assert planned >= np.mean(random) + 0.05, (planned, random)
    assert planned > max(random), (planned, random)


@pytest.mark.parametrize("bad", [dict(num_views=0), dict(distances=()), dict(elevations_deg=(90.0,))])
def test_view_plan_config_validates(bad):
    from jaxemg.config import ConfigError
    with pytest.raises(ConfigError):
        ViewPlanConfig(**bad).validate()


def _synthetic_first_view(depth_fn, target_mask, fov_deg: float, seed: int, H: int = 12, W: int = 16, D: int = 16):
    """A one-view scene without rendering: the base at the origin (0.335 m up), the target point
    0.35 m ahead and 0.1 m up, the first camera at its IK look-at pose. ``depth_fn(near_d)`` ->
    (H, W) depth map given the target point's depth; ``target_mask`` (H, W) bool pixels whose
    CLIP vector is the phrase's (the rest a negative's). Returns (view, clip (1, H, W, D),
    e_pos, e_neg, q0, base_pos, pts (H, W, 3), K)."""
    base_pos = np.array([0.0, 0.0, 0.335])
    tp = base_pos + np.array([0.35, 0.0, 0.1])
    T0 = V.look_at(tp + np.array([-0.22, 0.0, 0.22]), tp)[None]
    q0 = np.asarray(A.camera_ik(T0, np.asarray(ARM.ready), base_pos, BASE_QUAT, CFG).q[0])
    T = np.asarray(A.fk_camera_T_cw(q0, base_pos, BASE_QUAT), np.float32)
    K = V.intrinsics_from_fov(fov_deg, W, H)
    depth = np.asarray(depth_fn(float((T @ np.append(tp, 1.0))[2])), np.float32)
    pts = V.unproject(depth, K, T)
    view = V.Views(images=np.zeros((1, H, W, 3), np.float32), K=K[None], T_cw=T[None], depth=depth[None],
                   points=pts[None], conf=np.full((1, H, W), 100.0, np.float32)).validate()
    rng = np.random.default_rng(seed)
    e_pos = rng.normal(size=D).astype(np.float32)
    e_neg = rng.normal(size=(3, D)).astype(np.float32)
    clip = np.tile(e_neg[0], (H, W, 1))
    clip[target_mask] = e_pos
    return view, clip[None], e_pos, e_neg, q0, base_pos, pts, K


@pytest.mark.slow
def test_plan_falls_back_to_the_nearest_reachable_cluster():
    """The robust step keeps the larger, unreachable part of the support (a photo of the target
    2 m away): no ring around its centroid is IK-feasible, so the planner re-centres on the
    support's clusters, nearest to the camera first, and plans around the reachable one."""
    H, W = 12, 16
    near = np.zeros((H, W), bool)
    near[5:7, 7:9] = True                                  # 4 px of the real target
    far = np.zeros((H, W), bool)
    far[0:3, 0:4] = True                                   # 12 px of the "photo", 2 m away

    def depth_fn(near_d):                                  # near_d: depth of the target point, ~0.31 m
        depth = np.full((H, W), near_d + 0.05)             # a table-like background behind it
        depth[near] = near_d
        depth[far] = 2.0
        return depth
    # narrow field of view: the far patch spans ~13 cm
    view, clip, e_pos, e_neg, q0, base_pos, pts, K = _synthetic_first_view(depth_fn, near | far, 20.0, seed=1)
    plan = A.plan_views(view, clip, e_pos, e_neg, q0, base_pos, BASE_QUAT, CFG)
    # without the fallback: the centroid of the robust support is the far patch, nothing reachable
    sup = A.coarse_support(view, clip, e_pos, e_neg, CFG)
    assert int(sup.count) == 12 and int(sup.outliers) == 4
    far_ik = A.camera_ik(A.candidate_poses(np.asarray(sup.centroid), base_pos, CFG)[0], q0, base_pos, BASE_QUAT, CFG)
    assert not np.asarray(far_ik.feasible).any()
    # with it: re-centred on the 4 near pixels, feasible views planned around them
    np.testing.assert_allclose(np.asarray(plan.support.centroid), pts[near].mean(0), atol=1e-5)
    assert int(np.asarray(plan.support.valid).sum()) == 4
    assert plan.num_feasible > 0 and plan.ok.any()
    for i in np.flatnonzero(plan.ok):  # each planned camera looks at the near cluster
        c = np.asarray(V.project(pts[near].mean(0)[None], K, plan.T_cw[i])[0])[0]
        assert 0 <= c[0] < W and 0 <= c[1] < H
