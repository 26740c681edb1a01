"""Episode scripts of the posture env: target placement, height shifts, arm payload motion.

Pure functions of a key and the config; the env stores their outputs in its info.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.posture.config import ArmMotionConfig, PostureEnvConfig
from jaxemg.posture.model_info import ModelInfo
from jaxemg.robot.transforms import rot_z


@struct.dataclass
class TargetPlan:
    """Target object of one episode (world frame).

    Attributes:
      xy: (2,) object position, m.
      z0, z1: () object height before and after the shift, m.
      platform0, platform1: () platform heights before / after the shift, m.
      shift_step: () int32 control step of the shift (beyond the episode if none).
    """

    xy: jax.Array
    z0: jax.Array
    z1: jax.Array
    platform0: jax.Array
    platform1: jax.Array
    shift_step: jax.Array

    def position(self, step: jax.Array) -> jax.Array:
        """(3,) target position at control step ``step``, world frame, m."""
        z = jnp.where(step >= self.shift_step, self.z1, self.z0)
        return jnp.concatenate([self.xy, z[None]])

    def platform(self, step: jax.Array) -> jax.Array:
        return jnp.where(step >= self.shift_step, self.platform1, self.platform0)


def sample_platform(key: jax.Array, cfg: PostureEnvConfig) -> jax.Array:
    """() platform height, m: with prob boundary_prob uniform in crouch_below + boundary_band
    (clipped at 0), else one of the paper's levels with prob level_prob, else uniform in height_range."""
    t = cfg.target
    k1, k2, k3, k4, k5 = jax.random.split(key, 5)
    levels = jnp.asarray(t.platform_levels, jnp.float32)
    level = levels[jax.random.randint(k1, (), 0, levels.shape[0])]
    uniform = jax.random.uniform(k2, (), jnp.float32, *t.height_range)
    h = jnp.where(jax.random.uniform(k3) < t.level_prob, level, uniform)
    if t.boundary_prob > 0:
        lo, hi = (cfg.crouch_below + b for b in t.boundary_band)
        near = jnp.maximum(jax.random.uniform(k4, (), jnp.float32, lo, hi), 0.0)
        h = jnp.where(jax.random.uniform(k5) < t.boundary_prob, near, h)
    return h


def sample_target(key: jax.Array, cfg: PostureEnvConfig, base_xy: jax.Array, base_yaw: jax.Array) -> TargetPlan:
    """Places the target relative to the initial base pose (footprint frame) and plans its shift."""
    t = cfg.target
    ks = jax.random.split(key, 9)
    if cfg.task == "posture":
        side = jnp.where(jax.random.bernoulli(ks[0]), 1.0, -1.0)
        rel = jnp.stack([jax.random.uniform(ks[1], (), jnp.float32, *t.ahead),
                         side * jax.random.uniform(ks[2], (), jnp.float32, *t.lateral)])
    else:
        dist = jax.random.uniform(ks[1], (), jnp.float32, *t.stance_distance)
        bearing = jax.random.uniform(ks[2], (), jnp.float32, *t.stance_bearing)
        rel = dist * jnp.stack([jnp.cos(bearing), jnp.sin(bearing)])
    xy = base_xy + rot_z(base_yaw) @ rel
    p0, p1 = sample_platform(ks[3], cfg), sample_platform(ks[4], cfg)
    h0 = jax.random.uniform(ks[5], (), jnp.float32, *t.object_height)
    h1 = jax.random.uniform(ks[6], (), jnp.float32, *t.object_height)
    lo, hi = (int(round(s / cfg.physics.ctrl_dt)) for s in t.shift_time)
    shift = jax.random.randint(ks[7], (), lo, hi + 1, jnp.int32)
    no_shift = jax.random.uniform(ks[8]) >= t.shift_prob
    shift = jnp.where(no_shift, jnp.int32(2**30), shift)
    return TargetPlan(xy=xy, z0=p0 + h0, z1=p1 + h1, platform0=p0, platform1=p1, shift_step=shift)


@struct.dataclass
class ArmPlan:
    """Current arm move: smoothstep from ``q_from`` to ``q_to`` over [t0, t0 + duration) steps."""

    q_from: jax.Array
    q_to: jax.Array
    t0: jax.Array
    duration: jax.Array


def arm_goal(key: jax.Array, cfg: ArmMotionConfig, info: ModelInfo) -> jax.Array:
    amp = jnp.asarray(cfg.amplitude, jnp.float32)
    q = jnp.asarray(info.arm_ready) + jax.random.uniform(key, (6,), jnp.float32, -1.0, 1.0) * amp
    return jnp.clip(q, info.arm_range[:, 0], info.arm_range[:, 1])


def arm_start(key: jax.Array, cfg: PostureEnvConfig, info: ModelInfo) -> ArmPlan:
    k1, k2 = jax.random.split(key)
    stow = jnp.asarray(info.arm_stow)
    goal = arm_goal(k1, cfg.arm_motion, info) if cfg.arm_motion.enabled else stow
    return ArmPlan(q_from=stow, q_to=goal, t0=jnp.int32(0), duration=_duration(k2, cfg))


def _duration(key, cfg: PostureEnvConfig) -> jax.Array:
    lo, hi = cfg.arm_motion.move_time
    d = jax.random.uniform(key, (), jnp.float32, lo, hi) / cfg.physics.ctrl_dt
    return jnp.maximum(1, d.astype(jnp.int32))


def arm_target(plan: ArmPlan, step: jax.Array) -> jax.Array:
    """(6,) arm servo targets at control step ``step``."""
    s = jnp.clip((step - plan.t0).astype(jnp.float32) / plan.duration.astype(jnp.float32), 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    return plan.q_from + (plan.q_to - plan.q_from) * s


def arm_advance(key: jax.Array, plan: ArmPlan, step: jax.Array, cfg: PostureEnvConfig, info: ModelInfo) -> ArmPlan:
    """Starts a new random move when the current one has finished."""
    if not cfg.arm_motion.enabled:
        return plan
    k1, k2 = jax.random.split(key)
    done = step >= plan.t0 + plan.duration
    new = ArmPlan(q_from=plan.q_to, q_to=arm_goal(k1, cfg.arm_motion, info), t0=step, duration=_duration(k2, cfg))
    return jax.tree.map(lambda a, b: jnp.where(done, a, b), new, plan)
