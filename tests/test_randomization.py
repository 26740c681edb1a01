"""Domain randomization: samples stay inside their ranges, differ across envs, and land in
the right MJX model fields."""
import dataclasses

import jax
import numpy as np
import pytest
from mujoco import mjx

from jaxemg.posture import randomization as R
from jaxemg.posture.config import RandomizationConfig
from jaxemg.posture.model_info import model_info

N = 256


@pytest.fixture(scope="module")
def setup(model):
    info = model_info(model)
    cfg = RandomizationConfig()
    params = jax.jit(jax.vmap(lambda k: R.sample(k, cfg, info, model.nbody, 0.02)))(
        jax.random.split(jax.random.PRNGKey(0), N))
    return info, cfg, params


@pytest.mark.parametrize("name", ["floor_friction", "payload_mass", "payload_com", "kp_scale", "kd_scale",
                                  "motor_strength", "damping_scale", "armature_scale", "joint_offset",
                                  "push_velocity"])
@pytest.mark.slow
def test_inside_ranges_and_different_across_envs(setup, name):
    _, cfg, p = setup
    lo, hi = getattr(cfg, name)
    x = np.asarray(getattr(p, name))
    assert x.min() >= lo and x.max() <= hi, name
    assert np.unique(x.reshape(N, -1)[:, 0]).size > N * 0.9, f"{name} barely varies across envs"
    # Samples cover the range (not stuck in a corner).
    assert x.min() < lo + 0.2 * (hi - lo) and x.max() > hi - 0.2 * (hi - lo)


def test_discrete_and_mass_params(setup, model):
    info, cfg, p = setup
    lat = np.asarray(p.latency)
    assert set(np.unique(lat)) == set(range(cfg.max_latency + 1))
    steps = np.asarray(p.push_interval)
    assert steps.min() >= round(cfg.push_interval[0] / 0.02) and steps.max() <= round(cfg.push_interval[1] / 0.02)
    ms = np.asarray(p.mass_scale)
    robot = info.robot_bodies
    assert np.all(ms[:, ~robot] == 1.0)
    assert ms[:, robot].min() >= cfg.mass_scale[0] and ms[:, robot].max() <= cfg.mass_scale[1]


def test_disabled_gives_nominal(model):
    info = model_info(model)
    cfg = dataclasses.replace(RandomizationConfig(), enabled=False)
    p = R.sample(jax.random.PRNGKey(1), cfg, info, model.nbody, 0.02)
    assert float(p.kp_scale) == 1.0 and float(p.payload_mass) == 0.0 and int(p.latency) == 0
    np.testing.assert_array_equal(np.asarray(p.mass_scale), 1.0)


@pytest.mark.slow
def test_apply_writes_model_fields(setup, model):
    info, _, p = setup
    mx = mjx.put_model(model, impl="jax")
    one = jax.tree.map(lambda x: x[3], p)
    out = R.apply(mx, one, info)
    g = info.gripper_body
    np.testing.assert_allclose(out.geom_friction[info.floor_geom, 0], one.floor_friction, rtol=1e-6)
    s = np.asarray(one.motor_strength)
    np.testing.assert_allclose(out.actuator_gainprm[:12, 0], info.leg_kp * one.kp_scale * s, rtol=1e-6)
    np.testing.assert_allclose(out.actuator_biasprm[:12, 1], -info.leg_kp * one.kp_scale * s, rtol=1e-6)
    np.testing.assert_allclose(out.actuator_biasprm[:12, 2], -info.leg_kd * one.kd_scale * s, rtol=1e-6)
    np.testing.assert_allclose(out.actuator_forcerange[:12, 1], info.torque_limit * s, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.actuator_gear[:12, 0]), 1.0)  # the gear would move the PD target
    np.testing.assert_allclose(out.qpos0[7:19], model.qpos0[7:19] + np.asarray(one.joint_offset), atol=1e-7)
    np.testing.assert_allclose(out.dof_damping[6:18], model.dof_damping[6:18] * np.asarray(one.damping_scale), rtol=1e-6)
    # Arm actuators and non-leg dofs are untouched.
    np.testing.assert_array_equal(np.asarray(out.actuator_gainprm[12:]), model.actuator_gainprm[12:].astype(np.float32))
    # Payload: gripper mass grows by the payload; the combined centre of mass is the weighted mean.
    m_grip = model.body_mass[g] * float(one.mass_scale[g])
    assert float(out.body_mass[g]) == pytest.approx(m_grip + float(one.payload_mass), rel=1e-6)
    com = (m_grip * model.body_ipos[g] + float(one.payload_mass) * np.asarray(one.payload_com)) / (m_grip + float(one.payload_mass))
    np.testing.assert_allclose(np.asarray(out.body_ipos[g]), com, atol=1e-6)
    # Total robot mass moves by mass scaling + payload only.
    total = float(np.sum(np.asarray(out.body_mass)[info.robot_bodies]))
    expect = float(np.sum(model.body_mass[info.robot_bodies] * np.asarray(one.mass_scale)[info.robot_bodies])) + float(one.payload_mass)
    assert total == pytest.approx(expect, rel=1e-5)


