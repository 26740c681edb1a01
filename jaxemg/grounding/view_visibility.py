"""Which support points a candidate camera sees (active view acquisition, step 3).

:func:`support_visibility`: a support point is seen by a camera if it projects inside the
image, at z-depth > ``near``, and is not behind the occluder cloud: occluder points are
projected into a coarse z-buffer (``zbuffer_width`` cells wide, min depth per cell) and the
point must have z <= zbuf + depth_tol + depth_rel_tol z in its cell (its own surface is in
the occluder set, so it is never hidden by itself). Only surfaces the first view saw can
occlude (what it did not see is unknown).

Frames: world z up; cameras OpenCV (x right, y down, z forward), ``T_cw`` world-to-camera;
metres and radians. Config: :class:`jaxemg.grounding.config.ViewPlanConfig`.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxemg import views as V
from jaxemg.grounding.coarse_support import CoarseSupport
from jaxemg.grounding.config import ViewPlanConfig
from jaxemg.precision import highest_precision

F32 = jnp.float32


def zbuffer_shape(width: int, height: int, zbuffer_width: int) -> tuple[int, int]:
    """(gh, gw) of the coarse z-buffer for (width, height) images."""
    gw = int(zbuffer_width)
    return max(1, int(round(gw * height / width))), gw


@highest_precision
def support_visibility(points, valid, T_cw, K, width: int, height: int, occluders, occluder_valid,
                       cfg: ViewPlanConfig = ViewPlanConfig()) -> jax.Array:
    """(N,) bool: which support points one camera sees (module docstring, step 3).

    Args:
      points: (N, 3) world support points; valid: (N,) bool.
      T_cw: (4, 4) OpenCV world-to-camera; K: (3, 3) intrinsics of a width x height image (px).
      occluders: (M, 3) world points; occluder_valid: (M,) bool.
      cfg: near, depth_tol, depth_rel_tol, zbuffer_width.
    vmap over T_cw (and K) for many cameras; jit-friendly (width, height and cfg static).
    """
    gh, gw = zbuffer_shape(width, height, cfg.zbuffer_width)

    def cells(P):
        uv, z = V.project(P, K, T_cw)
        inside = (z > cfg.near) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        cu = jnp.clip(jnp.floor(uv[:, 0] * gw / width), 0, gw - 1).astype(jnp.int32)
        cv = jnp.clip(jnp.floor(uv[:, 1] * gh / height), 0, gh - 1).astype(jnp.int32)
        return cv * gw + cu, z, inside

    oc, oz, oin = cells(jnp.asarray(occluders, F32))
    oin = oin & occluder_valid
    zbuf = jnp.full(gh * gw + 1, jnp.inf, F32).at[jnp.where(oin, oc, gh * gw)].min(oz)
    sc, sz, sin = cells(jnp.asarray(points, F32))
    return sin & valid & (sz <= zbuf[sc] + cfg.depth_tol + cfg.depth_rel_tol * sz)


@functools.partial(jax.jit, static_argnames=("width", "height", "cfg"))
def candidate_visibility(support: CoarseSupport, T_cw, K, width: int, height: int,
                         cfg: ViewPlanConfig = ViewPlanConfig()) -> jax.Array:
    """(C, N_s) bool :func:`support_visibility` of every candidate T_cw (C, 4, 4), one K (3, 3)."""
    return jax.vmap(lambda T: support_visibility(support.points, support.valid, T, K, width, height,
                                                 support.occluders, support.occluder_valid, cfg))(T_cw)
