"""Binning and sorting of the tiled rasterizer (steps 2-4 of rasterize.py's docstring).

Each visible Gaussian covers a rectangle of tiles (:func:`tile_rects`) and emits its first M
tile ids (:func:`tile_ids`); one sort of all (tile, depth) entries makes each tile's entries
contiguous and front to back (:func:`sorted_entries`); :func:`tile_lists` cuts that list into K
slots per tile for the XLA compositor (the Pallas kernels read the flat list directly).
"""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

from jaxemg.splat.projection import Projected

# The packed sort key tile_id * N + depth_rank is an int32: used while (n_tiles + 1) * N < this.
PACKED_KEY_LIMIT = 2 ** 31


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


def sorted_entries(tile_id: jax.Array, depth: jax.Array, n_tiles: int,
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
    """Front-to-back Gaussian lists of every tile, truncated to K (sorted_entries' list cut
    into (n_tiles, K) slots).

    Args:
      tile_id, depth, n_tiles, packed: as sorted_entries. K: slots per tile.
    Returns:
      gids (n_tiles, K) int32 Gaussian ids (0 in empty slots), ok (n_tiles, K) bool slot used,
      counts (n_tiles,) int32 entries per tile before truncation.
    """
    gid_of, starts, counts = sorted_entries(tile_id, depth, n_tiles, packed)
    k = jnp.arange(K, dtype=jnp.int32)[None, :]
    ok = k < counts[:, None]
    slot = jnp.minimum(starts[:, None] + k, tile_id.size - 1)
    return jnp.where(ok, gid_of(slot), 0), ok, counts
