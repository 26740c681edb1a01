"""JAX arm FK/IK (jaxemg.robot.arm_kinematics) against MuJoCo's kinematics of the built model.

Tolerances: float32 FK vs float64 MuJoCo, base positions within +-2 m: positions 1e-5 m,
rotation matrix entries 1e-5 (observed about 3e-7 for both).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxemg.robot.transforms import quat_to_rot, rot_to_quat
from jaxemg.robot import arm_kinematics as ak
from jaxemg.robot import builder
from jaxemg.robot.arm_params import ARM

POS_TOL = 1e-5  # m
ROT_TOL = 1e-5

LO = np.array([l.range[0] for l in ARM.links])
HI = np.array([l.range[1] for l in ARM.links])


@pytest.fixture(scope="module")
def model():
    return builder.build_model()


def _random_quat(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _random_batch(n, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(LO, HI, size=(n, 6))
    base_pos = rng.uniform(-2.0, 2.0, size=(n, 3))
    base_quat = _random_quat(rng, n)
    return q, base_pos, base_quat


def _mujoco_frames(model, q, base_pos, base_quat):
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[0:3], data.qpos[3:7], data.qpos[19:25] = base_pos, base_quat, q
    mujoco.mj_kinematics(model, data)
    bid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in ak.body_names()]
    assert min(bid) >= 0
    tcp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "wrist_cam_cv")
    assert tcp >= 0 and cam >= 0
    return dict(link_pos=data.xpos[bid].copy(), link_rot=data.xmat[bid].reshape(-1, 3, 3).copy(),
                tcp_pos=data.site_xpos[tcp].copy(), tcp_rot=data.site_xmat[tcp].reshape(3, 3).copy(),
                cam_pos=data.site_xpos[cam].copy(), cam_rot=data.site_xmat[cam].reshape(3, 3).copy())


def test_arm_qpos_layout_matches_builder(model):
    assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, 0) == "root"
    for i, link in enumerate(ARM.links):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{link.name}_joint")
        assert model.jnt_qposadr[jid] == builder.ARM_QPOS.start + i
        np.testing.assert_allclose(model.jnt_range[jid], link.range)


def test_fk_matches_mujoco(model):
    q, bp, bq = _random_batch(24, seed=0)
    for i in range(len(q)):
        ref = _mujoco_frames(model, q[i], bp[i], bq[i])
        fk = ak.forward_kinematics(q[i], bp[i], bq[i])
        for key in ("link_pos", "tcp_pos", "cam_pos"):
            np.testing.assert_allclose(np.asarray(getattr(fk, key)), ref[key], atol=POS_TOL, rtol=0, err_msg=key)
        for key in ("link_rot", "tcp_rot", "cam_rot"):
            np.testing.assert_allclose(np.asarray(getattr(fk, key)), ref[key], atol=ROT_TOL, rtol=0, err_msg=key)
        assert fk.tcp_pos.dtype == jnp.float32 and fk.link_pos.shape == (7, 3) and fk.link_rot.shape == (7, 3, 3)


def test_fk_base_frame_default(model):
    q, _, _ = _random_batch(4, seed=1)
    for qi in q:
        ref = _mujoco_frames(model, qi, np.zeros(3), np.array([1.0, 0, 0, 0]))
        fk = ak.forward_kinematics(qi)
        np.testing.assert_allclose(np.asarray(fk.tcp_pos), ref["tcp_pos"], atol=POS_TOL, rtol=0)
        np.testing.assert_allclose(np.asarray(fk.cam_rot), ref["cam_rot"], atol=ROT_TOL, rtol=0)
    # Zero configuration: arm stretched along base +x at the shoulder height.
    fk0 = ak.forward_kinematics(jnp.zeros(6))
    sh = np.array(ARM.shoulder_pos)
    np.testing.assert_allclose(np.asarray(fk0.tcp_pos), sh + [ARM.reach, 0, 0], atol=1e-6)
    # The camera's optical axis (+z) points forward and down by camera_pitch.
    np.testing.assert_allclose(np.asarray(fk0.cam_rot[:, 2]),
                               [np.cos(ARM.camera_pitch), 0, -np.sin(ARM.camera_pitch)], atol=1e-6)


def test_fk_vmap_equals_per_sample():
    q, bp, bq = _random_batch(20, seed=2)
    batched = jax.vmap(ak.forward_kinematics)(q, bp, bq)
    assert batched.link_pos.shape == (20, 7, 3) and batched.cam_rot.shape == (20, 3, 3)
    for i in range(len(q)):
        single = ak.forward_kinematics(q[i], bp[i], bq[i])
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single)):
            np.testing.assert_allclose(np.asarray(a[i]), np.asarray(b), atol=1e-6, rtol=0)


@pytest.mark.slow
def test_jacobian_matches_autodiff():
    q, bp, bq = _random_batch(5, seed=3)
    for i in range(len(q)):
        qi = jnp.asarray(q[i], jnp.float32)
        J = ak.tcp_jacobian(qi, bp[i], bq[i])
        Jp = jax.jacfwd(lambda x: ak.forward_kinematics(x, bp[i], bq[i]).tcp_pos)(qi)
        np.testing.assert_allclose(np.asarray(J[:3]), np.asarray(Jp), atol=1e-5)
        R = ak.forward_kinematics(qi, bp[i], bq[i]).tcp_rot
        dR = jax.jacfwd(lambda x: ak.forward_kinematics(x, bp[i], bq[i]).tcp_rot)(qi)  # (3, 3, 6)
        for j in range(6):
            W = np.asarray(dR[:, :, j] @ R.T)  # skew(omega_j)
            np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], np.asarray(J[3:, j]), atol=1e-5)


@pytest.mark.slow
def test_rotation_helpers():
    rng = np.random.default_rng(4)
    quats = _random_quat(rng, 50)
    R = quat_to_rot(quats)
    q_back = np.asarray(rot_to_quat(R))
    same = np.minimum(np.abs(q_back - quats).max(1), np.abs(q_back + quats).max(1))
    assert same.max() < 1e-5
    # Small rotation about a known axis is recovered accurately.
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for angle in (1e-4, 1e-2, 1.0, 3.0):
        qa = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
        vec, ang = ak.rotation_error(quat_to_rot(qa) @ R[0], R[0])
        np.testing.assert_allclose(np.asarray(vec), angle * axis, rtol=2e-3, atol=2e-6)
        assert abs(float(ang) - angle) < 2e-3 * angle + 2e-6


def _fk_targets(n, seed):
    q, bp, bq = _random_batch(n, seed)
    fk = jax.vmap(ak.forward_kinematics)(q, bp, bq)
    return q, bp.astype(np.float32), bq.astype(np.float32), fk


@pytest.mark.slow
def test_ik_position_reaches_fk_targets():
    q_true, bp, bq, fk = _fk_targets(48, seed=5)
    seeds = ak.ik_seeds()
    # Different start: no seed equals the configuration that produced the target.
    assert np.abs(np.asarray(seeds)[None] - q_true[:, None]).max(-1).min() > 0.1
    res = jax.jit(jax.vmap(lambda t, p, r: ak.solve_ik_multi_seed(t, seeds, p, r)))(fk.tcp_pos, bp, bq)
    rate = float(np.mean(np.asarray(res.feasible)))
    assert rate >= 0.95, rate
    ok = np.asarray(res.feasible)
    assert np.all(np.asarray(res.pos_err)[ok] < 1e-3)
    assert np.all(np.asarray(res.within_limits))
    q = np.asarray(res.q)
    assert np.all(q >= LO - 1e-6) and np.all(q <= HI + 1e-6)
    # Reported error agrees with an independent FK of the solution.
    check = jax.vmap(ak.forward_kinematics)(res.q, bp, bq).tcp_pos
    np.testing.assert_allclose(np.linalg.norm(np.asarray(check - fk.tcp_pos), axis=-1),
                               np.asarray(res.pos_err), atol=1e-5)
    # Single seed (ready pose) alone also does well on this batch.
    single = jax.vmap(lambda t, p, r: ak.solve_ik(t, jnp.asarray(ARM.ready), p, r))(fk.tcp_pos, bp, bq)
    assert float(np.mean(np.asarray(single.feasible))) >= 0.85


def test_ik_far_target_infeasible():
    seeds = ak.ik_seeds()
    shoulder = np.array(ARM.shoulder_pos)
    for direction in ([1.0, 0, 0], [0, 1.0, 0], [0.6, 0, -0.8], [-1.0, 0, 0]):
        target = shoulder + 2.0 * np.asarray(direction)
        res = ak.solve_ik_multi_seed(target, seeds)
        assert not bool(res.feasible)
        assert float(res.pos_err) > 2.0 - ARM.reach - 1e-3
        assert bool(res.within_limits)


@pytest.mark.slow
def test_ik_with_orientation():
    q_true, bp, bq, fk = _fk_targets(24, seed=6)
    seeds = ak.ik_seeds(num_random=16)
    res = jax.jit(jax.vmap(lambda t, R, p, r: ak.solve_ik_multi_seed(t, seeds, p, r, target_rot=R)))(
        fk.tcp_pos, fk.tcp_rot, bp, bq)
    ok = np.asarray(res.feasible)
    assert ok.mean() >= 0.9, ok.mean()
    assert np.all(np.asarray(res.pos_err)[ok] < 1e-3)
    assert np.all(np.asarray(res.rot_err)[ok] < 1e-2)
    got = jax.vmap(ak.forward_kinematics)(res.q, bp, bq).tcp_rot
    dev = np.abs(np.asarray(got) - np.asarray(fk.tcp_rot)).max(axis=(1, 2))
    assert np.all(dev[ok] < 2e-2)
    # Position-only IK does not report an orientation error.
    pos_only = ak.solve_ik(fk.tcp_pos[0], jnp.asarray(ARM.ready), bp[0], bq[0])
    assert float(pos_only.rot_err) == 0.0


def test_ik_clamps_start_and_respects_limits():
    target = jnp.asarray([0.35, 0.1, 0.1])
    start = jnp.asarray(ARM.ready, jnp.float32).at[3].set(LO[3] - 1.0).at[4].set(HI[4] + 1.0)
    res = ak.solve_ik(target, start)
    ref = ak.solve_ik(target, jnp.clip(start, LO, HI))  # same as starting from the clamped start
    np.testing.assert_allclose(np.asarray(res.q), np.asarray(ref.q), atol=1e-6)
    assert bool(res.within_limits) and bool(res.feasible)
    # A start with every joint at its upper limit is a constrained local minimum for this
    # target (every descent direction leaves the box): IK stays inside the limits, reports
    # infeasible, and multi-seed IK finds the solution.
    stuck = ak.solve_ik(target, jnp.asarray(HI + 1.0, jnp.float32))
    assert bool(stuck.within_limits) and not bool(stuck.feasible)
    assert np.all(np.asarray(stuck.q) <= HI + 1e-6)
    assert bool(ak.solve_ik_multi_seed(target, ak.ik_seeds()).feasible)


def test_jitted_ik_does_not_recompile():
    traces = []

    def run(target, q0, base_pos, base_quat):
        traces.append(1)
        return ak.solve_ik(target, q0, base_pos, base_quat)

    f = jax.jit(run)
    r1 = f(jnp.asarray([0.3, 0.1, 0.2]), jnp.asarray(ARM.ready), jnp.zeros(3), jnp.asarray([1.0, 0, 0, 0]))
    r2 = f(jnp.asarray([0.85, 0.0, 0.4]), jnp.asarray(ARM.stow), jnp.asarray([0.5, 0.1, 0.3]),
           jnp.asarray([0.99, 0.0, 0.05, 0.1]))
    assert len(traces) == 1
    assert bool(r1.feasible) and bool(r2.feasible)
    # The module-level jit of solve_ik caches one executable for new float values too.
    if hasattr(ak.solve_ik, "_cache_size"):
        before = ak.solve_ik._cache_size()
        ak.solve_ik(np.array([0.3, 0.0, 0.1], np.float32), np.array(ARM.ready, np.float32))
        ak.solve_ik(np.array([0.2, 0.1, 0.0], np.float32), np.array(ARM.stow, np.float32))
        assert ak.solve_ik._cache_size() <= before + 1


def test_ik_seeds_deterministic():
    a, b = ak.ik_seeds(num_random=5), ak.ik_seeds(num_random=5)
    assert a.shape == (13, 6) and a.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(a[0]), ARM.ready, atol=1e-7)
    np.testing.assert_allclose(np.asarray(a[1]), ARM.stow, atol=1e-7)
    assert np.all(np.asarray(a) >= LO - 1e-6) and np.all(np.asarray(a) <= HI + 1e-6)
