"""Tiled rasterizer (jaxemg.splat.rasterize) against the dense reference (jaxemg.splat.reference),
analytic single-pixel cases, gradients, culling, empty scenes, per-tile lists and capacity
overflow (visible loss vs harmless truncation behind saturated pixels).

Tolerances (float32 unless stated; observed values on the 2-core CPU in brackets):
  fast vs reference: rgb, alpha, features 1e-5 abs [<= 3.6e-7]; expected depth 1e-4 m where
  alpha > 0.01 [<= 4.8e-7 m]. Scenes compared with the reference keep every stop-rule decision
  (T (1 - alpha) vs 1e-4) at least STOP_MARGIN = 1e-3 away in ln T (checked in float64): the fast
  path's log-space transmittance and the reference's sequential products round differently (by
  < ~1e-5 in ln T), and a flipped decision would move a pixel by ~alpha 1e-4.
  analytic pixels: 1e-6 abs (float32 opacity rounding is ~6e-8).
  gradients, float64: fast vs reference 1e-9 x the largest entry [<= 2.0e-15]; fast vs central
  differences (eps = 1e-8 along one random direction per parameter group, and for the pose)
  1e-5 relative [<= 3.8e-7]. float32 fast-path gradient vs the float64 one: 1e-4 x the
  largest entry [7.7e-7].
  rigid motion of scene + camera: 3e-5 abs on rgb/alpha/features [<= 6.3e-6; float32 rounding
  of the moved means, translations up to 2 m], 1e-4 m on depth.
Every scene uses the same capacity (128 rows, padded with invalid rows) and image size so the
jitted renderers compile once per dtype.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.splat.camera import intrinsics, make_camera, se3_perturb
from jaxemg.splat.gaussians import PARAM_FIELDS, Gaussians, make_gaussians
from jaxemg.splat.projection import project as _project_eager
from jaxemg.splat.binning import tile_lists
from jaxemg.splat.rasterize import RasterConfig, RasterOverflowError, check_overflow, rasterize
from jaxemg.splat.reference import render_reference
from jaxemg.views import look_at

W, H = 61, 45  # not multiples of 16: 4 x 3 tiles, padded and cropped
NCAP, F = 128, 8
BG = (0.1, 0.2, 0.3)
CFG = RasterConfig(max_tiles_per_gaussian=12, max_per_tile=NCAP, tile_batch=4, far=6.0,
                   background=BG)
K_SCENE = np.array(intrinsics(50.0, 50.0, 30.7, 22.2))
T_SCENE = look_at(eye=(0.5, -2.0, 0.9), target=(0.0, 0.0, 0.2))
K_AXIS = np.array(intrinsics(50.0, 50.0, 32.5, 24.5))  # optical axis hits pixel (row 24, col 32)

RGB_TOL, DEPTH_TOL = 1e-5, 1e-4
project = jax.jit(_project_eager)  # eager op-by-op is slow on CPU; near/far/eps2d traced


# ------------------------------------------------------------------------------------------------
# scene helpers
def blank_scene(n=NCAP):
    """Arrays of an all-invalid scene (zeros, zero quaternions)."""
    return dict(means=np.zeros((n, 3)), log_scales=np.zeros((n, 3)), quats=np.zeros((n, 4)),
                opacity_logits=np.zeros(n), colors=np.zeros((n, 3)), features=np.zeros((n, F)),
                valid=np.zeros(n, bool))


def _put(scene, i, p_c, log_scales, opacity, color, T=np.eye(4), quat=(1.0, 0, 0, 0),
         feature=None):
    """Writes a valid row i with camera-frame centre p_c (camera pose T)."""
    R, t = T[:3, :3], T[:3, 3]
    scene["means"][i] = (np.asarray(p_c, float) - t) @ R
    scene["log_scales"][i] = log_scales
    scene["quats"][i] = quat
    scene["opacity_logits"][i] = np.log(opacity / (1 - opacity))
    scene["colors"][i] = color
    scene["features"][i] = 0.0 if feature is None else feature
    scene["valid"][i] = True


def random_scene(seed):
    """100 Gaussians in view (camera T_SCENE) + rows that must be culled + invalid padding.

    Rows 0-2: opacity < 1/255; 100-102: behind the camera (big, opaque); 103-104: beyond far
    (6 m), on the axis; 105: z = 0.005 m (< near); 106: z = 0 exactly; 107-127: invalid, zeros.
    """
    rng = np.random.default_rng(seed)
    s = blank_scene()
    n = 100
    z = rng.uniform(1.0, 3.5, n)
    p_c = np.stack([z * rng.uniform(-0.7, 0.7, n), z * rng.uniform(-0.55, 0.55, n), z], 1)
    R, t = T_SCENE[:3, :3], T_SCENE[:3, 3]
    s["means"][:n] = (p_c - t) @ R
    s["log_scales"][:n] = np.log(rng.uniform(0.01, 0.2, (n, 3)))
    s["quats"][:n] = rng.normal(size=(n, 4))
    s["opacity_logits"][:n] = 2.0 * rng.normal(size=n)
    s["opacity_logits"][:3] = -7.0
    # Rows 80-99: an opaque cluster near the image centre, so many pixels saturate and the
    # transmittance stop rule is exercised.
    m = slice(80, n)
    p_c[m, 0], p_c[m, 1] = z[m] * rng.uniform(-0.3, 0.3, 20), z[m] * rng.uniform(-0.25, 0.25, 20)
    s["means"][m] = (p_c[m] - t) @ R
    s["log_scales"][m] = np.log(rng.uniform(0.08, 0.3, (20, 3)))
    s["opacity_logits"][m] = rng.uniform(2.0, 5.0, 20)
    s["colors"][:n] = rng.uniform(0, 1, (n, 3))
    s["features"][:n] = rng.normal(size=(n, F))
    s["valid"][:n] = True
    culled = [((0.1, 0.0, -0.5), 0.9), ((0.0, 0.2, -1.0), 0.9), ((-0.3, 0.0, -2.0), 0.9),
              ((0.0, 0.0, 7.0), 0.9), ((0.2, 0.1, 8.0), 0.9), ((0.0, 0.0, 0.005), 0.9),
              ((0.0, 0.0, 0.0), 0.9)]
    for k, (pc, o) in enumerate(culled):
        _put(s, 100 + k, pc, np.log([0.5, 0.5, 0.5]), o, rng.uniform(0, 1, 3), T=T_SCENE,
             quat=rng.normal(size=4), feature=rng.normal(size=F))
    return s


def gaussians_of(scene, dtype=jnp.float32) -> Gaussians:
    return make_gaussians(dtype=dtype, **scene)


def scene_cam(dtype=jnp.float32, w=W, h=H):
    return make_camera(K_SCENE, T_SCENE, w, h, dtype=dtype)


def axis_cam(dtype=jnp.float32):
    return make_camera(K_AXIS, np.eye(4), W, H, dtype=dtype)


def max_diff(a, b, mask=None):
    d = np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))
    if mask is not None:
        d = np.where(mask, d, 0.0)
    return float(d.max())


def assert_close_to_reference(out, ref):
    assert max_diff(out.rgb, ref.rgb) <= RGB_TOL
    assert max_diff(out.alpha, ref.alpha) <= RGB_TOL
    assert max_diff(out.features, ref.features) <= RGB_TOL
    assert max_diff(out.depth, ref.depth, np.asarray(ref.alpha) > 0.01) <= DEPTH_TOL


def stop_rule_margin(g, cam, w=W, h=H):
    """Smallest |ln(T (1 - alpha)) - ln(1e-4)| over the stop-rule decisions of the reference
    (every considered Gaussian-pixel pair up to the pixel's stop), in float64. The fast path
    (log-space transmittance, parallel scan) and the reference (sequential float32 products)
    round ln T differently, by < ~1e-5 here; a decision closer than that to the 1e-4 cut-off
    could flip one Gaussian in one pixel (an error ~ alpha 1e-4 > RGB_TOL), so scenes compared
    with the reference must keep a margin (STOP_MARGIN)."""
    p = project(g, cam, CFG.near, CFG.far, CFG.eps2d)
    m, c, o, z = (np.asarray(a, np.float64) for a in (p.means2d, p.conics, p.opacities, p.depths))
    vis = np.asarray(p.visible)
    jj, ii = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    log_t, done, margin = np.zeros_like(jj), np.zeros(jj.shape, bool), np.inf
    for i in np.argsort(np.where(vis, z, np.inf), kind="stable")[:int(vis.sum())]:
        dx, dy = m[i, 0] - jj, m[i, 1] - ii
        sig = 0.5 * (c[i, 0] * dx * dx + c[i, 2] * dy * dy) + c[i, 1] * dx * dy
        a = np.minimum(0.999, o[i] * np.exp(-sig))
        considered = ~done & (sig >= 0) & (a >= 1 / 255)
        nxt = log_t + np.log1p(-a)
        if considered.any():
            margin = min(margin, float(np.abs(nxt - np.log(1e-4))[considered].min()))
        stop = considered & (nxt <= np.log(1e-4))
        log_t = np.where(considered & ~stop, nxt, log_t)
        done |= stop
    return margin


STOP_MARGIN = 1e-3


# ------------------------------------------------------------------------------------------------
# forward
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_fast_matches_reference_random_scenes(seed):
    g, cam = gaussians_of(random_scene(seed)), scene_cam()
    assert stop_rule_margin(g, cam) > STOP_MARGIN  # [seed 0: 0.075, seed 1: 1.3e-3]
    out, ref = rasterize(g, cam, CFG), render_reference(g, cam, CFG)
    assert out.rgb.shape == (H, W, 3) and out.features.shape == (H, W, F)
    assert out.depth.shape == (H, W) and out.alpha.shape == (H, W)
    check_overflow(out, CFG)
    # The scene is non-trivial: covered, and saturated (T < 1e-3) somewhere; T never reaches
    # 1e-4 (the stop rule: a Gaussian that would take T to <= 1e-4 is not composited).
    alpha = np.asarray(ref.alpha)
    assert alpha.mean() > 0.3 and alpha.min() < 0.5
    assert 1 - alpha.max() < 1e-3
    # (0.998: float32 spacing of alpha near 1 is 6e-8, i.e. 6e-4 of T = 1e-4.)
    assert 1 - alpha.max() > 0.998e-4 and 1 - np.asarray(out.alpha).max() > 0.998e-4
    assert_close_to_reference(out, ref)


@pytest.mark.slow
def test_image_size_multiple_of_tile():
    # (Seed 8: stop-rule margin 4e-3; seed 2, used before, had 1.1e-4.)
    g, cam = gaussians_of(random_scene(8)), scene_cam(w=64, h=48)
    assert stop_rule_margin(g, cam, 64, 48) > STOP_MARGIN
    out, ref = rasterize(g, cam, CFG), render_reference(g, cam, CFG)
    assert out.rgb.shape == (48, 64, 3)
    assert_close_to_reference(out, ref)


@pytest.mark.parametrize("o", [0.8, 0.9999])
def test_single_gaussian_analytic_peak(o):
    """Isotropic Gaussian on the optical axis: Sigma_2 = (f s / z)^2 + 0.3 px^2, so
    alpha = min(0.999, o exp(-d^2 / (2 Sigma_2))) at pixel offset d, and 0 where that is < 1/255."""
    s, z = 0.02, 2.0
    color = np.array([0.9, 0.5, 0.2])
    scene = blank_scene()
    _put(scene, 7, (0.0, 0.0, z), np.log([s, s, s]), o, color, quat=(0.3, -0.5, 0.7, 0.1))
    g, cam = gaussians_of(scene), axis_cam()
    o32 = float(g.opacity()[7])
    var = (50.0 * s / z) ** 2 + 0.3
    bg = np.array(BG)
    for render in (rasterize, render_reference):
        out = render(g, cam, CFG)
        for (di, dj) in [(0, 0), (0, 1), (1, 0), (1, -1), (-2, 0), (0, 3), (2, 2)]:
            a = min(0.999, o32 * np.exp(-0.5 * (di * di + dj * dj) / var))
            a = a if a >= 1 / 255 else 0.0
            assert abs(float(out.alpha[24 + di, 32 + dj]) - a) < 1e-6, (di, dj)
            np.testing.assert_allclose(out.rgb[24 + di, 32 + dj], a * color + (1 - a) * bg,
                                       atol=1e-6)
            assert abs(float(out.depth[24 + di, 32 + dj]) - (z if a > 0 else 0.0)) < 1e-5
        assert abs(float(out.alpha[24, 32]) - min(o, 0.999)) < 1e-6  # peak alpha = opacity


def test_transmittance_stop_rule_analytic():
    """Five opaque (0.95) point-like Gaussians stacked on the axis (stored out of depth order).
    At the centre pixel T: 1, 0.05, 2.5e-3, 1.25e-4, then 6.25e-6 <= 1e-4: the fourth and fifth
    are not composited (gsplat's exclusive stop), so alpha = 1 - 1.25e-4 exactly."""
    depths = [2.5, 1.0, 3.0, 1.5, 2.0]
    colors = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1]], float)
    scene = blank_scene()
    for k, (z, c) in enumerate(zip(depths, colors)):
        _put(scene, 10 + 3 * k, (0.0, 0.0, z), np.log([1e-5] * 3), 0.95, c)
    g, cam = gaussians_of(scene), axis_cam()
    o = float(g.opacity()[10])
    order = np.argsort(depths)
    w = np.array([o, o * (1 - o), o * (1 - o) ** 2])  # the three front-most
    T = (1 - o) ** 3
    rgb = w @ colors[order[:3]] + T * np.array(BG)
    depth = w @ np.array(depths)[order[:3]] / w.sum()
    for render in (rasterize, render_reference):
        out = render(g, cam, CFG)
        assert abs(float(out.alpha[24, 32]) - (1 - T)) < 1e-6
        np.testing.assert_allclose(out.rgb[24, 32], rgb, atol=1e-6)
        assert abs(float(out.depth[24, 32]) - depth) < 1e-5


