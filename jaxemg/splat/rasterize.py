"""Tile-based differentiable rasterizer (the fast path), pure JAX, static shapes.

Algorithm (all capacities static, see RasterConfig; compositing rules of gsplat v1.5.3, written
out plainly in reference.py):
  1. project() every Gaussian (projection.py): means2d, depth, conic, radii, visibility.
  2. Binning: each visible Gaussian covers the tile rectangle of its box; it emits its first
     M = max_tiles_per_gaussian tile ids (row-major within the rectangle) into an (N, M)
     buffer; unused entries get the sentinel tile id n_tiles. Gaussians covering more than M
     tiles are counted (overflow.gaussians_over_tile_capacity).
  3. Sort (tile_lists): one stable argsort of the N depths (culled rows last) gives each
     Gaussian its depth rank; every entry gets the packed int32 key tile_id * N + rank and the
     N * M keys are sorted once (a single-operand sort): entries of a tile become contiguous and
     front-to-back, depth ties in Gaussian index order (the reference's stable order), sentinels
     last. Tile boundaries by a binary search of the keys t * N. When (n_tiles + 1) * N does not
     fit an int32, a stable 2-key sort of (tile id, depth) carrying the Gaussian id gives the same
     lists (slower).
  4. Each tile takes its first K = max_per_tile entries.
  5. Per tile, vectorised over the (K, P = tile_size^2) Gaussian-pixel matrix:
     sigma = 1/2 (a dx^2 + c dy^2) + b dx dy, alpha = min(0.999, o exp(-sigma)), alpha = 0 where
     sigma < 0 or alpha < 1/255 or the slot is empty; log-space transmittance
     S = cumsum_K log(1 - alpha), T_incl = exp(S) (T after slot k), T_excl = T_incl shifted by one
     slot (T before slot k). gsplat stops before the first Gaussian that would bring T to
     <= 1e-4 (that Gaussian excluded): stop = the first slot with T_incl <= 1e-4 (K if none), and
     slot k is composited iff it is kept and k < stop (a monotone mask whatever the rounding of
     the scan). Weights w = alpha * T_excl; final T = exp(sum of the composited log(1 - alpha)).
     One matmul w^T @ [rgb | depth | 1 | features] gives all channels at once (HIGHEST precision:
     no TF32 on GPUs). Tiles are processed by lax.map in batches of tile_batch (bounds memory);
     each batch is rematerialised in the backward pass when remat=True.
     (S is a parallel prefix scan, _cumsum0; its gradient is again a prefix scan. The cumprod
     used before had a gradient ~4x costlier, 87 % of a forward + backward on CPU.)
  6. Overflow: a tile with more than K entries lost Gaussians that could be visible only if some
     pixel of the tile had not stopped within its K slots (stop == K): those tiles are
     overflow.tiles_over_capacity; all tiles with more than K entries are
     overflow.tiles_truncated (informational; truncation behind saturated pixels is exact).
  7. Tiles are stitched into the padded image and cropped to (height, width).

Gradients flow through the gathers into means, scales, quats, opacities, colours, features and
the camera pose (tile assignment and masks are piecewise constant, as in gsplat).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Optional

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.precision import highest_precision
from jaxemg.splat.camera import Camera
from jaxemg.splat.composite_pallas import GEO_WIDTH, KERNELS, composite_tiles, is_pow2
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.projection import ALPHA_MAX, ALPHA_MIN, T_MIN, Projected, project

# The packed sort key tile_id * N + depth_rank is an int32: used while (n_tiles + 1) * N < this.
PACKED_KEY_LIMIT = 2 ** 31


@dataclasses.dataclass(frozen=True)
class RasterConfig:
    """Static rasterizer settings (hashable; a jit static argument).

    Fields:
      tile_size: tile edge, px (gsplat: 16; pixels per tile P = tile_size^2).
      max_tiles_per_gaussian: M, tile intersections one Gaussian may emit; Gaussians covering
        more tiles lose the extra tiles (counted in overflow.gaussians_over_tile_capacity).
        Memory/sort size: N * M entries.
      max_per_tile: K, Gaussians composited per tile (the front-most K in depth order). A tile
        listing more loses the rest; that loss is visible only where a pixel's transmittance is
        still > 1e-4 after the K-th slot (gsplat would have gone on compositing there): such
        tiles are counted in overflow.tiles_over_capacity (and check_overflow raises). Tiles
        whose every pixel already stopped within the K slots render exactly as with an unlimited
        K; they are only counted in overflow.tiles_truncated. So K may be below
        overflow.max_per_tile_seen in dense, opaque scenes. Memory: tile_batch * K * P per
        intermediate.
      tile_batch: tiles evaluated together per lax.map step (vmapped); bounds peak memory.
      near, far: depth culling planes, m (gsplat: 0.01, 1e10).
      eps2d: screen-space dilation added to Sigma_2, px^2 (gsplat: 0.3).
      background: RGB added as background * T_final (features and depth get no background).
      remat: recompute each tile batch (with slot_chunk: each chunk) in the backward pass
        instead of storing the (K, P) matrices of every tile (backward memory ~ one batch
        instead of all tiles, at the cost of one extra forward evaluation per tile). With
        slot_chunk, remat=False stores every chunk's matrices, zeros for skipped ones, and the
        backward pass gains little (measured on CPU: forward 3.5x faster, backward not).
      slot_chunk: 0 (default): every tile composites all K slots at once (dense). > 0 (must
        divide K): tiles are grouped into batches of similar list length (sorted by count) and
        each batch composites its slots in chunks of this many, skipping a chunk (lax.cond)
        when no tile of the batch lists that many Gaussians or every pixel of the batch has
        already stopped (T <= 1e-4). The skips are exact (same image and gradients up to float
        rounding); they pay off when most lists are much shorter than K. Under jax.vmap (e.g.
        over cameras) a cond with a batched predicate runs both branches, so render several
        views with lax.map to keep the savings (jaxemg.splat.fit does).
      kernel: "xla" (default): steps 4-5 above in plain XLA. "pallas": the Pallas (Triton) GPU
        kernels of composite_pallas.py instead: each tile walks its own depth-sorted list
        (no K slots, max_per_tile, tile_batch, remat and slot_chunk unused, nothing truncated)
        with a per-pixel early exit, and the backward pass recomputes the list front to back
        instead of storing per-slot residuals. float32 only; GPU only (on other backends
        rasterize raises). "pallas_interpret": the same kernels in Pallas interpret mode, any
        backend (slow: for tests on CPU). "auto": "pallas" for float32 Gaussians when JAX's
        default backend is a GPU (and tile_size^2 is a power of two), "xla" otherwise
        (FitConfig's default). On an H100 (640 x 480,
        RGB + 16 features, docs/benchmarks.md) the Pallas forward + backward took 1.1x gsplat's
        time at 100k and 300k Gaussians where the XLA path took 7.6x and 17x.
      pallas_chunk: entries composited between two early-exit checks of the Pallas kernels.
    """
    tile_size: int = 16
    max_tiles_per_gaussian: int = 16
    max_per_tile: int = 256
    tile_batch: int = 16
    near: float = 0.01
    far: float = 1e10
    eps2d: float = 0.3
    background: tuple = (0.0, 0.0, 0.0)
    remat: bool = True
    slot_chunk: int = 0
    kernel: str = "xla"
    pallas_chunk: int = 16

    def __post_init__(self):
        for name in ("tile_size", "max_tiles_per_gaussian", "max_per_tile", "tile_batch"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name}: expected a positive int, got {v!r}")
        c = self.slot_chunk
        if isinstance(c, bool) or not isinstance(c, int) or c < 0 or (c and self.max_per_tile % c):
            raise ValueError(f"slot_chunk: expected 0 (dense) or a positive divisor of max_per_tile="
                             f"{self.max_per_tile}, got {c!r}")
        if self.kernel not in ("xla", "auto") + KERNELS:
            raise ValueError(f"kernel: expected one of {('xla', 'auto') + KERNELS}, got {self.kernel!r}")
        c = self.pallas_chunk
        if isinstance(c, bool) or not isinstance(c, int) or c <= 0:
            raise ValueError(f"pallas_chunk: expected a positive int, got {c!r}")
        if self.kernel in KERNELS and not is_pow2(self.tile_size ** 2):
            raise ValueError(f"tile_size: the Pallas kernels need tile_size^2 a power of two, got "
                             f"{self.tile_size}")
        if not (0 < self.near < self.far):
            raise ValueError(f"near/far: expected 0 < near < far, got near={self.near}, far={self.far}")
        if not self.eps2d > 0:
            raise ValueError(f"eps2d: expected > 0 (keeps Sigma_2 invertible), got {self.eps2d}")
        bg = tuple(float(b) for b in self.background)
        if len(bg) != 3:
            raise ValueError(f"background: expected 3 values (RGB), got {self.background!r}")
        object.__setattr__(self, "background", bg)


@struct.dataclass
class Overflow:
    """Capacity report of one render (int32 scalars).

    The image is exact (nothing visible was dropped) iff tiles_over_capacity == 0 and
    gaussians_over_tile_capacity == 0; check_overflow raises otherwise.

    Fields:
      tiles_over_capacity: tiles that listed more than max_per_tile (K) Gaussians AND have at
        least one pixel whose transmittance is still > 1e-4 after the K-th slot, i.e. a pixel
        that had not stopped (gsplat's T(1 - alpha) <= 1e-4 rule) within the K front-most
        Gaussians, so the dropped farther ones could have contributed to it. (Conservative: a
        dropped Gaussian may still miss that pixel or be fainter than 1/255 there.)
      max_per_tile_seen: largest number of Gaussians any tile listed (informational; K >= this
        never truncates a tile).
      gaussians_over_tile_capacity: Gaussians whose box covered more than max_tiles_per_gaussian
        tiles (tiles past the first M were dropped).
      tiles_truncated: tiles that listed more than K Gaussians, visible loss or not
        (informational; >= tiles_over_capacity; those not in tiles_over_capacity render exactly).
        Defaults to 0 for reports built by hand.
    """
    tiles_over_capacity: jax.Array
    max_per_tile_seen: jax.Array
    gaussians_over_tile_capacity: jax.Array
    tiles_truncated: jax.Array = 0

    @staticmethod
    def zero() -> "Overflow":
        z = jnp.zeros((), jnp.int32)
        return Overflow(z, z, z, z)


@struct.dataclass
class RenderOutput:
    """One rendered view.

    Fields:
      rgb: (H, W, 3) sum_i w_i c_i + T background.
      depth: (H, W) expected depth sum w z / max(sum w, 1e-10), m (0 where nothing renders).
      alpha: (H, W) 1 - T (accumulated opacity).
      features: (H, W, F) sum_i w_i f_i (no background).
      overflow: Overflow capacity report (zeros for the dense reference).
    """
    rgb: jax.Array
    depth: jax.Array
    alpha: jax.Array
    features: jax.Array
    overflow: Overflow


class RasterOverflowError(RuntimeError):
    """A render exceeded a static capacity of RasterConfig (the image is missing Gaussians)."""


def check_overflow(out: RenderOutput, config: Optional[RasterConfig] = None) -> RenderOutput:
    """Eager check: raises RasterOverflowError naming the RasterConfig field to raise if any
    capacity overflowed visibly (Overflow: tiles_over_capacity, gaussians_over_tile_capacity);
    returns ``out`` unchanged otherwise (also when tiles were only truncated behind saturated
    pixels). (Not for use under jit.)"""
    o = out.overflow
    n_tiles, seen, n_g = (int(o.tiles_over_capacity), int(o.max_per_tile_seen),
                          int(o.gaussians_over_tile_capacity))
    msgs = []
    if n_tiles > 0:
        cur = f" (now {config.max_per_tile})" if config is not None else ""
        msgs.append(f"{n_tiles} tile(s) had more Gaussians than max_per_tile{cur} with pixels still "
                    f"transparent (T > {T_MIN:g}) after the last slot; the fullest tile had {seen}: "
                    f"raise RasterConfig.max_per_tile (>= {seen} never truncates)")
    if n_g > 0:
        cur = f" (now {config.max_tiles_per_gaussian})" if config is not None else ""
        msgs.append(f"{n_g} Gaussian(s) covered more tiles than max_tiles_per_gaussian{cur}: "
                    f"raise RasterConfig.max_tiles_per_gaussian")
    if msgs:
        raise RasterOverflowError("; ".join(msgs))
    return out


def channel_values(g: Gaussians, proj: Projected) -> jax.Array:
    """(N, 3 + 1 + 1 + F) per-Gaussian values composited in one pass: rgb, depth (m), 1 (gives
    sum w for the expected-depth normaliser), features."""
    ones = jnp.ones_like(proj.depths)[:, None]
    return jnp.concatenate([g.colors, proj.depths[:, None], ones, g.features], axis=-1)


def finish(acc: jax.Array, T: jax.Array, background) -> tuple:
    """Channels (..., 5 + F) and final transmittance (...) -> (rgb, depth, alpha, features)."""
    bg = jnp.asarray(background, acc.dtype)
    rgb = acc[..., :3] + T[..., None] * bg
    depth = acc[..., 3] / jnp.maximum(acc[..., 4], 1e-10)
    return rgb, depth, 1.0 - T, acc[..., 5:]


def tile_rects(proj: Projected, tile_size: int, tiles_x: int, tiles_y: int):
    """(N,) x0, x1, y0, y1 int32 tile ranges [x0, x1) x [y0, y1) covered by each box (gsplat's
    floor((m - r) / ts), ceil((m + r) / ts), clipped to the grid); empty when not visible."""
    m = jax.lax.stop_gradient(proj.means2d)
    r = proj.radii.astype(m.dtype)
    x0 = jnp.clip(jnp.floor((m[:, 0] - r[:, 0]) / tile_size), 0, tiles_x)
    x1 = jnp.clip(jnp.ceil((m[:, 0] + r[:, 0]) / tile_size), 0, tiles_x)
    y0 = jnp.clip(jnp.floor((m[:, 1] - r[:, 1]) / tile_size), 0, tiles_y)
    y1 = jnp.clip(jnp.ceil((m[:, 1] + r[:, 1]) / tile_size), 0, tiles_y)
    vis = proj.visible
    x1 = jnp.where(vis, x1, x0)
    y1 = jnp.where(vis, y1, y0)
    return tuple(a.astype(jnp.int32) for a in (x0, x1, y0, y1))


def tile_ids(proj: Projected, tile_size: int, tiles_x: int, tiles_y: int, M: int):
    """(N, M) int32 tile ids emitted by each Gaussian (the sentinel n_tiles where none) and the
    (N,) number of tiles each box covers."""
    x0, x1, y0, y1 = tile_rects(proj, tile_size, tiles_x, tiles_y)
    bw = x1 - x0
    n_cover = bw * (y1 - y0)  # (N,) tiles covered (0 if not visible)
    m = jnp.arange(M, dtype=jnp.int32)[None, :]
    bw_safe = jnp.maximum(bw, 1)[:, None]
    tile_id = (y0[:, None] + m // bw_safe) * tiles_x + x0[:, None] + m % bw_safe
    return jnp.where(m < n_cover[:, None], tile_id, tiles_x * tiles_y), n_cover


def _sorted_entries(tile_id: jax.Array, depth: jax.Array, n_tiles: int,
                    packed: Optional[bool] = None):
    """The (tile, depth)-sorted intersection list.

    Args:
      tile_id: (N, M) int32 tile of each entry, n_tiles for no entry.
      depth: (N,) sort depth (no gradient); ties keep the Gaussian index order.
      n_tiles: number of tiles.
      packed: True: one sort of int32 keys tile * N + depth rank (requires
        (n_tiles + 1) * N < PACKED_KEY_LIMIT, ValueError otherwise); False: the stable 2-key
        sort of (tile, depth); None: packed when it fits. Both give identical lists.
    Returns:
      gid_of: (...) int32 positions in the sorted list of N * M entries -> their Gaussian ids
        (entries of tile t are positions starts[t] .. starts[t] + counts[t] - 1, front to back;
        the sentinels come last), a function so that callers gather only the positions they
        read; starts (n_tiles,) int32, counts (n_tiles,) int32.
    """
    N, M = tile_id.shape
    fits = (n_tiles + 1) * N < PACKED_KEY_LIMIT
    if packed is None:
        packed = fits
    if packed and not fits:
        raise ValueError(f"packed sort key: (n_tiles + 1) * N = {(n_tiles + 1) * N} does not fit "
                         f"an int32 (n_tiles={n_tiles}, N={N}); use packed=False")
    tile_id = tile_id.astype(jnp.int32)
    depth = jax.lax.stop_gradient(depth)
    if packed:
        order = jnp.argsort(depth, stable=True).astype(jnp.int32)  # rank -> Gaussian id
        rank = jnp.zeros((N,), jnp.int32).at[order].set(jnp.arange(N, dtype=jnp.int32))
        # Unique keys except the sentinels (>= n_tiles * N, never listed): stability is moot.
        keys = jax.lax.sort((tile_id * N + rank[:, None]).reshape(-1), is_stable=False)
        bounds = jnp.arange(n_tiles + 1, dtype=jnp.int32) * N

        def gid_of(pos):
            return order[keys[pos] % N]
    else:
        keys, _, sorted_gid = jax.lax.sort(
            (tile_id.reshape(-1), jnp.broadcast_to(depth[:, None], (N, M)).reshape(-1),
             jnp.broadcast_to(jnp.arange(N, dtype=jnp.int32)[:, None], (N, M)).reshape(-1)),
            num_keys=2, is_stable=True)
        bounds = jnp.arange(n_tiles + 1, dtype=jnp.int32)

        def gid_of(pos):
            return sorted_gid[pos]
    edges = jnp.searchsorted(keys, bounds, side="left", method="scan").astype(jnp.int32)
    return gid_of, edges[:-1], edges[1:] - edges[:-1]


def tile_lists(tile_id: jax.Array, depth: jax.Array, n_tiles: int, K: int,
                packed: Optional[bool] = None):
    """Front-to-back Gaussian lists of every tile, truncated to K (_sorted_entries' list cut
    into (n_tiles, K) slots).

    Args:
      tile_id, depth, n_tiles, packed: as _sorted_entries. K: slots per tile.
    Returns:
      gids (n_tiles, K) int32 Gaussian ids (0 in empty slots), ok (n_tiles, K) bool slot used,
      counts (n_tiles,) int32 entries per tile before truncation.
    """
    gid_of, starts, counts = _sorted_entries(tile_id, depth, n_tiles, packed)
    k = jnp.arange(K, dtype=jnp.int32)[None, :]
    ok = k < counts[:, None]
    slot = jnp.minimum(starts[:, None] + k, tile_id.size - 1)
    return jnp.where(ok, gid_of(slot), 0), ok, counts


def _cumsum0(x: jax.Array) -> jax.Array:
    """Inclusive cumulative sum along axis 0 as a parallel prefix scan (lax.associative_scan;
    its autodiff is the same scan of the tangents and its transpose). jnp.cumsum's lowering (a
    reduce-window that XLA rewrites into a tree) and its transpose measured ~1.5x slower on CPU
    in _composite's forward + backward."""
    return jax.lax.associative_scan(jnp.add, x, axis=0)


