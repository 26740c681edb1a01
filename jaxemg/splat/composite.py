"""The XLA compositor of the tiled rasterizer (step 5 of rasterize.py's docstring).

Per tile, vectorised over the (K, P) Gaussian-pixel matrix of its K slots: alphas, a log-space
prefix sum for the transmittance, gsplat's stop rule as a mask, one matmul for all channels
(``_composite``); optionally in chunks of slots that are skipped once no tile of a batch needs
them (``_composite_tiles_chunked``, RasterConfig.slot_chunk). :func:`composite_tiles_xla` runs
every tile of one render; :func:`channel_values` / :func:`finish` are the channels composited
and read back.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.projection import ALPHA_MAX, ALPHA_MIN, T_MIN, Projected
from jaxemg.splat.raster_config import RasterConfig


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


def composite_tiles_xla(proj: Projected, values: jax.Array, tile_gids: jax.Array, slot_ok: jax.Array,
                        counts: jax.Array, tiles_x: int, dtype, config: RasterConfig):
    """Every tile of one render on the XLA path: projected Gaussians, (N, C) channel values,
    :func:`jaxemg.splat.binning.tile_lists`' (n_tiles, K) gids and slots used and (n_tiles,)
    list lengths -> (n_tiles, P, C) channels, (n_tiles, P) final T, (n_tiles,) bool "a pixel is
    still transparent after the K-th slot". Dense (lax.map over batches of tile_batch tiles,
    rematerialised with config.remat) or chunked (config.slot_chunk)."""
    ts = config.tile_size
    P = ts * ts
    n_tiles = tile_gids.shape[0]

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
    return acc, T, live
