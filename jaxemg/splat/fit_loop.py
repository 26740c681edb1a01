"""The fit's optimisation loop: one jitted ``lax.scan`` over iterations (fit.py's docstring, step 3).

:func:`make_loss_fn` is the per-step loss (photometric, depth, feature terms) of a subset of
views; :func:`build_loop` wraps it with the Adam updates and the densification into the scan;
:func:`compiled_loop` caches the compiled scan per config and shapes.
"""
from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxemg.precision import highest_precision
from jaxemg.splat import losses
from jaxemg.splat.densify import densify_if_due, screen_gradient_norms
from jaxemg.splat.feature_targets import decode_maps
from jaxemg.splat.fit_config import FitConfig
from jaxemg.splat.gaussians import PARAM_FIELDS, Gaussians
from jaxemg.splat.multiview import composite, render_views


def _labels() -> dict:
    return {name: name for name in PARAM_FIELDS}


def make_optimizers(cfg: FitConfig):
    """(Gaussian optimizer, aux optimizer): Adam per parameter group (the means' lr decays
    exponentially from lr_means to lr_means_final), and Adam for the decoder and, with
    background "learn", the background colour (frozen otherwise)."""
    decay = cfg.lr_means_final / cfg.lr_means
    sched = optax.exponential_decay(cfg.lr_means, transition_steps=max(cfg.iterations, 1), decay_rate=decay)
    lrs = {"means": sched, "log_scales": cfg.lr_log_scales, "quats": cfg.lr_quats,
           "opacity_logits": cfg.lr_opacity, "colors": cfg.lr_colors, "features": cfg.lr_features}
    g_opt = optax.multi_transform({k: optax.adam(v, eps=cfg.adam_eps) for k, v in lrs.items()}, _labels())
    bg = optax.adam(cfg.lr_colors) if cfg.background == "learn" else optax.set_to_zero()
    a_opt = optax.multi_transform({"decoder": optax.adam(cfg.lr_decoder), "background": bg},
                                  {"decoder": "decoder", "background": "background"})
    return g_opt, a_opt


def make_loss_fn(cfg: FitConfig, width: int, height: int, fmap: tuple[int, int] | None):
    """loss_fn(params, aux, deltas, valid, data, sel) -> (total, terms) of the views ``sel``
    (module docstring of fit.py, step 3; ``deltas``: per-view mean offsets or None)."""
    has_feat = fmap is not None
    raster = dataclasses.replace(cfg.raster, background=(0.0, 0.0, 0.0))

    def loss_fn(params, aux, deltas, valid, data, sel):
        g = Gaussians(valid=valid, **params)
        K, T = data["K"][sel], data["T_cw"][sel]
        out = render_views(g, K, T, width, height, raster, deltas)
        target = data["images"][sel]
        image = composite(out, aux["background"])
        rgb_v, parts = losses.photometric_loss(image, target, cfg.lambda_ssim, cfg.ssim_padding)
        rgb = jnp.mean(rgb_v)
        terms = {"rgb": rgb, "l1": jnp.mean(parts["l1"]), "ssim": jnp.mean(parts["ssim"]),
                 "psnr": jnp.mean(losses.psnr(jnp.clip(image, 0, 1), target))}
        total = rgb
        if cfg.depth_weight > 0:
            z, m = data["depth"][sel], data["depth_mask"][sel]
            dz = jnp.abs(out.depth - z) / jnp.where(m, z, 1.0)
            depth_l = jnp.sum(jnp.where(m, dz, 0.0)) / jnp.maximum(jnp.sum(m), 1)
            total = total + cfg.depth_weight * depth_l
            terms["depth"] = depth_l
        if has_feat:
            h, w = fmap
            c_hat, d_hat = decode_maps(aux["decoder"], out, h, w, cfg.normalize_latent)
            clip_l = losses.cosine_loss(c_hat, data["clip"][sel], data["clip_mask"][sel])
            dino_l = losses.cosine_loss(d_hat, data["dino"][sel], data["dino_mask"][sel])
            feat = cfg.clip_weight * clip_l + cfg.dino_weight * dino_l
            total = total + cfg.feature_weight * feat
            terms.update(clip=clip_l, dino=dino_l, feature=feat)
        terms["total"] = total
        o = out.overflow
        terms["overflow_tiles"] = jnp.sum(o.tiles_over_capacity)
        terms["max_per_tile_seen"] = jnp.max(o.max_per_tile_seen)
        return total, terms

    return loss_fn


