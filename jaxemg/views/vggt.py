"""Reading a VGGT run (its prediction dict saved as .npz, VGGT's key names) into :class:`Views`."""
from __future__ import annotations

import os

import numpy as np

from jaxemg.views.container import Views
from jaxemg.views.projection import unproject
from jaxemg.views.rigid import nearest_rigid


VGGT_CONF_THRESHOLD = 5.0
"""VGGT ``demo_colmap.py``'s default ``--conf_thres_value`` for depth_conf."""

VGGT_REQUIRED = ("images", "extrinsic", "intrinsic", "depth", "depth_conf")
VGGT_OPTIONAL = ("world_points", "world_points_conf")


def load_vggt_npz(path: str | os.PathLike, conf_threshold: float = VGGT_CONF_THRESHOLD,
                  points_from: str = "depth") -> Views:
    """Reads an .npz of a VGGT run (the prediction dict saved with VGGT's key names) into Views.

    Expected keys (a leading batch axis of size 1 is dropped):
      ``images`` (S,3,H,W) (VGGT's layout) or (S,H,W,3), float in [0, 1] or uint8;
      ``extrinsic`` (S,3,4) (or (S,4,4)) OpenCV camera-from-world; ``intrinsic`` (S,3,3);
      ``depth`` (S,H,W,1) or (S,H,W); ``depth_conf`` (S,H,W); optional ``world_points``
      (S,H,W,3) and ``world_points_conf`` (S,H,W).

    Args:
      path: the .npz file.
      conf_threshold: pixels whose confidence (of the branch chosen by ``points_from``) is
        below it, or whose depth is not positive and finite, become invalid (depth 0, conf 0,
        points = camera centre). Default 5.0 = VGGT's ``demo_colmap.py``; 0 keeps all pixels.
      points_from: ``"depth"`` (default): points are ``unproject(depth, K, T_cw)`` and conf is
        ``depth_conf``; VGGT's README notes points from depth + cameras are usually more
        accurate than its point-map branch. ``"world_points"``: points from VGGT's point-map
        head and conf = ``world_points_conf`` (both keys required); depth stays VGGT's depth.
    Rotations of ``extrinsic`` off orthonormal by 1e-5..1e-2 (e.g. saved in half precision) are
    projected onto the nearest rotation (translations kept); worse ones raise ValueError.
    Returns:
      validated numpy :class:`Views` (no masks). Scale is VGGT's normalized scale, world =
      first camera (see :meth:`Views.scaled`).
    Raises:
      ValueError listing missing and present keys, or naming a key with a wrong shape.
    """
    if points_from not in ("depth", "world_points"):
        raise ValueError(f"points_from must be 'depth' or 'world_points', got {points_from!r}")
    with np.load(path, allow_pickle=False) as z:
        present = sorted(z.files)
        need = VGGT_REQUIRED + (VGGT_OPTIONAL if points_from == "world_points" else ())
        missing = [k for k in need if k not in present]
        if missing:
            raise ValueError(f"{os.fspath(path)}: missing VGGT keys {missing} (points_from={points_from!r}); "
                             f"present: {present}; required: {list(need)}")
        arr = {k: np.asarray(z[k]) for k in need}

    ext = arr["extrinsic"]
    if ext.ndim == 4 and ext.shape[0] == 1:  # saved with the batch axis
        arr = {k: (v[0] if v.ndim >= 1 and v.shape[0] == 1 else v) for k, v in arr.items()}
        ext = arr["extrinsic"]
    if ext.ndim != 3 or ext.shape[1:] not in ((3, 4), (4, 4)):
        raise ValueError(f"extrinsic: expected (S,3,4) or (S,4,4), got {ext.shape}")
    S = ext.shape[0]
    T = np.tile(np.eye(4, dtype=np.float64), (S, 1, 1))
    T[:, :3, :] = ext[:, :3, :].astype(np.float64)

    images = arr["images"]
    if images.ndim != 4 or images.shape[0] != S:
        raise ValueError(f"images: expected (S,3,H,W) or (S,H,W,3) with S={S}, got {images.shape}")
    if images.shape[1] == 3 and images.shape[-1] != 3:
        images = np.transpose(images, (0, 2, 3, 1))
    elif images.shape[-1] != 3:
        raise ValueError(f"images: expected (S,3,H,W) or (S,H,W,3), got {images.shape}")
    if images.dtype == np.uint8:
        images = images.astype(np.float32) / 255.0
    images = np.clip(np.nan_to_num(images.astype(np.float32)), 0.0, 1.0)
    H, W = images.shape[1:3]

    depth = arr["depth"]
    if depth.ndim == 4 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.shape != (S, H, W):
        raise ValueError(f"depth: expected (S,H,W,1) or (S,H,W) = {(S, H, W)}, got {arr['depth'].shape}")
    K = arr["intrinsic"]
    if K.shape != (S, 3, 3):
        raise ValueError(f"intrinsic: expected {(S, 3, 3)}, got {K.shape}")
    K = K.astype(np.float32)

    if points_from == "depth":
        conf = arr["depth_conf"]
    else:
        conf = arr["world_points_conf"]
    name = "depth_conf" if points_from == "depth" else "world_points_conf"
    if conf.ndim == 4 and conf.shape[-1] == 1:
        conf = conf[..., 0]
    if conf.shape != (S, H, W):
        raise ValueError(f"{name}: expected {(S, H, W)}, got {conf.shape}")
    depth = depth.astype(np.float32)
    conf = conf.astype(np.float32)
    valid = np.isfinite(depth) & (depth > 0) & np.isfinite(conf) & (conf >= conf_threshold)
    if points_from == "world_points":
        wp = arr["world_points"]
        if wp.shape != (S, H, W, 3):
            raise ValueError(f"world_points: expected {(S, H, W, 3)}, got {wp.shape}")
        valid &= np.all(np.isfinite(wp), axis=-1)
    depth = np.where(valid, depth, 0.0).astype(np.float32)
    conf = np.where(valid, np.maximum(conf, 0.0), 0.0).astype(np.float32)
    T = nearest_rigid(T, "extrinsic")
    T32 = T.astype(np.float32)
    points = unproject(depth, K, T32)
    if points_from == "world_points":
        points = np.where(valid[..., None], arr["world_points"].astype(np.float32), points)
    return Views(images=images, K=K, T_cw=T32, depth=depth, points=points.astype(np.float32),
                 conf=conf).validate()
