"""Rotation helpers (quaternions are wxyz, MuJoCo's order).

JAX functions broadcast over leading axes: ``quat (..., 4)``, ``R (..., 3, 3)``.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.precision import highest_precision

F32 = jnp.float32


def quat_to_rot(quat: jax.Array, dtype=F32, zero_safe: bool = False) -> jax.Array:
    """(..., 4) quaternion wxyz (any norm, normalized here) -> (..., 3, 3) rotation matrix
    (body-to-world; for the splat Gaussians local-to-world).

    Args:
      quat: (..., 4) wxyz.
      dtype: the dtype it is computed in: float32 (default) or None to keep the input's (jax
        arrays; the Gaussians' dtype).
      zero_safe: False (the robot's kinematics and env): divide by ``jnp.linalg.norm`` (a zero
        quaternion gives NaN). True (the Gaussians, whose padded rows of a fixed-capacity
        buffer may be zero): divide by sqrt(max-guarded sum of squares), so a zero quaternion
        gives the identity with a finite gradient. Both give the same rotation for a non-zero
        quaternion up to float rounding (the two normalizations round differently, so each
        caller keeps the one its results were produced with).
    """
    quat = jnp.asarray(quat, dtype)
    if zero_safe:
        n2 = jnp.sum(quat * quat, axis=-1, keepdims=True)
        quat = quat / jnp.sqrt(jnp.where(n2 > 0, n2, 1.0))
    else:
        quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def rot_to_quat(rot: jax.Array) -> jax.Array:
    """Quaternion of a rotation matrix (numerically robust branch selection).

    Args:
      rot: (..., 3, 3) rotation matrix.
    Returns:
      (..., 4) unit quaternion wxyz with w >= 0.
    """
    R = jnp.asarray(rot, F32)
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Four candidate formulas, each well conditioned when its "pivot" is the largest.
    t = jnp.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22,
                   1 - r00 - r11 + r22], axis=-1)
    cand = jnp.stack([
        jnp.stack([t[..., 0], r21 - r12, r02 - r20, r10 - r01], axis=-1),
        jnp.stack([r21 - r12, t[..., 1], r10 + r01, r02 + r20], axis=-1),
        jnp.stack([r02 - r20, r10 + r01, t[..., 2], r21 + r12], axis=-1),
        jnp.stack([r10 - r01, r02 + r20, r21 + r12, t[..., 3]], axis=-1),
    ], axis=-2)  # (..., 4, 4)
    idx = jnp.argmax(t, axis=-1)
    q = jnp.take_along_axis(cand, idx[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


def yaw_of_quat(quat: jax.Array) -> jax.Array:
    """(..., 4) wxyz (need not be normalized) -> (...,) heading of the body x axis about world z,
    in (-pi, pi], radians."""
    quat = jnp.asarray(quat, F32)
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """(...,) yaw, rad -> (..., 4) wxyz rotation about world z."""
    h = 0.5 * jnp.asarray(yaw, F32)
    zero = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), zero, zero, jnp.sin(h)], -1)


def rot_z(yaw: jax.Array) -> jax.Array:
    """(...,) yaw, rad -> (..., 2, 2) planar rotation (:func:`rotate_z` applies it to 3D vectors)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


@highest_precision
def rotate_z(yaw: jax.Array, v: jax.Array) -> jax.Array:
    """(..., 3) vectors rotated about world z by ``yaw`` (...,), rad (z kept)."""
    xy = jnp.einsum("...ij,...j->...i", rot_z(yaw), v[..., :2], precision=jax.lax.Precision.HIGHEST)
    return jnp.concatenate([xy, v[..., 2:]], axis=-1)


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angles wrapped to [-pi, pi), radians."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def camera_rotation(pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Wrist camera orientation in the last arm link frame (numpy, used by the model builder
    and the JAX kinematics alike).

    Returns (R_mujoco, R_opencv): (3, 3) rotation matrices whose columns are the camera axes
    in the link frame. MuJoCo cameras look along their -z with +y up; OpenCV cameras look
    along +z with +y down and +x right. Both look along the link's +x, pitched down (towards
    -z) by ``pitch`` radians.
    """
    c, s = math.cos(pitch), math.sin(pitch)
    fwd = np.array([c, 0.0, -s])
    up = np.array([s, 0.0, c])
    right = np.cross(fwd, up)
    return np.stack([right, up, -fwd], axis=1), np.stack([right, -up, fwd], axis=1)