def build_loop(cfg: FitConfig, width: int, height: int, fmap: tuple[int, int] | None, num_views: int):
    """The jitted scan over iterations for static settings (cached by :func:`compiled_loop`)."""
    g_opt, a_opt = make_optimizers(cfg)
    b = cfg.views_per_iteration or num_views
    subset = b < num_views
    densify = cfg.mode == "densify"
    grad_fn = jax.value_and_grad(make_loss_fn(cfg, width, height, fmap), argnums=(0, 1, 2), has_aux=True)

    def step(carry, it, data):
        params, valid, aux, g_state, a_state, acc, cnt = carry
        key = jax.random.fold_in(data["key"], it)
        k_sel, k_split = jax.random.split(key)
        sel = (jax.random.permutation(k_sel, num_views)[:b] if subset
               else jnp.arange(num_views, dtype=jnp.int32))
        n = valid.shape[0]
        deltas = jnp.zeros((b, n, 3), params["means"].dtype) if densify else None
        (_, terms), (g_params, g_aux, g_delta) = grad_fn(params, aux, deltas, valid, data, sel)
        upd, g_state = g_opt.update(g_params, g_state, params)
        upd = dict(upd)
        upd["means"] = upd["means"] * data["extent"]
        upd = {k: jnp.where(valid.reshape((n,) + (1,) * (v.ndim - 1)), v, 0) for k, v in upd.items()}
        params = optax.apply_updates(params, upd)
        params["colors"] = jnp.clip(params["colors"], 0.0, 1.0)
        a_upd, a_state = a_opt.update(g_aux, a_state, aux)
        aux = optax.apply_updates(aux, a_upd)
        aux["background"] = jnp.clip(aux["background"], 0.0, 1.0)
        terms["num_valid"] = jnp.sum(valid).astype(jnp.int32)
        if densify:
            norm = screen_gradient_norms(g_delta, params["means"], data["K"][sel], data["T_cw"][sel],
                                         width, height, b)
            acc = acc + jnp.sum(norm, axis=0)
            cnt = cnt + jnp.sum((norm > 0).astype(acc.dtype), axis=0)
            params, valid, g_state, acc, cnt, st = densify_if_due(it, params, valid, g_state, acc, cnt,
                                                                  data["extent"], k_split, cfg)
            terms.update(st)
        return (params, valid, aux, g_state, a_state, acc, cnt), terms

    def run(params, valid, aux, data):
        g_state = g_opt.init(params)
        a_state = a_opt.init(aux)
        n = valid.shape[0]
        acc = jnp.zeros((n,), params["means"].dtype)
        carry = (params, valid, aux, g_state, a_state, acc, jnp.zeros_like(acc))
        carry, hist = jax.lax.scan(lambda c, i: step(c, i, data), carry,
                                   jnp.arange(cfg.iterations, dtype=jnp.int32))
        params, valid, aux = carry[:3]
        return params, valid, aux, hist

    return jax.jit(highest_precision(run))  # the whole fit, the feature decoder included


_LOOP_CACHE: dict = {}


def compiled_loop(cfg: FitConfig, width, height, fmap, num_views, args):
    """(compiled executable, compile seconds); cached per config, sizes and argument shapes."""
    avals = jax.tree_util.tree_map(lambda x: (tuple(np.shape(x)), str(jnp.asarray(x).dtype)), args)
    key = (cfg, width, height, fmap, num_views, jax.tree_util.tree_structure(args), str(avals))
    if key in _LOOP_CACHE:
        return _LOOP_CACHE[key], 0.0
    t0 = time.perf_counter()
    exe = build_loop(cfg, width, height, fmap, num_views).lower(*args).compile()
    dt = time.perf_counter() - t0
    _LOOP_CACHE[key] = exe
    return exe, dt
