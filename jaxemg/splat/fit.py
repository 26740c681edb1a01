"""Fitting semantic Gaussians to a few calibrated views: RGB + CLIP + DINO distillation.

``fit(views, config, features) -> FitResult``:

1. Init (jaxemg.splat.init): confident points -> ``config.capacity`` Gaussians with a
   ``config.latent_dim`` latent (zeros); a decoder (jaxemg.splat.decoder) latent -> CLIP / DINO.
2. Targets: CLIP = mask-average-pooled ``features.clip`` (jaxemg.features.pooling, the paper's
   refinement), DINO = ``features.dino``; both L2-normalised, at the feature-map resolution
   (h, w) of ``features`` (or ``config.feature_map_size``). Loss pixels: CLIP where
   ``masks >= 0`` (pooled vector non-zero), DINO where the DINO vector is non-zero.
3. One jitted ``lax.scan`` over ``config.iterations``. Each iteration renders all V views (or a
   seeded random subset of ``views_per_iteration``) with ``vmap`` over cameras of the tiled
   rasterizer, in ONE pass for RGB and the latent (channels are concatenated inside the
   rasterizer) at the image resolution. The rendered latent and alpha are area-averaged to
   (h, w), the latent is divided by the pooled alpha (``normalize_latent``: a pixel decodes
   like its Gaussians do one by one), decoded by the MLP, and compared by cosine:

       L = mean_v [(1 - l) L1 + l (1 - SSIM)]                       (l = lambda_ssim = 0.2)
         + feature_weight * (clip_weight * mean(1 - cos(C_hat, C_pooled))
                             + dino_weight * mean(1 - cos(D_hat, D)))

   (the paper's L_feat with lambda_D = dino_weight / clip_weight = 0.1; means over loss pixels
   instead of sums), plus optionally depth_weight * mean(|z_hat - z| / z) against the views'
   depth. Adam per parameter group (optax.multi_transform); the means' step is
   additionally multiplied by the scene extent (Inria's spatial_lr_scale), and decays
   exponentially from lr_means to lr_means_final. Colours are clipped to [0, 1] after each
   step.
4. Mode "densify" (optional, fixed capacity, static shapes): init fills
   ``densify_init_fraction`` of the rows; every ``densify_every`` iterations in
   [densify_from, densify_until) Gaussians whose mean screen-space gradient (NDC units, as
   Inria/gsplat: per view |dL/d mean2d| * (W/2, H/2) * views, averaged over the iterations a
   Gaussian was seen) exceeds ``densify_grad_threshold`` are cloned (max scale <=
   ``densify_percent_dense`` * extent) or split (two samples from the Gaussian, scales / 1.6)
   into invalid rows, highest gradient first, as many as there are free rows; the Adam moments
   of touched rows are reset; then rows with opacity < ``prune_opacity`` become invalid.
   Screen gradients come from a zero per-view offset of the means (dL/d offset_v is view v's
   gradient); dL/du = (R_v g)_x z / fx exactly up to the EWA Jacobian's dependence on the mean.
5. Final check: all views rendered with the result; their overflow is stored in
   ``FitResult.overflow`` and, with ``overflow="raise"`` (default), any dropped Gaussian raises
   RasterOverflowError naming the RasterConfig field to raise.

Features are rendered in the same pass as RGB at full resolution, not in a second
low-resolution pass (why: docs/decisions.md, "Splat fit: features in the RGB pass").

Where each part lives: settings (fit_config.py), feature targets and the latent decode
(feature_targets.py), rendering V views (multiview.py), the optimisation loop (fit_loop.py),
densification (densify.py), held-out metrics and overflow reports (fit_metrics.py); this module
prepares the inputs and runs them (:func:`fit`).
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.features.types import FeatureMaps
from jaxemg.splat import decoder as dec_mod
from jaxemg.splat.feature_targets import prepare_targets
from jaxemg.splat.fit_config import FitConfig, raster_for_size  # noqa: F401 (re-exported: the fit's API)
from jaxemg.splat.fit_loop import compiled_loop
from jaxemg.splat.fit_metrics import check_overflow_report, overflow_report
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.init import init_from_views
from jaxemg.splat.multiview import render_all

__all__ = ("fit", "FitConfig", "FitResult", "raster_for_size", "scene_extent", "mean_colour")


@dataclasses.dataclass
class FitResult:
    """Output of :func:`fit`.

    Fields:
      gaussians: fitted Gaussians (capacity rows, ``valid`` mask).
      decoder: decoder params (None when fitted without features).
      background: (3,) RGB composited behind the Gaussians (pass it to evaluate_views).
      history: per-iteration arrays (iterations,): total, rgb, l1, ssim, psnr (training views
        rendered that step), depth (with depth_weight > 0), clip, dino (feature cosine losses),
        feature (their weighted sum),
        overflow_tiles (tiles over max_per_tile, summed over the views of the step),
        max_per_tile_seen, num_valid, and for "densify": num_cloned, num_split, num_pruned
        (non-zero on densify steps).
      overflow: final render of every training view: per-view lists tiles_over_capacity,
        max_per_tile_seen, gaussians_over_tile_capacity, tiles_truncated; "ok" (nothing dropped) and
        "training_max_tiles_over" (largest per-step count during the fit).
      timings: seconds: init (points, kNN, targets), compile (0 if the loop was cached),
        optimize (the scan, after compile, block_until_ready), final_render, total.
      extent: scene extent used for the means' lr (m).
      config: the FitConfig.
    """

    gaussians: Gaussians
    decoder: dict | None
    background: np.ndarray
    history: dict[str, np.ndarray]
    overflow: dict[str, Any]
    timings: dict[str, float]
    extent: float
    config: FitConfig


def scene_extent(T_cw) -> float:
    """Inria's cameras_extent: 1.1 x the largest distance of a camera centre from their mean
    (m); a single camera (or coincident ones) gives 1.0."""
    T = np.asarray(T_cw, np.float64)
    R, t = T[:, :3, :3], T[:, :3, 3]
    centres = -np.einsum("vji,vj->vi", R, t)
    r = float(np.max(np.linalg.norm(centres - centres.mean(0), axis=1)))
    return 1.1 * r if r > 1e-6 else 1.0


def mean_colour(images) -> np.ndarray:
    """(3,) mean RGB of images (V,H,W,3): the fit's initial background colour."""
    return np.asarray(images, np.float64).reshape(-1, 3).mean(0)


