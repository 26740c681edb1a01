"""Tile-based differentiable rasterizer (the fast path), pure JAX, static shapes.

Algorithm (all capacities static, see RasterConfig; compositing rules of gsplat v1.5.3, written
out plainly in reference.py):
  1. project() every Gaussian (projection.py): means2d, depth, conic, radii, visibility.
  2. Binning: each visible Gaussian covers the tile rectangle of its box; it emits its first
     M = max_tiles_per_gaussian tile ids (row-major within the rectangle) into a flat (N*M,)
     buffer; unused entries get the sentinel tile id n_tiles. Gaussians covering more than M
     tiles are counted (overflow.gaussians_over_tile_capacity).
  3. One stable lexicographic sort of (tile id, depth) carrying the Gaussian id: entries of a
     tile become contiguous and front-to-back; sentinels go last. Depth ties keep the Gaussian
     index order (same as the reference). Per-tile counts by bincount, start offsets by cumsum.
  4. Each tile takes its first K = max_per_tile entries (tiles with more are counted:
     overflow.tiles_over_capacity, overflow.max_per_tile_seen).
  5. Per tile, vectorised over the (K, P = tile_size^2) Gaussian-pixel matrix:
     sigma = 1/2 (a dx^2 + c dy^2) + b dx dy, alpha = min(0.999, o exp(-sigma)), alpha = 0 where
     sigma < 0 or alpha < 1/255 or the slot is empty; inclusive transmittance by a cumulative
     product along K; Gaussian k is composited iff T_incl[k] > 1e-4 (T is non-increasing, so this
     mask is exactly gsplat's "stop before T <= 1e-4, that Gaussian excluded"); weights
     w = alpha * T_excl. One matmul w^T @ [rgb | depth | 1 | features] gives all channels at once.
     Tiles are processed by lax.map in batches of tile_batch (bounds memory); each batch is
     rematerialised in the backward pass when remat=True.
  6. Tiles are stitched into the padded image and cropped to (height, width).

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

from jaxemg.splat.camera import Camera
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.projection import ALPHA_MAX, ALPHA_MIN, T_MIN, Projected, project


@dataclasses.dataclass(frozen=True)
class RasterConfig:
    """Static rasterizer settings (hashable; a jit static argument).

    Fields:
      tile_size: tile edge, px (gsplat: 16; pixels per tile P = tile_size^2).
      max_tiles_per_gaussian: M, tile intersections one Gaussian may emit; Gaussians covering
        more tiles lose the extra tiles (counted in overflow.gaussians_over_tile_capacity).
        Memory/sort size: N * M entries.
      max_per_tile: K, Gaussians composited per tile (front-most K); tiles with more are
        counted in overflow.tiles_over_capacity. Memory: tile_batch * K * P per intermediate.
      tile_batch: tiles evaluated together per lax.map step (vmapped); bounds peak memory.
      near, far: depth culling planes, m (gsplat: 0.01, 1e10).
      eps2d: screen-space dilation added to Sigma_2, px^2 (gsplat: 0.3).
      background: RGB added as background * T_final (features and depth get no background).
      remat: recompute each tile batch in the backward pass instead of storing the (K, P)
        matrices of every tile (backward memory ~ one batch instead of all tiles, at the cost
        of one extra forward evaluation per tile).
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

    def __post_init__(self):
        for name in ("tile_size", "max_tiles_per_gaussian", "max_per_tile", "tile_batch"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name}: expected a positive int, got {v!r}")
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
    """Capacity report of one render (int32 scalars; all 0 when nothing was dropped).

    Fields:
      tiles_over_capacity: tiles that had more than max_per_tile Gaussians (the farthest were
        dropped).
      max_per_tile_seen: largest number of Gaussians any tile had (set max_per_tile >= this).
      gaussians_over_tile_capacity: Gaussians whose box covered more than max_tiles_per_gaussian
        tiles (tiles past the first M were dropped).
    """
    tiles_over_capacity: jax.Array
    max_per_tile_seen: jax.Array
    gaussians_over_tile_capacity: jax.Array

    @staticmethod
    def zero() -> "Overflow":
        z = jnp.zeros((), jnp.int32)
        return Overflow(z, z, z)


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
    capacity overflowed; returns ``out`` unchanged otherwise. (Not for use under jit.)"""
    o = out.overflow
    n_tiles, seen, n_g = (int(o.tiles_over_capacity), int(o.max_per_tile_seen),
                          int(o.gaussians_over_tile_capacity))
    msgs = []
    if n_tiles > 0:
        cur = f" (now {config.max_per_tile})" if config is not None else ""
        msgs.append(f"{n_tiles} tile(s) had more Gaussians than max_per_tile{cur}; the fullest had "
                    f"{seen}: raise RasterConfig.max_per_tile to >= {seen}")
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


def _tile_rects(proj: Projected, tile_size: int, tiles_x: int, tiles_y: int):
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


@functools.partial(jax.jit, static_argnames=("config",))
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
    N = g.num
    dtype = g.means.dtype

    proj = project(g, cam, config.near, config.far, config.eps2d)
    values = channel_values(g, proj)  # (N, C)

    # --- binning: up to M tile ids per Gaussian --------------------------------------------------
    x0, x1, y0, y1 = _tile_rects(proj, ts, tiles_x, tiles_y)
    bw = x1 - x0
    n_cover = bw * (y1 - y0)  # (N,) tiles covered (0 if not visible)
    m = jnp.arange(M, dtype=jnp.int32)[None, :]
    bw_safe = jnp.maximum(bw, 1)[:, None]
    tile_id = (y0[:, None] + m // bw_safe) * tiles_x + x0[:, None] + m % bw_safe
    emitted = m < n_cover[:, None]
    key_tile = jnp.where(emitted, tile_id, n_tiles).reshape(-1)  # (N*M,)
    depth_sg = jax.lax.stop_gradient(proj.depths)
    key_depth = jnp.broadcast_to(depth_sg[:, None], (N, M)).reshape(-1)
    gid = jnp.broadcast_to(jnp.arange(N, dtype=jnp.int32)[:, None], (N, M)).reshape(-1)
    key_tile, _, gid = jax.lax.sort((key_tile, key_depth, gid), num_keys=2, is_stable=True)

    counts = jnp.bincount(key_tile, length=n_tiles + 1)[:n_tiles].astype(jnp.int32)
    starts = jnp.cumsum(counts) - counts
    overflow = Overflow(
        tiles_over_capacity=jnp.sum(counts > K).astype(jnp.int32),
        max_per_tile_seen=jnp.max(counts).astype(jnp.int32),
        gaussians_over_tile_capacity=jnp.sum(n_cover > M).astype(jnp.int32))

    # --- per-tile lists: first K entries of each tile ---------------------------------------------
    k = jnp.arange(K, dtype=jnp.int32)[None, :]
    slot_ok = k < counts[:, None]  # (n_tiles, K)
    slot = jnp.clip(starts[:, None] + k, 0, N * M - 1)
    tile_gids = jnp.where(slot_ok, gid[slot], 0)

    # Pixel offsets inside a tile, row-major; centres at +0.5.
    pix = jnp.arange(P, dtype=jnp.int32)
    off_x = (pix % ts).astype(dtype) + 0.5
    off_y = (pix // ts).astype(dtype) + 0.5
    means2d, conics, opac = proj.means2d, proj.conics, proj.opacities

    def one_tile(args):
        t, gids, ok = args  # (), (K,), (K,)
        px = (t % tiles_x).astype(dtype) * ts + off_x  # (P,)
        py = (t // tiles_x).astype(dtype) * ts + off_y
        mu = means2d[gids]  # (K, 2)
        con = conics[gids]  # (K, 3)
        dx = mu[:, :1] - px[None, :]  # (K, P)
        dy = mu[:, 1:] - py[None, :]
        sigma = 0.5 * (con[:, :1] * dx * dx + con[:, 2:] * dy * dy) + con[:, 1:2] * dx * dy
        alpha = jnp.minimum(ALPHA_MAX, opac[gids][:, None] * jnp.exp(-sigma))
        keep = ok[:, None] & (sigma >= 0) & (alpha >= ALPHA_MIN)
        a = jnp.where(keep, alpha, 0.0)
        T_incl = jnp.cumprod(1.0 - a, axis=0)
        T_excl = jnp.concatenate([jnp.ones_like(T_incl[:1]), T_incl[:-1]], axis=0)
        use = keep & (T_incl > T_MIN)
        w = jnp.where(use, a * T_excl, 0.0)
        T_final = jnp.prod(jnp.where(use, 1.0 - a, 1.0), axis=0)  # (P,)
        acc = w.T @ values[gids]  # (P, C)
        return acc, T_final

    fn = jax.checkpoint(one_tile) if config.remat else one_tile
    tiles = jnp.arange(n_tiles, dtype=jnp.int32)
    acc, T = jax.lax.map(fn, (tiles, tile_gids, slot_ok), batch_size=min(config.tile_batch, n_tiles))

    # --- stitch tiles (n_tiles, P, .) -> (H, W, .) ------------------------------------------------
    C = values.shape[-1]
    acc = acc.reshape(tiles_y, tiles_x, ts, ts, C).transpose(0, 2, 1, 3, 4)
    acc = acc.reshape(tiles_y * ts, tiles_x * ts, C)[:H, :W]
    T = T.reshape(tiles_y, tiles_x, ts, ts).transpose(0, 2, 1, 3).reshape(tiles_y * ts, tiles_x * ts)
    T = T[:H, :W]
    rgb, depth, alpha, feats = finish(acc, T, config.background)
    return RenderOutput(rgb=rgb, depth=depth, alpha=alpha, features=feats, overflow=overflow)
