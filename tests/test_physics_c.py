"""C-MuJoCo physics backend (jaxemg.posture.physics_c): exactness against plain C MuJoCo,
agreement with MJX through the env, per-env randomization rows, batch shapes, no
recompilation.

Only ``test_env_matches_mjx`` compiles MJX (one jitted function of 16 envs x 50 steps,
called twice); everything else compiles in seconds because the physics is a callback.
"""
import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxemg.config import apply_overrides
from jaxemg.posture import randomization
from jaxemg.posture.config import PostureEnvConfig, RandomizationConfig
from jaxemg.posture.env import PostureEnv
from jaxemg.posture.model_info import model_info
from jaxemg.posture.physics_c import CMujocoPhysics

NSUB = 5
# MJX (float32) vs C MuJoCo (float64), 1 s of the env with zero residuals, DR off. Measured on
# 64 envs (2026-12, jax 0.10.2 CPU, mujoco 4.0.1, mjx 3.17.0): max |d base height| 2.5e-7 m,
# max |d leg angle| 2.3e-6 rad; the same for rows with one randomized field (mass, payload,
# gear, damping, armature, offset, kp, kd, friction >= 0.6) but for hypersensitive rows (below).
# A real physics mismatch is far larger: a 1% kp error gives 0.7 mm / 3.7e-3 rad, dropping the
# solver warm start 3.5 mm / 1.8e-2 rad. Tolerances: ~80x the measured noise, 35x below 1% kp.
HEIGHT_TOL = 2e-5
LEG_TOL = 2e-4


@pytest.fixture(scope="module")
def setup(model):
    info = model_info(model)
    return model, info


# the defaults plus contact softness and a log-uniform damping range, so every written field varies
DR_CFG = dataclasses.replace(RandomizationConfig(), contact_time_scale=(0.8, 2.0), contact_dmin_scale=(0.05, 1.0),
                             contact_width_scale=(1.0, 20.0), damping_scale=(0.5, 10.0),
                             log_uniform=("damping_scale", "contact_dmin_scale", "contact_width_scale"))


def _sample_dr(info, nbody, n, seed):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return jax.vmap(lambda k: randomization.sample(k, DR_CFG, info, nbody, 0.02))(keys)


def _reference_model(model, info, p):
    """A copy of ``model`` with one env's DR parameters written in by hand (numpy float64)."""
    m = copy.copy(model)
    p = jax.tree.map(lambda x: np.asarray(x, np.float64), p)
    g = info.gripper_body
    m.geom_friction[info.floor_geom, 0] = p.floor_friction
    m.geom_solref[info.floor_geom, 0] = model.geom_solref[info.floor_geom, 0] * p.contact_time_scale
    m.geom_solimp[info.floor_geom, 0] = model.geom_solimp[info.floor_geom, 0] * p.contact_dmin_scale
    m.geom_solimp[info.floor_geom, 2] = model.geom_solimp[info.floor_geom, 2] * p.contact_width_scale
    m.body_mass[:] = model.body_mass * p.mass_scale
    m.body_inertia[:] = model.body_inertia * p.mass_scale[:, None]
    m0 = m.body_mass[g]
    m.body_mass[g] = m0 + p.payload_mass
    m.body_ipos[g] = (m0 * model.body_ipos[g] + p.payload_mass * p.payload_com) / (m0 + p.payload_mass)
    m.actuator_gainprm[:12, 0] = info.leg_kp * p.kp_scale * p.motor_strength
    m.actuator_biasprm[:12, 1] = -info.leg_kp * p.kp_scale * p.motor_strength
    m.actuator_biasprm[:12, 2] = -info.leg_kd * p.kd_scale * p.motor_strength
    m.actuator_forcerange[:12, 0] = -info.torque_limit * p.motor_strength
    m.actuator_forcerange[:12, 1] = info.torque_limit * p.motor_strength
    m.dof_damping[6:18] = model.dof_damping[6:18] * p.damping_scale
    m.dof_armature[6:18] = model.dof_armature[6:18] * p.armature_scale
    m.qpos0[7:19] = model.qpos0[7:19] + p.joint_offset
    return m


