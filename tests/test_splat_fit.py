"""Semantic splat fitting (jaxemg.splat.init / losses / decoder / fit, jaxemg.features).

Fast paths against slow references: mask pooling vs a plain loop, SSIM vs a plain-loop window
sum (both paddings), the hashed-grid kNN vs exact brute force. Init on synthetic views (no
OpenGL): count = capacity, padding invalid, the confidence filter, colours from pixels, scales
= exact kNN rule. Bad inputs raise ValueError naming the field. A tiny fit on rendered views
(48 x 32, 4 views, 300 Gaussians, 50 steps; skipped without OpenGL) must lower the loss, raise
held-out PSNR by >= 1.5 dB over the init (measured +2.0: 21.3 -> 23.3 dB) and the held-out CLIP
cosine from ~0 to >= 0.8 (measured 0.96); densify mode (RGB only) keeps every shape and changes
the valid count.
"""
from __future__ import annotations

import dataclasses
import os
from unittest import mock

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxemg import views as V  # noqa: E402
from jaxemg.features.oracle import OracleConfig, OracleFeatures, text_embedding  # noqa: E402
from jaxemg.features.pooling import mask_average_pool, mask_average_pool_reference  # noqa: E402
from jaxemg.features.types import FeatureMaps, FeatureSource  # noqa: E402
from jaxemg.precision import record_matmuls  # noqa: E402
from jaxemg.splat import decoder as D  # noqa: E402
from jaxemg.splat import fit as F  # noqa: E402
from jaxemg.splat import fit_metrics as FM  # noqa: E402
from jaxemg.splat import losses as L  # noqa: E402
from jaxemg.splat import init as init_mod  # noqa: E402
from jaxemg.splat.init import EXACT_KNN_MAX, InitConfig, init_from_views, knn_exact, knn_grid, knn_scales  # noqa: E402
from jaxemg.splat.rasterize import RasterConfig, RasterOverflowError  # noqa: E402

# ----------------------------------------------------------------------------- references


def test_mask_pooling_matches_plain_loop():
    rng = np.random.default_rng(0)
    f = rng.standard_normal((2, 6, 7, 5)).astype(np.float32)
    m = rng.integers(-1, 4, (2, 6, 7)).astype(np.int32)
    m[1][m[1] == 2] = 3  # an id missing in one view
    got = np.asarray(mask_average_pool(f, m))
    ref = mask_average_pool_reference(f, m)
    np.testing.assert_allclose(got, ref, atol=1e-6)
    assert np.all(got[m < 0] == 0)
    # every pixel of one mask carries the same vector, the mean of the mask
    sel = m[0] == 1
    np.testing.assert_allclose(got[0][sel], np.broadcast_to(f[0][sel].mean(0), got[0][sel].shape), atol=1e-6)


@pytest.mark.parametrize("padding", ["valid", "same"])
@pytest.mark.slow
def test_ssim_matches_plain_loop(padding):
    rng = np.random.default_rng(1)
    x = rng.uniform(size=(14, 17, 3)).astype(np.float32)
    y = np.clip(x + 0.2 * rng.standard_normal(x.shape), 0, 1).astype(np.float32)
    got = float(L.ssim(jnp.asarray(x), jnp.asarray(y), padding))
    ref = L.ssim_reference(x, y, padding)
    assert abs(got - ref) < 1e-5, (got, ref)
    assert 0.05 < ref < 0.95  # a non-trivial value
    np.testing.assert_allclose(float(L.ssim(jnp.asarray(x), jnp.asarray(x), padding)), 1.0, atol=1e-6)
    batch = L.ssim(jnp.stack([x, x]), jnp.stack([y, x]), padding)
    np.testing.assert_allclose(np.asarray(batch), [got, 1.0], atol=1e-6)
    loss, parts = L.photometric_loss(jnp.asarray(y), jnp.asarray(x), 0.2, padding)
    np.testing.assert_allclose(float(loss), 0.8 * np.abs(x - y).mean() + 0.2 * (1 - ref), atol=1e-5)