@pytest.mark.slow
def test_log_uniform_ranges_and_contact_softness_reach_the_floor(model):
    """Fields in ``log_uniform`` are uniform in log space (median at the geometric mean, inside
    the range); the contact scales multiply the floor's solref time constant and solimp dmin /
    width and nothing else; a log-uniform field with a bound <= 0 or an unknown name is refused."""
    info = model_info(model)
    cfg = dataclasses.replace(RandomizationConfig(), damping_scale=(0.5, 32.0), contact_time_scale=(0.8, 2.0),
                              contact_dmin_scale=(0.05, 1.0), contact_width_scale=(1.0, 20.0),
                              log_uniform=("damping_scale", "contact_dmin_scale", "contact_width_scale"))
    cfg.validate()
    p = jax.jit(jax.vmap(lambda k: R.sample(k, cfg, info, model.nbody, 0.02)))(jax.random.split(jax.random.PRNGKey(2), 4096))
    d = np.asarray(p.damping_scale)
    assert d.min() >= 0.5 * (1 - 1e-6) and d.max() <= 32.0 * (1 + 1e-6)
    assert np.median(d) == pytest.approx(4.0, rel=0.08)          # sqrt(0.5 * 32); uniform would give 16.25
    assert np.mean(np.log(d) < np.log(2.0)) == pytest.approx(1 / 3, abs=0.03)
    t = np.asarray(p.contact_time_scale)
    assert np.median(t) == pytest.approx(1.4, rel=0.05)           # plain uniform
    # the other fields' draws are those of the defaults' (their own keys)
    p0 = jax.jit(jax.vmap(lambda k: R.sample(k, RandomizationConfig(), info, model.nbody, 0.02)))(
        jax.random.split(jax.random.PRNGKey(2), 4096))
    np.testing.assert_array_equal(np.asarray(p.kp_scale), np.asarray(p0.kp_scale))
    np.testing.assert_array_equal(np.asarray(p0.contact_width_scale), 1.0)
    mx = mjx.put_model(model, impl="jax")
    one = jax.tree.map(lambda x: x[7], p)
    out = R.apply(mx, one, info)
    f = info.floor_geom
    ref_solref, ref_solimp = model.geom_solref.copy(), model.geom_solimp.copy()
    ref_solref[f, 0] *= float(one.contact_time_scale)
    ref_solimp[f, 0] *= float(one.contact_dmin_scale)
    ref_solimp[f, 2] *= float(one.contact_width_scale)
    np.testing.assert_allclose(np.asarray(out.geom_solref), ref_solref, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(out.geom_solimp), ref_solimp, rtol=1e-6)
    assert float(one.contact_width_scale) != 1.0 and float(one.contact_dmin_scale) != 1.0
    for bad, msg in [(dict(log_uniform=("push_velocity",)), "not one of"),
                     (dict(log_uniform=("damping_scale",), damping_scale=(0.0, 2.0)), "bounds > 0")]:
        with pytest.raises(ValueError, match=msg):
            dataclasses.replace(RandomizationConfig(), **bad).validate()


def test_vector_summary_shape(setup):
    _, _, p = setup
    v = jax.vmap(R.as_vector)(p)
    assert v.shape == (N, 16) and np.all(np.isfinite(np.asarray(v)))


@pytest.mark.slow
def test_motor_strength_keeps_the_pd_target(setup, model):
    """At q = ctrl (and zero velocity) a randomized leg servo exerts no torque, whatever its
    strength; 0.1 rad away it exerts strength x kp_scale x kp x 0.1, capped by its scaled limit."""
    info, _, p = setup
    mx = mjx.put_model(model, impl="jax")
    one = jax.tree.map(lambda x: x[5], p)
    m = R.apply(mx, one, info)
    q = np.asarray(info.keyframe_qpos[0], np.float32)
    ctrl = np.concatenate([q[7:19], info.arm_stow, np.zeros(2, np.float32)])
    forces = jax.jit(lambda m, q: mjx.forward(m, mjx.make_data(m).replace(qpos=q, ctrl=ctrl)).qfrc_actuator)
    np.testing.assert_allclose(np.asarray(forces(m, q))[6:18], 0.0, atol=1e-4)
    off = q.copy()
    off[7:19] -= 0.1
    tau = np.asarray(forces(m, off))[6:18]
    expect = np.minimum(float(one.kp_scale) * info.leg_kp * np.asarray(one.motor_strength) * 0.1,
                        info.torque_limit * np.asarray(one.motor_strength))
    np.testing.assert_allclose(tau, expect, rtol=1e-4)