def _start(info, nv, n):
    """Stand keyframe with per-env leg perturbations, and sinusoidal leg targets."""
    q = np.tile(info.keyframe_qpos[0].astype(np.float32), (n, 1))
    q[:, 7:19] += 0.1 * np.sin(np.arange(12) + np.arange(n)[:, None]).astype(np.float32)
    ctrl0 = np.concatenate([info.targets[0], info.arm_stow, np.zeros(2)]).astype(np.float32)
    return jnp.asarray(q), jnp.zeros((n, nv), jnp.float32), ctrl0


def _ctrls(ctrl0, t, n):
    k = np.arange(t)[:, None, None]
    wave = 0.25 * np.sin(0.15 * k + np.arange(n)[None, :, None] + np.arange(20)[None, None, :])
    return jnp.asarray(ctrl0 + wave * (np.arange(20) < 12), jnp.float32)


def _scan_fn(ph):
    @jax.jit
    def roll(dr, s, ctrls):
        def body(s, c):
            s = jax.vmap(lambda d, s, c: ph.step(d, s, c, NSUB))(dr, s, c)
            return s, (s.qpos, s.qvel, s.foot_pos, s.actuator_force, s.joint_torque, s.exact)
        return jax.lax.scan(body, s, ctrls)
    return roll


def _exact(x, nq, nv):
    """float64 [time, qpos, qvel, act, warmstart] from the state's uint32 bits."""
    x = np.ascontiguousarray(np.asarray(x)).view(np.float64)
    return x[..., 1:1 + nq], x[..., 1 + nq:1 + nq + nv], x[..., -nv:]


@pytest.mark.slow
def test_matches_plain_c_mujoco(setup):
    """3 envs with different DR parameters, 100 control steps of varying targets, with a qpos
    edit in JAX after 50 steps: bit-identical to ``mj_step`` on hand-randomized models."""
    model, info = setup
    nq, nv, n, t = model.nq, model.nv, 3, 100
    ph = CMujocoPhysics(model, info)
    dr = _sample_dr(info, model.nbody, n, seed=0)
    qpos, qvel, ctrl0 = _start(info, nv, n)
    ctrls = _ctrls(ctrl0, t, n)
    s = s_init = jax.jit(jax.vmap(ph.init, in_axes=(0, 0, 0, None)))(dr, qpos, qvel, ctrl0)
    roll = _scan_fn(ph)
    s, out1 = roll(dr, s, ctrls[:50])
    # An edit in JAX (as tests and pushes do) must reach the host: the edited element continues
    # from its float32 value, the rest from the exact float64 state.
    s = s.replace(qpos=s.qpos.at[:, 9].add(0.05), qvel=s.qvel.at[:, 0].add(0.3))
    s, out2 = roll(dr, s, ctrls[50:])
    out = [np.concatenate([a, b]) for a, b in zip(out1, out2)]
    assert roll._cache_size() == 1

    for i in range(n):
        m = _reference_model(model, info, jax.tree.map(lambda x: x[i], dr))
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(qpos[i], np.float64)
        mujoco.mj_kinematics(m, d)
        init = jax.tree.map(lambda x: np.asarray(x[i]), s_init)
        np.testing.assert_array_equal(init.foot_pos, d.site_xpos[info.foot_sites].astype(np.float32))
        np.testing.assert_array_equal(init.qacc_warmstart, 0.0)
        for k in range(t):
            if k == 50:
                d.qpos[9] = np.float64(np.float32(np.float32(d.qpos[9]) + np.float32(0.05)))
                d.qvel[0] = np.float64(np.float32(np.float32(d.qvel[0]) + np.float32(0.3)))
            d.ctrl[:] = np.asarray(ctrls[k, i], np.float64)
            for _ in range(NSUB):
                mujoco.mj_step(m, d)
            q64, v64, w64 = _exact(out[5][k, i], nq, nv)
            np.testing.assert_array_equal(q64, d.qpos, err_msg=f"env {i} step {k}")
            np.testing.assert_array_equal(v64, d.qvel, err_msg=f"env {i} step {k}")
            np.testing.assert_array_equal(w64, d.qacc_warmstart, err_msg=f"env {i} step {k}")
            np.testing.assert_array_equal(out[0][k, i], d.qpos.astype(np.float32))
            np.testing.assert_array_equal(out[1][k, i], d.qvel.astype(np.float32))
            np.testing.assert_array_equal(out[2][k, i], d.site_xpos[info.foot_sites].astype(np.float32))
            np.testing.assert_array_equal(out[3][k, i], d.actuator_force.astype(np.float32))
            np.testing.assert_array_equal(out[4][k, i], d.qfrc_actuator[6:18].astype(np.float32))
        # a real trajectory (finite, with contacts and large motion), not a trivially equal one
        assert np.all(np.isfinite(d.qpos)) and d.ncon > 0
        assert np.abs(d.qpos[7:19] - np.asarray(qpos[i])[7:19]).max() > 0.1