def test_psnr_and_cosine_loss():
    x = jnp.zeros((4, 5, 3))
    assert abs(float(L.psnr(x + 0.1, x)) - 20.0) < 1e-4
    a = jnp.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    b = jnp.array([[2.0, 0.0], [1.0, 0.0], [5.0, 5.0]])
    np.testing.assert_allclose(float(L.cosine_loss(a, b)), 1.0 / 3.0, atol=1e-6)
    np.testing.assert_allclose(float(L.cosine_loss(a, b, jnp.array([True, False, True]))), 0.0, atol=1e-6)


def test_masked_psnr_matches_numpy():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 1, (2, 2, 5, 6, 3)).astype(np.float32)
    m = rng.uniform(size=(2, 5, 6)) < 0.4
    m[1] = False
    got = np.asarray(L.masked_psnr(jnp.asarray(x), jnp.asarray(y), jnp.asarray(m)))
    want0 = -10 * np.log10(np.mean((x[0][m[0]] - y[0][m[0]]) ** 2))
    np.testing.assert_allclose(got[0], want0, rtol=1e-5)
    assert np.isnan(got[1])
    full = np.ones((2, 5, 6), bool)
    np.testing.assert_allclose(np.asarray(L.masked_psnr(jnp.asarray(x), jnp.asarray(y), jnp.asarray(full))),
                               np.asarray(L.psnr(jnp.asarray(x), jnp.asarray(y))), rtol=1e-5)


def _cloud(rng, n_plane=300, n_ball=120):
    """A table-like plane, a ball above it and a far sparse cluster (needs the coarse level)."""
    plane = np.c_[rng.uniform(0, 0.4, n_plane), rng.uniform(0, 0.3, n_plane), np.zeros(n_plane)]
    d = rng.standard_normal((n_ball, 3))
    ball = 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0.2, 0.15, 0.08]
    far = rng.uniform(0, 0.5, (12, 3)) + [2.0, 0.0, 0.0]
    return np.concatenate([plane, ball, far]).astype(np.float32)


