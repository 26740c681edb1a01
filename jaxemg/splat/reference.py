"""Dense reference renderer: the specification of the compositing rules, written plainly.

Every visible Gaussian is tested against every pixel (no tiles, no capacities), in one global
front-to-back depth order (stable: ties keep the Gaussian index order). For each pixel centre
(j + 0.5, i + 0.5), with d = means2d - pixel, the loop over Gaussians is gsplat v1.5.3's:

    sigma = 1/2 (a dx^2 + c dy^2) + b dx dy
    alpha = min(0.999, o exp(-sigma))
    if sigma < 0 or alpha < 1/255: skip this Gaussian
    if T (1 - alpha) <= 1e-4: stop (this Gaussian is not composited)
    w = alpha T;  accumulate w * (rgb, depth, 1, features);  T = T (1 - alpha)

Outputs: rgb + T background, expected depth sum w z / max(sum w, 1e-10), alpha = 1 - T,
features. Cost O(N H W) time and O(H W) memory per step of a lax.scan over Gaussians; use it on
small scenes and images only (tests).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxemg.splat.camera import Camera
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.projection import ALPHA_MAX, ALPHA_MIN, T_MIN, project
from jaxemg.splat.raster_config import RasterConfig
from jaxemg.splat.render_output import Overflow, RenderOutput


@functools.partial(jax.jit, static_argnames=("config",))
def render_reference(g: Gaussians, cam: Camera,
                     config: RasterConfig = RasterConfig()) -> RenderOutput:
    """Dense render of one camera. Uses config.near, far, eps2d, background (capacities unused).

    Returns RenderOutput with (H, W) images; overflow is all zeros (nothing is ever dropped).
    """
    W, H = cam.width, cam.height
    proj = project(g, cam, config.near, config.far, config.eps2d)
    # Per-Gaussian values composited together: rgb (3), depth (1), 1 (gives sum w), features (F).
    ones = jnp.ones_like(proj.depths)[:, None]
    values = jnp.concatenate([g.colors, proj.depths[:, None], ones, g.features], axis=-1)

    # Pixel centres, row-major (H*W,).
    jj, ii = jnp.meshgrid(jnp.arange(W), jnp.arange(H))
    px = jj.reshape(-1).astype(g.means.dtype) + 0.5
    py = ii.reshape(-1).astype(g.means.dtype) + 0.5

    # Global front-to-back order; invisible Gaussians last (and skipped anyway).
    order = jnp.argsort(jnp.where(proj.visible, jax.lax.stop_gradient(proj.depths), jnp.inf),
                        stable=True)

    def step(carry, i):
        T, done, acc = carry  # (HW,), (HW,) bool, (HW, C)
        dx = proj.means2d[i, 0] - px
        dy = proj.means2d[i, 1] - py
        a, b, c = proj.conics[i, 0], proj.conics[i, 1], proj.conics[i, 2]
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = jnp.minimum(ALPHA_MAX, proj.opacities[i] * jnp.exp(-sigma))
        considered = proj.visible[i] & ~done & (sigma >= 0) & (alpha >= ALPHA_MIN)
        next_T = T * (1.0 - alpha)
        stop = considered & (next_T <= T_MIN)
        composite = considered & ~stop
        w = jnp.where(composite, alpha * T, 0.0)
        acc = acc + w[:, None] * values[i][None, :]
        T = jnp.where(composite, next_T, T)
        return (T, done | stop, acc), None

    init = (jnp.ones((H * W,), g.means.dtype), jnp.zeros((H * W,), bool),
            jnp.zeros((H * W, values.shape[-1]), g.means.dtype))
    (T, _, acc), _ = jax.lax.scan(step, init, order)
    acc, T = acc.reshape(H, W, -1), T.reshape(H, W)
    rgb = acc[..., :3] + T[..., None] * jnp.asarray(config.background, acc.dtype)
    depth = acc[..., 3] / jnp.maximum(acc[..., 4], 1e-10)
    return RenderOutput(rgb=rgb, depth=depth, alpha=1.0 - T, features=acc[..., 5:],
                        overflow=Overflow.zero())
