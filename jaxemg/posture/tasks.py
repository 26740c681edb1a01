"""Episode scripts of the posture env: target placement, height shifts, arm payload motion.

Pure functions of a key and the config; the env stores their outputs in its info.
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.posture.config import ArmMotionConfig, PostureEnvConfig
from jaxemg.posture.model_info import ModelInfo
from jaxemg.precision import highest_precision
from jaxemg.robot.transforms import rot_z
from jaxemg.rng import uniform_many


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


def _platform_draws(key: jax.Array, cfg: PostureEnvConfig) -> tuple[jax.Array, list, list]:
    """sample_platform's keys: (randint key, uniform keys, uniform specs) for a batched draw."""
    t = cfg.target
    k1, k2, k3, k4, k5 = jax.random.split(key, 5)
    keys, specs = [k2, k3], [((), *t.height_range), ((), 0.0, 1.0)]
    if t.boundary_prob > 0:
        lo, hi = (cfg.crouch_below + b for b in t.boundary_band)
        keys, specs = keys + [k4, k5], specs + [((), lo, hi), ((), 0.0, 1.0)]
    return k1, keys, specs


def _platform_from(k_level: jax.Array, u: Sequence[jax.Array], cfg: PostureEnvConfig) -> jax.Array:
    t = cfg.target
    levels = jnp.asarray(t.platform_levels, jnp.float32)
    level = levels[jax.random.randint(k_level, (), 0, levels.shape[0])]
    h = jnp.where(u[1] < t.level_prob, level, u[0])
    if t.boundary_prob > 0:
        h = jnp.where(u[3] < t.boundary_prob, jnp.maximum(u[2], 0.0), h)
    return h


def sample_platform(key: jax.Array, cfg: PostureEnvConfig) -> jax.Array:
    """() platform height, m: with prob boundary_prob uniform in crouch_below + boundary_band
    (clipped at 0), else one of the paper's levels with prob level_prob, else uniform in height_range."""
    k_level, keys, specs = _platform_draws(key, cfg)
    return _platform_from(k_level, uniform_many(keys, specs), cfg)


@highest_precision
def sample_target(key: jax.Array, cfg: PostureEnvConfig, base_xy: jax.Array, base_yaw: jax.Array) -> TargetPlan:
    """Places the target relative to the initial base pose (footprint frame) and plans its shift.

    The uniform draws (each from its own key, as separate jax.random calls would make them) are
    one batched draw (jaxemg.rng): this function's compile time is mostly random number code."""
    t = cfg.target
    ks = jax.random.split(key, 9)
    if cfg.task == "posture":  # bernoulli(ks[0]) is uniform(ks[0]) < 0.5
        keys, specs = [ks[0], ks[1], ks[2]], [((), 0.0, 1.0), ((), *t.ahead), ((), *t.lateral)]
    else:
        keys, specs = [ks[1], ks[2]], [((), *t.stance_distance), ((), *t.stance_bearing)]
    n_rel = len(keys)
    (l0, k0, s0), (l1, k1, s1) = _platform_draws(ks[3], cfg), _platform_draws(ks[4], cfg)
    keys += k0 + k1 + [ks[5], ks[6], ks[8]]
    specs += s0 + s1 + [((), *t.object_height), ((), *t.object_height), ((), 0.0, 1.0)]
    u = uniform_many(keys, specs)
    if cfg.task == "posture":
        side = jnp.where(u[0] < 0.5, 1.0, -1.0)
        rel = jnp.stack([u[1], side * u[2]])
    else:
        rel = u[0] * jnp.stack([jnp.cos(u[1]), jnp.sin(u[1])])
    xy = base_xy + rot_z(base_yaw) @ rel
    n_p = len(s0)
    p0 = _platform_from(l0, u[n_rel:n_rel + n_p], cfg)
    p1 = _platform_from(l1, u[n_rel + n_p:n_rel + 2 * n_p], cfg)
    h0, h1, u_shift = u[-3:]
    lo, hi = (int(round(s / cfg.physics.ctrl_dt)) for s in t.shift_time)
    shift = jax.random.randint(ks[7], (), lo, hi + 1, jnp.int32)
    no_shift = u_shift >= t.shift_prob
    shift = jnp.where(no_shift, jnp.int32(2**30), shift)
    return TargetPlan(xy=xy, z0=p0 + h0, z1=p1 + h1, platform0=p0, platform1=p1, shift_step=shift)


@struct.dataclass
class ArmPlan:
    """Current arm move: smoothstep from ``q_from`` to ``q_to`` over [t0, t0 + duration) steps."""

    q_from: jax.Array
    q_to: jax.Array
    t0: jax.Array
    duration: jax.Array


def _arm_goal_from(u: jax.Array, cfg: ArmMotionConfig, info: ModelInfo) -> jax.Array:
    """(6,) arm goal from u (6,) uniform in [-1, 1)."""
    q = jnp.asarray(info.arm_ready) + u * jnp.asarray(cfg.amplitude, jnp.float32)
    return jnp.clip(q, info.arm_range[:, 0], info.arm_range[:, 1])


def _next_move(key: jax.Array, cfg: PostureEnvConfig, info: ModelInfo) -> tuple[jax.Array, jax.Array]:
    """(goal (6,), duration () int32 steps) of a random move: the goal from uniform(k1, (6,),
    -1, 1) and _duration(k2) for k1, k2 = split(key), in one batched draw."""
    k1, k2 = jax.random.split(key)
    lo, hi = cfg.arm_motion.move_time
    u, d = uniform_many([k1, k2], [((6,), -1.0, 1.0), ((), lo, hi)])
    return _arm_goal_from(u, cfg.arm_motion, info), _steps(d, cfg)


def arm_start(key: jax.Array, cfg: PostureEnvConfig, info: ModelInfo) -> ArmPlan:
    stow = jnp.asarray(info.arm_stow)
    if cfg.arm_motion.enabled:
        goal, duration = _next_move(key, cfg, info)
    else:
        goal, duration = stow, _duration(jax.random.split(key)[1], cfg)
    return ArmPlan(q_from=stow, q_to=goal, t0=jnp.int32(0), duration=duration)


def _steps(seconds: jax.Array, cfg: PostureEnvConfig) -> jax.Array:
    return jnp.maximum(1, (seconds / cfg.physics.ctrl_dt).astype(jnp.int32))


def _duration(key, cfg: PostureEnvConfig) -> jax.Array:
    lo, hi = cfg.arm_motion.move_time
    return _steps(jax.random.uniform(key, (), jnp.float32, lo, hi), cfg)


def arm_target(plan: ArmPlan, step: jax.Array) -> jax.Array:
    """(6,) arm servo targets at control step ``step``."""
    s = jnp.clip((step - plan.t0).astype(jnp.float32) / plan.duration.astype(jnp.float32), 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    return plan.q_from + (plan.q_to - plan.q_from) * s


def arm_advance(key: jax.Array, plan: ArmPlan, step: jax.Array, cfg: PostureEnvConfig, info: ModelInfo) -> ArmPlan:
    """Starts a new random move when the current one has finished."""
    if not cfg.arm_motion.enabled:
        return plan
    done = step >= plan.t0 + plan.duration
    goal, duration = _next_move(key, cfg, info)
    new = ArmPlan(q_from=plan.q_to, q_to=goal, t0=step, duration=duration)
    return jax.tree.map(lambda a, b: jnp.where(done, a, b), new, plan)
