"""Gaussians from calibrated views (VGGT-style depth + confidence): the geometry initialisation.

``init_from_views(views, capacity, cfg)``:
  1. Confidence filter: pixels with ``views.valid`` (conf > 0 and depth > 0) and
     ``conf >= cfg.conf_threshold`` (VGGT's demo_colmap.py keeps depth_conf >= 5; synthetic
     views have conf 100). Their ``views.points`` (world) and ``views.images`` colours are the
     candidate points.
  2. Seeded random subsample (numpy ``default_rng(cfg.seed).permutation``) to
     ``min(num_points, capacity, cfg.max_points)`` rows; the remaining rows up to ``capacity``
     are padding with ``valid=False`` (zeros, identity quaternions).
  3. Scale: sqrt of the mean *squared* distance to the ``cfg.knn`` (3) nearest other kept
     points -- the rule of Inria's ``distCUDA2`` and gsplat's simple_trainer
     (``sqrt((knn(points, 4)[:, 1:] ** 2).mean(-1))``) -- times ``cfg.scale_multiplier``,
     clamped to [cfg.min_scale, cfg.max_scale]; isotropic ``log_scales``; identity quaternions
     (wxyz (1, 0, 0, 0), Inria's; gsplat draws random ones); opacity ``cfg.opacity`` (0.1) as
     a logit; colours = the pixels' RGB; ``features`` zeros (or N(0, feature_std)).

k nearest neighbours (``knn``): ``"grid"`` (default) is a GPU-friendly hashed voxel grid, exact
up to the documented approximations below; ``"exact"`` is the O(N^2) numpy reference
(``knn_exact``), used in tests.

Hashed grid (``knn_grid``), all shapes static: cell size s (default: the median of the exact
k-th neighbour distance of an evenly spaced sample of up to 1024 points); cell of a
point = floor((p - p_min) / s), hashed (x 73856093 ^ y 19349663 ^ z 83492791, mod a power of two
>= 2N) and sorted (ties in a seeded random order); each query point reads at most
``max_per_cell`` entries of each of the 27 hash buckets around its cell (binary search for the
bucket's run) and keeps the k nearest. A point is *resolved* when its k-th distance is <= s and
no bucket it read was cut (any point within s lies in the 27 cells, and hash collisions only add
candidates, so then the result is exact). Unresolved points retry at cell sizes
``level_ratio``^l * s (defaults: 5 levels, ratio 3, i.e. up to 81 x the median spacing), and up
to ``fallback`` (2048) points still unresolved are brute-forced against all points (chunked
lax.map + top_k). The result is certified exact unless more than ``fallback`` points remain
(``KnnStats.approximate``: they keep the grid's best candidates, real points, so distances are
upper bounds). Cost ~ N * 27 * max_per_cell * levels + fallback * N distance evaluations
(100k points: ~5e8), versus N^2 = 1e10 for brute force. Measured on 100k points of 4 rendered
640 x 480 views (spacing 2 mm near the cameras to 5 cm on the far floor): 478 uncertified
points, scales (sqrt mean d^2) equal to scipy's exact kd-tree to 1e-3 for all but < 0.001 % of
the points (worst 30 %); 12 s on the 2-core CPU.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.splat.gaussians import Gaussians, make_gaussians


KNN_METHODS = ("auto", "grid", "exact")
EXACT_KNN_MAX = 2048
"""knn_method="auto" uses the exact numpy kNN up to this many points."""


@dataclasses.dataclass(frozen=True)
class InitConfig:
    """Settings of :func:`init_from_views` (module docstring)."""

    conf_threshold: float = 0.0
    """Keep pixels with conf >= this (and conf > 0, depth > 0); VGGT's demo: 5.0."""
    max_points: int | None = None
    """At most this many valid rows (None: capacity); the rest is padding (densify mode)."""
    seed: int = 0
    """Seed of the subsample (and of feature noise)."""
    knn: int = 3
    """Neighbours of the scale rule (Inria / gsplat: 3)."""
    knn_method: str = "auto"
    """"grid" (hashed voxel grid, GPU-friendly), "exact" (O(N^2) numpy reference) or "auto":
    exact up to EXACT_KNN_MAX points, else grid. The grid's compile (~6 s on a 2-core CPU) is
    most of a small scene's init; exact takes 0.2 s for 1,000 points there (0.6 s for 2,048)."""
    scale_multiplier: float = 1.0
    """Factor on the kNN scale."""
    min_scale: float = 1e-4
    """Smallest initial standard deviation, m (duplicate points have distance 0)."""
    max_scale: float = 1.0
    """Largest initial standard deviation, m."""
    opacity: float = 0.1
    """Initial opacity (Inria / gsplat: 0.1)."""
    num_features: int = 16
    """Width F of the semantic latent."""
    feature_std: float = 0.0
    """Std of the initial latent (0: zeros, as Feature Splatting)."""

    def validate(self) -> "InitConfig":
        if self.knn_method not in KNN_METHODS:
            raise ValueError(f"knn_method: expected one of {KNN_METHODS}, got {self.knn_method!r}")
        if not 0.0 < self.opacity < 1.0:
            raise ValueError(f"opacity: expected in (0, 1), got {self.opacity}")
        if self.knn < 1:
            raise ValueError(f"knn: expected >= 1, got {self.knn}")
        if not 0 < self.min_scale <= self.max_scale:
            raise ValueError(f"min_scale/max_scale: expected 0 < min_scale <= max_scale, got "
                             f"{self.min_scale}, {self.max_scale}")
        if self.max_points is not None and self.max_points < 1:
            raise ValueError(f"max_points: expected >= 1 or None, got {self.max_points}")
        if self.num_features < 0:
            raise ValueError(f"num_features: expected >= 0, got {self.num_features}")
        return self