def _slot_alphas(dx, dy, con, opac, ok):
    """(K, P) offsets, (K, 3) conics, (K,) opacities, (K,) slot used -> (K, P) alpha (0 where
    skipped: empty slot, sigma < 0 or alpha < 1/255), (K, P) bool kept, (K, P) log(1 - alpha)
    (<= 0; 0 where skipped)."""
    sigma = 0.5 * (con[:, :1] * dx * dx + con[:, 2:] * dy * dy) + con[:, 1:2] * dx * dy
    alpha = jnp.minimum(ALPHA_MAX, opac[:, None] * jnp.exp(-sigma))
    keep = ok[:, None] & (sigma >= 0) & (alpha >= ALPHA_MIN)
    a = jnp.where(keep, alpha, 0.0)
    return a, keep, jnp.log1p(-a)


def _composite(dx: jax.Array, dy: jax.Array, con: jax.Array, opac: jax.Array, vals: jax.Array,
               ok: jax.Array):
    """One tile: (K, P) offsets means2d - pixel, (K, 3) conics, (K,) opacities, (K, C) values,
    (K,) slot used -> (P, C) accumulated channels, (P,) final T, () bool "a pixel is still
    transparent after the K-th slot"."""
    K = dx.shape[0]
    a, keep, log_t = _slot_alphas(dx, dy, con, opac, ok)
    T_incl = jnp.exp(_cumsum0(log_t))  # T after slot k (stop rule not yet applied)
    T_excl = jnp.concatenate([jnp.ones_like(T_incl[:1]), T_incl[:-1]], axis=0)
    kk = jnp.arange(K, dtype=jnp.int32)[:, None]
    stop = jnp.min(jnp.where(jax.lax.stop_gradient(T_incl) <= T_MIN, kk, K), axis=0)  # (P,)
    use = keep & (kk < stop)
    w = jnp.where(use, a * T_excl, 0.0)
    T_final = jnp.exp(jnp.sum(jnp.where(use, log_t, 0.0), axis=0))  # (P,)
    acc = jnp.einsum("kp,kc->pc", w, vals, precision=jax.lax.Precision.HIGHEST)  # (P, C)
    return acc, T_final, jnp.any(stop == K)


