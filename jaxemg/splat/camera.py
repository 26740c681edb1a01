"""Pinhole camera for splatting: intrinsics, OpenCV world-to-camera pose, image size.

Conventions: camera frame OpenCV (x right, y down, z forward); ``T_cw (4, 4)`` maps world points
to camera points (p_c = R p_w + t); pixel (row i, column j) has its centre at u = j + 0.5,
v = i + 0.5 (so u in [0, width) covers the image); metres and radians.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg import views as V
from jaxemg.precision import highest_precision


@struct.dataclass
class Camera:
    """One pinhole camera.

    Fields:
      K: (3, 3) intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
      T_cw: (4, 4) world-to-camera rigid transform (OpenCV camera frame), m.
      width, height: image size in pixels (static: part of the pytree structure, so a new size
        recompiles and jit sees Python ints).
    """
    K: jax.Array
    T_cw: jax.Array
    width: int = struct.field(pytree_node=False)
    height: int = struct.field(pytree_node=False)

    @property
    def fx(self) -> jax.Array:
        return self.K[0, 0]

    @property
    def fy(self) -> jax.Array:
        return self.K[1, 1]

    @property
    def cx(self) -> jax.Array:
        return self.K[0, 2]

    @property
    def cy(self) -> jax.Array:
        return self.K[1, 2]


def intrinsics(fx: float, fy: float, cx: float, cy: float, dtype=jnp.float32) -> jax.Array:
    """(3, 3) pinhole K from focal lengths and principal point, pixels."""
    return jnp.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype)


def make_camera(K, T_cw, width: int, height: int, *, dtype=jnp.float32) -> Camera:
    """Validated constructor (value checks need concrete K, T_cw; tracers get shape checks).

    Raises:
      ValueError naming the field: K not (3, 3), non-finite, fx/fy <= 0 or last row not
      (0, 0, 1); T_cw not (4, 4), non-finite, bottom row not (0, 0, 0, 1) or rotation block not
      a proper rotation (tolerance 1e-4); width/height not positive integers.
    """
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
            raise ValueError(f"{name}: expected a positive int, got {v!r}")
    if isinstance(K, jax.core.Tracer) or isinstance(T_cw, jax.core.Tracer):  # shapes only
        K, T_cw = jnp.asarray(K, dtype), jnp.asarray(T_cw, dtype)
        if K.shape != (3, 3):
            raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
        if T_cw.shape != (4, 4):
            raise ValueError(f"T_cw: expected shape (4, 4), got {T_cw.shape}")
        return Camera(K=K, T_cw=T_cw, width=int(width), height=int(height))
    Kn = np.asarray(K, np.float64)
    if Kn.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {Kn.shape}")
    if not np.all(np.isfinite(Kn)):
        raise ValueError("K: contains non-finite values")
    if Kn[0, 0] <= 0 or Kn[1, 1] <= 0:
        raise ValueError(f"K: focal lengths must be > 0, got fx={Kn[0, 0]}, fy={Kn[1, 1]}")
    if not np.allclose(Kn[2], [0, 0, 1]) or Kn[1, 0] != 0:
        raise ValueError(f"K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {Kn.tolist()}")
    Tn = np.asarray(T_cw, np.float64)
    if Tn.shape != (4, 4):
        raise ValueError(f"T_cw: expected shape (4, 4), got {Tn.shape}")
    if not np.all(np.isfinite(Tn)):
        raise ValueError("T_cw: contains non-finite values")
    if not np.allclose(Tn[3], [0, 0, 0, 1]):
        raise ValueError(f"T_cw: bottom row must be (0, 0, 0, 1), got {Tn[3].tolist()}")
    R = Tn[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) <= 0:
        raise ValueError("T_cw: rotation block is not a proper rotation (R R^T != I or det <= 0)")
    return Camera(K=jnp.asarray(K, dtype), T_cw=jnp.asarray(T_cw, dtype),
                  width=int(width), height=int(height))


def look_at(eye, target, up, K, width: int, height: int, *, dtype=jnp.float32) -> Camera:
    """Camera at ``eye`` (m, world) looking at ``target`` with world ``up`` (pose:
    :func:`jaxemg.views.look_at`), intrinsics K (3, 3), image width x height px."""
    return make_camera(K, V.look_at(eye, target, up), width, height, dtype=dtype)


def _hat(w: jax.Array) -> jax.Array:
    """(3,) -> (3, 3) skew-symmetric matrix with hat(w) v = w x v."""
    z = jnp.zeros_like(w[0])
    return jnp.stack([jnp.stack([z, -w[2], w[1]]),
                      jnp.stack([w[2], z, -w[0]]),
                      jnp.stack([-w[1], w[0], z])])


@highest_precision
def se3_exp(xi: jax.Array) -> jax.Array:
    """Exponential map of se(3).

    Args:
      xi: (6,) = (v, omega): translational part v (m) first, then the rotation vector omega (rad).
    Returns:
      (4, 4) rigid transform [[R, V v], [0, 1]], R = exp(hat(omega)). Smooth (and correctly
      differentiable) at xi = 0: small angles use Taylor series.
    """
    v, w = xi[:3], xi[3:]
    th2 = jnp.dot(w, w)
    small = th2 < 1e-2
    th2s = jnp.where(small, 1.0, th2)  # safe in the exact branch (finite gradients at 0)
    th = jnp.sqrt(th2s)
    # A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3
    A = jnp.where(small, 1 - th2 / 6 + th2 * th2 / 120 - th2 ** 3 / 5040, jnp.sin(th) / th)
    half = jnp.sin(0.5 * th) / th
    B = jnp.where(small, 0.5 - th2 / 24 + th2 * th2 / 720 - th2 ** 3 / 40320,
                  2.0 * half * half)
    C = jnp.where(small, 1.0 / 6 - th2 / 120 + th2 * th2 / 5040 - th2 ** 3 / 362880,
                  (th - jnp.sin(th)) / (th * th2s))
    W = _hat(w)
    W2 = W @ W
    eye = jnp.eye(3, dtype=xi.dtype)
    R = eye + A * W + B * W2
    V = eye + B * W + C * W2
    top = jnp.concatenate([R, (V @ v)[:, None]], axis=1)
    bottom = jnp.array([[0.0, 0.0, 0.0, 1.0]], xi.dtype)
    return jnp.concatenate([top, bottom], axis=0)


@highest_precision
def se3_perturb(T_cw: jax.Array, xi: jax.Array) -> jax.Array:
    """exp(xi) @ T_cw: a left (camera-frame) perturbation of a world-to-camera pose.

    Args:
      T_cw: (4, 4) world-to-camera.
      xi: (6,) (v m, omega rad) as in se3_exp; xi = 0 returns T_cw.
    Returns:
      (4, 4) perturbed world-to-camera; differentiate w.r.t. xi at 0 for pose gradients.
    """
    return se3_exp(jnp.asarray(xi, T_cw.dtype)) @ T_cw
