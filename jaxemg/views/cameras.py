"""Camera intrinsics and poses: pinhole K from a field of view, the look-at pose (OpenCV)."""
from __future__ import annotations

import numpy as np


def intrinsics_from_fov(fovy_deg: float, width: int, height: int, fovx_deg: float | None = None) -> np.ndarray:
    """(3, 3) float32 intrinsics with the principal point at the image centre.

    ``fy = (H/2) / tan(fovy/2)``; ``fx = fy`` (square pixels, MuJoCo's cameras) unless
    ``fovx_deg`` is given (``fx = (W/2) / tan(fovx/2)``, as VGGT's pose encoding).
    """
    fy = 0.5 * height / np.tan(np.radians(fovy_deg) / 2)
    fx = fy if fovx_deg is None else 0.5 * width / np.tan(np.radians(fovx_deg) / 2)
    return np.array([[fx, 0, width / 2], [0, fy, height / 2], [0, 0, 1]], np.float32)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) float64 OpenCV world-to-camera transform of a camera at ``eye`` looking at
    ``target``, image "up" (-y) as close to ``up`` as possible (for a view straight along
    ``up`` the image x axis is world +x)."""
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z = z / n
    up = np.asarray(up, np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking along +-up: pick image x = world x (or y)
        ref = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
        x = ref - z * np.dot(ref, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R_wc = np.stack([x, y, z], axis=1)  # columns: camera axes in the world
    T = np.eye(4)
    T[:3, :3] = R_wc.T
    T[:3, 3] = -R_wc.T @ eye
    return T