def _validate_inputs(views, features, cfg: FitConfig):
    for name in ("points", "conf", "depth", "images", "K", "T_cw"):
        if getattr(views, name, None) is None:
            raise ValueError(f"views.{name}: missing (fit needs images, K, T_cw, depth, points and conf; "
                             "e.g. from VGGT via jaxemg.views.load_vggt_npz or jaxemg.sim.render)")
    views.validate()
    V = views.num_views
    cfg.validate(V)
    if features is not None:
        if not isinstance(features, FeatureMaps):
            raise ValueError(f"features: expected FeatureMaps or None, got {type(features).__name__}")
        features.validate(V)
    return V


def fit(views, config: FitConfig = FitConfig(), features: FeatureMaps | None = None) -> FitResult:
    """Fits Gaussians (and the feature decoder) to ``views`` (module docstring).

    Args:
      views: :class:`jaxemg.views.Views` (images, K, T_cw, depth, points, conf).
      config: FitConfig.
      features: FeatureMaps of the same V views (CLIP, DINO, masks), or None for an RGB-only fit
        (no decoder; the latent stays at its init).
    Returns:
      FitResult.
    Raises:
      ValueError naming the problem (missing points/conf, wrong shapes, NaN, bad config);
      RasterOverflowError if the final render dropped Gaussians and config.overflow == "raise".
    """
    t_start = time.perf_counter()
    V = _validate_inputs(views, features, config)
    cfg = config
    H, W = views.height, views.width
    init_cfg = dataclasses.replace(cfg.init, num_features=cfg.latent_dim)
    if cfg.mode == "densify":
        cap = max(1, int(cfg.capacity * cfg.densify_init_fraction))
        init_cfg = dataclasses.replace(init_cfg, max_points=min(cap, init_cfg.max_points or cap))
    g0 = init_from_views(views, cfg.capacity, init_cfg)
    extent = scene_extent(views.T_cw)
    data = {"images": jnp.asarray(views.images, jnp.float32), "K": jnp.asarray(views.K, jnp.float32),
            "T_cw": jnp.asarray(views.T_cw, jnp.float32), "extent": jnp.float32(extent),
            "key": jax.random.PRNGKey(cfg.seed)}
    if cfg.depth_weight > 0:
        conf = np.asarray(views.conf)
        z = np.asarray(views.depth, np.float32)
        data["depth"] = jnp.asarray(z)
        data["depth_mask"] = jnp.asarray((conf > 0) & (z > 0) & (conf >= cfg.init.conf_threshold))
    fmap = None
    decoder = None
    if features is not None:
        tg = prepare_targets(features, V, cfg.feature_map_size)
        fmap = tuple(int(x) for x in tg["clip"].shape[1:3])
        data.update({k: jnp.asarray(v) for k, v in tg.items()})
        decoder = dec_mod.init_decoder(jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1), cfg.latent_dim,
                                       int(tg["clip"].shape[-1]), int(tg["dino"].shape[-1]), cfg.decoder_hidden)
    if isinstance(cfg.background, str):
        bg0 = mean_colour(views.images)
    else:
        bg0 = np.asarray(cfg.background, np.float64)
    aux = {"decoder": decoder, "background": jnp.asarray(bg0, jnp.float32)}
    jax.block_until_ready(data)
    t_init = time.perf_counter() - t_start

    args = (g0.params(), g0.valid, aux, data)
    exe, t_compile = compiled_loop(cfg, W, H, fmap, V, args)
    t0 = time.perf_counter()
    params, valid, aux, hist = jax.block_until_ready(exe(*args))
    t_opt = time.perf_counter() - t0
    decoder, background = aux["decoder"], np.asarray(aux["background"])

    g = Gaussians(valid=valid, **params)
    t0 = time.perf_counter()
    out = jax.block_until_ready(render_all(g, views.K, views.T_cw, W, H, cfg.raster))
    t_final = time.perf_counter() - t0
    history = {k: np.asarray(v) for k, v in hist.items()}
    rep = overflow_report(out.overflow)
    rep["training_max_tiles_over"] = int(np.max(history["overflow_tiles"])) if history["overflow_tiles"].size else 0
    timings = {"init": t_init, "compile": t_compile, "optimize": t_opt, "final_render": t_final,
               "total": time.perf_counter() - t_start}
    result = FitResult(gaussians=g, decoder=decoder, background=background, history=history, overflow=rep, timings=timings,
                       extent=extent, config=cfg)
    check_overflow_report(rep, cfg.raster, cfg.overflow, "fit: final render of the training views")
    return result
