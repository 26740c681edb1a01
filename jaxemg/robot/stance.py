"""Pre-manipulation stance and analytic arm reachability (pure JAX, batched over leading dims).

Footprint frame: origin = the base position projected onto the floor (world z = 0),
x = the base heading (yaw only, roll and pitch ignored), z = world up. A point's footprint
z is therefore its world height above the floor.

The stance rule (object p = (x_obj, y_obj, z_obj) in the footprint frame):

  x* = x_obj - d_x
  y* = y_obj - sign(y_obj) d_y        (jnp.sign: an object exactly on the heading line,
                                        y_obj = 0, gives sign = 0 and y* = y_obj = 0)
  psi* = atan2(y_obj, x_obj)          (heading towards the object, seen from the origin)
  mode = crouch (1) if z_obj < crouch_below else stand (0)   (index into poses.MODES)

Units: metres and radians; quaternions wxyz. Every function accepts arrays with any
leading batch shape (..., 3) / (..., 4) that broadcast together.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.precision import highest_precision
from jaxemg.robot.arm_params import ARM, ArmParams
from jaxemg.robot.poses import MODES
from jaxemg.robot.transforms import quat_to_rot, rotate_z, wrap_angle, yaw_of_quat

F32 = jnp.float32
STAND, CROUCH = MODES.index("stand"), MODES.index("crouch")


def world_to_footprint(p_world: jax.Array, base_pos: jax.Array, base_quat: jax.Array) -> jax.Array:
    """World points to the base footprint frame.

    Args:
      p_world: (..., 3) points in the world, metres.
      base_pos: (..., 3) base position in the world, metres (its z is ignored).
      base_quat: (..., 4) base orientation wxyz (only its yaw is used).
    Returns:
      (..., 3) points in the footprint frame, metres (z = world height).
    """
    p_world, base_pos = jnp.asarray(p_world, F32), jnp.asarray(base_pos, F32)
    d = p_world - base_pos * jnp.asarray([1.0, 1.0, 0.0], F32)
    return rotate_z(-yaw_of_quat(base_quat), d)


def footprint_to_world(p_fp: jax.Array, base_pos: jax.Array, base_quat: jax.Array) -> jax.Array:
    """Inverse of :func:`world_to_footprint`: (..., 3) footprint points to (..., 3) world points, metres."""
    p_fp, base_pos = jnp.asarray(p_fp, F32), jnp.asarray(base_pos, F32)
    return rotate_z(yaw_of_quat(base_quat), p_fp) + base_pos * jnp.asarray([1.0, 1.0, 0.0], F32)


@struct.dataclass
class Stance:
    """Target stance of the base before manipulation.

    Attributes:
      x: (...,) target base x, metres.
      y: (...,) target base y, metres.
      psi: (...,) target heading, radians.
      mode: (...,) int32 height mode, index into ``poses.MODES`` (0 = stand, 1 = crouch).
    Frame: footprint frame for :func:`stance`, world frame for :func:`stance_in_world`.
    """

    x: jax.Array
    y: jax.Array
    psi: jax.Array
    mode: jax.Array


def stance(p_obj: jax.Array, d_x: float = 0.35, d_y: float = 0.20, crouch_below: float = 0.30) -> Stance:
    """The paper's stance rule in the footprint frame.

    Args:
      p_obj: (..., 3) object position in the footprint frame, metres.
      d_x: stand-off behind the object along footprint x, metres.
      d_y: lateral stand-off, metres, towards the footprint x axis (``jnp.sign(0) = 0``:
        an object with y_obj = 0 gives y* = 0).
      crouch_below: object heights strictly below this (metres) select crouch; at or
        above it, stand.
    Returns:
      :class:`Stance` in the footprint frame; x, y, psi float32 (...,), mode int32 (...,).
    """
    p = jnp.asarray(p_obj, F32)
    x_o, y_o, z_o = p[..., 0], p[..., 1], p[..., 2]
    x = x_o - d_x
    y = y_o - jnp.sign(y_o) * d_y
    psi = jnp.arctan2(y_o, x_o)
    mode = jnp.where(z_o < crouch_below, CROUCH, STAND).astype(jnp.int32)
    return Stance(x=x, y=y, psi=psi, mode=mode)


def stance_in_world(p_obj_world: jax.Array, base_pos: jax.Array, base_quat: jax.Array,
                    d_x: float = 0.35, d_y: float = 0.20, crouch_below: float = 0.30) -> Stance:
    """The stance rule for a world-frame object, returned in the world frame.

    The object is expressed in the current base footprint frame, :func:`stance` is applied
    there, and the stance position / heading are mapped back to the world.

    Args:
      p_obj_world: (..., 3) object position in the world, metres.
      base_pos: (..., 3) current base position, metres.
      base_quat: (..., 4) current base orientation wxyz.
      d_x, d_y, crouch_below: as in :func:`stance`.
    Returns:
      :class:`Stance` with x, y world metres, psi world yaw in [-pi, pi), mode int32.
    """
    p_fp = world_to_footprint(p_obj_world, base_pos, base_quat)
    s = stance(p_fp, d_x, d_y, crouch_below)
    xy = footprint_to_world(jnp.stack([s.x, s.y, jnp.zeros_like(s.x)], axis=-1), base_pos, base_quat)
    psi = wrap_angle(yaw_of_quat(base_quat) + s.psi)
    return Stance(x=xy[..., 0], y=xy[..., 1], psi=psi, mode=s.mode)


@struct.dataclass
class Reachability:
    """Analytic reachability of a point by the arm (spherical shell around the shoulder).

    Attributes:
      distance: (...,) shoulder-to-target distance, metres.
      margin: (...,) ``min(arm.reach - distance, distance - min_reach)``, metres; > 0 inside.
      reachable: (...,) bool, ``margin > 0``.
      score: (...,) ``sigmoid(margin / softness)`` in (0, 1).
    """

    distance: jax.Array
    margin: jax.Array
    reachable: jax.Array
    score: jax.Array


@highest_precision
def shoulder_position(base_pos: jax.Array, base_quat: jax.Array, arm: ArmParams = ARM) -> jax.Array:
    """(..., 3) world position of the shoulder point (on the J1 axis, at the J2 axis), metres.

    ``base_pos + R(base_quat) @ arm.shoulder_pos``; independent of the joint angles.
    """
    R = quat_to_rot(base_quat)
    return jnp.asarray(base_pos, F32) + jnp.einsum("...ij,j->...i", R, jnp.asarray(arm.shoulder_pos, F32))


def reachability(p_target_world: jax.Array, base_pos: jax.Array, base_quat: jax.Array,
                 arm: ArmParams = ARM, min_reach: float = 0.10, softness: float = 0.03) -> Reachability:
    """Whether the TCP can reach a point, from the shell ``min_reach < |p - shoulder| < arm.reach``.

    ``arm.reach`` is an exact upper bound (all link offsets beyond the shoulder are
    collinear at q = 0). ``min_reach`` is a conservative inner bound (the arm itself can
    fold closer). Joint limits (e.g. J1 cannot point straight back), self-collision and
    the robot body are not modelled.

    Args:
      p_target_world: (..., 3) target TCP position in the world, metres.
      base_pos: (..., 3) base position, metres.
      base_quat: (..., 4) base orientation wxyz.
      arm: arm table.
      min_reach: inner radius of the shell, metres.
      softness: metres; temperature of the score sigmoid.
    Returns:
      :class:`Reachability` (float32 / bool arrays of the broadcast batch shape).
    """
    shoulder = shoulder_position(base_pos, base_quat, arm)
    d = jnp.linalg.norm(jnp.asarray(p_target_world, F32) - shoulder, axis=-1)
    margin = jnp.minimum(arm.reach - d, d - min_reach)
    return Reachability(distance=d, margin=margin, reachable=margin > 0,
                        score=jax.nn.sigmoid(margin / softness))


def reachability_for_mode(p_obj_footprint: jax.Array, mode: jax.Array, mode_heights,
                          arm: ArmParams = ARM, min_reach: float = 0.10,
                          softness: float = 0.03) -> Reachability:
    """:func:`reachability` of a footprint-frame point for a level base at the footprint
    origin, at the base height of ``mode``.

    Args:
      p_obj_footprint: (..., 3) target in the footprint frame, metres.
      mode: (...,) int index into ``poses.MODES`` (0 = stand, 1 = crouch).
      mode_heights: (h_stand, h_crouch) base heights in metres, in ``poses.MODES`` order
        (see :func:`heights_tuple`), or a (len(MODES),) array.
      arm, min_reach, softness: as in :func:`reachability`.
    Returns:
      :class:`Reachability` of the broadcast batch shape.
    """
    p = jnp.asarray(p_obj_footprint, F32)
    h = jnp.asarray(mode_heights, F32)[jnp.asarray(mode, jnp.int32)]
    zeros = jnp.zeros_like(h)
    base_pos = jnp.stack([zeros, zeros, h], axis=-1)
    base_quat = jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0, 0.0], F32), h.shape + (4,))
    return reachability(p, base_pos, base_quat, arm, min_reach, softness)


def heights_tuple(heights: dict[str, float]) -> tuple[float, ...]:
    """Orders a ``poses.mode_heights(model)`` dict as ``poses.MODES``: (h_stand, h_crouch), metres."""
    return tuple(float(heights[name]) for name in MODES)