@pytest.mark.slow
def test_knn_grid_matches_exact():
    p = _cloud(np.random.default_rng(2))
    d_ex, _ = knn_exact(p, 3)
    d, idx, st = knn_grid(jnp.asarray(p), 3)
    np.testing.assert_allclose(np.asarray(d), d_ex, rtol=1e-4, atol=1e-6)
    assert int(st.approximate) == 0 and int(st.fine_unresolved) >= 12  # the far cluster needs coarse cells
    idx = np.asarray(idx)
    assert np.all(idx != np.arange(len(p))[:, None])  # never itself
    np.testing.assert_allclose(np.linalg.norm(p[idx] - p[:, None], axis=-1), np.asarray(d), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(knn_scales(p, 3, "grid"), knn_scales(p, 3, "exact"), rtol=1e-4, atol=1e-6)
    # "auto" (InitConfig's default): the exact numpy kNN up to EXACT_KNN_MAX points, else the grid
    assert len(p) <= EXACT_KNN_MAX
    np.testing.assert_array_equal(knn_scales(p, 3, "auto"), knn_scales(p, 3, "exact"))
    with mock.patch.object(init_mod, "EXACT_KNN_MAX", len(p) - 1):
        np.testing.assert_array_equal(knn_scales(p, 3, "auto"), knn_scales(p, 3, "grid"))
    with pytest.raises(ValueError, match="knn_method"):
        knn_scales(p, 3, "kd")
    # one level, a too-small bucket read limit and a small fallback: truncation is reported,
    # the brute force resolves what it can, the rest is flagged approximate (upper bounds)
    d2, _, st2 = knn_grid(jnp.asarray(p), 3, max_per_cell=1, levels=1, fallback=16)
    assert int(st2.truncated_buckets) > 0 and int(st2.brute_forced) == 16 and int(st2.approximate) > 0
    assert np.all(np.asarray(d2) >= d_ex - 1e-6)  # candidates found are real points: upper bounds


# ----------------------------------------------------------------------------- init


def _synthetic_views(V_=2, H=8, W=10, seed=0):
    """Views of the plane z = 0 from above; column 0 has conf 3 (below a threshold of 5) and
    depth z = 1.5 (so its points are identifiable); pixel (0, 1) has conf 0."""
    rng = np.random.default_rng(seed)
    K = np.stack([V.intrinsics_from_fov(60.0, W, H)] * V_)
    T = np.stack([V.look_at([0.1 * v, 0.0, 1.0], [0.1 * v, 0.01, 0.0]) for v in range(V_)]).astype(np.float32)
    depth = np.ones((V_, H, W), np.float32)
    depth[:, :, 0] = 1.5
    conf = np.full((V_, H, W), 100.0, np.float32)
    conf[:, :, 0] = 3.0
    conf[:, 0, 1] = 0.0
    images = rng.uniform(size=(V_, H, W, 3)).astype(np.float32)
    return V.Views(images=images, K=K.astype(np.float32), T_cw=T, depth=depth,
                   points=V.unproject(depth, K, T), conf=conf).validate()


def test_init_count_padding_colours_and_conf_filter():
    views = _synthetic_views()
    pts = np.asarray(views.points).reshape(-1, 3)
    cols = np.asarray(views.images).reshape(-1, 3)
    conf = np.asarray(views.conf).reshape(-1)
    n_ok = int(np.sum(conf >= 5.0))
    g = init_from_views(views, 300, InitConfig(conf_threshold=5.0, knn_method="exact"))
    valid = np.asarray(g.valid)
    assert g.num == 300 and valid.sum() == n_ok and not valid[n_ok:].any()
    means = np.asarray(g.means)[valid]
    # every valid row is a confident pixel's point, carrying that pixel's colour
    d = np.linalg.norm(means[:, None] - pts[None], axis=-1)
    j = np.argmin(d, axis=1)
    assert np.all(d[np.arange(len(j)), j] < 1e-6)
    assert np.all(conf[j] >= 5.0)
    np.testing.assert_allclose(np.asarray(g.colors)[valid], cols[j], atol=1e-6)
    assert np.all(np.asarray(g.opacity())[valid] == pytest.approx(0.1, abs=1e-6))
    np.testing.assert_array_equal(np.asarray(g.quats)[valid], np.tile([1.0, 0, 0, 0], (n_ok, 1)))
    assert np.all(np.asarray(g.features) == 0) and g.num_features == 16
    # scales: isotropic sqrt(mean squared distance to the 3 nearest kept points)
    s = np.exp(np.asarray(g.log_scales)[valid])
    np.testing.assert_allclose(s, np.repeat(knn_scales(means, 3, "exact")[:, None], 3, 1), rtol=1e-5)
    # without the threshold, conf > 0 pixels (all but pixel (0, 1)) are kept
    g2 = init_from_views(views, 300, InitConfig(knn_method="exact"))
    assert int(g2.num_valid) == int(np.sum(conf > 0))


def test_init_subsample_is_seeded_and_exact_capacity():
    views = _synthetic_views()
    cfg = InitConfig(seed=3, knn_method="exact", scale_multiplier=0.5)
    a = init_from_views(views, 50, cfg)
    b = init_from_views(views, 50, cfg)
    c = init_from_views(views, 50, dataclasses.replace(cfg, seed=4))
    assert int(a.num_valid) == 50 and a.num == 50
    np.testing.assert_array_equal(np.asarray(a.means), np.asarray(b.means))
    assert not np.array_equal(np.asarray(a.means), np.asarray(c.means))
    s = np.exp(np.asarray(a.log_scales[:, 0]))
    np.testing.assert_allclose(s, 0.5 * knn_scales(np.asarray(a.means), 3, "exact"), rtol=1e-5)


def test_bad_inputs_raise_value_errors_naming_the_problem():
    views = _synthetic_views()
    with pytest.raises(ValueError, match="points"):
        init_from_views(views.replace(points=None), 10)
    with pytest.raises(ValueError, match="conf"):
        init_from_views(views.replace(conf=np.asarray(views.conf)[:, :4]), 10)
    nan_pts = np.asarray(views.points).copy()
    nan_pts[0, 3, 3] = np.nan
    with pytest.raises(ValueError, match="points"):
        init_from_views(views.replace(points=nan_pts), 10)
    with pytest.raises(ValueError, match="capacity"):
        init_from_views(views, 0)
    with pytest.raises(ValueError, match="confidence"):
        init_from_views(views, 10, InitConfig(conf_threshold=1e6))
    cfg = F.FitConfig(iterations=2, capacity=10)
    with pytest.raises(ValueError, match="points"):
        F.fit(views.replace(points=None), cfg)
    with pytest.raises(ValueError, match="conf"):
        F.fit(views.replace(conf=None), cfg)
    nan_img = np.asarray(views.images).copy()
    nan_img[1, 2, 2, 0] = np.nan
    with pytest.raises(ValueError, match="images"):
        F.fit(views.replace(images=nan_img), cfg)
    with pytest.raises(ValueError, match="depth"):
        F.fit(views.replace(depth=np.asarray(views.depth)[:, :, :5]), cfg)
    good = FeatureMaps(clip=np.zeros((2, 4, 5, 8), np.float32), dino=np.zeros((2, 4, 5, 3), np.float32),
                       masks=np.zeros((2, 4, 5), np.int32))
    with pytest.raises(ValueError, match="features.clip"):
        F.fit(views, cfg, good.replace(clip=good.clip[:1]))
    with pytest.raises(ValueError, match="features.dino"):
        F.fit(views, cfg, good.replace(dino=good.dino[:, :3]))
    bad = np.array(good.clip)
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        F.fit(views, cfg, good.replace(clip=bad))
    with pytest.raises(ValueError, match="masks"):
        F.fit(views, cfg, good.replace(masks=good.masks.astype(np.int64)))
    with pytest.raises(ValueError, match="mode"):
        F.fit(views, dataclasses.replace(cfg, mode="grow"))
    with pytest.raises(ValueError, match="views_per_iteration"):
        F.fit(views, dataclasses.replace(cfg, views_per_iteration=3))
    with pytest.raises(ValueError, match="OracleFeatures"):
        OracleFeatures().extract(np.asarray(views.images))


def test_overflow_report_names_the_raster_field():
    rep = {"tiles_over_capacity": [0, 3], "max_per_tile_seen": [10, 70], "gaussians_over_tile_capacity": [0, 0],
           "ok": False}
    with pytest.raises(RasterOverflowError, match="max_per_tile"):
        FM.check_overflow_report(rep, RasterConfig(max_per_tile=64), "raise", "fit")
    with pytest.warns(RuntimeWarning, match="max_per_tile"):
        FM.check_overflow_report(rep, RasterConfig(max_per_tile=64), "warn", "fit")
    rep2 = dict(rep, tiles_over_capacity=[0, 0], gaussians_over_tile_capacity=[2, 0])
    with pytest.raises(RasterOverflowError, match="max_tiles_per_gaussian"):
        FM.check_overflow_report(rep2, RasterConfig(), "raise", "fit")
    FM.check_overflow_report(dict(rep, ok=True), RasterConfig(), "raise", "fit")  # nothing dropped: no error


@pytest.mark.slow
def test_decoder_shapes_and_per_gaussian_decode():
    p = D.init_decoder(jax.random.PRNGKey(0), 4, 6, 3, hidden=8)
    c, d = D.decode(p, jnp.zeros((2, 5, 7, 4)))
    assert c.shape == (2, 5, 7, 6) and d.shape == (2, 5, 7, 3)
    assert D.decoder_dims(p) == (4, 8, 6, 3)
    # the zero latent still reaches the hidden layer (non-zero biases): gradients flow to it
    g = jax.grad(lambda z: jnp.sum(D.decode(p, z)[0] ** 2))(jnp.zeros((4,)))
    assert float(jnp.max(jnp.abs(g))) > 0


# ----------------------------------------------------------------------------- oracle


def test_oracle_features_from_segmentation():
    views = _synthetic_views(H=28, W=42)
    masks = np.zeros((2, 28, 42), np.int32)
    masks[:, 5:20, 10:30] = 1
    masks[:, 0:3, :] = -1
    views = views.replace(masks=masks, class_ids=np.array([0, 3], np.int32),
                          class_names=("background", "banana", "bottle", "bowl"))
    orc = OracleFeatures(OracleConfig(clip_dim=16, dino_dim=8, patch=7, map_width=21, floor_z=None))
    assert isinstance(orc, FeatureSource)
    fm = orc.extract(views)
    assert fm.clip.shape == (2, 14, 21, 16) and fm.dino.shape == (2, 14, 21, 8) and fm.masks.shape == (2, 14, 21)
    pooled = np.asarray(mask_average_pool(fm.clip, fm.masks))
    bowl = text_embedding("bowl", 16)
    inside = fm.masks == 1
    # coarse 4 x 6 patch grid: the object's pooled CLIP is blurred with the table's, yet closest
    # to its own class's text embedding
    names = ["bowl", "table", "floor", "banana", "bottle"]
    emb = np.stack([text_embedding(n, 16) for n in names])
    cos = pooled[inside] @ emb.T / np.linalg.norm(pooled[inside], axis=-1, keepdims=True)
    assert np.all(np.argmax(cos, axis=1) == 0) and np.all(cos[:, 0] > 0.5)
    assert np.all(fm.masks[:, 0] == -1)  # no surface -> in no mask
    # at one pixel per patch the pooled vector is the class embedding itself
    fine = OracleFeatures(OracleConfig(clip_dim=16, dino_dim=8, patch=1, map_width=None, floor_z=None)).extract(views)
    pf = np.asarray(mask_average_pool(fine.clip, fine.masks))
    np.testing.assert_allclose(pf[fine.masks == 1], np.broadcast_to(bowl, pf[fine.masks == 1].shape), atol=1e-5)
    assert fine.clip.shape[1:3] == (28, 42)
    np.testing.assert_allclose(np.linalg.norm(bowl), 1.0, atol=1e-6)
    np.testing.assert_array_equal(text_embedding("bowl", 16), bowl)  # fixed per class name
    assert abs(float(text_embedding("bottle", 16) @ bowl)) < 0.9


# ----------------------------------------------------------------------------- fit (rendered views)

W, H = 48, 32
CAP = 300
RASTER = RasterConfig(max_per_tile=256, max_tiles_per_gaussian=6, tile_batch=6, remat=False)  # seen: <= 200
INIT = InitConfig(opacity=0.5, scale_multiplier=0.7, knn_method="exact")  # FitConfig's, exact kNN (no compile)


@pytest.fixture(scope="module")
def scene_views(gl):
    from jaxemg.sim import render as R
    from jaxemg.sim import scenes as S
    scene = S.make_tabletop_scene(0, S.SceneConfig(num_distractors=3))
    fit_poses = R.wrist_camera_poses(scene.target_pos, 4)
    held = R.wrist_camera_poses(scene.target_pos, 2, distance=0.4, azimuth_deg=225.0, azimuth_span_deg=180.0)
    with R.ViewRenderer(scene, W, H) as r:
        vf, vh = r.render(fit_poses), r.render(held)
    orc = OracleFeatures(OracleConfig(clip_dim=32, dino_dim=16, map_width=24))
    return vf, vh, orc.extract(vf), orc.extract(vh)


@pytest.mark.slow
def test_tiny_fit_improves_heldout_psnr_and_features(scene_views):
    vf, vh, ff, fh = scene_views
    cfg = F.FitConfig(iterations=50, capacity=CAP, raster=RASTER, latent_dim=8, decoder_hidden=32, init=INIT)
    res = F.fit(vf, cfg, ff)
    h = res.history
    assert h["total"].shape == (50,) and np.all(np.isfinite(h["total"]))
    assert h["total"][-5:].mean() < 0.6 * h["total"][:5].mean()
    assert h["clip"][-5:].mean() < 0.3 * h["clip"][:5].mean()
    assert res.overflow["ok"] and res.gaussians.num == CAP and int(res.gaussians.num_valid) == CAP
    g0 = init_from_views(vf, CAP, dataclasses.replace(cfg.init, num_features=8))
    dec0 = D.init_decoder(jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1), 8, 32, 16, 32)  # fit's init
    e0 = FM.evaluate_views(g0, dec0, vh, fh, cfg, F.mean_colour(vf.images))
    e1 = FM.evaluate_views(res.gaussians, res.decoder, vh, fh, cfg, res.background, seen=V.coverage(vh, vf))
    assert e1["psnr_mean"] > e0["psnr_mean"] + 1.5, (e0["psnr"], e1["psnr"])  # measured +2.0 dB
    assert 0.3 < e1["seen_fraction_mean"] <= 1.0
    assert e1["psnr_seen_mean"] > e1["psnr_mean"] - 0.5   # the unseen periphery is the harder part
    assert abs(e0["clip_cos_mean"]) < 0.5  # the zero latent decodes to one constant vector
    assert e1["clip_cos_mean"] > 0.8, e1["clip_cos"]
    assert set(res.timings) >= {"init", "compile", "optimize", "final_render", "total"}


