"""Per-tile compositing as Pallas kernels (GPU via Triton; CPU tests via interpret mode).

The XLA path (composite.py) composites every tile over a static K slots (dense (K, P)
matrices, all slots always evaluated and their residuals stored for the backward pass). These
kernels walk each tile's own slice of the depth-sorted intersection list, as gsplat's CUDA
kernels do:

  forward  (one program per tile, P = tile_size^2 pixels as a vector): for each entry of the
           tile's list, front to back, alpha = min(0.999, o exp(-sigma)) with
           sigma = 1/2 (a dx^2 + c dy^2) + b dx dy, skipped where sigma < 0 or alpha < 1/255;
           a pixel stops before the entry that would bring T (1 - alpha) to <= 1e-4 (that entry
           excluded); w = alpha T; acc += w v; T *= 1 - alpha. The loop runs in chunks of
           ``chunk`` entries and ends when the list ends or every pixel of the tile has stopped.
  backward (same programs, forward order, no residuals): recomputes alpha and T entry by entry
           and uses the identity sum_{j > k} w_j (g . v_j) = G - sum_{j <= k} w_j (g . v_j),
           G = g . acc per pixel (from the forward output), so nothing is divided by 1 - alpha:
             dL/dv_k     = sum_p w_k g
             dL/dalpha_k = T_k (g . v_k) - (G - G_<=k) / (1 - alpha_k) - gT T_final / (1 - alpha_k)
           then through alpha = o exp(-sigma) (zero where clamped at 0.999) to the opacity, the
           conic (a, b, c) and the 2D mean. Each entry's per-Gaussian gradient (summed over the
           tile's pixels) is added atomically to the Gaussian's row (float atomics: the order of
           the additions, hence the last bits, can differ between runs, as in gsplat).

These are the same compositing rules as the XLA path (composite.py; and the dense reference in
reference.py), up to float rounding: transmittance is a running product here and a log-space
prefix sum there. Unlike the XLA path there is no per-tile capacity K: every listed Gaussian is
composited (RasterConfig.max_per_tile is not used; max_tiles_per_gaussian still bounds the list).

Inputs are the flat sorted list (binning.sorted_entries) and per-Gaussian tables:
  geo  (N, 8) float32: u, v (2D mean, px), conic a, b, c (1/px^2), opacity, 0, 0.
  vals (N, C) float32 channel values, C a power of two (pad with zeros).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from jaxemg.splat.projection import ALPHA_MAX, ALPHA_MIN, T_MIN

GEO_WIDTH = 8  # columns of the geo table: u, v, a, b, c, opacity, unused, unused
KERNELS = ("pallas", "pallas_interpret")


def is_pow2(n: int) -> bool:
    """n a positive power of two (Triton block shapes must be)."""
    return n > 0 and not n & (n - 1)


def _compiler_params(num_warps: int):
    from jax.experimental.pallas import triton as plgpu
    return plgpu.CompilerParams(num_warps=num_warps, num_stages=1)


def _atomic_add(ref, idx, val, interpret: bool):
    """ref[idx] += val, atomically on the GPU (Triton atomic_add); a plain read-add-write in
    interpret mode (programs run one after the other there)."""
    if interpret:
        ref[idx] = ref[idx] + val
    else:
        from jax.experimental.pallas import triton as plgpu
        plgpu.atomic_add(ref, idx, val)


def _pixel_centres(tiles_x: int, tile_size: int):
    """This program's tile -> (P,) pixel-centre x, y (px, row-major in the tile)."""
    t = pl.program_id(0)
    P = tile_size * tile_size
    pix = jnp.arange(P, dtype=jnp.int32)
    px = ((t % tiles_x) * tile_size + pix % tile_size).astype(jnp.float32) + 0.5
    py = ((t // tiles_x) * tile_size + pix // tile_size).astype(jnp.float32) + 0.5
    return t, px, py


def _entry(gid_ref, geo_ref, start, count, k, L: int, px, py):
    """Entry k of the tile's list -> Gaussian id, (P,) alpha (0 where skipped), (P,) bool kept,
    and the pieces the backward pass needs."""
    in_list = k < count
    gid = gid_ref[jnp.minimum(start + k, L - 1)]
    u, v = geo_ref[gid, 0], geo_ref[gid, 1]
    ca, cb, cc, op = geo_ref[gid, 2], geo_ref[gid, 3], geo_ref[gid, 4], geo_ref[gid, 5]
    dx, dy = u - px, v - py
    sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
    raw = op * jnp.exp(-sigma)
    alpha = jnp.minimum(ALPHA_MAX, raw)
    keep = in_list & (sigma >= 0.0) & (alpha >= ALPHA_MIN)
    alpha = jnp.where(keep, alpha, 0.0)
    return gid, alpha, keep, (dx, dy, ca, cb, cc, op, raw)


def _transmit(alpha, keep, T, alive):
    """One entry's compositing rule on (P,) vectors: alpha, kept, T before, pixel not stopped ->
    weight w = alpha T where composited (else 0), composited mask, T after, alive after. A pixel
    stops before the entry that would bring T to <= T_MIN (that entry is not composited)."""
    nT = T * (1.0 - alpha)
    stops = keep & (nT <= T_MIN)
    use = keep & alive & jnp.logical_not(stops)
    return jnp.where(use, alpha * T, 0.0), use, jnp.where(use, nT, T), alive & jnp.logical_not(stops)


def _walk(count, chunk: int, entry, carry):
    """carry = entry(k, carry) for k = 0, 1, ... in chunks of ``chunk`` entries, until k reaches
    the list length ``count`` or no pixel is alive (``carry[-1]``, (P,) bool, after a chunk)."""
    def cond(c):
        return (c[0] < count) & (jnp.max(c[-1].astype(jnp.float32)) > 0.0)

    def body(c):
        return (c[0] + chunk,) + tuple(jax.lax.fori_loop(c[0], c[0] + chunk, entry, c[1:]))

    return jax.lax.while_loop(cond, body, (jnp.int32(0),) + tuple(carry))[1:]


def _fwd_kernel(gid_ref, start_ref, count_ref, geo_ref, vals_ref, acc_ref, t_ref, live_ref, *,
                tiles_x: int, tile_size: int, chunk: int, L: int):
    t, px, py = _pixel_centres(tiles_x, tile_size)
    start, count = start_ref[t], count_ref[t]
    P, C = tile_size * tile_size, vals_ref.shape[1]

    def entry(k, carry):
        acc, T, alive = carry
        gid, alpha, keep, _ = _entry(gid_ref, geo_ref, start, count, k, L, px, py)
        w, _, T, alive = _transmit(alpha, keep, T, alive)
        acc = acc + w[:, None] * vals_ref[pl.ds(gid, 1), :]  # (P, 1) x (1, C)
        return acc, T, alive

    acc, T, alive = _walk(count, chunk, entry, (jnp.zeros((P, C), jnp.float32),
                                                jnp.ones((P,), jnp.float32), jnp.ones((P,), jnp.bool_)))
    acc_ref[...] = acc
    t_ref[...] = T
    live_ref[...] = jnp.full((1,), jnp.max(alive.astype(jnp.int32)), jnp.int32)


def _bwd_kernel(gid_ref, start_ref, count_ref, geo_ref, vals_ref, gacc_ref, G_ref, tf_ref, gt_ref,
                dgeo_in, dvals_in, dgeo_ref, dvals_ref, *, tiles_x: int, tile_size: int,
                chunk: int, L: int, interpret: bool):
    del dgeo_in, dvals_in  # aliased to dgeo_ref / dvals_ref (zero-initialised accumulators)
    t, px, py = _pixel_centres(tiles_x, tile_size)
    start, count = start_ref[t], count_ref[t]
    P = tile_size * tile_size
    g = gacc_ref[...]  # (P, C) dL/dacc
    G = G_ref[...]  # (P,) g . acc
    back = gt_ref[...] * tf_ref[...]  # (P,) dL/dT_final * T_final
    col = jnp.arange(GEO_WIDTH, dtype=jnp.int32)

    def entry(k, carry):
        G_le, T, alive = carry
        gid, alpha, keep, (dx, dy, ca, cb, cc, op, raw) = _entry(
            gid_ref, geo_ref, start, count, k, L, px, py)
        w, use, T_next, alive = _transmit(alpha, keep, T, alive)
        gv = jnp.sum(g * vals_ref[pl.ds(gid, 1), :], axis=1)  # (P,) g . v
        G_le = G_le + w * gv
        inv = 1.0 / (1.0 - alpha)
        d_alpha = jnp.where(use, T * gv - (G - G_le) * inv - back * inv, 0.0)
        unclamped = raw < ALPHA_MAX
        d_sigma = jnp.where(unclamped, -alpha * d_alpha, 0.0)  # d alpha / d sigma = -alpha
        d_op = jnp.sum(jnp.where(unclamped, alpha / op, 0.0) * d_alpha)
        d_u = jnp.sum(d_sigma * (ca * dx + cb * dy))
        d_v = jnp.sum(d_sigma * (cc * dy + cb * dx))
        d_a = jnp.sum(d_sigma * 0.5 * dx * dx)
        d_b = jnp.sum(d_sigma * dx * dy)
        d_c = jnp.sum(d_sigma * 0.5 * dy * dy)
        row = (jnp.where(col == 0, d_u, 0.0) + jnp.where(col == 1, d_v, 0.0)
               + jnp.where(col == 2, d_a, 0.0) + jnp.where(col == 3, d_b, 0.0)
               + jnp.where(col == 4, d_c, 0.0) + jnp.where(col == 5, d_op, 0.0))
        _atomic_add(dgeo_ref, (pl.ds(gid, 1), slice(None)),
                    jnp.where(k < count, row, 0.0)[None, :], interpret)
        dv = jnp.sum(w[:, None] * g, axis=0)  # (C,)
        _atomic_add(dvals_ref, (pl.ds(gid, 1), slice(None)), dv[None, :], interpret)
        return G_le, T_next, alive

    _walk(count, chunk, entry, (jnp.zeros((P,), jnp.float32), jnp.ones((P,), jnp.float32),
                                jnp.ones((P,), jnp.bool_)))


def _check_inputs(gids, starts, counts, geo, vals, tile_size):
    C = vals.shape[1]
    if not is_pow2(C):
        raise ValueError(f"vals: channel count must be a power of two (pad with zeros), got {C}")
    if not is_pow2(tile_size * tile_size):
        raise ValueError(f"tile_size: tile_size^2 must be a power of two, got {tile_size}")
    if geo.shape != (vals.shape[0], GEO_WIDTH):
        raise ValueError(f"geo: expected ({vals.shape[0]}, {GEO_WIDTH}), got {geo.shape}")
    for name, x in (("geo", geo), ("vals", vals)):
        if x.dtype != jnp.float32:
            raise ValueError(f"{name}: the Pallas compositor is float32 only, got {x.dtype}")
    if starts.shape != counts.shape or gids.ndim != 1:
        raise ValueError(f"gids (L,), starts (n_tiles,), counts (n_tiles,) expected, got "
                         f"{gids.shape}, {starts.shape}, {counts.shape}")


def _fwd_call(gids, starts, counts, geo, vals, tiles_x, tile_size, chunk, interpret, num_warps):
    n_tiles, P, C = starts.shape[0], tile_size * tile_size, vals.shape[1]
    kern = functools.partial(_fwd_kernel, tiles_x=tiles_x, tile_size=tile_size, chunk=chunk,
                             L=gids.shape[0])
    return pl.pallas_call(
        kern,
        grid=(n_tiles,),
        in_specs=[pl.no_block_spec] * 5,
        out_specs=[pl.BlockSpec((None, P, C), lambda t: (t, 0, 0)),
                   pl.BlockSpec((None, P), lambda t: (t, 0)),
                   pl.BlockSpec((None, 1), lambda t: (t, 0))],
        out_shape=[jax.ShapeDtypeStruct((n_tiles, P, C), jnp.float32),
                   jax.ShapeDtypeStruct((n_tiles, P), jnp.float32),
                   jax.ShapeDtypeStruct((n_tiles, 1), jnp.int32)],
        interpret=interpret,
        compiler_params=None if interpret else _compiler_params(num_warps),
        name="splat_composite_fwd",
    )(gids, starts, counts, geo, vals)


def _bwd_call(gids, starts, counts, geo, vals, gacc, G, tf, gt, tiles_x, tile_size, chunk,
              interpret, num_warps):
    n_tiles, P, C = starts.shape[0], tile_size * tile_size, vals.shape[1]
    kern = functools.partial(_bwd_kernel, tiles_x=tiles_x, tile_size=tile_size, chunk=chunk,
                             L=gids.shape[0], interpret=interpret)
    tile3 = pl.BlockSpec((None, P, C), lambda t: (t, 0, 0))
    tile2 = pl.BlockSpec((None, P), lambda t: (t, 0))
    return pl.pallas_call(
        kern,
        grid=(n_tiles,),
        in_specs=[pl.no_block_spec] * 5 + [tile3, tile2, tile2, tile2] + [pl.no_block_spec] * 2,
        out_specs=[pl.no_block_spec, pl.no_block_spec],
        out_shape=[jax.ShapeDtypeStruct(geo.shape, jnp.float32),
                   jax.ShapeDtypeStruct(vals.shape, jnp.float32)],
        input_output_aliases={9: 0, 10: 1},
        interpret=interpret,
        compiler_params=None if interpret else _compiler_params(num_warps),
        name="splat_composite_bwd",
    )(gids, starts, counts, geo, vals, gacc, G, tf, gt, jnp.zeros_like(geo), jnp.zeros_like(vals))


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6, 7, 8, 9))
def composite_tiles(gids, starts, counts, geo, vals, tiles_x: int, tile_size: int,
                    chunk: int = 16, interpret: bool = False, num_warps: int = 4):
    """Composites every tile's depth-sorted list (module docstring).

    Args:
      gids: (L,) int32 Gaussian ids of the intersection list sorted by (tile, depth).
      starts, counts: (n_tiles,) int32 first entry and length of each tile's list in gids.
      geo: (N, 8) float32 per-Gaussian u, v, conic a, b, c, opacity, 0, 0 (GEO_WIDTH).
      vals: (N, C) float32 channel values, C a power of two.
      tiles_x: tiles per image row; tile t covers pixels x in [t % tiles_x * ts, +ts),
        y in [t // tiles_x * ts, +ts). tile_size: ts, px (ts^2 a power of two).
      chunk: entries per early-exit check. interpret: Pallas interpret mode (CPU tests).
      num_warps: Triton warps per program.
    Returns:
      acc (n_tiles, P, C) composited channels sum w v (pixels row-major in the tile),
      T (n_tiles, P) final transmittance, live (n_tiles,) int32 1 where a pixel had not
      stopped when the list ended. Differentiable w.r.t. geo and vals (columns 6, 7 get zero).
    """
    _check_inputs(gids, starts, counts, geo, vals, tile_size)
    acc, T, live = _fwd_call(gids, starts, counts, geo, vals, tiles_x, tile_size, chunk,
                             interpret, num_warps)
    return acc, T, live[:, 0]


def _composite_fwd(gids, starts, counts, geo, vals, tiles_x, tile_size, chunk, interpret,
                   num_warps):
    out = composite_tiles(gids, starts, counts, geo, vals, tiles_x, tile_size, chunk, interpret,
                          num_warps)
    return out, (gids, starts, counts, geo, vals, out[0], out[1])


def _composite_bwd(tiles_x, tile_size, chunk, interpret, num_warps, res, cts):
    gids, starts, counts, geo, vals, acc, T = res
    gacc, gT, _ = cts
    gacc = jnp.asarray(gacc, jnp.float32)
    gT = jnp.asarray(gT, jnp.float32)
    G = jnp.sum(gacc * acc, axis=-1)
    dgeo, dvals = _bwd_call(gids, starts, counts, geo, vals, gacc, G, T, gT, tiles_x, tile_size,
                            chunk, interpret, num_warps)
    zi = lambda x: jnp.zeros(x.shape, jax.dtypes.float0)  # noqa: E731  integer inputs
    return zi(gids), zi(starts), zi(counts), dgeo, dvals


composite_tiles.defvjp(_composite_fwd, _composite_bwd)
