"""Domain randomization of the posture env: per-env parameters and their effect on the model.

``sample(key, cfg, info)`` draws one :class:`DRParams` (vmap it for many envs);
``apply(mx, params, info)`` returns the MJX model with those parameters written in.
Both are pure; the env calls ``apply`` inside its vmapped step, so every env runs
its own physics parameters while the state carries only the small parameter struct.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.posture.config import RandomizationConfig
from jaxemg.posture.model_info import ModelInfo
from jaxemg.posture.mjx_import import mjx
from jaxemg.rng import uniform_many


@struct.dataclass
class DRParams:
    """Randomized physical parameters of one env (all float32 unless noted).

    Attributes:
      floor_friction: () floor sliding friction.
      mass_scale: (nbody,) per-body mass and inertia scale (1 for non-robot bodies).
      payload_mass: () kg added to the gripper body.
      payload_com: (3,) payload position in the gripper frame, m.
      kp_scale, kd_scale: () leg servo gain scales.
      motor_strength: (12,) per-joint leg torque scales: multiply the servo's whole output
        (kp, kd and the torque limit), so the PD target stays where it is.
      damping_scale, armature_scale: (12,) leg joint passive damping / armature scales.
      joint_offset: (12,) leg encoder zero offsets, rad (added to qpos0).
      latency: () int32 action latency in control steps.
      push_interval: () int32 control steps between pushes.
      push_velocity: () max horizontal velocity kick, m/s.
      obs_noise_scale: () multiplier of the observation-noise half-widths (0 = clean observations).
      contact_time_scale: () scale of the floor's solref time constant (softer, slower contacts > 1).
      contact_dmin_scale, contact_width_scale: () scales of the floor's solimp dmin (impedance at
        zero penetration; < 1 softer) and width (penetration over which it reaches dmax, m; > 1
        softer). The floor has contact priority 1, so its solref / solimp decide every foot contact.
    """

    floor_friction: jax.Array
    mass_scale: jax.Array
    payload_mass: jax.Array
    payload_com: jax.Array
    kp_scale: jax.Array
    kd_scale: jax.Array
    motor_strength: jax.Array
    damping_scale: jax.Array
    armature_scale: jax.Array
    joint_offset: jax.Array
    latency: jax.Array
    push_interval: jax.Array
    push_velocity: jax.Array
    obs_noise_scale: jax.Array
    contact_time_scale: jax.Array
    contact_dmin_scale: jax.Array
    contact_width_scale: jax.Array


CONTACT_FIELDS = ("contact_time_scale", "contact_dmin_scale", "contact_width_scale")
"""The contact-softness scales (drawn from their own key, so adding them left the other draws as they were)."""


def nominal(info: ModelInfo, nbody: int, ctrl_dt: float, floor_friction: float = 0.8) -> DRParams:
    """The un-randomized parameters (what ``enabled=False`` gives)."""
    f32 = jnp.float32
    return DRParams(
        floor_friction=jnp.asarray(floor_friction, f32), mass_scale=jnp.ones(nbody, f32),
        payload_mass=jnp.zeros((), f32), payload_com=jnp.zeros(3, f32),
        kp_scale=jnp.ones((), f32), kd_scale=jnp.ones((), f32), motor_strength=jnp.ones(12, f32),
        damping_scale=jnp.ones(12, f32), armature_scale=jnp.ones(12, f32), joint_offset=jnp.zeros(12, f32),
        latency=jnp.zeros((), jnp.int32), push_interval=jnp.asarray(10**6, jnp.int32),
        push_velocity=jnp.zeros((), f32), obs_noise_scale=jnp.zeros((), f32),
        **{name: jnp.ones((), f32) for name in CONTACT_FIELDS},
    )


def sample(key: jax.Array, cfg: RandomizationConfig, info: ModelInfo, nbody: int, ctrl_dt: float) -> DRParams:
    """Draws one env's parameters from the ranges in ``cfg`` (nominal if disabled)."""
    if not cfg.enabled:
        return nominal(info, nbody, ctrl_dt)
    ks = jax.random.split(key, 14)
    robot = jnp.asarray(info.robot_bodies)
    fields = {"floor_friction": (0, ()), "mass_scale": (1, (nbody,)), "payload_mass": (2, ()),
              "payload_com": (3, (3,)), "kp_scale": (4, ()), "kd_scale": (5, ()), "motor_strength": (6, (12,)),
              "damping_scale": (7, (12,)), "armature_scale": (8, (12,)), "joint_offset": (9, (12,)),
              "push_velocity": (12, ()), "obs_noise_scale": (13, ())}
    # one batched draw, the numbers of a jax.random.uniform per field with its key ks[i]; the
    # fields in cfg.log_uniform are drawn uniformly in log space (bounds > 0, validated)
    def bounds(name):
        lo, hi = getattr(cfg, name)
        return (math.log(lo), math.log(hi)) if name in cfg.log_uniform else (lo, hi)

    kc = jax.random.split(jax.random.fold_in(key, 1), len(CONTACT_FIELDS))
    keys = [ks[i] for i, _ in fields.values()] + list(kc)
    fields.update({name: (None, ()) for name in CONTACT_FIELDS})
    draws = uniform_many(keys, [(shape, *bounds(name)) for name, (_, shape) in fields.items()])
    u = {name: jnp.exp(d) if name in cfg.log_uniform else d for name, d in zip(fields, draws)}
    u["mass_scale"] = jnp.where(robot, u["mass_scale"], 1.0)
    lo = max(1, int(round(cfg.push_interval[0] / ctrl_dt)))
    hi = max(lo + 1, int(round(cfg.push_interval[1] / ctrl_dt)) + 1)
    return DRParams(
        **u,
        latency=jax.random.randint(ks[10], (), 0, cfg.max_latency + 1, jnp.int32),
        push_interval=jax.random.randint(ks[11], (), lo, hi, jnp.int32),
    )


