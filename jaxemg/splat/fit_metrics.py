"""Quality and capacity reports of a fit: held-out image / feature metrics and overflow reports.

:func:`evaluate_views` renders fitted Gaussians on (held-out) views and returns PSNR / SSIM /
L1 (optionally over the pixels the fitting views saw) and the CLIP / DINO cosines of the decoded
features; :func:`overflow_report` lists a batched render's overflow per view and
:func:`check_overflow_report` applies the fit's overflow policy to such a report.
"""
from __future__ import annotations

import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.features.types import FeatureMaps
from jaxemg.precision import highest_precision
from jaxemg.splat import losses
from jaxemg.splat.feature_targets import decode_maps, prepare_targets
from jaxemg.splat.fit_config import FitConfig
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.multiview import composite, render_all
from jaxemg.splat.raster_config import RasterConfig
from jaxemg.splat.render_output import Overflow, RasterOverflowError, RenderOutput, check_overflow


def overflow_report(o: Overflow) -> dict:
    """Per-view overflow lists of a batched Overflow, plus "ok"."""
    rep = {k: np.asarray(getattr(o, k)).reshape(-1).tolist()
           for k in ("tiles_over_capacity", "max_per_tile_seen", "gaussians_over_tile_capacity", "tiles_truncated")}
    rep["ok"] = not (any(rep["tiles_over_capacity"]) or any(rep["gaussians_over_tile_capacity"]))
    return rep


def check_overflow_report(rep: dict, raster: RasterConfig, policy: str, what: str) -> None:
    """Applies the overflow policy of FitConfig.overflow to an :func:`overflow_report` ``rep``.

    Nothing happens when nothing was dropped (``rep["ok"]``) or with policy "ignore"; otherwise
    the message of :func:`jaxemg.splat.render_output.check_overflow` for the summed report
    (naming the RasterConfig field to raise), prefixed by ``what`` and followed by the per-view
    counts, is raised as RasterOverflowError ("raise") or warned as a RuntimeWarning ("warn").
    """
    if rep["ok"] or policy == "ignore":
        return
    agg = Overflow(tiles_over_capacity=jnp.int32(sum(rep["tiles_over_capacity"])),
                   max_per_tile_seen=jnp.int32(max(rep["max_per_tile_seen"])),
                   gaussians_over_tile_capacity=jnp.int32(sum(rep["gaussians_over_tile_capacity"])))
    try:
        check_overflow(RenderOutput(rgb=None, depth=None, alpha=None, features=None, overflow=agg), raster)
    except RasterOverflowError as e:
        msg = (f"{what}: {e} (FitConfig.raster; per view tiles_over_capacity="
               f"{rep['tiles_over_capacity']}, gaussians_over_tile_capacity="
               f"{rep['gaussians_over_tile_capacity']}; FitConfig.overflow='warn' records it instead)")
        if policy == "raise":
            raise RasterOverflowError(msg) from None
        warnings.warn(msg, RuntimeWarning, stacklevel=3)


@functools.partial(jax.jit, static_argnames=("padding",))
@highest_precision
def _image_metrics(out: RenderOutput, bg, images, padding: str, seen=None):
    """(psnr, ssim, l1, psnr over ``seen`` or None), each (V,)."""
    rgb = jnp.clip(composite(out, bg), 0.0, 1.0)
    psnr_seen = None if seen is None else losses.masked_psnr(rgb, images, seen)
    return losses.psnr(rgb, images), losses.ssim(rgb, images, padding), losses.l1(rgb, images), psnr_seen


@functools.partial(jax.jit, static_argnames=("normalize",))
@highest_precision
def _feature_cosines(decoder, out: RenderOutput, tg: dict, normalize: bool):
    h, w = tg["clip"].shape[1:3]
    c_hat, d_hat = decode_maps(decoder, out, h, w, normalize)
    return (losses.cosine_similarity(c_hat, tg["clip"]), losses.cosine_similarity(d_hat, tg["dino"]))


def evaluate_views(gaussians: Gaussians, decoder: dict | None, views, features: FeatureMaps | None = None,
                   config: FitConfig = FitConfig(), background=None, seen=None) -> dict:
    """Image and feature quality of fitted Gaussians on (held-out) views.

    Renders every view with ``config.raster`` (its background replaced by ``background``, the
    fit's ``FitResult.background``; None: config.raster.background); returns python floats /
    lists:
      psnr, ssim, l1: per view (image in [0, 1], rendered rgb clipped to [0, 1]); psnr_mean, ...
      clip_cos, dino_cos: per view mean cosine between the decoded rendered features and the
        targets of :func:`prepare_targets` over their loss pixels (CLIP: pixels inside masks),
        and their means (only with features and a decoder);
      overflow: per-view overflow report of these renders;
      psnr_seen, seen_fraction: with ``seen`` ((V, H, W) bool, e.g. ``views.coverage(views,
        fitting_views)``), the PSNR over the seen pixels and their fraction, per view.
    """
    for name in ("images", "K", "T_cw"):
        if getattr(views, name, None) is None:
            raise ValueError(f"views.{name}: missing")
    images = np.asarray(views.images, np.float32)
    if images.ndim != 4 or images.shape[-1] != 3 or not np.all(np.isfinite(images)):
        raise ValueError(f"views.images: expected finite (V,H,W,3), got shape {images.shape}")
    V, H, W = images.shape[:3]
    bg = config.raster.background if background is None else background
    out = render_all(gaussians, views.K, views.T_cw, W, H, dataclasses.replace(config.raster, background=(0.0, 0.0, 0.0)))
    if seen is not None:
        seen = np.asarray(seen, bool)
        if seen.shape != (V, H, W):
            raise ValueError(f"seen: expected a (V, H, W) = {(V, H, W)} bool mask, got shape {seen.shape}")
    psnr, ssim, l1, psnr_seen = _image_metrics(out, jnp.asarray(bg, jnp.float32), jnp.asarray(images),
                                               config.ssim_padding, None if seen is None else jnp.asarray(seen))
    res = {"psnr": np.asarray(psnr).tolist(), "ssim": np.asarray(ssim).tolist(), "l1": np.asarray(l1).tolist()}
    if seen is not None:
        res["psnr_seen"] = np.asarray(psnr_seen).tolist()
        res["seen_fraction"] = seen.reshape(V, -1).mean(axis=1).tolist()
    if features is not None and decoder is not None:
        tg = prepare_targets(features, V, config.feature_map_size)
        for name, cos in zip(("clip", "dino"), _feature_cosines(decoder, out, tg, config.normalize_latent)):
            cos = np.asarray(cos)
            m = tg[f"{name}_mask"]
            res[f"{name}_cos"] = [float(cos[v][m[v]].mean()) if m[v].any() else float("nan") for v in range(V)]
    for k in list(res):
        res[f"{k}_mean"] = float(np.nanmean(res[k]))
    res["overflow"] = overflow_report(out.overflow)
    return res