def _composite_chunk(dx, dy, con, opac, vals, ok, log_t_all, log_t_used, acc):
    """One chunk of k slots of one tile, continuing a tile's running state (_composite's rules
    with the transmittance carried in): (k, P) offsets, (k, 3) conics, (k,) opacities, (k, C)
    values, (k,) slot used; (P,) log T after the previous slots (all kept slots: the stop rule
    and T_excl), (P,) log T of the composited slots (the final T), (P, C) accumulated channels
    -> the three updated."""
    a, keep, log_t = _slot_alphas(dx, dy, con, opac, ok)
    s_incl = log_t_all[None, :] + _cumsum0(log_t)  # log T after slot k
    s_excl = jnp.concatenate([log_t_all[None, :], s_incl[:-1]], axis=0)
    # T_incl is non-increasing: slot k is before the stop iff T_incl[k] > T_MIN (_composite's
    # k < stop), whatever happened in earlier chunks.
    use = keep & (jnp.exp(jax.lax.stop_gradient(s_incl)) > T_MIN)
    w = jnp.where(use, a * jnp.exp(s_excl), 0.0)
    acc = acc + jnp.einsum("kp,kc->pc", w, vals, precision=jax.lax.Precision.HIGHEST)
    return s_incl[-1], log_t_used + jnp.sum(jnp.where(use, log_t, 0.0), axis=0), acc