@pytest.mark.slow
def test_env_matches_mjx():
    """PostureEnv with backend "mujoco" vs "mjx": same reset keys, zero residuals, 1 s, DR off.
    A second call (same executables) runs 8 single-field DR variants x 2 reset keys to check
    that both backends write the parameters into the model alike."""
    n, t = 16, 50
    runs = {}
    for backend in ("mjx", "mujoco"):
        cfg = apply_overrides(PostureEnvConfig(), ["randomization.enabled=False", f"physics.backend={backend}"])
        env = PostureEnv(cfg)

        @jax.jit
        def run(keys, dr, env=env):
            s = jax.vmap(env.reset)(keys)
            s = s.replace(info=s.info.replace(dr=dr))

            def body(s, _):
                a = jnp.zeros((n, 13)).at[:, 12].set(jnp.where(s.info.mode == 1, 1.0, -1.0))
                s = jax.vmap(env.step)(s, a)
                return s, (s.physics.qpos, s.done)
            return jax.lax.scan(body, s, None, length=t)[1]
        runs[backend] = run
    info, nbody = env.info, env.mj_model.nbody
    keys = jax.random.split(jax.random.PRNGKey(11), n)
    nom = randomization.nominal(info, nbody, env.dt)
    robot = jnp.asarray(info.robot_bodies)
    j = jnp.arange(12) / 11.0
    variants = [nom,
                nom.replace(mass_scale=jnp.where(robot, 1.15, 1.0).astype(jnp.float32)),
                nom.replace(payload_mass=jnp.float32(0.45), payload_com=jnp.array([0.03, -0.02, 0.02], jnp.float32)),
                nom.replace(motor_strength=(0.85 + 0.2 * j).astype(jnp.float32)),
                nom.replace(damping_scale=(0.6 + 0.8 * j).astype(jnp.float32)),
                nom.replace(armature_scale=(1.4 - 0.8 * j).astype(jnp.float32)),
                nom.replace(joint_offset=(0.04 * jnp.sin(7 * j)).astype(jnp.float32)),
                nom.replace(floor_friction=jnp.float32(1.1), kp_scale=jnp.float32(1.1), kd_scale=jnp.float32(0.8))]
    stack = lambda ps: jax.tree.map(lambda *x: jnp.stack(x), *ps)  # noqa: E731
    for name, dr in (("nominal", stack([nom] * n)), ("randomized", stack(variants * 2))):
        (qm, dm), (qc, dc) = (jax.tree.map(np.asarray, runs[b](keys, dr)) for b in ("mjx", "mujoco"))
        assert dm.max() == 0 and dc.max() == 0, name
        dh = np.abs(qc[:, :, 2] - qm[:, :, 2]).max(0)
        dleg = np.abs(qc[:, :, 7:19] - qm[:, :, 7:19]).max((0, 2))
        print(f"{name}: max |dh| {dh.max():.2e} m, max |dleg| {dleg.max():.2e} rad")
        if name == "nominal":
            assert dh.max() < HEIGHT_TOL and dleg.max() < LEG_TOL, (dh.max(), dleg.max())
        else:
            # Some (key, parameter) rows pass a hypersensitive moment (contact onset at landing):
            # measured 3.0e-3 rad / 1.3e-4 m for the armature row with key 5, where scaling the
            # armature by 1.001 moves the C trajectory itself by 3.0e-3 rad while MJX moves 3e-5.
            # That happens for one reset key; a mis-written parameter shows for both. So: every
            # variant matches tightly for at least one of its two keys, and all rows stay close.
            pair = lambda x: np.stack([x[:8], x[8:]])  # noqa: E731
            assert np.all(pair(dh).min(0) < HEIGHT_TOL) and np.all(pair(dleg).min(0) < LEG_TOL), (dh, dleg)
            assert dh.max() < 2e-3 and dleg.max() < 0.03, (dh, dleg)
        # both height modes were exercised and the robots moved (settling, scripted arm)
        assert qc[-1, :, 2].min() < 0.22 and qc[-1, :, 2].max() > 0.3, name
        assert np.abs(qc[-1, :, 19:25] - qc[0, :, 19:25]).max() > 0.05, name
    for r in runs.values():
        assert r._cache_size() == 1


