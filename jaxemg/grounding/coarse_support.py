"""Coarse target support of the first wrist view (active view acquisition, step 1).

:func:`coarse_support`: relevance of the first view's CLIP map (:func:`relevance`, the
grounding's tau / delta / mode; with the view's segment masks the CLIP map is mask-average
pooled first, :func:`jaxemg.features.pooling.mask_average_pool`, the paper's "combine SAM
masks": without them the blur of a patch-token map leaks relevance onto the background next
to the target), the map pixels with s > delta and a valid depth -> world points (the image's
points sampled at each map pixel's centre, nearest, as the oracle resizes masks); the robust
step of the localization (points farther than ``grounding.outlier_radius`` from the
coordinate-wise median dropped, counted in ``outliers``); a fixed capacity N_s, evenly
subsampled in raster order when more (``overflow``); plus the first view's whole valid point
map, evenly subsampled to N_o, as the occluder set.

Frames: world z up; cameras OpenCV (x right, y down, z forward), ``T_cw`` world-to-camera;
metres and radians. Config: :class:`jaxemg.grounding.config.ViewPlanConfig`.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg import views as V
from jaxemg.features.pooling import mask_average_pool
from jaxemg.features.types import nearest_pixel_index
from jaxemg.grounding.config import GroundingConfig, ViewPlanConfig
from jaxemg.grounding.relevance import relevance
from jaxemg.precision import highest_precision

F32 = jnp.float32


@struct.dataclass
class CoarseSupport:
    """Rough 3D target support from the first view (world frame, metres).

    points: (N_s, 3) support points; valid: (N_s,) bool; count: () int32 support pixels before
    subsampling (after the robust step); outliers: () int32 pixels the robust step dropped;
    overflow: () bool (count > N_s: evenly subsampled); empty: () bool (count == 0); centroid:
    (3,) mean of the valid points (0 if empty); radius: () largest distance of a valid point to
    the centroid; occluders: (N_o, 3) first-view surface points; occluder_valid: (N_o,) bool;
    relevance: (h, w) per-map-pixel relevance s.
    """

    points: jax.Array
    valid: jax.Array
    count: jax.Array
    outliers: jax.Array
    overflow: jax.Array
    empty: jax.Array
    centroid: jax.Array
    radius: jax.Array
    occluders: jax.Array
    occluder_valid: jax.Array
    relevance: jax.Array


def subsample(mask: jax.Array, capacity: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Deterministic fixed-capacity selection of the True entries of ``mask``.

    Args:
      mask: (N,) bool; capacity: S (static).
    Returns:
      (idx (S,) int32 indices into mask, valid (S,) bool, count () int32 = sum(mask)). The n True
      entries in index order; if n > S, entries floor(j n / S), j = 0..S-1 of them (evenly spread).
    """
    n = jnp.sum(mask).astype(jnp.int32)
    order = jnp.argsort(jnp.logical_not(mask).astype(jnp.int32), stable=True)
    j = jnp.arange(capacity)
    spread = jnp.floor(j.astype(F32) * (n.astype(F32) / capacity)).astype(jnp.int32)
    pos = jnp.where(n > capacity, jnp.minimum(spread, n - 1), j)
    idx = order[jnp.clip(pos, 0, mask.shape[0] - 1)].astype(jnp.int32)
    return idx, j < n, n


@functools.partial(jax.jit, static_argnames=("tau", "delta", "mode", "outlier_radius",
                                             "support_capacity", "occluder_capacity"))
@highest_precision
def _coarse_support(points, valid, clip, e_pos, e_neg, tau, delta, mode, outlier_radius,
                    support_capacity, occluder_capacity):
    H, W = valid.shape
    h, w, D = clip.shape
    ri, ci = nearest_pixel_index(H, W, h, w)
    p_map = points[ri][:, ci].reshape(h * w, 3)
    v_map = valid[ri][:, ci].reshape(h * w)
    s = relevance(clip.reshape(h * w, D), e_pos, e_neg, tau=tau, mode=mode)
    sel = (s > delta) & v_map
    n_raw = jnp.sum(sel).astype(jnp.int32)
    if outlier_radius is not None:
        med = jnp.nanmedian(jnp.where(sel[:, None], p_map, jnp.nan), axis=0)
        sel = sel & (jnp.linalg.norm(p_map - med, axis=-1) <= outlier_radius)
    idx, ok, n = subsample(sel, support_capacity)
    pts = p_map[idx]
    wts = ok.astype(F32)
    centroid = jnp.sum(pts * wts[:, None], 0) / jnp.maximum(jnp.sum(wts), 1.0)
    radius = jnp.max(jnp.where(ok, jnp.linalg.norm(pts - centroid, axis=-1), 0.0))
    oidx, ook, _ = subsample(valid.reshape(H * W), occluder_capacity)
    return CoarseSupport(points=pts, valid=ok, count=n, outliers=n_raw - n, overflow=n > support_capacity, empty=n == 0,
                         centroid=centroid, radius=radius, occluders=points.reshape(H * W, 3)[oidx],
                         occluder_valid=ook, relevance=s.reshape(h, w))


def coarse_support(first_view: V.Views, clip_map, e_pos, e_neg, cfg: ViewPlanConfig = ViewPlanConfig(),
                   grounding: GroundingConfig = GroundingConfig(), masks=None) -> CoarseSupport:
    """Coarse target support of the first view (module docstring, step 1).

    Args:
      first_view: :class:`Views` with exactly one view (points (1,H,W,3) world, conf, depth).
      clip_map: (1, h, w, Dc) or (h, w, Dc) CLIP map of that view (e.g. ``FeatureMaps.clip``).
      e_pos: (Dc,) text embedding of the target phrase; e_neg: (M, Dc) negatives.
      cfg: capacities; grounding: tau, delta, relevance mode and outlier_radius.
      masks: (1, h, w) or (h, w) int segment ids of the map (``FeatureMaps.masks``; -1 = none)
        to mask-average pool the CLIP map with, or None to use it as is.
    Returns:
      :class:`CoarseSupport` (jax arrays).
    """
    if first_view.num_views != 1:
        raise ValueError(f"coarse_support: expected one view, got {first_view.num_views}")
    clip = jnp.asarray(clip_map, F32)
    clip = clip[0] if clip.ndim == 4 else clip
    if clip.ndim != 3:
        raise ValueError(f"clip_map: expected (1, h, w, D) or (h, w, D), got {clip.shape}")
    if masks is not None:
        m = np.asarray(masks).reshape(clip.shape[:2])
        clip = mask_average_pool(clip[None], m[None])[0]
    return _coarse_support(jnp.asarray(first_view.points[0], F32), jnp.asarray(first_view.valid[0]),
                           clip, jnp.asarray(e_pos, F32), jnp.asarray(e_neg, F32),
                           float(grounding.tau), float(grounding.delta), grounding.relevance_mode,
                           None if grounding.outlier_radius is None else float(grounding.outlier_radius),
                           int(cfg.support_capacity), int(cfg.occluder_capacity))