def test_culled_rows_do_not_render():
    """Gaussians behind the camera, closer than near or beyond far render exactly as if absent."""
    scene = random_scene(3)
    g, cam = gaussians_of(scene), scene_cam()
    pruned = dict(scene, valid=scene["valid"].copy())
    pruned["valid"][100:107] = False
    out, out_pruned = rasterize(g, cam, CFG), rasterize(gaussians_of(pruned), cam, CFG)
    assert max_diff(out.rgb, out_pruned.rgb) == 0.0
    assert max_diff(out.alpha, out_pruned.alpha) == 0.0
    assert max_diff(out.features, out_pruned.features) == 0.0
    vis = np.asarray(project(g, cam, CFG.near, CFG.far, CFG.eps2d).visible)
    assert not vis[100:107].any() and not vis[:3].any() and not vis[107:].any()
    # Not vacuous: with a larger far plane the two far rows (on the axis) would be drawn.
    assert np.asarray(project(g, cam, CFG.near, 1e10, CFG.eps2d).visible)[103:105].all()


def test_empty_tiles_are_background():
    scene = blank_scene()
    # Small Gaussian centred on pixel (6, 6): its box (radius 2 px) stays in tile (0, 0).
    z = 2.0
    _put(scene, 0, ((6.5 - 32.5) / 50 * z, (6.5 - 24.5) / 50 * z, z), np.log([0.01] * 3), 0.9,
         (1.0, 1.0, 1.0), feature=np.ones(F))
    g, cam = gaussians_of(scene), axis_cam()
    out = rasterize(g, cam, CFG)
    outside = np.ones((H, W), bool)
    outside[:16, :16] = False
    alpha = np.asarray(out.alpha)
    assert alpha[:16, :16].max() > 0.8
    assert (alpha[outside] == 0).all()
    assert (np.asarray(out.rgb)[outside] == np.array(BG, np.float32)).all()
    assert (np.asarray(out.depth)[outside] == 0).all()
    assert (np.asarray(out.features)[outside] == 0).all()