# ----------------------------------------------------------------------------- kNN


def knn_exact(points, k: int, chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Exact k nearest other points (numpy float64 brute force, O(N^2) time, chunked memory).

    Args:
      points: (N, 3). k: neighbours (a point is never its own neighbour; duplicates are).
    Returns:
      (dist (N, k) float64 ascending, idx (N, k) int64); missing neighbours (N <= k) get
      dist inf and idx -1.
    """
    p = np.asarray(points, np.float64)
    n = p.shape[0]
    dist = np.full((n, k), np.inf)
    idx = np.full((n, k), -1, np.int64)
    kk = min(k, n - 1)
    if kk <= 0:
        return dist, idx
    for s in range(0, n, chunk):
        q = p[s:s + chunk]
        d2 = np.sum((q[:, None, :] - p[None, :, :]) ** 2, axis=-1)
        d2[np.arange(len(q)), np.arange(s, s + len(q))] = np.inf
        part = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
        pd = np.take_along_axis(d2, part, axis=1)
        order = np.argsort(pd, axis=1, kind="stable")
        idx[s:s + chunk, :kk] = np.take_along_axis(part, order, axis=1)
        dist[s:s + chunk, :kk] = np.sqrt(np.take_along_axis(pd, order, axis=1))
    return dist, idx


@struct.dataclass
class KnnStats:
    """Diagnostics of :func:`knn_grid` (int32 / float32 scalars)."""

    cell_size: jax.Array
    """Fine cell size s, m."""
    truncated_buckets: jax.Array
    """Points (not yet resolved at that level) with a bucket read cut at max_per_cell, summed
    over levels."""
    fine_unresolved: jax.Array
    """Points not resolved at the finest level (k-th distance > s or a truncated bucket)."""
    brute_forced: jax.Array
    """Points resolved by the brute-force fallback (exact)."""
    approximate: jax.Array
    """Points left uncertified (more than ``fallback`` after the grid levels): their neighbours
    are the grid's best candidates (usually right; distances are upper bounds)."""


def _estimate_cell(p: jax.Array, k: int, sample: int, quantile: float, chunk: int = 128) -> jax.Array:
    """Quantile of the exact k-th neighbour distance of an evenly spaced sample of points."""
    n = p.shape[0]
    m = min(n, sample)
    sel = jnp.asarray(np.linspace(0, n - 1, m).round().astype(np.int32))
    d2, _ = _brute_force(p, sel, k, chunk)
    return jnp.sqrt(jnp.quantile(d2[:, -1], quantile))


def _brute_force(p: jax.Array, sel: jax.Array, k: int, chunk: int):
    """Exact k nearest other points of the query rows ``sel`` against all of ``p`` (lax.map
    over chunks of queries): (d2 (m, k), idx (m, k)); missing -> inf, -1."""
    n = p.shape[0]
    m = sel.shape[0]
    chunk = max(1, min(chunk, m))
    pad = (-m) % chunk
    selp = jnp.concatenate([sel, jnp.broadcast_to(sel[:1], (pad,))]) if pad else sel
    kk = min(k, n - 1)

    def one(ic):
        d2 = jnp.sum((p[ic][:, None, :] - p[None, :, :]) ** 2, axis=-1)
        d2 = jnp.where(jnp.arange(n)[None, :] == ic[:, None], jnp.inf, d2)
        neg, idx = jax.lax.top_k(-d2, kk)
        return -neg, idx.astype(jnp.int32)

    d2, idx = jax.lax.map(one, selp.reshape(-1, chunk))
    d2, idx = d2.reshape(-1, kk)[:m], idx.reshape(-1, kk)[:m]
    if kk < k:
        d2 = jnp.concatenate([d2, jnp.full((m, k - kk), jnp.inf, d2.dtype)], axis=1)
        idx = jnp.concatenate([idx, jnp.full((m, k - kk), -1, jnp.int32)], axis=1)
    return d2, idx


def _hash(c: jax.Array, table_bits: int) -> jax.Array:
    h = (c[..., 0] * np.int32(73856093)) ^ (c[..., 1] * np.int32(19349663)) ^ (c[..., 2] * np.int32(83492791))
    return h & np.int32((1 << table_bits) - 1)


_OFFSETS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(27, 3)


def _grid_level(p, k, s, max_per_cell, table_bits, key, chunk):
    """k nearest candidates of every point among its 27 neighbouring hash buckets (cell size s):
    (d2 (N, k), idx (N, k), truncated (N,) bool: some bucket of the point was cut)."""
    n = p.shape[0]
    lo = jnp.min(p, axis=0)
    cells = jnp.clip(jnp.floor((p - lo) / s), 0, 2 ** 20).astype(jnp.int32)
    keys = _hash(cells, table_bits)
    tie = jax.random.randint(key, (n,), 0, 2 ** 30, dtype=jnp.int32)
    sorted_keys, _, order = jax.lax.sort((keys, tie, jnp.arange(n, dtype=jnp.int32)), num_keys=2)
    offs = jnp.asarray(_OFFSETS, jnp.int32)
    pad = (-n) % chunk
    qidx = jnp.concatenate([jnp.arange(n, dtype=jnp.int32), jnp.zeros((pad,), jnp.int32)])
    j = jnp.arange(max_per_cell, dtype=jnp.int32)

    def one(qi):  # (chunk,) query indices
        qc = cells[qi][:, None, :] + offs[None, :, :]  # (B, 27, 3)
        h = _hash(qc, table_bits)
        start = jnp.searchsorted(sorted_keys, h, side="left").astype(jnp.int32)
        end = jnp.searchsorted(sorted_keys, h, side="right").astype(jnp.int32)
        cnt = end - start
        # the same bucket can appear for several offsets (hash collisions): read it once
        first = jnp.ones(h.shape, bool)
        for o in range(1, 27):
            first = first.at[:, o].set(jnp.all(h[:, o:o + 1] != h[:, :o], axis=1))
        ok = (j < cnt[..., None]) & first[..., None]  # (B, 27, C)
        cand = order[jnp.clip(start[..., None] + j, 0, n - 1)].reshape(qi.shape[0], -1)
        ok = ok.reshape(qi.shape[0], -1) & (cand != qi[:, None])
        d2 = jnp.sum((p[cand] - p[qi][:, None, :]) ** 2, axis=-1)
        d2 = jnp.where(ok, d2, jnp.inf)
        neg, pos = jax.lax.top_k(-d2, k)
        trunc = jnp.any((cnt > max_per_cell) & first, axis=1)
        return -neg, jnp.take_along_axis(cand, pos, axis=1), trunc

    d2, idx, trunc = jax.lax.map(one, qidx.reshape(-1, chunk))
    return d2.reshape(-1, k)[:n], idx.reshape(-1, k)[:n], trunc.reshape(-1)[:n]


@functools.partial(jax.jit, static_argnames=("k", "max_per_cell", "levels", "level_ratio", "chunk",
                                             "sample", "quantile", "fallback"))
def knn_grid(points: jax.Array, k: int = 3, cell_size=None, max_per_cell: int = 24, levels: int = 5,
             level_ratio: float = 3.0, chunk: int = 2048, sample: int = 1024, quantile: float = 0.5,
             fallback: int = 2048, seed: int = 0):
    """k nearest other points on a hashed voxel grid with a brute-force fallback (module docstring).

    Args:
      points: (N, 3) float. k: neighbours. cell_size: fine cell size s (None: estimated).
      max_per_cell: entries read per hash bucket. levels: cell sizes s, r s, r^2 s, ...
      level_ratio: r. chunk: query points per lax.map step. sample, quantile: cell estimate.
      fallback: at most this many unresolved points are brute-forced (static).
    Returns:
      (dist (N, k) ascending, idx (N, k) int32, KnnStats); exact unless stats.approximate > 0;
      missing neighbours (N <= k) have dist inf and idx -1.
    """
    p = jnp.asarray(points, jnp.float32)
    n = p.shape[0]
    if n < 2:
        z = jnp.int32(0)
        return (jnp.full((n, k), jnp.inf), jnp.full((n, k), -1, jnp.int32),
                KnnStats(jnp.float32(0), z, jnp.int32(n), z, z))
    s0 = _estimate_cell(p, k, sample, quantile) if cell_size is None else jnp.asarray(cell_size, jnp.float32)
    s0 = jnp.maximum(s0, 1e-6)
    table_bits = max(int(np.ceil(np.log2(2 * n))), 4)
    chunk = min(chunk, n)
    key = jax.random.PRNGKey(seed)

    def level(carry, lvl):  # one cell size per step (a scan: the level is compiled once)
        best_d2, best_idx, done, trunc_total = carry
        s = s0 * jnp.asarray(level_ratio, jnp.float32) ** lvl.astype(jnp.float32)
        d2, idx, trunc = _grid_level(p, k, s, max_per_cell, table_bits, jax.random.fold_in(key, lvl), chunk)
        ok = (d2[:, -1] <= s * s) & ~trunc  # neighbours within s are all in the 27 cells
        take = ~done & (ok | (d2[:, -1] <= best_d2[:, -1]))  # coarse buckets may be cut
        best_d2 = jnp.where(take[:, None], d2, best_d2)
        best_idx = jnp.where(take[:, None], idx, best_idx)
        trunc_total = trunc_total + jnp.sum(trunc & ~done).astype(jnp.int32)  # points still open
        return (best_d2, best_idx, done | ok, trunc_total), jnp.sum(~ok).astype(jnp.int32)

    init = (jnp.full((n, k), jnp.inf, jnp.float32), jnp.full((n, k), -1, jnp.int32), jnp.zeros((n,), bool),
            jnp.int32(0))
    (best_d2, best_idx, done, trunc_total), unresolved = jax.lax.scan(
        level, init, jnp.arange(levels, dtype=jnp.int32))
    fine_unresolved = unresolved[0]
    # brute force for (up to ``fallback``) points the grid could not resolve
    n_left = jnp.sum(~done).astype(jnp.int32)
    m = min(fallback, n)
    if m > 0:
        rows = jnp.argsort(done, stable=True)[:m].astype(jnp.int32)  # unresolved first
        bd2, bidx = _brute_force(p, rows, k, 256)
        use = jnp.arange(m) < n_left
        best_d2 = best_d2.at[rows].set(jnp.where(use[:, None], bd2, best_d2[rows]))
        best_idx = best_idx.at[rows].set(jnp.where(use[:, None], bidx, best_idx[rows]))
    brute = jnp.minimum(n_left, m).astype(jnp.int32)
    missing = jnp.isinf(best_d2)
    stats = KnnStats(cell_size=s0, truncated_buckets=trunc_total, fine_unresolved=fine_unresolved,
                     brute_forced=brute, approximate=(n_left - brute).astype(jnp.int32))
    return jnp.sqrt(best_d2), jnp.where(missing, -1, best_idx), stats


def knn_scales(points, k: int = 3, method: str = "grid") -> np.ndarray:
    """(N,) sqrt(mean of squared distances to the k nearest other points) (module docstring).
    method: "grid", "exact" or "auto" (exact for N <= EXACT_KNN_MAX)."""
    if method == "auto":
        method = "exact" if len(points) <= EXACT_KNN_MAX else "grid"
    if method == "exact":
        d, _ = knn_exact(points, k)
        d = np.where(np.isfinite(d), d, np.nan)
        out = np.sqrt(np.nanmean(d ** 2, axis=1))
        return np.nan_to_num(out, nan=0.0)
    if method != "grid":
        raise ValueError(f"knn_method: expected one of {KNN_METHODS}, got {method!r}")
    d, _, _ = knn_grid(jnp.asarray(points, jnp.float32), k)
    d = np.asarray(d, np.float64)
    d = np.where(np.isfinite(d), d, np.nan)
    return np.nan_to_num(np.sqrt(np.nanmean(d ** 2, axis=1)), nan=0.0)


# ----------------------------------------------------------------------------- init


def candidate_points(views, conf_threshold: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(points (P, 3), colours (P, 3)) float32 of the pixels kept by the confidence filter.

    Raises ValueError naming the problem: no points/conf, wrong shapes, non-finite kept values.
    """
    for name in ("images", "points", "conf", "depth"):
        if getattr(views, name, None) is None:
            raise ValueError(f"views.{name}: missing (init needs points, conf and depth per pixel, "
                             "e.g. from VGGT or jaxemg.sim.render)")
    images = np.asarray(views.images)
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"views.images: expected shape (V,H,W,3), got {images.shape}")
    V, H, W = images.shape[:3]
    points = np.asarray(views.points)
    conf = np.asarray(views.conf)
    depth = np.asarray(views.depth)
    if points.shape != (V, H, W, 3):
        raise ValueError(f"views.points: expected shape {(V, H, W, 3)}, got {points.shape}")
    if conf.shape != (V, H, W):
        raise ValueError(f"views.conf: expected shape {(V, H, W)}, got {conf.shape}")
    if depth.shape != (V, H, W):
        raise ValueError(f"views.depth: expected shape {(V, H, W)}, got {depth.shape}")
    if not np.all(np.isfinite(conf)):
        raise ValueError("views.conf: contains non-finite values (NaN or inf)")
    keep = (conf > 0) & (depth > 0) & (conf >= conf_threshold)
    pts, col = points[keep], images[keep]
    if not np.all(np.isfinite(pts)):
        raise ValueError("views.points: non-finite values at confident pixels")
    if not np.all(np.isfinite(col)):
        raise ValueError("views.images: non-finite values at confident pixels")
    return pts.astype(np.float32), np.clip(col, 0.0, 1.0).astype(np.float32)


def init_from_views(views, capacity: int, cfg: InitConfig = InitConfig()) -> Gaussians:
    """Fixed-capacity Gaussians from the confident pixels of ``views`` (module docstring).

    Args:
      views: :class:`jaxemg.views.Views` with points, conf, depth and images.
      capacity: number of rows N (static).
      cfg: InitConfig.
    Returns:
      Gaussians with N rows; ``min(points, capacity, max_points)`` are valid.
    Raises:
      ValueError naming the problem (missing points/conf, wrong shapes, NaN, no confident
      pixel, bad capacity).
    """
    cfg = cfg.validate()
    if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 1:
        raise ValueError(f"capacity: expected a positive int, got {capacity!r}")
    pts, col = candidate_points(views, cfg.conf_threshold)
    if pts.shape[0] == 0:
        raise ValueError(f"views: no pixel passes the confidence filter (conf > 0, depth > 0, conf >= "
                         f"{cfg.conf_threshold})")
    rng = np.random.default_rng(cfg.seed)
    n = min(pts.shape[0], int(capacity), cfg.max_points or int(capacity))
    sel = rng.permutation(pts.shape[0])[:n]
    pts, col = pts[sel], col[sel]
    scale = knn_scales(pts, cfg.knn, cfg.knn_method) * cfg.scale_multiplier
    scale = np.clip(scale, cfg.min_scale, cfg.max_scale)

    N, F = int(capacity), cfg.num_features
    means = np.zeros((N, 3), np.float32)
    log_scales = np.full((N, 3), np.log(cfg.min_scale), np.float32)
    quats = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (N, 1))
    logit = np.float32(np.log(cfg.opacity / (1.0 - cfg.opacity)))
    opacity_logits = np.full((N,), logit, np.float32)
    colors = np.zeros((N, 3), np.float32)
    features = np.zeros((N, F), np.float32)
    valid = np.zeros((N,), bool)
    means[:n], colors[:n], valid[:n] = pts, col, True
    log_scales[:n] = np.log(scale)[:, None]
    if cfg.feature_std > 0 and F > 0:
        features[:n] = rng.standard_normal((n, F)).astype(np.float32) * cfg.feature_std
    return make_gaussians(means, log_scales, quats, opacity_logits, colors, features, jnp.asarray(valid))
