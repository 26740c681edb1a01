"""Reward terms of the posture env: small named functions of one :class:`RewardContext`.

Each term returns an unweighted scalar; the env multiplies it by its weight in
``RewardConfig.scales`` and by the control period, sums, and logs every weighted
term as ``metrics["reward/<name>"]`` (Playground's convention).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.posture.config import RewardConfig


@struct.dataclass
class RewardContext:
    """Everything the terms read (one env, one control step).

    Attributes:
      reach_margin: () arm reachability margin of the target (> 0 inside the arm's shell), m.
      base_height: () m.  mode_height: () nominal height of the active mode blend, m.
      mode: () int32 active mode.  rule_mode: () int32 paper's rule mode for the target.
      stance_err: (3,) dx, dy (m, base heading frame), dpsi (rad).
      drift: (2,) base xy minus the episode's start xy, m.
      gravity: (3,) projected gravity.  lin_vel: (3,) world m/s.  ang_vel: (3,) base rad/s.
      torque: (12,) leg torques, Nm.  joint_vel: (12,) rad/s.  joint_pos: (12,) rad.
      soft_lo, soft_hi: (12,) soft joint limits, rad.
      action: (13,) this step's action.  last_action: (13,) previous action.
      foot_contact: (4,) float.  foot_vel: (4, 3) m/s.  switched: () float.  fell: () float.
      switch_logit: () this step's switch action minus the switch threshold (> 0 commands crouch).
      target_height: () the target's height above the floor, m (world z).  crouch_below: () the
        rule's threshold on it, m.
    """

    reach_margin: jax.Array
    base_height: jax.Array
    mode_height: jax.Array
    mode: jax.Array
    rule_mode: jax.Array
    stance_err: jax.Array
    drift: jax.Array
    gravity: jax.Array
    lin_vel: jax.Array
    ang_vel: jax.Array
    torque: jax.Array
    joint_vel: jax.Array
    joint_pos: jax.Array
    soft_lo: jax.Array
    soft_hi: jax.Array
    action: jax.Array
    last_action: jax.Array
    foot_contact: jax.Array
    foot_vel: jax.Array
    switched: jax.Array
    fell: jax.Array
    switch_logit: jax.Array
    target_height: jax.Array
    crouch_below: jax.Array


def reach(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    """Saturating ramp of the reach margin: 0 at -reach_softness, 0.5 at the shell, 1 from +reach_softness
    on (no reward for leaning further once the target is comfortably inside the shell)."""
    return jnp.clip(0.5 + c.reach_margin / (2.0 * cfg.reach_softness), 0.0, 1.0)


def mode_height(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.exp(-jnp.square(c.base_height - c.mode_height) / cfg.height_sigma**2)


def mode_rule(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return (c.mode == c.rule_mode).astype(jnp.float32)


def _stance_kernel(err: jax.Array, sigma_xy: float, sigma_yaw: float) -> jax.Array:
    """exp(-(dx^2 + dy^2) / sigma_xy^2) * exp(-dpsi^2 / sigma_yaw^2) of err = (dx, dy, dpsi)."""
    return jnp.exp(-jnp.sum(jnp.square(err[:2])) / sigma_xy**2) * jnp.exp(-jnp.square(err[2]) / sigma_yaw**2)


def stance(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return _stance_kernel(c.stance_err, cfg.stance_sigma, cfg.yaw_sigma)


def stance_fine(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return _stance_kernel(c.stance_err, cfg.stance_fine_sigma, cfg.yaw_fine_sigma)


def settle(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    """stance_fine's kernel times exp(-|v|^2 / settle_sigma^2): standing still at the stance
    (docs/decisions.md, "Stance task reward")."""
    return stance_fine(c, cfg) * jnp.exp(-jnp.sum(jnp.square(c.lin_vel)) / cfg.settle_sigma**2)


def drift(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.square(c.drift))


def upright(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.square(c.gravity[:2]))


def lin_vel(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.square(c.lin_vel))


def ang_vel(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.square(c.ang_vel[:2]))


def torque(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.square(c.torque))


def energy(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.abs(c.torque * c.joint_vel))


def residual(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.square(c.action[:12]))


def action_rate(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(jnp.square(c.action[:12] - c.last_action[:12]))


def joint_limit(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    below = jnp.clip(c.soft_lo - c.joint_pos, 0.0, None)
    above = jnp.clip(c.joint_pos - c.soft_hi, 0.0, None)
    return jnp.sum(below + above)


def foot_slip(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.sum(c.foot_contact * jnp.sum(jnp.square(c.foot_vel[:, :2]), -1))


def switch_margin(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    """The switch action's margin on the rule's side, clip(s * logit / switch_margin, -1, 1) with
    s = +1 for a crouch target and -1 for a stand one; 0 for targets within switch_margin_band of
    the threshold (where the measured height may fall on either side). Rewards a decision that
    holds by itself, from this step on, instead of one the leg motion completes later."""
    side = jnp.where(c.rule_mode == 1, 1.0, -1.0)
    far = jnp.abs(c.target_height - c.crouch_below) > cfg.switch_margin_band
    return jnp.where(far, jnp.clip(side * c.switch_logit / cfg.switch_margin, -1.0, 1.0), 0.0)


def switch(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return c.switched


def termination(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return c.fell


def alive(c: RewardContext, cfg: RewardConfig) -> jax.Array:
    return jnp.ones((), jnp.float32)


TERMS = {
    "reach": reach, "mode_height": mode_height, "mode_rule": mode_rule, "stance": stance, "stance_fine": stance_fine,
    "settle": settle, "drift": drift,
    "upright": upright, "lin_vel": lin_vel, "ang_vel": ang_vel, "torque": torque, "energy": energy,
    "residual": residual, "action_rate": action_rate, "joint_limit": joint_limit, "foot_slip": foot_slip,
    "switch_margin": switch_margin, "switch": switch,
    "termination": termination, "alive": alive,
}
"""Term name -> function; names match the fields of ``RewardScales``."""


def total(c: RewardContext, cfg: RewardConfig, dt: float) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(reward, {"reward/<term>": weighted term}) with reward = dt * sum(weight * term).

    Terms whose weight is 0 are skipped entirely (not traced).
    """
    parts = {}
    for name, fn in TERMS.items():
        w = getattr(cfg.scales, name)
        if w != 0.0:
            parts[f"reward/{name}"] = w * fn(c, cfg) * dt
    r = sum(parts.values()) if parts else jnp.zeros((), jnp.float32)
    return jnp.asarray(r, jnp.float32), parts
