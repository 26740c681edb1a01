"""Planar-distractor rejection: a target support that is a picture on a display (paper, "Photo
deception": a photo-realistic banana on a tablet must not be grasped).

The support is rejected iff 1 and 2 hold, and 3 if ``require_panel`` is passed (the
experimental ``GroundingConfig.experimental.require_panel``; thresholds: :class:`PlanarConfig`):

1. flat: a trimmed weighted PCA of the support means (std1 >= std2 >= std3; the support's
   ``trim_keep`` share of mass nearest the plane, fitted again ``trim_iterations`` times, so
   that a few strays off a display's plane do not make it thick) has std3 / std2 <
   flat_ratio and std3 < max_thickness, and the whole support lies within ``max_depth`` of that
   plane (the opacity-weighted ``depth_quantile`` of |distance|). A real object on a table has
   height, so std3 is a sizeable fraction of std2 even when seen only from above; the depth
   keeps a box seen only from its side (its near wall holds 95 % of the mass, its rim and side
   walls reach 13-17 cm behind it; a 4 cm display board's edges reach 5 cm) from passing as a
   display.
2. display-like orientation: the plane (normal n = e3) is tilted from horizontal by at least
   min_tilt, i.e. |n_z| <= cos(min_tilt) (upright or propped screens and frames).
3. coplanar panel: among the *non-support* valid Gaussians near the support -- in-plane
   distance from the support centre <= (support in-plane radius + context_margin) and
   |distance to the plane| <= context_depth -- the ones within ``band`` of the plane carry at
   least min_coplanar_fraction of the opacity mass, and at least min_coplanar_mass (sum of
   alpha). This is the screen / bezel / picture surround the photographed target sits in.

Everything is in the world frame (z up), metres; pure JAX, static shapes.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.grounding.config import PlanarConfig
from jaxemg.grounding.pose import pca_frame, weighted_quantile
from jaxemg.precision import highest_precision

PLANAR_REASONS = (
    "not flat: the support has thickness",
    "flat but near-horizontal: lies on a surface (not display-like)",
    "flat and tilted, but no coplanar panel around it",
    "flat and tilted (display-like; with require_panel: inside a coplanar panel): photo distractor",
    "planar check disabled",
    "flat and tilted, but a part matching the phrase stands behind it: a container's near wall (merged)",
)
"""Reason code -> text (index = PlanarCheck.reason)."""


@struct.dataclass
class PlanarCheck:
    """Outcome and diagnostics of :func:`planar_check` (all 0-d arrays).

    reject: bool, the support is a planar display distractor; reason: int32 index into
    PLANAR_REASONS; thickness: std3, m; flatness: std3 / std2;
    tilt: plane tilt from horizontal, rad; coplanar_fraction: coplanar share of the context
    opacity mass; coplanar_mass: sum of alpha of the coplanar context Gaussians;
    depth: depth_quantile of the support's |distance| to the plane (opacity-weighted), m;
    centre: (3,) centroid of the (trimmed) plane fit, world, m (where a rejected display is);
    normal: (3,) unit plane normal (e3 of the fit, sign as the PCA gives it), world;
    radius: largest in-plane distance of a support centre from ``centre``, m.
    """
    reject: jax.Array
    reason: jax.Array
    thickness: jax.Array
    flatness: jax.Array
    tilt: jax.Array
    coplanar_fraction: jax.Array
    coplanar_mass: jax.Array
    depth: jax.Array
    centre: jax.Array
    normal: jax.Array
    radius: jax.Array


@highest_precision
def trimmed_plane(means: jax.Array, w: jax.Array, keep: float, iterations: int
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Trimmed weighted PCA: :func:`pca_frame` of the rows nearest the plane.

    Fits the plane to all rows with weight (``w`` (N,) >= 0), then ``iterations`` times to the
    rows whose |distance| to the last plane is at most its weighted ``keep``-quantile (weights
    ``w``). Returns (centre (3,) m, R (3, 3) columns e1, e2, e3 = normal, std (3,) m) of the
    last fit; ``keep`` = 1 or ``iterations`` = 0: the plain PCA.
    """
    c, R, std = pca_frame(means, w)
    if keep >= 1.0:
        return c, R, std
    for _ in range(iterations):                                # static, small
        dist = jnp.abs((means - c) @ R[:, 2])
        w_in = jnp.where(dist <= weighted_quantile(dist, w, keep), w, 0.0)
        c, R, std = pca_frame(means, jnp.where(jnp.sum(w_in) > 0, w_in, w))
    return c, R, std


@highest_precision
def planar_check(means: jax.Array, opacity: jax.Array, valid: jax.Array, support: jax.Array,
                 weights: jax.Array, cfg: PlanarConfig = PlanarConfig(), require_panel: bool = False
                 ) -> PlanarCheck:
    """Planar-distractor test of one support (module docstring).

    Args:
      means: (N, 3) Gaussian centres, world, m; opacity: (N,) alpha in (0, 1); valid: (N,) bool;
      support: (N,) bool target support; weights: (N,) PCA weights (e.g. alpha / trace Sigma;
        only support rows are used); cfg: static thresholds; require_panel: static, reject only
        inside a coplanar panel (condition 3; experimental, ``GroundingConfig.experimental``).
    """
    dt = means.dtype
    if not cfg.enabled:
        z = jnp.zeros((), dt)
        return PlanarCheck(jnp.zeros((), bool), jnp.asarray(4, jnp.int32), z, z, z, z, z, z, jnp.zeros((3,), dt),
                           jnp.array([0.0, 0.0, 1.0], dt), z)
    w = jnp.where(support, weights, 0.0)
    c, R, std = trimmed_plane(means, w, cfg.trim_keep, cfg.trim_iterations)
    n = R[:, 2]
    d = means - c
    dn = d @ n
    a_sup = jnp.where(support, opacity, 0.0)
    depth = weighted_quantile(jnp.abs(dn), a_sup, cfg.depth_quantile)
    thickness = std[2]
    flatness = std[2] / jnp.maximum(std[1], 1e-12)
    flat = (flatness < cfg.flat_ratio) & (thickness < cfg.max_thickness) & (depth < cfg.max_depth)
    tilt = jnp.arccos(jnp.clip(jnp.abs(n[2]), 0.0, 1.0))
    tilted = tilt >= cfg.min_tilt

    r_plane = jnp.linalg.norm(d - dn[:, None] * n, axis=-1)
    r_support = jnp.max(jnp.where(support, r_plane, 0.0))
    context = valid & ~support & (r_plane <= r_support + cfg.context_margin) \
        & (jnp.abs(dn) <= cfg.context_depth)
    coplanar = context & (jnp.abs(dn) < cfg.band)
    m_ctx = jnp.sum(jnp.where(context, opacity, 0.0))
    m_cop = jnp.sum(jnp.where(coplanar, opacity, 0.0))
    frac = m_cop / jnp.maximum(m_ctx, 1e-12)
    panel = (frac >= cfg.min_coplanar_fraction) & (m_cop >= cfg.min_coplanar_mass)

    reject = flat & tilted & (panel | (not require_panel))
    reason = jnp.where(~flat, 0, jnp.where(~tilted, 1, jnp.where(reject, 3, 2))).astype(jnp.int32)
    return PlanarCheck(reject, reason, thickness, flatness, tilt, frac, m_cop, depth, c, n, r_support)