def apply(mx: mjx.Model, p: DRParams, info: ModelInfo) -> mjx.Model:
    """Writes ``p`` into the MJX model (pure; returns a new model)."""
    g = info.gripper_body
    legs = slice(6, 18)
    mass = mx.body_mass * p.mass_scale
    inertia = mx.body_inertia * p.mass_scale[:, None]
    # Payload: a point mass at payload_com in the gripper frame merges into the gripper body.
    m0, c0 = mass[g], mx.body_ipos[g]
    m1 = m0 + p.payload_mass
    com = (m0 * c0 + p.payload_mass * p.payload_com) / m1
    mass = mass.at[g].set(m1)
    ipos = mx.body_ipos.at[g].set(com)
    # Motor strength scales the servo's output (gain and bias terms, and the torque limit).
    # Not the gear: for a position servo the gear also scales the actuator length (q), which
    # would move the PD target to ctrl / gear and scale the stiffness by gear^2.
    kp = info.leg_kp * p.kp_scale * p.motor_strength
    kd = info.leg_kd * p.kd_scale * p.motor_strength
    gain = mx.actuator_gainprm.at[:12, 0].set(kp)
    bias = mx.actuator_biasprm.at[:12, 1].set(-kp)
    bias = bias.at[:12, 2].set(-kd)
    limit = jnp.asarray(info.torque_limit) * p.motor_strength
    forcerange = mx.actuator_forcerange.at[:12].set(jnp.stack([-limit, limit], -1))
    return mx.tree_replace({
        "geom_friction": mx.geom_friction.at[info.floor_geom, 0].set(p.floor_friction),
        "geom_solref": mx.geom_solref.at[info.floor_geom, 0].multiply(p.contact_time_scale),
        "geom_solimp": mx.geom_solimp.at[info.floor_geom, 0].multiply(p.contact_dmin_scale)
                                     .at[info.floor_geom, 2].multiply(p.contact_width_scale),
        "body_mass": mass,
        "body_inertia": inertia,
        "body_ipos": ipos,
        "actuator_gainprm": gain,
        "actuator_biasprm": bias,
        "actuator_forcerange": forcerange,
        "dof_damping": mx.dof_damping.at[legs].multiply(p.damping_scale),
        "dof_armature": mx.dof_armature.at[legs].multiply(p.armature_scale),
        "qpos0": mx.qpos0.at[7:19].add(p.joint_offset),
    })


def as_vector(p: DRParams) -> jax.Array:
    """Compact (16,) summary for the privileged critic observation (roughly unit scale)."""
    return jnp.concatenate([
        jnp.stack([p.floor_friction, p.payload_mass, p.kp_scale, p.kd_scale,
                   jnp.mean(p.motor_strength), jnp.mean(p.damping_scale), jnp.mean(p.armature_scale),
                   jnp.mean(p.mass_scale), p.latency.astype(jnp.float32), p.push_velocity]),
        p.payload_com * 10.0,
        jnp.stack([jnp.mean(p.joint_offset) * 10.0, jnp.std(p.joint_offset) * 10.0,
                   jnp.log(p.contact_width_scale / p.contact_dmin_scale) / 4.0]),
    ])
