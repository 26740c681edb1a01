"""Densification of the fit at fixed capacity (mode "densify"; fit.py's docstring, step 4).

Screen-space gradients of the means (:func:`screen_gradient_norms`, NDC units) are accumulated
per Gaussian; every ``densify_every`` iterations in [densify_from, densify_until)
:func:`densify_if_due` clones or splits the Gaussians whose mean gradient passes the threshold
into free rows (:func:`densify`), resets their Adam moments (:func:`reset_rows`) and prunes the
transparent ones. All shapes are static.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxemg.precision import highest_precision
from jaxemg.robot.transforms import quat_to_rot
from jaxemg.splat.fit_config import FitConfig
from jaxemg.splat.gaussians import PARAM_FIELDS


@highest_precision
def screen_gradient_norms(g_delta: jax.Array, means: jax.Array, K: jax.Array, T_cw: jax.Array,
                          width: int, height: int, num_views: int) -> jax.Array:
    """(V, N) per-view screen-space gradient norm of each mean, NDC units (Inria / gsplat).

    Args:
      g_delta: (V, N, 3) gradient of the loss w.r.t. a zero per-view offset of the means (world).
      means: (N, 3) world, m; K: (V, 3, 3); T_cw: (V, 4, 4) OpenCV world-to-camera of those views.
      width, height: image size, px; num_views: V (the per-view loss is a mean over V views).
    dL/du = (R_v g)_x z / fx, exactly up to the EWA Jacobian's dependence on the mean; times
    (W / 2, H / 2) for NDC and V for one view's share of the mean.
    """
    b = num_views
    R, t = T_cw[:, :3, :3], T_cw[:, :3, 3]
    g_c = jnp.einsum("vij,vnj->vni", R, g_delta)
    z = jnp.einsum("vij,nj->vni", R, means)[..., 2] + t[:, None, 2]
    gu = g_c[..., 0] * z / K[:, None, 0, 0] * (0.5 * width) * b
    gv = g_c[..., 1] * z / K[:, None, 1, 1] * (0.5 * height) * b
    return jnp.sqrt(gu * gu + gv * gv)


def reset_rows(state, mask: jax.Array, n: int):
    """Zeroes the per-Gaussian rows ``mask`` of every (N, ...) leaf of an optimizer state."""
    def f(x):
        if hasattr(x, "ndim") and x.ndim >= 1 and x.shape[0] == n:
            return jnp.where(mask.reshape((n,) + (1,) * (x.ndim - 1)), 0, x)
        return x
    return jax.tree_util.tree_map(f, state)


@highest_precision
def densify(params: dict, valid, acc, cnt, extent, key, cfg: FitConfig):
    """One clone/split/prune step at fixed capacity (module docstring, 4)."""
    n = valid.shape[0]
    avg = acc / jnp.maximum(cnt, 1.0)
    cand = valid & (avg >= cfg.densify_grad_threshold)
    n_free = n - jnp.sum(valid)
    n_new = jnp.minimum(jnp.sum(cand), n_free)
    src = jnp.argsort(-jnp.where(cand, avg, -1.0), stable=True)
    dst = jnp.argsort(valid.astype(jnp.int32), stable=True)
    active = jnp.arange(n) < n_new
    scales = jnp.exp(params["log_scales"][src])
    split = active & (jnp.max(scales, axis=-1) > cfg.densify_percent_dense * extent)
    R = quat_to_rot(params["quats"][src], dtype=None, zero_safe=True)
    eps = jax.random.normal(key, (2, n, 3), scales.dtype)
    off = jnp.einsum("nij,knj->kni", R, scales[None] * eps)
    means_src = params["means"][src]
    logs_src = params["log_scales"][src]
    shrink = jnp.log(1.6).astype(logs_src.dtype)
    sp = split[:, None]
    parent = {"means": jnp.where(sp, means_src + off[0], means_src),
              "log_scales": jnp.where(sp, logs_src - shrink, logs_src)}
    child_means = jnp.where(sp, means_src + off[1], means_src)
    new = {}
    for name in PARAM_FIELDS:
        x = params[name]
        child = x[src]
        if name in parent:
            x = x.at[src].set(parent[name])
            child = child_means if name == "means" else parent["log_scales"]
        act = active.reshape((n,) + (1,) * (x.ndim - 1))
        new[name] = x.at[dst].set(jnp.where(act, child, x[dst]))
    valid = valid.at[dst].set(valid[dst] | active)
    touched = jnp.zeros((n,), bool).at[dst].set(active) | jnp.zeros((n,), bool).at[src].set(split)
    prune = valid & (jax.nn.sigmoid(new["opacity_logits"]) < cfg.prune_opacity)
    valid = valid & ~prune
    stats = {"num_cloned": jnp.sum(active & ~split), "num_split": jnp.sum(split), "num_pruned": jnp.sum(prune)}
    return new, valid, touched, {k: v.astype(jnp.int32) for k, v in stats.items()}


def densify_if_due(it, params: dict, valid, g_state, acc, cnt, extent, key, cfg: FitConfig):
    """At a densify iteration (it + 1 in (densify_from, densify_end] and a multiple of
    densify_every): :func:`densify`, Adam moments of the touched rows reset, gradient
    accumulators (N,) ``acc`` / ``cnt`` zeroed; otherwise everything unchanged. Returns
    (params, valid, g_state, acc, cnt, stats: num_cloned / num_split / num_pruned int32)."""
    n = valid.shape[0]
    it1 = it + 1
    go = (it1 > cfg.densify_from) & (it1 <= cfg.densify_end) & (it1 % cfg.densify_every == 0)

    def do(args):
        params, valid, g_state, acc, cnt = args
        params, valid, touched, st = densify(params, valid, acc, cnt, extent, key, cfg)
        return params, valid, reset_rows(g_state, touched, n), jnp.zeros_like(acc), jnp.zeros_like(cnt), st

    def skip(args):
        params, valid, g_state, acc, cnt = args
        z0 = jnp.zeros((), jnp.int32)
        return params, valid, g_state, acc, cnt, {"num_cloned": z0, "num_split": z0, "num_pruned": z0}

    return jax.lax.cond(go, do, skip, (params, valid, g_state, acc, cnt))
