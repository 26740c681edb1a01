"""Pinhole projection and unprojection of the views (pixel centres at + 0.5; package docstring)."""
from __future__ import annotations

import numpy as np

from jaxemg.precision import highest_precision
from jaxemg.views.backend import array_module


def pixel_grid(height: int, width: int, xp=np):
    """(H, W, 2) pixel-centre coordinates (u, v) = (j + 0.5, i + 0.5), float32."""
    v, u = xp.meshgrid(xp.arange(height, dtype=xp.float32) + 0.5,
                       xp.arange(width, dtype=xp.float32) + 0.5, indexing="ij")
    return xp.stack([u, v], axis=-1)


@highest_precision
def unproject(depth, K, T_cw):
    """World points of z-depth maps (pixel centres at + 0.5; jaxemg.views package docstring).

    Args:
      depth: (..., H, W) z-depth along the optical axis (0 gives the camera centre).
      K: (..., 3, 3) intrinsics (zero skew assumed).
      T_cw: (..., 4, 4) world-to-camera transforms (or (..., 3, 4)).
    Returns:
      (..., H, W, 3) world points, float32; numpy for numpy inputs, jax for any jax input
      (jit/vmap-able).
    """
    xp = array_module(depth, K, T_cw)
    depth = xp.asarray(depth, xp.float32)
    K = xp.asarray(K, xp.float32)
    T = xp.asarray(T_cw, xp.float32)
    H, W = depth.shape[-2:]
    uv = pixel_grid(H, W, xp)
    fx, fy = K[..., 0, 0, None, None], K[..., 1, 1, None, None]
    cx, cy = K[..., 0, 2, None, None], K[..., 1, 2, None, None]
    x = (uv[..., 0] - cx) / fx * depth
    y = (uv[..., 1] - cy) / fy * depth
    X_c = xp.stack([x, y, depth], axis=-1)
    R, t = T[..., :3, :3], T[..., :3, 3]
    # X_w = R^T (X_c - t)
    diff = X_c - t[..., None, None, :]
    return xp.einsum("...ji,...hwj->...hwi", R, diff).astype(xp.float32)


@highest_precision
def project(points, K, T_cw):
    """Pixel coordinates of world points (inverse of :func:`unproject`).

    Args:
      points: (..., N, 3) world points (leading axes broadcast against the cameras').
      K: (..., 3, 3) intrinsics.
      T_cw: (..., 4, 4) world-to-camera transforms.
    Returns:
      (uv (..., N, 2), z (..., N)): continuous pixel coordinates (pixel (i, j) covers
      [j, j+1) x [i, i+1)) and camera-frame z-depth (<= 0: behind the camera).
    """
    xp = array_module(points, K, T_cw)
    P = xp.asarray(points, xp.float32)
    K = xp.asarray(K, xp.float32)
    T = xp.asarray(T_cw, xp.float32)
    X_c = xp.einsum("...ij,...nj->...ni", T[..., :3, :3], P) + T[..., None, :3, 3]
    z = X_c[..., 2]
    zs = xp.where(xp.abs(z) > 1e-12, z, 1e-12)
    u = K[..., None, 0, 0] * X_c[..., 0] / zs + K[..., None, 0, 1] * X_c[..., 1] / zs + K[..., None, 0, 2]
    v = K[..., None, 1, 1] * X_c[..., 1] / zs + K[..., None, 1, 2]
    return xp.stack([u, v], axis=-1), z
