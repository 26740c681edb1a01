"""The chunked compositing path of the tiled rasterizer (RasterConfig.slot_chunk > 0) against the
dense path and the reference: images, overflow records, gradients, vmap, the fit's view loop.

The chunked path sorts tiles by list length into batches and skips a chunk of slots for a batch
when no tile lists that many Gaussians or every pixel has stopped; those skips must be exact.
Tolerances as in test_splat_rasterize (fast vs reference 1e-5 / 1e-4 m); chunked vs dense
float64 gradients 1e-9 x the largest entry (the two paths sum ln T in a different order)
[observed <= 1e-15].
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.splat.multiview import render_views
from jaxemg.splat.gaussians import PARAM_FIELDS
from jaxemg.splat.rasterize import RasterConfig, check_overflow, rasterize
from jaxemg.splat.reference import render_reference
from test_splat_rasterize import (CFG, STACK_CFG, STOP_MARGIN, assert_close_to_reference, axis_cam,
                                  gaussians_of, loss_terms, max_diff, random_scene, scene_cam,
                                  stacked_scene, stop_rule_margin)

# (slot_chunk, tile_batch, remat); the 4 x 3 grid has 12 tiles: tile_batch 5 pads the last batch,
# slot_chunk 128 = K is one chunk, 8 is 16 chunks.
CHUNKED = [(8, 4, True), (16, 5, False), (32, 12, True), (128, 3, True)]


def _chunked(cfg, chunk, batch, remat):
    return dataclasses.replace(cfg, slot_chunk=chunk, tile_batch=batch, remat=remat)


def _assert_same_render(a, b, tol=1e-6):
    for x, y in ((a.rgb, b.rgb), (a.alpha, b.alpha), (a.features, b.features)):
        assert max_diff(x, y) <= tol
    assert max_diff(a.depth, b.depth, np.asarray(b.alpha) > 0.01) <= 1e-5
    for f in ("tiles_over_capacity", "max_per_tile_seen", "gaussians_over_tile_capacity", "tiles_truncated"):
        assert int(getattr(a.overflow, f)) == int(getattr(b.overflow, f)), f


@pytest.mark.parametrize("chunk, batch, remat", CHUNKED)
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_chunked_matches_reference_and_dense(seed, chunk, batch, remat):
    g, cam = gaussians_of(random_scene(seed)), scene_cam()
    assert stop_rule_margin(g, cam) > STOP_MARGIN
    cfg = _chunked(CFG, chunk, batch, remat)
    out = rasterize(g, cam, cfg)
    check_overflow(out, cfg)
    assert_close_to_reference(out, render_reference(g, cam, CFG))
    _assert_same_render(out, rasterize(g, cam, CFG))


@pytest.mark.parametrize("chunk", [2, 4])
@pytest.mark.slow
def test_chunked_skips_behind_opaque_layers_exactly(chunk):
    """Four opaque layers stop every pixel by the third slot; with K = 8 the later chunks of
    every batch are skipped (all pixels stopped), the 24-long tile (0, 0) is truncated but
    invisible, and the image equals the dense one and the reference."""
    g, cam = stacked_scene(0.98, 4, with_small=True), axis_cam()
    cfg = _chunked(STACK_CFG, chunk, 3, True)
    out = rasterize(g, cam, cfg)
    assert int(out.overflow.tiles_truncated) == 1 and int(out.overflow.tiles_over_capacity) == 0
    _assert_same_render(out, rasterize(g, cam, STACK_CFG))
    assert_close_to_reference(out, render_reference(g, cam, CFG))


def test_chunked_reports_visible_truncation():
    """Thirty faint layers: every tile still transparent after K = 8 slots is over capacity,
    exactly as on the dense path (the live flag survives the chunk carry)."""
    g, cam = stacked_scene(0.05, 30, with_small=False), axis_cam()
    out = rasterize(g, cam, _chunked(STACK_CFG, 4, 5, False))
    assert int(out.overflow.tiles_over_capacity) == 12 and int(out.overflow.max_per_tile_seen) == 30
    _assert_same_render(out, rasterize(g, cam, STACK_CFG))


def _grad(cfg, g, cam):
    loss = loss_terms(lambda gg, cc, _: rasterize(gg, cc, cfg), g, cam)
    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))(g.params(), jnp.zeros(6, g.means.dtype))


@pytest.mark.slow
@pytest.mark.parametrize("remat", [True, False])
def test_chunked_gradients_float64_match_dense(remat):
    """Dense float64 gradients are checked against the reference and finite differences in
    test_splat_rasterize; the chunked ones (skipped chunks included) must equal them."""
    with jax.enable_x64(True):
        g, cam = gaussians_of(random_scene(6), jnp.float64), scene_cam(jnp.float64)
        v_d, (gp_d, gx_d) = _grad(CFG, g, cam)
        v_c, (gp_c, gx_c) = _grad(_chunked(CFG, 16, 5, remat), g, cam)
        assert abs(float(v_c) - float(v_d)) <= 1e-9 * abs(float(v_d))
        for name in PARAM_FIELDS:
            a, b = np.asarray(gp_c[name]), np.asarray(gp_d[name])
            assert np.abs(b).max() > 1e-3, name
            assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), name
        assert np.abs(np.asarray(gx_c) - np.asarray(gx_d)).max() <= 1e-9 * np.abs(np.asarray(gx_d)).max()


@pytest.mark.slow
def test_chunked_under_vmap_and_the_fits_view_loop():
    """Batched over cameras (vmap: the chunk skips become selects; the fit's lax.map over views)
    both give the dense images, and the fit's loop gives the dense gradients."""
    scene = random_scene(0)
    g = gaussians_of(scene)
    cams = [scene_cam(), axis_cam()]
    Ks = jnp.stack([c.K for c in cams])
    Ts = jnp.stack([c.T_cw for c in cams])
    cfg = _chunked(CFG, 16, 4, True)
    dense = [rasterize(g, c, CFG) for c in cams]
    vm = jax.jit(jax.vmap(lambda K, T: rasterize(g, cams[0].replace(K=K, T_cw=T), cfg)))(Ks, Ts)
    mapped = jax.jit(lambda gg: render_views(gg, Ks, Ts, cams[0].width, cams[0].height, cfg))(g)
    for i, d in enumerate(dense):
        for batch in (vm, mapped):
            one = jax.tree_util.tree_map(lambda x: x[i], batch)
            _assert_same_render(one, d)

    assert_view_loop_grads_match(g, Ks, Ts, cams[0].width, cams[0].height, cfg)


def assert_view_loop_grads_match(g, Ks, Ts, w, h, raster, ref=CFG, tol=1e-4):
    """Gradients of a loss on the fit's view loop (render_views over cameras Ks, Ts) with
    ``raster`` equal those with the dense ``ref`` to tol x the largest entry, per parameter."""
    def loss(p, cfg):
        o = render_views(g.replace(**p), Ks, Ts, w, h, cfg)
        return jnp.sum(o.rgb ** 2) + jnp.sum(o.depth) + jnp.sum(o.features)
    gr = jax.jit(jax.grad(lambda p: loss(p, ref)))(g.params())
    gt = jax.jit(jax.grad(lambda p: loss(p, raster)))(g.params())
    for name in PARAM_FIELDS:
        a, b = np.asarray(gt[name], np.float64), np.asarray(gr[name], np.float64)
        assert np.abs(a - b).max() <= tol * np.abs(b).max(), name


@pytest.mark.parametrize("chunk", [-1, 3, True, 2.0])
def test_slot_chunk_must_divide_max_per_tile(chunk):
    with pytest.raises(ValueError, match="slot_chunk"):
        RasterConfig(max_per_tile=8, slot_chunk=chunk)