def _composite_tiles_chunked(tile_fn, tiles, gids, ok, counts, B: int, chunk: int, P: int, C: int,
                             dtype, remat: bool):
    """All tiles by _composite_chunk: (n,) tile ids, (n, K) gids and slots used, (n,) list lengths
    -> (n, P, C) channels, (n, P) final T, (n,) bool "a pixel is still transparent after the K-th
    slot". Tiles are sorted by list length (longest first) into batches of B; a batch runs chunk
    j only if some tile lists more than j * chunk Gaussians and some pixel has not stopped.
    ``tile_fn(t, gids, ok)`` gives one tile's (dx, dy, conics, opacities, values, ok) for the
    chunk's slots."""
    n, K = gids.shape
    nb = -(-n // B)
    pad = nb * B - n
    order = jnp.argsort(-counts, stable=True).astype(jnp.int32)
    if pad:
        order = jnp.concatenate([order, jnp.zeros((pad,), jnp.int32)])
    valid = jnp.arange(nb * B) < n  # padded rows: slots forced unused
    t_b = tiles[order].reshape(nb, B)
    g_b = gids[order].reshape(nb, B, K // chunk, chunk).transpose(0, 2, 1, 3)  # (nb, nc, B, k)
    o_b = (ok[order] & valid[:, None]).reshape(nb, B, K // chunk, chunk).transpose(0, 2, 1, 3)
    c_b = jnp.where(valid, counts[order], 0).reshape(nb, B)
    log_tmin = jnp.log(jnp.asarray(T_MIN, dtype))

    def one_batch(args):
        t, g, o, cnt = args  # (B,), (nc, B, k), (nc, B, k), (B,)
        longest = jnp.max(cnt)

        def step(carry, xs):
            j, gj, oj = xs

            def run(c):
                def tile(tt, gg, oo, lta, ltu, ac):
                    return _composite_chunk(*tile_fn(tt, gg, oo), lta, ltu, ac)
                return jax.vmap(tile)(t, gj, oj, *c)
            if remat:  # recompute the chunk in the backward (a skipped chunk stores nothing)
                run = jax.checkpoint(run)
            live = jnp.any(jax.lax.stop_gradient(carry[0]) > log_tmin)
            return jax.lax.cond((j * chunk < longest) & live, run, lambda c: c, carry), None

        init = (jnp.zeros((B, P), dtype), jnp.zeros((B, P), dtype), jnp.zeros((B, P, C), dtype))
        (lta, ltu, acc), _ = jax.lax.scan(step, init, (jnp.arange(K // chunk), g, o))
        return acc, jnp.exp(ltu), jnp.any(jax.lax.stop_gradient(lta) > log_tmin, axis=1)

    acc, T, live = jax.lax.map(one_batch, (t_b, g_b, o_b, c_b))
    inv = jnp.zeros((n,), jnp.int32).at[order[:n]].set(jnp.arange(n, dtype=jnp.int32))
    return (acc.reshape(nb * B, P, C)[inv], T.reshape(nb * B, P)[inv], live.reshape(nb * B)[inv])


@functools.partial(jax.jit, static_argnames=("config",))
@highest_precision
def rasterize(g: Gaussians, cam: Camera, config: RasterConfig = RasterConfig()) -> RenderOutput:
    """Renders rgb, expected depth, alpha and features of one camera (fast tiled path).

    Args:
      g: Gaussians (N rows, F features). cam: Camera (width, height static).
      config: static capacities and constants (RasterConfig).
    Returns:
      RenderOutput with (H, W) images and the overflow record; call check_overflow(out) in
      eager code (or log out.overflow) -- overflow is never silent.
    """
    ts = config.tile_size
    M, K, P = config.max_tiles_per_gaussian, config.max_per_tile, ts * ts
    W, H = cam.width, cam.height
    tiles_x, tiles_y = -(-W // ts), -(-H // ts)
    n_tiles = tiles_x * tiles_y
    dtype = g.means.dtype

    proj = project(g, cam, config.near, config.far, config.eps2d)
    values = channel_values(g, proj)  # (N, C)

    # --- binning and per-tile lists (first K entries of each tile, front to back) -----------------
    tile_id, n_cover = tile_ids(proj, ts, tiles_x, tiles_y, M)
    sort_depth = jnp.where(proj.visible, proj.depths, jnp.inf)  # culled rows last (never listed)
    kernel = resolve_kernel(config, dtype)
    if kernel != "xla":
        acc, T, overflow = _composite_pallas(proj, values, tile_id, sort_depth, n_cover,
                                             tiles_x, n_tiles, config, kernel == "pallas_interpret")
        return _stitch(acc, T, overflow, tiles_x, tiles_y, ts, W, H, config.background)
    tile_gids, slot_ok, counts = tile_lists(tile_id, sort_depth, n_tiles, K)

    # Pixel offsets inside a tile, row-major; centres at +0.5.
    pix = jnp.arange(P, dtype=jnp.int32)
    off_x = (pix % ts).astype(dtype) + 0.5
    off_y = (pix // ts).astype(dtype) + 0.5
    means2d, conics, opac = proj.means2d, proj.conics, proj.opacities

    def tile_inputs(t, gids, ok):
        """Tile t's slots: (), (k,), (k,) -> (k, P) dx, dy, (k, 3) conics, (k,) opacities,
        (k, C) values, (k,) ok."""
        px = (t % tiles_x).astype(dtype) * ts + off_x  # (P,)
        py = (t // tiles_x).astype(dtype) * ts + off_y
        mu = means2d[gids]  # (k, 2)
        return (mu[:, :1] - px[None, :], mu[:, 1:] - py[None, :], conics[gids], opac[gids],
                values[gids], ok)

    def one_tile(args):
        return _composite(*tile_inputs(*args))

    tiles = jnp.arange(n_tiles, dtype=jnp.int32)
    if config.slot_chunk:
        acc, T, live = _composite_tiles_chunked(tile_inputs, tiles, tile_gids, slot_ok, counts,
                                                min(config.tile_batch, n_tiles), config.slot_chunk, P,
                                                values.shape[-1], dtype, config.remat)
    else:
        fn = jax.checkpoint(one_tile) if config.remat else one_tile
        acc, T, live = jax.lax.map(fn, (tiles, tile_gids, slot_ok),
                                   batch_size=min(config.tile_batch, n_tiles))

    truncated = counts > K
    overflow = Overflow(
        tiles_over_capacity=jnp.sum(truncated & live).astype(jnp.int32),
        max_per_tile_seen=jnp.max(counts).astype(jnp.int32),
        gaussians_over_tile_capacity=jnp.sum(n_cover > M).astype(jnp.int32),
        tiles_truncated=jnp.sum(truncated).astype(jnp.int32))

    return _stitch(acc, T, overflow, tiles_x, tiles_y, ts, W, H, config.background)


def _stitch(acc, T, overflow: Overflow, tiles_x: int, tiles_y: int, ts: int, W: int, H: int,
            background) -> RenderOutput:
    """Tiles (n_tiles, P, C) channels and (n_tiles, P) transmittance -> RenderOutput (H, W)."""
    C = acc.shape[-1]
    acc = acc.reshape(tiles_y, tiles_x, ts, ts, C).transpose(0, 2, 1, 3, 4)
    acc = acc.reshape(tiles_y * ts, tiles_x * ts, C)[:H, :W]
    T = T.reshape(tiles_y, tiles_x, ts, ts).transpose(0, 2, 1, 3).reshape(tiles_y * ts, tiles_x * ts)
    T = T[:H, :W]
    rgb, depth, alpha, feats = finish(acc, T, background)
    return RenderOutput(rgb=rgb, depth=depth, alpha=alpha, features=feats, overflow=overflow)


def resolve_kernel(config: RasterConfig, dtype) -> str:
    """RasterConfig.kernel -> the compositor used: "auto" is "pallas" for float32 on a GPU
    backend with tile_size^2 a power of two, and "xla" otherwise; other values unchanged."""
    if config.kernel != "auto":
        return config.kernel
    gpu = jax.default_backend() == "gpu"
    return "pallas" if gpu and is_pow2(config.tile_size ** 2) and jnp.dtype(dtype) == jnp.float32 else "xla"


def _composite_pallas(proj: Projected, values: jax.Array, tile_id: jax.Array,
                      sort_depth: jax.Array, n_cover: jax.Array, tiles_x: int, n_tiles: int,
                      config: RasterConfig, interpret: bool):
    """Steps 3-5 with the Pallas kernels (RasterConfig.kernel resolved to "pallas" or, with
    ``interpret``, "pallas_interpret"): the flat sorted list, the per-Gaussian tables (geo
    (N, 8), values padded to a power of two) and composite_tiles -> (n_tiles, P, C) channels,
    (n_tiles, P) T, Overflow (no per-tile capacity: only max_tiles_per_gaussian can overflow)."""
    if not interpret and jax.default_backend() != "gpu":
        raise ValueError(f"RasterConfig.kernel='pallas' runs on a GPU only (backend here: "
                         f"{jax.default_backend()!r}); use kernel='xla', or 'pallas_interpret' "
                         f"for a (slow) check of the kernels")
    if values.dtype != jnp.float32:
        raise ValueError(f"RasterConfig.kernel={config.kernel!r} is float32 only, got Gaussians "
                         f"of dtype {values.dtype}")
    gid_of, starts, counts = _sorted_entries(tile_id, sort_depth, n_tiles)
    gids = gid_of(jnp.arange(tile_id.size, dtype=jnp.int32))
    N, C = values.shape
    zero = jnp.zeros((N, GEO_WIDTH - 6), values.dtype)
    geo = jnp.concatenate([proj.means2d, proj.conics, proj.opacities[:, None], zero], axis=1)
    Cp = 1 << max(0, (C - 1).bit_length())  # next power of two
    vals = jnp.pad(values, ((0, 0), (0, Cp - C)))
    acc, T, _ = composite_tiles(gids, starts, counts, geo, vals, tiles_x, config.tile_size,
                                config.pallas_chunk, interpret)
    z = jnp.zeros((), jnp.int32)
    overflow = Overflow(tiles_over_capacity=z, max_per_tile_seen=jnp.max(counts).astype(jnp.int32),
                        gaussians_over_tile_capacity=jnp.sum(n_cover > config.max_tiles_per_gaussian
                                                             ).astype(jnp.int32),
                        tiles_truncated=z)
    return acc[..., :C], T, overflow
