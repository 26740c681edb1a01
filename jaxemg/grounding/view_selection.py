"""Greedy choice of the next views from the scored candidates (active view acquisition, step 4).

:func:`greedy_select`: K greedy argmax steps of
J(v) = lambda_cov C_sem + lambda_par C_par - lambda_move C_move, where
C_sem(v)  = fraction of valid support points visible from v;
C_par(v)  = w min_s angle(d_v, d_s) / pi + (1 - w) * (fraction of support points visible
            from v and from none of the views chosen so far), d = unit direction from the
            centroid to the camera centre, s over the first view and the chosen views
            (w = ``par_direction_weight``): new viewing directions (the angle, not 1 - cos,
            so that 25 deg apart is not nearly "the same"), and coverage that the plan does
            not have yet (the first view is not counted there: it saw every support point by
            construction). The coarse support is the surface the first view saw, so only
            the direction part can reward views of the sides it did not see;
C_move(v) = |q_v - q_prev| (rad, Euclidean in joint space), q_prev = the current q for the
            first pick, then the previously chosen view's q (the arm visits them in order).
Each term is normalized over the still available feasible candidates (:func:`normalize_term`:
divided by its maximum by default, or min-max); chosen views are never picked again;
candidates with raw C_sem < ``min_sem_coverage`` are eligible only when no other feasible one
is left.

Frames: world z up; cameras OpenCV (x right, y down, z forward), ``T_cw`` world-to-camera;
metres and radians. Config: :class:`jaxemg.grounding.config.ViewPlanConfig`.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.grounding.config import ViewPlanConfig
from jaxemg.precision import highest_precision

F32 = jnp.float32
TERM_NAMES = ("C_sem", "C_par", "C_move")


@struct.dataclass
class Selection:
    """Greedy choice of K views. index: (K,) int32 candidate index (-1: none left); ok: (K,) bool;
    score: (K,) J of the chosen view; terms: (K, 3) normalized [C_sem, C_par, C_move]; terms_raw:
    (K, 3) the same before normalization (fractions, fractions, rad)."""

    index: jax.Array
    ok: jax.Array
    score: jax.Array
    terms: jax.Array
    terms_raw: jax.Array


def normalize_term(x: jax.Array, mask: jax.Array, mode: str = "max") -> jax.Array:
    """(C,) term x >= 0 scaled to [0, 1] over the candidates in ``mask`` (0 outside it).

    "max": x / max_mask(x) (keeps ratios: 0.8 vs 1.0 coverage stays 0.8 vs 1.0); "minmax":
    (x - min) / (max - min) (stretches the spread of the available candidates to [0, 1]). A term
    that is 0 (max) or constant (minmax) over the mask gives 0 everywhere.
    """
    hi = jnp.max(jnp.where(mask, x, -jnp.inf))
    lo = jnp.min(jnp.where(mask, x, jnp.inf)) if mode == "minmax" else jnp.zeros((), x.dtype)
    if mode not in ("max", "minmax"):
        raise ValueError(f"normalization: expected 'max' or 'minmax', got {mode!r}")
    span = hi - lo
    return jnp.where(mask & (span > 1e-9), (x - lo) / jnp.where(span > 1e-9, span, 1.0), 0.0)


def _unit(x):
    return x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), 1e-9)


@functools.partial(jax.jit, static_argnames=("cfg",))
@highest_precision
def greedy_select(visible, valid, centers, q, feasible, q_current, first_center, centroid,
                  cfg: ViewPlanConfig = ViewPlanConfig()) -> Selection:
    """K greedy argmax steps of J (module docstring, step 4).

    Args:
      visible: (C, N) bool support visibility per candidate; valid: (N,) bool support points.
      centers: (C, 3) candidate camera centres, m; q: (C, 6) their joints, rad; feasible: (C,).
      q_current: (6,) joints at the first view; first_center: (3,) first camera centre;
      centroid: (3,) support centroid (world, m).
    Returns:
      :class:`Selection` with K = cfg.num_views.
    """
    vis = visible & valid[None, :]
    n_valid = jnp.maximum(jnp.sum(valid), 1).astype(F32)
    c_sem = jnp.sum(vis, axis=1) / n_valid
    dirs = _unit(centers - centroid)
    w = cfg.par_direction_weight

    def step(carry, _):
        chosen, covered, maxcos, q_prev = carry
        avail = feasible & ~chosen
        good = avail & (c_sem >= cfg.min_sem_coverage)
        elig = jnp.where(jnp.any(good), good, avail)
        new = jnp.sum(vis & ~covered[None, :], axis=1) / n_valid
        c_par = w * jnp.arccos(jnp.clip(maxcos, -1.0, 1.0)) / jnp.pi + (1.0 - w) * new
        c_move = jnp.linalg.norm(q - q_prev, axis=1)
        raw = jnp.stack([c_sem, c_par, c_move], axis=1)
        norm = jnp.stack([normalize_term(t, elig, cfg.normalization) for t in (c_sem, c_par, c_move)], axis=1)
        J = cfg.lambda_cov * norm[:, 0] + cfg.lambda_par * norm[:, 1] - cfg.lambda_move * norm[:, 2]
        k = jnp.argmax(jnp.where(elig, J, -jnp.inf))
        ok = jnp.any(elig)
        chosen = chosen.at[k].set(chosen[k] | ok)
        covered = jnp.where(ok, covered | vis[k], covered)
        maxcos = jnp.where(ok, jnp.maximum(maxcos, dirs @ dirs[k]), maxcos)
        q_prev = jnp.where(ok, q[k], q_prev)
        out = (jnp.where(ok, k, -1).astype(jnp.int32), ok, jnp.where(ok, J[k], 0.0), norm[k], raw[k])
        return (chosen, covered, maxcos, q_prev), out

    C, N = visible.shape
    maxcos0 = dirs @ _unit(first_center - centroid)
    init = (jnp.zeros(C, bool), jnp.zeros(N, bool), maxcos0, jnp.asarray(q_current, F32))
    _, (idx, ok, score, terms, raw) = jax.lax.scan(step, init, None, length=cfg.num_views)
    return Selection(index=idx, ok=ok, score=score, terms=terms, terms_raw=raw)