def test_rigid_motion_of_scene_and_camera():
    """Moving the world (scene by G, camera T_cw -> T_cw G^-1) leaves the image unchanged."""
    scene = random_scene(4)
    rng = np.random.default_rng(40)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = R, rng.uniform(-2, 2, 3)
    moved = dict(scene, means=scene["means"] @ R.T + G[:3, 3])
    qs = scene["quats"]  # q_G * q_i (Hamilton product, wxyz)
    a0, a1, a2, a3 = q
    b0, b1, b2, b3 = qs[:, 0], qs[:, 1], qs[:, 2], qs[:, 3]
    moved["quats"] = np.stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                               a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                               a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                               a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0], 1)
    cam2 = make_camera(K_SCENE, T_SCENE @ np.linalg.inv(G), W, H)
    out = rasterize(gaussians_of(scene), scene_cam(), CFG)
    out2 = rasterize(gaussians_of(moved), cam2, CFG)
    assert float(np.asarray(out.alpha).mean()) > 0.3
    assert max_diff(out.rgb, out2.rgb) <= 3e-5
    assert max_diff(out.alpha, out2.alpha) <= 3e-5
    assert max_diff(out.features, out2.features) <= 3e-5
    assert max_diff(out.depth, out2.depth, np.asarray(out.alpha) > 0.01) <= 1e-4