def test_dr_rows_differ_and_changed_rows_are_rewritten(setup):
    model, info = setup
    n = 2
    ph = CMujocoPhysics(model, info)
    nom = randomization.nominal(info, model.nbody, 0.02)
    dr = jax.tree.map(lambda x: jnp.stack([x, x]), nom)
    dr = dr.replace(kp_scale=jnp.array([0.8, 1.2], jnp.float32))
    qpos, qvel, ctrl0 = _start(info, model.nv, 1)
    qpos, qvel = jnp.tile(qpos, (n, 1)), jnp.tile(qvel, (n, 1))  # identical envs but for kp
    ctrls = _ctrls(ctrl0, 20, 1)
    ctrls = jnp.tile(ctrls, (1, n, 1))
    s0 = jax.jit(jax.vmap(ph.init, in_axes=(0, 0, 0, None)))(dr, qpos, qvel, ctrl0)
    roll = _scan_fn(ph)

    s, out = roll(dr, s0, ctrls)
    assert ph.stats["rows_written"] == 2  # first call: every row
    legs = np.asarray(out[0][:, :, 7:19])
    assert np.abs(legs[:, 0] - legs[:, 1]).max() > 1e-2  # softer servos track the targets worse
    assert np.abs(np.asarray(out[4][:, 0]) - np.asarray(out[4][:, 1])).max() > 0.1

    _, again = roll(dr, s0, ctrls)
    assert ph.stats["rows_written"] == 2  # same parameters every step: nothing rewritten
    np.testing.assert_array_equal(np.asarray(again[5]), np.asarray(out[5]))

    dr2 = dr.replace(kp_scale=jnp.array([0.8, 1.0], jnp.float32))
    _, changed = roll(dr2, s0, ctrls)
    assert ph.stats["rows_written"] == 3  # only row 1 changed
    np.testing.assert_array_equal(np.asarray(changed[5][:, 0]), np.asarray(out[5][:, 0]))
    fresh = CMujocoPhysics(model, info)
    _, ref = _scan_fn(fresh)(dr2, s0, ctrls)
    np.testing.assert_array_equal(np.asarray(changed[5]), np.asarray(ref[5]))
    assert not np.array_equal(np.asarray(changed[5][:, 1]), np.asarray(out[5][:, 1]))