@pytest.mark.slow
def test_densify_keeps_shapes_and_changes_valid_count(scene_views):
    vf = scene_views[0]  # RGB only, no depth term: a smaller graph to compile
    cfg = F.FitConfig(iterations=16, capacity=CAP, raster=RASTER, latent_dim=8, init=INIT, depth_weight=0.0,
                      mode="densify", densify_from=4, densify_every=4, densify_until=14,
                      densify_grad_threshold=1e-5, prune_opacity=0.09, views_per_iteration=2)
    with record_matmuls() as dots:  # the fit loop's matmuls (its only trace: a config of its own)
        res = F.fit(vf, cfg)
    assert dots and not [d for d, full in dots if not full], sorted({d.where for d, full in dots if not full})
    assert res.decoder is None and "clip" not in res.history
    g = res.gaussians
    assert g.means.shape == (CAP, 3) and g.features.shape == (CAP, 8) and g.valid.shape == (CAP,)
    nv = res.history["num_valid"]
    assert nv[0] == CAP // 2  # densify_init_fraction = 0.5
    assert len(np.unique(nv)) > 1 and int(g.num_valid) != CAP // 2
    assert res.history["num_cloned"].sum() + res.history["num_split"].sum() > 0
    assert np.all(np.isfinite(np.asarray(g.means))) and np.all(np.isfinite(res.history["total"]))
    # rows that became valid hold finite parameters from their source rows
    assert np.all(np.isfinite(np.asarray(g.log_scales)[np.asarray(g.valid)]))