# ------------------------------------------------------------------------------------------------
# capacity overflow
OVF_CFG = RasterConfig(max_tiles_per_gaussian=4, max_per_tile=8, tile_batch=4, far=6.0,
                       background=BG)


def _crowded_scene(with_big):
    """20 small Gaussians inside tile (0, 0), and optionally one big one covering all 12 tiles."""
    rng = np.random.default_rng(5)
    scene = blank_scene()
    for i in range(20):
        u, v, z = rng.uniform(4, 12), rng.uniform(4, 12), rng.uniform(1, 3)
        _put(scene, i, ((u - 32.5) / 50 * z, (v - 24.5) / 50 * z, z), np.log([0.01] * 3), 0.5,
             rng.uniform(0, 1, 3))
    if with_big:
        _put(scene, 20, (0.0, 0.0, 2.0), np.log([0.5] * 3), 0.9, (0.5, 0.5, 0.5))
    return gaussians_of(scene)


def test_overflow_max_per_tile_reported():
    g, cam = _crowded_scene(with_big=False), axis_cam()
    out = rasterize(g, cam, OVF_CFG)
    assert int(out.overflow.tiles_over_capacity) == 1  # half-transparent: the loss is visible
    assert int(out.overflow.tiles_truncated) == 1
    assert int(out.overflow.max_per_tile_seen) == 20
    assert int(out.overflow.gaussians_over_tile_capacity) == 0
    with pytest.raises(RasterOverflowError, match="max_per_tile") as err:
        check_overflow(out, OVF_CFG)
    assert "max_tiles_per_gaussian" not in str(err.value)
    # Dropping changed the image (it is not silently equal), and enough capacity fixes it.
    ref = render_reference(g, cam, CFG)
    assert max_diff(out.rgb, ref.rgb) > 1e-3
    ok = rasterize(g, cam, CFG)
    assert check_overflow(ok, CFG) is ok
    assert_close_to_reference(ok, ref)


