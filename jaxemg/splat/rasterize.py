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

Where each step lives: RasterConfig (raster_config.py), step 1 (projection.py), steps 2-4
(binning.py), step 5 on the XLA path (composite.py) or the Pallas kernels (composite_pallas.py),
steps 6-7 and the dispatch (this module); RenderOutput / Overflow / check_overflow
(render_output.py).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxemg.precision import highest_precision
from jaxemg.splat.binning import sorted_entries, tile_ids, tile_lists
from jaxemg.splat.camera import Camera
from jaxemg.splat.composite import channel_values, composite_tiles_xla, finish
from jaxemg.splat.composite_pallas import GEO_WIDTH, composite_tiles
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.projection import Projected, project
from jaxemg.splat.raster_config import RasterConfig, resolve_kernel
from jaxemg.splat.render_output import Overflow, RasterOverflowError, RenderOutput, check_overflow

# The rasterizer's API: the entry point, its settings and its output (defined in the modules
# named in the docstring).
__all__ = ("rasterize", "RasterConfig", "resolve_kernel", "RenderOutput", "Overflow", "RasterOverflowError",
           "check_overflow")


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
    M, K = config.max_tiles_per_gaussian, config.max_per_tile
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

    acc, T, live = composite_tiles_xla(proj, values, tile_gids, slot_ok, counts, tiles_x, dtype, config)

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
    gid_of, starts, counts = sorted_entries(tile_id, sort_depth, n_tiles)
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
