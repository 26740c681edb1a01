"""Rendering one set of Gaussians from V cameras (the fit's training and evaluation renders).

:func:`render_views` maps :func:`jaxemg.splat.rasterize.rasterize` over cameras (traceable,
optional per-view mean offsets for the densification's screen gradients); :func:`render_all` is
its jitted, cached eager entry; :func:`composite` puts a background behind a render.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxemg.precision import highest_precision
from jaxemg.splat.camera import Camera
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.raster_config import RasterConfig
from jaxemg.splat.rasterize import rasterize
from jaxemg.splat.render_output import RenderOutput


def batched_cameras(K, T_cw, width: int, height: int) -> Camera:
    """Batched Camera pytree (leaves with a leading view axis), no validation (traced)."""
    return Camera(K=K, T_cw=T_cw, width=width, height=height)


@highest_precision
def render_views(g: Gaussians, K, T_cw, width: int, height: int, raster: RasterConfig,
                  deltas=None) -> RenderOutput:
    """rasterize over cameras (and optional per-view mean offsets (V, N, 3)): vmap, or lax.map
    with RasterConfig.slot_chunk (its chunk skips would become selects under vmap)."""
    def one(K1, T1, d1):
        gi = g if d1 is None else g.replace(means=g.means + d1)
        return rasterize(gi, batched_cameras(K1, T1, width, height), raster)
    if raster.slot_chunk:
        def over_views(f, *xs):
            return jax.lax.map(lambda a: f(*a), xs)
    else:
        def over_views(f, *xs):
            return jax.vmap(f)(*xs)
    if deltas is None:
        return over_views(lambda a, b: one(a, b, None), K, T_cw)
    return over_views(one, K, T_cw, deltas)


_RENDER_CACHE: dict = {}


def render_all(g: Gaussians, K, T_cw, width: int, height: int, raster: RasterConfig) -> RenderOutput:
    """Renders V cameras (K (V,3,3), T_cw (V,4,4)) with one jitted vmapped rasterize."""
    key = (width, height, raster)
    if key not in _RENDER_CACHE:
        _RENDER_CACHE[key] = jax.jit(lambda g, K, T: render_views(g, K, T, width, height, raster))
    return _RENDER_CACHE[key](g, jnp.asarray(K, jnp.float32), jnp.asarray(T_cw, jnp.float32))


def composite(out: RenderOutput, background) -> jax.Array:
    """rgb + (1 - alpha) background of a render made with a zero raster background."""
    return out.rgb + (1.0 - out.alpha)[..., None] * jnp.asarray(background, out.rgb.dtype)