def test_overflow_max_tiles_per_gaussian_reported():
    g, cam = _crowded_scene(with_big=True), axis_cam()
    out = rasterize(g, cam, OVF_CFG)
    assert int(out.overflow.gaussians_over_tile_capacity) == 1
    assert int(out.overflow.max_per_tile_seen) == 21
    with pytest.raises(RasterOverflowError, match="max_tiles_per_gaussian"):
        check_overflow(out, OVF_CFG)
    assert int(rasterize(g, cam, CFG).overflow.gaussians_over_tile_capacity) == 0


# K = 8 with M = 12 (every tile of the 4 x 3 grid): only max_per_tile can overflow.
STACK_CFG = RasterConfig(max_tiles_per_gaussian=12, max_per_tile=8, tile_batch=4, far=6.0,
                         background=BG)


def stacked_scene(opacity, n_big, with_small):
    """n_big wide Gaussians (250 px std, covering all 12 tiles) stacked on the axis at z = 1,
    1.05, ..., and optionally the 20 small ones of _crowded_scene in tile (0, 0) behind them."""
    rng = np.random.default_rng(7)
    scene = blank_scene()
    for i in range(n_big):
        _put(scene, 30 + i, (0.0, 0.0, 1.0 + 0.05 * i), np.log([5.0] * 3), opacity,
             rng.uniform(0, 1, 3), feature=rng.normal(size=F))
    if with_small:
        for i in range(20):
            u, v, z = rng.uniform(4, 12), rng.uniform(4, 12), rng.uniform(2, 3)
            _put(scene, i, ((u - 32.5) / 50 * z, (v - 24.5) / 50 * z, z), np.log([0.01] * 3),
                 0.5, rng.uniform(0, 1, 3), feature=rng.normal(size=F))
    return gaussians_of(scene)