@pytest.mark.slow
def test_background_mean_stays_fixed_and_learn_moves(scene_views):
    vf = scene_views[0]  # RGB only, no depth term: a small graph
    base = dict(iterations=12, capacity=CAP, raster=RASTER, latent_dim=8, init=INIT, depth_weight=0.0)
    assert F.FitConfig().background == "mean"   # the default (docs/results.md: +0.9-1.1 dB held out)
    mean = F.mean_colour(vf.images)
    np.testing.assert_allclose(mean, np.asarray(vf.images, np.float64).mean(axis=(0, 1, 2)))   # per channel
    fixed = F.fit(vf, F.FitConfig(background="mean", **base))
    np.testing.assert_allclose(fixed.background, mean, atol=1e-6)   # composited, never optimised
    learned = F.fit(vf, F.FitConfig(background="learn", **base))
    assert np.abs(learned.background - mean).max() > 1e-3            # moved from its initial value
    assert np.all((learned.background >= 0) & (learned.background <= 1))
    with pytest.raises(ValueError, match="background"):
        F.FitConfig(background="black").validate()


def test_oracle_photo_display_fools_clip_not_dino():
    views = _synthetic_views(H=28, W=42)
    masks = np.zeros((2, 28, 42), np.int32)
    masks[:, 5:20, 10:30] = 1
    views = views.replace(masks=masks, class_ids=np.array([0, 1], np.int32), class_names=("background", "photo"))
    plain = OracleFeatures(OracleConfig(clip_dim=64, dino_dim=8, patch=7, map_width=None, floor_z=None))
    fooled = OracleFeatures(OracleConfig(clip_dim=64, dino_dim=8, patch=7, map_width=None, floor_z=None,
                                         photo_depicts="banana"))
    cp, dp = plain.segment_vectors(views)
    cf, df = fooled.segment_vectors(views)
    e = text_embedding("banana", 64)
    assert abs(float(cp[1] @ e)) < 0.4 and float(cf[1] @ e) > 0.95
    np.testing.assert_allclose(np.linalg.norm(cf[1]), 1.0, rtol=1e-5)
    np.testing.assert_array_equal(dp, df)               # DINO still sees "photo"
    np.testing.assert_array_equal(cp[0], cf[0])         # other segments unchanged
    with pytest.raises(ValueError, match="photo_weight"):
        OracleConfig(photo_weight=1.5).validate()
