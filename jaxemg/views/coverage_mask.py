"""Which pixels of target views show a surface point that some source view saw."""
from __future__ import annotations

import numpy as np

from jaxemg.views.container import Views
from jaxemg.views.projection import project, unproject


def coverage(target: "Views", sources: "Views", rel_tol: float = 0.02, abs_tol: float = 0.01) -> np.ndarray:
    """Which pixels of the ``target`` views show a surface point that some ``sources`` view saw.

    A target pixel with depth d > 0 unprojects to a world point X (its ``points``, or from
    ``depth``); X is *seen* by source view i if it projects inside that image in front of the
    camera and the source depth at that pixel (nearest pixel) agrees with X's z within
    ``rel_tol * z + abs_tol`` metres (so a point hidden behind a nearer surface is not seen).
    Pixels without depth are not covered. This is the mask of the masked held-out metrics
    (few-view benchmarks evaluate novel views on the region the input views observed: what no
    input view saw cannot be reconstructed, only hallucinated).

    Args:
      target: Views with depth (Vt, H, W) and K, T_cw.
      sources: Views with depth (Vs, Hs, Ws) and K, T_cw.
    Returns:
      (Vt, H, W) bool numpy array.
    """
    for name, v in (("target", target), ("sources", sources)):
        if getattr(v, "depth", None) is None:
            raise ValueError(f"coverage: {name}.depth is missing (needed to test visibility)")
    depth_t = np.asarray(target.depth, np.float32)
    pts = np.asarray(target.points if target.points is not None else unproject(depth_t, target.K, target.T_cw),
                     np.float32)
    Vt, H, W = depth_t.shape
    flat = pts.reshape(Vt * H * W, 3)
    ds = np.asarray(sources.depth, np.float32)
    Hs, Ws = ds.shape[1:]
    seen = np.zeros(Vt * H * W, bool)
    for i in range(ds.shape[0]):   # a handful of source views
        uv, z = project(flat, np.asarray(sources.K[i]), np.asarray(sources.T_cw[i]))
        u = np.floor(uv[:, 0]).astype(np.int64)
        v = np.floor(uv[:, 1]).astype(np.int64)
        inside = (z > 0) & (u >= 0) & (u < Ws) & (v >= 0) & (v < Hs)
        d = np.zeros_like(z)
        d[inside] = ds[i][v[inside], u[inside]]
        seen |= inside & (d > 0) & (np.abs(d - z) <= rel_tol * z + abs_tol)
    return (seen.reshape(Vt, H, W) & (depth_t > 0))
