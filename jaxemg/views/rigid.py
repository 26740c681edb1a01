"""Rigid 4 x 4 transforms: inverse, validity check, projection onto the nearest rotation."""
from __future__ import annotations

import numpy as np

from jaxemg.precision import highest_precision
from jaxemg.views.backend import array_module


@highest_precision
def invert_rigid(T):
    """Inverse of rigid transforms (..., 4, 4) (numpy or jax, matching the input)."""
    xp = array_module(T)
    R, t = T[..., :3, :3], T[..., :3, 3]
    Rt = xp.swapaxes(R, -1, -2)
    top = xp.concatenate([Rt, -(Rt @ t[..., None])], axis=-1)
    bottom = xp.broadcast_to(xp.asarray([0, 0, 0, 1], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], axis=-2)


def check_rigid(T, name: str = "T_cw", tol: float = 1e-4) -> None:
    """Raises ValueError naming ``name`` unless every (4, 4) in ``T`` is a proper rigid transform."""
    T = np.asarray(T, np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected (..., 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: non-finite values")
    if np.max(np.abs(T[..., 3, :] - np.array([0, 0, 0, 1.0]))) > tol:
        raise ValueError(f"{name}: last row must be (0, 0, 0, 1)")
    R = T[..., :3, :3]
    err = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)))
    if err > tol or np.any(np.linalg.det(R) < 0):
        raise ValueError(f"{name}: rotation is not orthonormal with det +1 (max |R^T R - I| = {err:.2g}); "
                         "expected a rigid OpenCV world-to-camera transform")


def nearest_rigid(T: np.ndarray, name: str, tol: float = 1e-2) -> np.ndarray:
    """Projects the rotations of (S,4,4) ``T`` onto the nearest rotations (SVD) when they are
    within ``tol`` of orthonormal (half-precision saves); ValueError naming ``name`` otherwise."""
    R = T[:, :3, :3]
    err = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)))
    if not np.isfinite(err) or err > tol or np.any(np.linalg.det(R) <= 0):
        raise ValueError(f"{name}: rotations are not rigid (max |R^T R - I| = {err:.2g}, "
                         f"min det = {np.min(np.linalg.det(R)):.3g}); expected OpenCV camera-from-world")
    if err <= 1e-5:
        return T
    U, _, Vt = np.linalg.svd(R)
    out = T.copy()
    out[:, :3, :3] = U @ Vt
    return out