def test_truncation_behind_opaque_layers_is_not_overflow():
    """Four opaque (0.98) layers cover the image; every pixel stops at the third (T: 1, ~0.03,
    ~1e-3, then <= 1e-4), so the 20 small Gaussians behind them in tile (0, 0) (24 listed > K = 8)
    are invisible: tile (0, 0) is truncated, yet nothing visible is lost."""
    g, cam = stacked_scene(0.98, 4, with_small=True), axis_cam()
    out = rasterize(g, cam, STACK_CFG)
    o = out.overflow
    assert int(o.tiles_truncated) == 1 and int(o.max_per_tile_seen) == 24
    assert int(o.tiles_over_capacity) == 0 and int(o.gaussians_over_tile_capacity) == 0
    assert check_overflow(out, STACK_CFG) is out
    ref = render_reference(g, cam, CFG)
    assert 1 - float(np.asarray(ref.alpha).min()) < 2e-3  # saturated everywhere
    assert_close_to_reference(out, ref)


def test_truncated_faint_layers_overflow():
    """Thirty faint (0.05) layers: T ~ 0.95^8 after K = 8 slots, so all 12 tiles lose visible
    Gaussians."""
    g, cam = stacked_scene(0.05, 30, with_small=False), axis_cam()
    out = rasterize(g, cam, STACK_CFG)
    o = out.overflow
    assert int(o.tiles_over_capacity) == 12 and int(o.tiles_truncated) == 12
    assert int(o.max_per_tile_seen) == 30
    with pytest.raises(RasterOverflowError, match="max_per_tile"):
        check_overflow(out, STACK_CFG)
    assert max_diff(out.alpha, render_reference(g, cam, CFG).alpha) > 0.1


# ------------------------------------------------------------------------------------------------
# per-tile lists
_tile_lists_jit = jax.jit(tile_lists, static_argnums=(2, 3, 4))


@pytest.mark.parametrize("packed", [True, False])
def test_tile_lists_front_to_back_ties_by_index(packed):
    """Both sorts (packed int32 keys; 2-key fallback) give each tile its entries by (depth,
    Gaussian index) -- depth ties (integer depths here) in index order -- truncated to K."""
    rng = np.random.default_rng(12)
    N, M, n_tiles, K = 64, 5, 7, 24
    tile_id = np.stack([rng.permutation(n_tiles)[:M] for _ in range(N)])  # distinct per row
    tile_id = np.where(rng.uniform(size=(N, M)) < 0.6, tile_id, n_tiles)
    depth = rng.integers(0, 4, N).astype(np.float32)
    depth[rng.uniform(size=N) < 0.1] = np.inf  # culled rows (they emit nothing)
    tile_id[np.isinf(depth)] = n_tiles
    gids, ok, counts = (np.asarray(a) for a in _tile_lists_jit(
        jnp.asarray(tile_id, jnp.int32), jnp.asarray(depth), n_tiles, K, packed))
    assert gids.shape == ok.shape == (n_tiles, K)
    truncated = 0
    for t in range(n_tiles):
        rows = [i for i in range(N) if t in tile_id[i]]
        expected = sorted(rows, key=lambda i: (depth[i], i))
        assert counts[t] == len(expected)
        assert gids[t][ok[t]].tolist() == expected[:K]
        assert (gids[t][~ok[t]] == 0).all() and ok[t].sum() == min(K, len(expected))
        truncated += len(expected) > K
    assert truncated > 0 and len(set(depth[np.isfinite(depth)])) < 5  # truncation and ties