@pytest.mark.slow
def test_batch_shapes(setup):
    """Unbatched inside jit, one vmap, and nested vmaps give the same physics."""
    model, info = setup
    ph = CMujocoPhysics(model, info)
    dr = _sample_dr(info, model.nbody, 6, seed=3)
    qpos, qvel, ctrl0 = _start(info, model.nv, 6)
    ctrl = _ctrls(ctrl0, 1, 6)[0]

    def one(d, q, v, c):
        s = ph.init(d, q, v, c)
        for _ in range(3):
            s = ph.step(d, s, c, NSUB)
        return s.exact, s.foot_pos

    flat = jax.jit(jax.vmap(one))(dr, qpos, qvel, ctrl)
    nested = jax.jit(jax.vmap(jax.vmap(one)))(*jax.tree.map(lambda x: x.reshape((2, 3) + x.shape[1:]),
                                                            (dr, qpos, qvel, ctrl)))
    single = jax.jit(one)(*jax.tree.map(lambda x: x[4], (dr, qpos, qvel, ctrl)))
    for a, b, c in zip(flat, nested, single):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b).reshape(a.shape))
        np.testing.assert_array_equal(np.asarray(a)[4], np.asarray(c))
    # an unbatched DR struct shared by a vmapped batch is broadcast to every row
    shared = jax.tree.map(lambda x: x[0], dr)
    out = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))(shared, qpos, qvel, ctrl)
    ref = jax.jit(jax.vmap(one))(jax.tree.map(lambda x: jnp.broadcast_to(x[0], x.shape), dr), qpos, qvel, ctrl)
    np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(ref[0]))


@pytest.mark.slow
def test_env_jit_vmap_scan_no_recompile():
    """The env (full DR, autoreset) under jit(vmap(scan(...))): finite, deterministic, one
    executable for calls with new values."""
    env = PostureEnv(apply_overrides(PostureEnvConfig(), ["physics.backend=mujoco"]))
    n, t = 8, 30
    traces = []

    @jax.jit
    @jax.vmap
    def rollout(key, actions):
        traces.append(1)

        def body(s, a):
            s = env.step_autoreset(s, a)
            return s, (s.physics.qpos, s.reward, s.done)
        return jax.lax.scan(body, env.reset(key), actions)[1]

    acts = lambda seed: jax.random.uniform(jax.random.PRNGKey(seed), (n, t, 13), minval=-1, maxval=1)  # noqa: E731
    keys = lambda seed: jax.random.split(jax.random.PRNGKey(seed), n)  # noqa: E731
    a = jax.tree.map(np.asarray, rollout(keys(0), acts(1)))
    b = jax.tree.map(np.asarray, rollout(keys(0), acts(1)))
    c = jax.tree.map(np.asarray, rollout(keys(2), acts(3)))
    assert rollout._cache_size() == 1 and len(traces) == 1
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    for x in a + c:
        assert np.all(np.isfinite(x))
    assert env.physics.stats["step_calls"] == 3 * t  # one host call per control step for the whole batch


def test_mj_step_loop_fallback_matches_batch(setup, monkeypatch):
    """Without mujoco.batch (older mujoco), a model pool and an mj_step loop give the same bits."""
    import jaxemg.posture.physics_c as physics_c
    model, info = setup
    dr = _sample_dr(info, model.nbody, 3, seed=5)
    qpos, qvel, ctrl0 = _start(info, model.nv, 3)
    ctrls = _ctrls(ctrl0, 10, 3)
    outs = []
    for batch_module in (physics_c.mj_batch, None):
        monkeypatch.setattr(physics_c, "mj_batch", batch_module)
        ph = CMujocoPhysics(model, info)
        s = jax.jit(jax.vmap(ph.init, in_axes=(0, 0, 0, None)))(dr, qpos, qvel, ctrl0)
        outs.append((s.foot_pos, _scan_fn(ph)(dr, s, ctrls)[1]))
    for a, b in zip(jax.tree.leaves(outs[0]), jax.tree.leaves(outs[1])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
