"""Small rotation helpers in JAX (quaternions are wxyz, MuJoCo's order).

All functions broadcast over leading axes: ``quat (..., 4)``, ``R (..., 3, 3)``.
"""
from __future__ import annotations

import jax.numpy as jnp


def quat_to_rot(q: jnp.ndarray) -> jnp.ndarray:
    """(..., 4) unit quaternion wxyz -> (..., 3, 3) rotation matrix (body-to-world)."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def yaw_of_quat(q: jnp.ndarray) -> jnp.ndarray:
    """(..., 4) wxyz -> (...,) heading angle of the body x axis about world z, rad."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_quat(yaw: jnp.ndarray) -> jnp.ndarray:
    """(...,) yaw, rad -> (..., 4) wxyz rotation about world z."""
    h = 0.5 * yaw
    zero = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), zero, zero, jnp.sin(h)], -1)


def rot_z(yaw: jnp.ndarray) -> jnp.ndarray:
    """(...,) yaw -> (..., 2, 2) planar rotation."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


def wrap_angle(a: jnp.ndarray) -> jnp.ndarray:
    """Wraps angles to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi
