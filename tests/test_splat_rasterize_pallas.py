"""The Pallas compositing kernels (RasterConfig.kernel="pallas", composite_pallas.py) against the
dense reference and the XLA path, run in Pallas interpret mode on the CPU; and their lowering to
Triton for a CUDA GPU (jax.export cross-lowering, no GPU needed), so an operation Triton cannot
lower fails here rather than on the device.

Tolerances (float32; observed on the 2-core CPU in brackets): images vs the reference as in
test_splat_rasterize (1e-5 abs, depth 1e-4 m where alpha > 0.01); float32 Pallas gradients vs
the float64 XLA gradients (checked against the reference and finite differences in
test_splat_rasterize) 1e-4 x the largest entry, the float32 XLA path's own tolerance there.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.splat.composite_pallas import composite_tiles
from jaxemg.splat.multiview import render_views
from jaxemg.splat.gaussians import PARAM_FIELDS
from jaxemg.splat.rasterize import RasterConfig, check_overflow, rasterize
from jaxemg.splat.reference import render_reference
from test_splat_rasterize_chunked import assert_view_loop_grads_match
from test_splat_rasterize import (CFG, STACK_CFG, STOP_MARGIN, assert_close_to_reference, axis_cam,
                                  gaussians_of, loss_terms, max_diff, random_scene, scene_cam,
                                  stacked_scene, stop_rule_margin)

PCFG = dataclasses.replace(CFG, kernel="pallas_interpret", pallas_chunk=8)
render_p = jax.jit(lambda g, cam: rasterize(g, cam, PCFG))


@pytest.mark.parametrize("seed", [0, 1])
def test_pallas_matches_reference(seed):
    g, cam = gaussians_of(random_scene(seed)), scene_cam()
    assert stop_rule_margin(g, cam) > STOP_MARGIN
    out = render_p(g, cam)
    check_overflow(out, PCFG)
    assert_close_to_reference(out, render_reference(g, cam, CFG))
    ref_fast = rasterize(g, cam, CFG)
    assert int(out.overflow.max_per_tile_seen) == int(ref_fast.overflow.max_per_tile_seen)
    assert int(out.overflow.tiles_over_capacity) == 0 and int(out.overflow.tiles_truncated) == 0


def test_pallas_with_8px_tiles_matches_reference():
    """P = 64 pixels per program (the small-image tile of fit.raster_for_size)."""
    g, cam = gaussians_of(random_scene(0)), scene_cam()
    cfg = dataclasses.replace(PCFG, tile_size=8, max_tiles_per_gaussian=48)
    out = rasterize(g, cam, cfg)
    check_overflow(out, cfg)
    assert_close_to_reference(out, render_reference(g, cam, CFG))


def test_pallas_has_no_per_tile_capacity():
    """Thirty faint layers: the XLA path with K = 8 reports every tile over capacity; the Pallas
    kernels composite all 30 entries of every list and match the reference."""
    g, cam = stacked_scene(0.05, 30, with_small=False), axis_cam()
    assert int(rasterize(g, cam, STACK_CFG).overflow.tiles_over_capacity) == 12
    cfg = dataclasses.replace(STACK_CFG, kernel="pallas_interpret", pallas_chunk=4)
    out = rasterize(g, cam, cfg)
    assert int(out.overflow.tiles_over_capacity) == 0 and int(out.overflow.max_per_tile_seen) == 30
    assert_close_to_reference(out, render_reference(g, cam, CFG))


def test_pallas_early_exit_behind_opaque_layers():
    """Four opaque layers stop every pixel by the third entry: the kernels leave the loop after
    the first chunk of 2, and the 20 Gaussians behind (tile (0, 0)) change nothing."""
    g, cam = stacked_scene(0.98, 4, with_small=True), axis_cam()
    out = rasterize(g, cam, dataclasses.replace(STACK_CFG, kernel="pallas_interpret", pallas_chunk=2))
    assert_close_to_reference(out, render_reference(g, cam, CFG))
    assert float(jnp.max(1.0 - out.alpha)) < 2e-3  # saturated everywhere


@pytest.mark.slow
def test_pallas_gradients_match_float64_xla():
    scene = random_scene(6)
    g, cam = gaussians_of(scene), scene_cam()
    loss = loss_terms(lambda gg, cc, _: rasterize(gg, cc, PCFG), g, cam)
    v32, (gp, gx) = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))(g.params(), jnp.zeros(6))
    with jax.enable_x64(True):
        g64, cam64 = gaussians_of(scene, jnp.float64), scene_cam(jnp.float64)
        loss64 = loss_terms(lambda gg, cc, _: rasterize(gg, cc, CFG), g64, cam64)
        v64, (gp64, gx64) = jax.jit(jax.value_and_grad(loss64, argnums=(0, 1)))(
            g64.params(), jnp.zeros(6, jnp.float64))
        gp64 = jax.tree_util.tree_map(np.asarray, gp64)
        gx64 = np.asarray(gx64)
    assert abs(float(v32) - float(v64)) <= 1e-4 * abs(float(v64))
    for name in PARAM_FIELDS:
        a, b = np.asarray(gp[name], np.float64), gp64[name]
        assert np.isfinite(a).all(), name
        assert np.abs(b).max() > 1e-3, name
        assert np.abs(a - b).max() <= 1e-4 * np.abs(b).max(), name
    assert np.abs(np.asarray(gx, np.float64) - gx64).max() <= 1e-4 * np.abs(gx64).max()


@pytest.mark.slow
def test_pallas_in_the_fits_view_loop_and_under_vmap():
    """Two cameras through the fit's lax.map loop and through jax.vmap (Pallas adds a grid axis
    for the batch) give the single-view images; the loop's gradients match the XLA path's."""
    g = gaussians_of(random_scene(0))
    cams = [scene_cam(), axis_cam()]
    Ks, Ts = jnp.stack([c.K for c in cams]), jnp.stack([c.T_cw for c in cams])
    w, h = cams[0].width, cams[0].height
    mapped = jax.jit(lambda gg: render_views(gg, Ks, Ts, w, h, PCFG))(g)
    vm = jax.jit(jax.vmap(lambda K, T: rasterize(g, cams[0].replace(K=K, T_cw=T), PCFG)))(Ks, Ts)
    for i, c in enumerate(cams):
        single = rasterize(g, c, CFG)
        for batch in (mapped, vm):
            one = jax.tree_util.tree_map(lambda x: x[i], batch)
            for x, y in ((one.rgb, single.rgb), (one.alpha, single.alpha), (one.features, single.features)):
                assert max_diff(x, y) <= 1e-5

    assert_view_loop_grads_match(g, Ks, Ts, w, h, PCFG)


@pytest.mark.slow
def test_empty_scene_pallas_is_background_with_zero_gradients():
    from test_splat_rasterize import blank_scene
    g, cam = gaussians_of(blank_scene()), scene_cam()
    out = render_p(g, cam)
    assert np.allclose(np.asarray(out.rgb), np.asarray(CFG.background)) and float(out.alpha.max()) == 0
    grads = jax.jit(jax.grad(lambda p: jnp.sum(rasterize(g.replace(**p), cam, PCFG).rgb)))(g.params())
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.asarray(leaf) == 0)


def test_composite_tiles_checks_its_inputs():
    gids, se = jnp.zeros(4, jnp.int32), jnp.zeros(2, jnp.int32)
    geo = jnp.zeros((3, 8), jnp.float32)
    with pytest.raises(ValueError, match="power of two"):
        composite_tiles(gids, se, se, geo, jnp.zeros((3, 6), jnp.float32), 2, 8, 4, True)
    with pytest.raises(ValueError, match="float32"):
        composite_tiles(gids, se, se, geo.astype(jnp.float16), jnp.zeros((3, 8), jnp.float16), 2, 8, 4, True)
    with pytest.raises(ValueError, match="geo"):
        composite_tiles(gids, se, se, geo[:, :6], jnp.zeros((3, 8), jnp.float32), 2, 8, 4, True)


def test_pallas_kernel_config_errors():
    with pytest.raises(ValueError, match="kernel"):
        RasterConfig(kernel="cuda")
    with pytest.raises(ValueError, match="pallas_chunk"):
        RasterConfig(kernel="pallas", pallas_chunk=0)
    with pytest.raises(ValueError, match="tile_size"):
        RasterConfig(kernel="pallas", tile_size=12)
    if jax.default_backend() != "gpu":
        g, cam = gaussians_of(random_scene(0)), scene_cam()
        with pytest.raises(ValueError, match="GPU only"):
            rasterize(g, cam, dataclasses.replace(CFG, kernel="pallas"))


def test_pallas_kernels_lower_to_triton_for_cuda(monkeypatch):
    """Forward and backward lower for a CUDA GPU (Pallas' Triton lowering runs here, the PTX
    compile does not): an operation the Triton lowering lacks fails this test on the CPU."""
    g, cam = gaussians_of(random_scene(0)), scene_cam()
    cfg = dataclasses.replace(CFG, kernel="pallas")
    import jaxemg.splat.rasterize as R

    def loss(p):
        out = R.rasterize.__wrapped__(g.replace(**p), cam, cfg)
        return jnp.sum(out.rgb) + jnp.sum(out.features) + jnp.sum(out.alpha)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")  # the GPU-only guard, at trace time
    exp = jax.export.export(
        jax.jit(jax.grad(loss)), platforms=["cuda"],
        disabled_checks=[jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")],
    )(g.params())
    text = exp.mlir_module()
    assert text.count("__gpu$xla.gpu.triton") >= 2  # forward and backward kernels


def test_auto_kernel_resolves_per_backend_dtype_and_tile(monkeypatch):
    from jaxemg.splat.fit import FitConfig
    from jaxemg.splat.rasterize import resolve_kernel
    cfg = RasterConfig(kernel="auto")
    assert FitConfig().raster.kernel == "auto"
    assert resolve_kernel(cfg, jnp.float32) == ("pallas" if jax.default_backend() == "gpu" else "xla")
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert resolve_kernel(cfg, jnp.float32) == "pallas"
    assert resolve_kernel(cfg, jnp.float64) == "xla"
    assert resolve_kernel(dataclasses.replace(cfg, tile_size=12), jnp.float32) == "xla"
    assert resolve_kernel(RasterConfig(kernel="pallas_interpret"), jnp.float32) == "pallas_interpret"
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert resolve_kernel(cfg, jnp.float32) == "xla"
