"""Pre-manipulation stance and analytic reachability (jaxemg.posture.stance)."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.robot.transforms import quat_to_rot, yaw_of_quat
from jaxemg.robot import stance as st
from jaxemg.robot import arm_kinematics as ak
from jaxemg.robot import builder, poses
from jaxemg.robot.arm_params import ARM

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0], np.float32)


def _yaw_quat(yaw):
    yaw = np.asarray(yaw, np.float64)
    return np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=-1).astype(np.float32)


def _quat_mul(a, b):
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def _random_quat(rng, n):
    q = rng.normal(size=(n, 4))
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def _angle_diff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


def _reference_stance(x, y, z, d_x=0.35, d_y=0.20, crouch_below=0.30):
    sign = (y > 0) - (y < 0)
    return x - d_x, y - sign * d_y, math.atan2(y, x), 1 if z < crouch_below else 0


@pytest.fixture(scope="module")
def heights():
    return st.heights_tuple(poses.mode_heights(builder.build_model()))


def test_stance_matches_scalar_reference():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 1.0], size=(200, 3)).astype(np.float32)
    pts[:10, 1] = 0.0    # on the heading line: sign(0) = 0 -> y* = y_obj
    pts[10:20, 2] = 0.30  # exactly at the threshold -> stand
    pts[20:25, 2] = np.nextafter(np.float32(0.30), np.float32(0.0))  # just below -> crouch
    for d_x, d_y, below in ((0.35, 0.20, 0.30), (0.5, 0.1, 0.45)):
        s = st.stance(pts, d_x, d_y, below)
        assert s.mode.dtype == jnp.int32
        for i, (x, y, z) in enumerate(pts.astype(np.float64)):
            rx, ry, rpsi, rmode = _reference_stance(float(x), float(y), float(np.float32(z)), d_x, d_y, below)
            assert abs(float(s.x[i]) - rx) < 1e-6
            assert abs(float(s.y[i]) - ry) < 1e-6
            assert _angle_diff(float(s.psi[i]), rpsi) < 1e-6
            if abs(float(z) - below) > 1e-6:
                assert int(s.mode[i]) == rmode
    s = st.stance(pts)
    np.testing.assert_array_equal(np.asarray(s.y[:10]), 0.0)
    np.testing.assert_array_equal(np.asarray(s.mode[10:20]), poses.MODES.index("stand"))
    np.testing.assert_array_equal(np.asarray(s.mode[20:25]), poses.MODES.index("crouch"))
    assert poses.MODES[int(st.stance(jnp.asarray([1.0, 0.5, 0.05])).mode)] == "crouch"
    assert poses.MODES[int(st.stance(jnp.asarray([1.0, 0.5, 0.75])).mode)] == "stand"


def test_batched_shapes_and_jit():
    p = jnp.ones((4, 5, 3)) * jnp.asarray([0.8, -0.3, 0.2])
    s = jax.jit(st.stance)(p)
    for leaf in (s.x, s.y, s.psi, s.mode):
        assert leaf.shape == (4, 5)
    bp = jnp.zeros((4, 5, 3))
    bq = jnp.broadcast_to(jnp.asarray(IDENTITY), (4, 5, 4))
    sw = jax.jit(st.stance_in_world)(p, bp, bq)
    assert sw.x.shape == (4, 5) and sw.mode.shape == (4, 5)
    r = jax.jit(st.reachability)(p, bp, bq)
    assert r.distance.shape == r.margin.shape == r.reachable.shape == r.score.shape == (4, 5)
    rm = st.reachability_for_mode(p, jnp.zeros((4, 5), jnp.int32), (0.33, 0.18))
    assert rm.margin.shape == (4, 5)
    # Single point with a batch of bases broadcasts.
    r1 = st.reachability(jnp.asarray([0.4, 0.0, 0.3]), bp, bq)
    assert r1.margin.shape == (4, 5)


def test_yaw_and_footprint_round_trip():
    rng = np.random.default_rng(1)
    n = 64
    yaw = rng.uniform(-np.pi, np.pi, n)
    np.testing.assert_allclose(_angle_diff(yaw_of_quat(_yaw_quat(yaw)), yaw), 0.0, atol=1e-5)
    # Roll/pitch are ignored: tilting about the body x/y axes keeps the yaw of the heading
    # (small tilts; a pure body-x roll never changes the heading).
    roll = rng.uniform(-0.5, 0.5, n)
    q_roll = np.stack([np.cos(roll / 2), np.sin(roll / 2), 0 * roll, 0 * roll], -1)
    np.testing.assert_allclose(_angle_diff(yaw_of_quat(_quat_mul(_yaw_quat(yaw), q_roll)), yaw), 0,
                               atol=1e-5)

    p = rng.uniform(-3, 3, (n, 3)).astype(np.float32)
    bp = rng.uniform(-3, 3, (n, 3)).astype(np.float32)
    bq = _random_quat(rng, n)
    fp = st.world_to_footprint(p, bp, bq)
    np.testing.assert_allclose(np.asarray(st.footprint_to_world(fp, bp, bq)), p, atol=1e-5)
    # z is the world height; the horizontal distance to the footprint origin is preserved.
    np.testing.assert_allclose(np.asarray(fp[:, 2]), p[:, 2], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(fp[:, :2]), axis=1),
                               np.linalg.norm(p[:, :2] - bp[:, :2], axis=1), atol=1e-5)
    # A point straight ahead of a yawed base lies on the footprint +x axis.
    ahead = bp * [1, 1, 0] + np.stack([np.cos(yaw), np.sin(yaw), np.full(n, 0.4)], -1).astype(np.float32)
    fa = np.asarray(st.world_to_footprint(ahead, bp, _yaw_quat(yaw)))
    np.testing.assert_allclose(fa, np.tile([1.0, 0.0, 0.4], (n, 1)), atol=1e-5)


def test_stance_invariant_under_yaw_and_translation():
    rng = np.random.default_rng(2)
    n = 64
    bp = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    bp[:, 2] = rng.uniform(0.15, 0.4, n)
    yaw0 = rng.uniform(-np.pi, np.pi, n)
    bq = _yaw_quat(yaw0)
    obj = (bp * [1, 1, 0] + rng.uniform([-1, -1, 0], [1, 1, 1], (n, 3))).astype(np.float32)
    # Rigid motion of the whole scene: yaw rotation by a about z, then translation t.
    a = rng.uniform(-np.pi, np.pi, n)
    t = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    t[:, 2] = 0.0
    c, s = np.cos(a), np.sin(a)

    def move(p):
        return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], -1) + t

    bp2, obj2 = move(bp).astype(np.float32), move(obj).astype(np.float32)
    bq2 = _quat_mul(_yaw_quat(a), bq).astype(np.float32)

    f1 = st.stance(st.world_to_footprint(obj, bp, bq))
    f2 = st.stance(st.world_to_footprint(obj2, bp2, bq2))
    np.testing.assert_allclose(np.asarray(f1.x), np.asarray(f2.x), atol=2e-5)
    np.testing.assert_allclose(np.asarray(f1.y), np.asarray(f2.y), atol=2e-5)
    assert _angle_diff(f1.psi, f2.psi).max() < 1e-4
    np.testing.assert_array_equal(np.asarray(f1.mode), np.asarray(f2.mode))

    w1 = st.stance_in_world(obj, bp, bq)
    w2 = st.stance_in_world(obj2, bp2, bq2)
    xy1 = np.stack([np.asarray(w1.x), np.asarray(w1.y), np.zeros(n)], -1)
    np.testing.assert_allclose(move(xy1)[:, :2], np.stack([w2.x, w2.y], -1), atol=5e-5)
    assert _angle_diff(np.asarray(w1.psi) + a, w2.psi).max() < 1e-4
    np.testing.assert_array_equal(np.asarray(w1.mode), np.asarray(w2.mode))
    # With the robot at the origin facing +x, world and footprint stance agree.
    w0 = st.stance_in_world(obj, np.zeros(3, np.float32), IDENTITY)
    f0 = st.stance(obj)
    np.testing.assert_allclose(np.asarray(w0.x), np.asarray(f0.x), atol=1e-6)
    np.testing.assert_allclose(np.asarray(w0.psi), np.asarray(f0.psi), atol=1e-6)


def test_reachability_definition():
    sh = np.array(ARM.shoulder_pos, np.float32)
    d = np.array([0.05, 0.10, 0.3, ARM.reach, 0.7], np.float32)
    r = st.reachability(sh + d[:, None] * [0, 0.6, 0.8], np.zeros(3, np.float32), IDENTITY)
    np.testing.assert_allclose(np.asarray(r.distance), d, atol=1e-6)
    np.testing.assert_allclose(np.asarray(r.margin), np.minimum(ARM.reach - d, d - 0.10), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(r.reachable), [False, False, True, False, False])
    np.testing.assert_allclose(np.asarray(r.score), 1 / (1 + np.exp(-np.asarray(r.margin) / 0.03)), atol=1e-6)
    assert np.all((np.asarray(r.score) > 0) & (np.asarray(r.score) < 1))
    # The shoulder is on the J1 axis: its position does not depend on J1 (FK body 3 = J2 origin).
    for j1 in (-2.0, 0.0, 1.3):
        fk = ak.forward_kinematics(jnp.asarray([j1, 0.3, -0.2, 0.1, 0.4, 0.0]))
        np.testing.assert_allclose(np.asarray(fk.link_pos[2]), sh, atol=1e-6)


@pytest.mark.slow
def test_reachability_consistent_with_ik():
    rng = np.random.default_rng(3)
    n = 320
    local = rng.uniform([0.1, -0.55, -0.45], [0.6, 0.55, 0.75], (n, 3)).astype(np.float32)
    bp = np.array([0.3, -0.2, 0.33], np.float32)
    bq = _quat_mul(_yaw_quat(0.7), np.array([np.cos(0.05), np.sin(0.05), 0, 0])).astype(np.float32)  # yaw + 0.1 rad roll
    R = np.asarray(quat_to_rot(bq))
    world = (bp + local @ R.T).astype(np.float32)
    r = st.reachability(world, bp, bq)
    seeds = ak.ik_seeds()
    res = jax.jit(jax.vmap(lambda t: ak.solve_ik_multi_seed(t, seeds, bp, bq)))(world)
    margin, ok, err = np.asarray(r.margin), np.asarray(res.feasible), np.asarray(res.pos_err)
    inside, outside = margin > 0.02, margin < -0.02
    assert inside.sum() >= 60 and outside.sum() >= 60
    rate = ok[inside].mean()
    assert rate >= 0.9, rate
    assert err[outside].min() > 0.01, err[outside].min()
    # IK's residual outside the outer shell is at least the shell distance (exact outer bound).
    outer = outside & (np.asarray(r.distance) > ARM.reach)
    assert np.all(err[outer] >= np.asarray(r.distance)[outer] - ARM.reach - 1e-4)


def test_reachability_for_mode_matches_base_pose(heights):
    rng = np.random.default_rng(4)
    n = 50
    p_fp = rng.uniform([-0.5, -0.6, 0.0], [1.0, 0.6, 1.0], (n, 3)).astype(np.float32)
    mode = rng.integers(0, 2, n).astype(np.int32)
    rm = st.reachability_for_mode(p_fp, mode, heights)
    h = np.asarray(heights, np.float32)[mode]
    # Equivalent level base at the footprint origin ...
    r0 = st.reachability(p_fp, np.stack([np.zeros(n), np.zeros(n), h], -1).astype(np.float32),
                         np.tile(IDENTITY, (n, 1)))
    # ... and anywhere in the world with any yaw, the object moved along with it.
    bp = np.concatenate([rng.uniform(-2, 2, (n, 2)), h[:, None]], 1).astype(np.float32)
    bq = _yaw_quat(rng.uniform(-np.pi, np.pi, n))
    r1 = st.reachability(st.footprint_to_world(p_fp, bp, bq), bp, bq)
    for r in (r0, r1):
        np.testing.assert_allclose(np.asarray(rm.distance), np.asarray(r.distance), atol=2e-5)
        np.testing.assert_allclose(np.asarray(rm.margin), np.asarray(r.margin), atol=2e-5)
        np.testing.assert_allclose(np.asarray(rm.score), np.asarray(r.score), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(rm.reachable), np.asarray(r0.reachable))


@pytest.mark.slow
def test_mode_heights_select_reachable_mode(heights):
    stand, crouch = poses.MODES.index("stand"), poses.MODES.index("crouch")
    assert heights[stand] > heights[crouch] > 0
    floor = jnp.asarray([0.35, 0.0, 0.03])
    high = jnp.asarray([0.35, 0.0, 0.80])
    assert bool(st.reachability_for_mode(floor, crouch, heights).reachable)
    assert not bool(st.reachability_for_mode(floor, stand, heights).reachable)
    assert bool(st.reachability_for_mode(high, stand, heights).reachable)
    assert not bool(st.reachability_for_mode(high, crouch, heights).reachable)
    # The stance rule's own mode choice agrees for these two objects.
    assert int(st.stance(floor).mode) == crouch and int(st.stance(high).mode) == stand
    # And IK agrees with the analytic verdict (level base at the mode height, multi-seed).
    seeds = ak.ik_seeds()
    for p, mode, expect in ((floor, crouch, True), (floor, stand, False), (high, stand, True),
                            (high, crouch, False)):
        res = ak.solve_ik_multi_seed(p, seeds, jnp.asarray([0.0, 0.0, heights[mode]]), IDENTITY)
        assert bool(res.feasible) == expect