def test_tile_lists_packed_key_must_fit_int32():
    with pytest.raises(ValueError, match="int32"):
        tile_lists(jnp.zeros((4, 1), jnp.int32), jnp.zeros(4), 2 ** 29, 1, True)


# ------------------------------------------------------------------------------------------------
# gradients
def loss_terms(render, g, cam, seed=0):
    """Scalar loss using every output channel with fixed random weights, as f(params, xi)."""
    rng = np.random.default_rng(seed)
    dt = g.means.dtype
    wr, wd, wa = (jnp.asarray(rng.normal(size=s), dt) for s in ((H, W, 3), (H, W), (H, W)))
    wf = jnp.asarray(rng.normal(size=(H, W, F)), dt)

    def loss(params, xi):
        out = render(g.replace(**params), cam.replace(T_cw=se3_perturb(cam.T_cw, xi)), CFG)
        return (jnp.sum(wr * out.rgb) + jnp.sum(wd * out.depth) + jnp.sum(wa * out.alpha)
                + jnp.sum(wf * out.features))
    return loss


def _near_alpha_threshold(g, cam):
    """Smallest |ln(255 alpha)| over visible Gaussian-pixel pairs (distance to the 1/255 skip)."""
    p = project(g, cam, CFG.near, CFG.far, CFG.eps2d)
    m, c, o = (np.asarray(a, np.float64) for a in (p.means2d, p.conics, p.opacities))
    vis = np.asarray(p.visible)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    dx, dy = m[vis, 0, None, None] - jj, m[vis, 1, None, None] - ii
    sig = 0.5 * (c[vis, 0, None, None] * dx * dx + c[vis, 2, None, None] * dy * dy) \
        + c[vis, 1, None, None] * dx * dy
    return float(np.abs(np.log(255.0 * o[vis, None, None]) - sig).min())


def _value_and_grad(render):
    """jit(value_and_grad) of the loss at (params, xi), with the scene and camera as arguments
    (one compile per renderer and dtype for the whole file)."""
    def loss(params, xi, g, cam):
        return loss_terms(render, g, cam)(params, xi)
    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))


_VG = {}


def _vg(render, g, cam, params=None, xi=None):
    key = (render, g.means.dtype)
    if key not in _VG:
        _VG[key] = _value_and_grad(render)
    params = g.params() if params is None else params
    xi = jnp.zeros(6, g.means.dtype) if xi is None else xi
    return _VG[key](params, xi, g, cam)


@pytest.mark.slow
def test_gradients_float64_match_reference_and_finite_differences():
    with jax.enable_x64(True):
        g, cam = gaussians_of(random_scene(6), jnp.float64), scene_cam(jnp.float64)
        # Central differences only make sense away from the 1/255 skip threshold; with
        # eps = 1e-8 a pair moves by < 1e-6 in ln(alpha), so require 1e-5 of margin.
        assert _near_alpha_threshold(g, cam) > 1e-5
        params, xi0 = g.params(), jnp.zeros(6, jnp.float64)
        _, gf = _vg(rasterize, g, cam)
        _, gr = _vg(render_reference, g, cam)

        def fast(p, xi):  # value only (reuses the compiled value_and_grad)
            return float(_vg(rasterize, g, cam, p, xi)[0])
        rng = np.random.default_rng(60)
        eps = 1e-8
        for name in PARAM_FIELDS + ("pose",):
            a = gf[1] if name == "pose" else gf[0][name]
            b = gr[1] if name == "pose" else gr[0][name]
            a, b = np.asarray(a), np.asarray(b)
            assert np.isfinite(a).all(), name
            scale = np.abs(b).max()
            assert scale > 1e-3, name  # the loss depends on this group
            assert np.abs(a - b).max() <= 1e-9 * scale, name
            v = rng.normal(size=a.shape)
            if name == "pose":
                fd = (fast(params, jnp.asarray(eps * v)) - fast(params, jnp.asarray(-eps * v))) / (2 * eps)
            else:
                plus = dict(params, **{name: params[name] + eps * v})
                minus = dict(params, **{name: params[name] - eps * v})
                fd = (fast(plus, xi0) - fast(minus, xi0)) / (2 * eps)
            an = float(np.sum(a * v))
            assert abs(fd - an) <= 1e-5 * max(abs(an), 1.0), (name, fd, an)


