"""6D pose of a Gaussian support: weighted PCA, Kabsch, point-to-point ICP (pure JAX, jittable).

Frames: every point is in the world frame, metres. A pose (R, t) maps object-frame points to
the world: x_world = R x_obj + t; R (3, 3) has the object axes as columns.

PCA frame and its sign convention (deterministic; :func:`pca_frame`):
  * centre c = sum w x / sum w; covariance C = sum w (x - c)(x - c)^T / sum w (support means
    only; the Gaussians' own covariances are not added).
  * columns e1, e2, e3 = eigenvectors of C by *decreasing* variance; std = sqrt(eigenvalues).
  * the signs of e1 and e3 are chosen, e2 = e3 x e1 (so det R = +1, right-handed):
    an axis a points along the positive third central moment, sign(sum w (a.(x - c))^3), when
    that moment is significant, |m3| >= skew_eps * std_a^3 -- this choice moves with the
    object (rigidly transforming the points transforms the frame the same way); otherwise
    (a symmetric spread along a) a . u >= 0 for a fixed world reference u: REF_MAJOR for e1
    (about +x, away from the robot), REF_MINOR for e3 (about +z, up). The references are
    tilted off the world axes so that axis-aligned shapes never tie.
  * equal variances leave the eigenvectors undetermined (any frame of the degenerate subspace).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.precision import highest_precision

REF_MAJOR = np.array([1.0, 0.5, 0.25], np.float32) / np.linalg.norm([1.0, 0.5, 0.25])
"""World reference of e1 when its spread is symmetric (about +x)."""
REF_MINOR = np.array([0.25, 0.5, 1.0], np.float32) / np.linalg.norm([0.25, 0.5, 1.0])
"""World reference of e3 when its spread is symmetric (about +z)."""


@highest_precision
def weighted_moments(points: jax.Array, w: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(centre (3,), covariance (3, 3)) of points (N, 3) with weights w (N,) >= 0 (zero total
    weight gives a zero centre and covariance)."""
    total = jnp.sum(w)
    safe = jnp.where(total > 0, total, 1.0)
    c = jnp.sum(w[:, None] * points, axis=0) / safe
    d = points - c
    C = (w[:, None] * d).T @ d / safe
    return c, 0.5 * (C + C.T)


def weighted_quantile(x: jax.Array, w: jax.Array, q) -> jax.Array:
    """() lower weighted q-quantile (q in [0, 1]) of x (N,) with weights w (N,) >= 0: the
    smallest x whose cumulative weight reaches q times the total; any x if all weights are 0."""
    order = jnp.argsort(x)
    cw = jnp.cumsum(w[order])
    i = jnp.searchsorted(cw, q * cw[-1], side="left")
    return x[order][jnp.clip(i, 0, x.shape[0] - 1)]


@highest_precision
def pca_frame(points: jax.Array, w: jax.Array, skew_eps: float = 0.1
              ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Weighted PCA with the module's sign convention.

    Args:
      points: (N, 3) world, m; w: (N,) weights >= 0 (0 = not in the set); skew_eps: relative
        third-moment threshold of the sign convention.
    Returns:
      centre (3,) m, R (3, 3) rotation with columns e1, e2, e3 (decreasing variance, det +1),
      std (3,) principal standard deviations, m, decreasing.
    """
    c, C = weighted_moments(points, w)
    evals, evecs = jnp.linalg.eigh(C)            # ascending
    evals, evecs = evals[::-1], evecs[:, ::-1]
    std = jnp.sqrt(jnp.maximum(evals, 0.0))
    total = jnp.sum(w)
    safe = jnp.where(total > 0, total, 1.0)
    d = points - c

    def orient(a, sd, ref):
        proj = d @ a
        m3 = jnp.sum(w * proj ** 3) / safe
        by_skew = jnp.abs(m3) >= skew_eps * sd ** 3
        s = jnp.where(by_skew & (m3 != 0), jnp.sign(m3), jnp.where(a @ ref < 0, -1.0, 1.0))
        return a * s

    e1 = orient(evecs[:, 0], std[0], jnp.asarray(REF_MAJOR, points.dtype))
    e3 = orient(evecs[:, 2], std[2], jnp.asarray(REF_MINOR, points.dtype))
    e2 = jnp.cross(e3, e1)
    e2 = e2 / jnp.maximum(jnp.linalg.norm(e2), 1e-12)
    return c, jnp.stack([e1, e2, e3], axis=1), std


@highest_precision
def canonicalize_template(points: np.ndarray, skew_eps: float = 0.1) -> np.ndarray:
    """(M, 3) template points expressed in their own PCA frame (centre 0, axes as
    :func:`pca_frame`), so a localized support's (R, position) is a consistent ICP start."""
    p = jnp.asarray(points, jnp.float32)
    c, R, _ = pca_frame(p, jnp.ones(p.shape[0], p.dtype), skew_eps)
    return np.asarray((p - c) @ R)


@highest_precision
def kabsch(src: jax.Array, dst: jax.Array, w: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Weighted rigid fit: (R (3, 3), t (3,)) minimising sum w |R src + t - dst|^2.

    src, dst: (K, 3); w: (K,) >= 0. Reflection fix: a det -1 solution is replaced by the best
    proper rotation (the singular vector of the smallest singular value flipped).
    """
    cs, _ = weighted_moments(src, w)
    cd, _ = weighted_moments(dst, w)
    H = ((src - cs) * w[:, None]).T @ (dst - cd)
    U, _, Vt = jnp.linalg.svd(H)
    d = jnp.sign(jnp.linalg.det(Vt.T @ U.T))
    d = jnp.where(d == 0, 1.0, d)
    D = jnp.diag(jnp.array([1.0, 1.0, 1.0], src.dtype).at[2].set(d))
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


@highest_precision
def icp(observed: jax.Array, w: jax.Array, template: jax.Array, R0: jax.Array, t0: jax.Array,
        iterations: int = 20, max_distance: float | None = None
        ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Point-to-point ICP: the pose (R, t) with observed ~ R template + t.

    Each iteration matches every observed point to its nearest transformed template point
    (brute force, (K, M) distances: small clouds only), then solves the weighted Kabsch problem;
    a fixed number of iterations (lax.fori_loop; static). Observed-to-template matching suits a
    partial observation of a complete template.

    Args:
      observed: (K, 3) world points, m; w: (K,) weights (0 = padding); template: (M, 3)
        object-frame points, m; R0 (3, 3), t0 (3,): initial pose; iterations: static int;
      max_distance: correspondences farther than this (m) get weight 0 (None: keep all).
    Returns:
      R (3, 3), t (3,), rmse () weighted RMS distance of the final correspondences, m.
    """
    def match(R, t):
        y = template @ R.T + t
        d2 = jnp.sum((observed[:, None, :] - y[None, :, :]) ** 2, axis=-1)
        j = jnp.argmin(d2, axis=1)
        dmin = jnp.take_along_axis(d2, j[:, None], axis=1)[:, 0]
        wi = w if max_distance is None else jnp.where(dmin <= max_distance ** 2, w, 0.0)
        return template[j], wi, dmin

    def body(_, Rt):
        R, t = Rt
        corr, wi, _ = match(R, t)
        return kabsch(corr, observed, wi)

    R, t = jax.lax.fori_loop(0, iterations, body, (R0.astype(observed.dtype), t0.astype(observed.dtype)))
    _, wi, dmin = match(R, t)
    total = jnp.sum(wi)
    rmse = jnp.sqrt(jnp.sum(wi * dmin) / jnp.where(total > 0, total, 1.0))
    return R, t, rmse