@pytest.mark.slow
def test_gradients_float32_match_float64():
    """The float32 gradient against the float64 one checked above (reference + differences)."""
    scene = random_scene(6)
    _, g32 = _vg(rasterize, gaussians_of(scene), scene_cam())
    with jax.enable_x64(True):
        _, g64 = _vg(rasterize, gaussians_of(scene, jnp.float64), scene_cam(jnp.float64))
        g64 = jax.tree_util.tree_map(np.asarray, g64)
    for a, b in zip(jax.tree_util.tree_leaves(g32), jax.tree_util.tree_leaves(g64)):
        a = np.asarray(a, np.float64)
        assert np.isfinite(a).all()
        assert np.abs(a - b).max() <= 1e-4 * np.abs(b).max()


@pytest.mark.parametrize("case", [pytest.param("all_invalid", marks=pytest.mark.slow), "all_behind_camera"])
def test_empty_scene_is_background_with_finite_gradients(case):
    scene = blank_scene()
    if case == "all_behind_camera":
        rng = np.random.default_rng(8)
        for i in range(NCAP):
            _put(scene, i, (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 0.0)),
                 np.log([0.3] * 3), 0.9, rng.uniform(0, 1, 3), T=T_SCENE,
                 quat=rng.normal(size=4))
    g, cam = gaussians_of(scene), scene_cam()
    for render in (rasterize, render_reference):
        out = render(g, cam, CFG)
        assert (np.asarray(out.rgb) == np.array(BG, np.float32)).all()
        assert (np.asarray(out.alpha) == 0).all() and (np.asarray(out.depth) == 0).all()
        assert (np.asarray(out.features) == 0).all()
    _, grads = _vg(rasterize, g, cam)
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.isfinite(np.asarray(leaf)).all()
        assert (np.asarray(leaf) == 0).all()


def test_degenerate_scales_are_finite():
    """Zero-ish scales (exp(-80)^2 underflows to 0 in float32) and flat discs: eps2d keeps
    Sigma_2 invertible; images and gradients stay finite and equal to the reference."""
    scene = random_scene(9)
    scene["log_scales"][3:40] = -30.0
    scene["log_scales"][40:60] = -80.0
    scene["log_scales"][60:80, 0] = -80.0
    g, cam = gaussians_of(scene), scene_cam()
    p = project(g, cam, CFG.near, CFG.far, CFG.eps2d)
    assert np.isfinite(np.asarray(p.conics)).all()
    assert np.asarray(p.visible)[40:60].any()
    assert np.asarray(p.conics)[40:60, 0].max() <= 1 / 0.3 + 1e-4  # Sigma_2 >= eps2d I
    assert stop_rule_margin(g, cam) > STOP_MARGIN  # [0.077]
    out, ref = rasterize(g, cam, CFG), render_reference(g, cam, CFG)
    for x in (out.rgb, out.depth, out.alpha, out.features):
        assert np.isfinite(np.asarray(x)).all()
    assert_close_to_reference(out, ref)
    value, grads = _vg(rasterize, g, cam)
    assert np.isfinite(float(value))
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.isfinite(np.asarray(leaf)).all()


# ------------------------------------------------------------------------------------------------
# configuration
@pytest.mark.parametrize("kwargs, field", [
    (dict(max_per_tile=0), "max_per_tile"),
    (dict(max_tiles_per_gaussian=-1), "max_tiles_per_gaussian"),
    (dict(tile_size=16.0), "tile_size"),
    (dict(tile_batch=0), "tile_batch"),
    (dict(near=0.0), "near"),
    (dict(eps2d=0.0), "eps2d"),
    (dict(background=(0.0, 1.0)), "background"),
])
def test_bad_config_raises(kwargs, field):
    with pytest.raises(ValueError, match=field):
        RasterConfig(**kwargs)
