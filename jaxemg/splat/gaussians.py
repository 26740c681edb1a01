"""3D Gaussians of a splatting scene, as one fixed-capacity pytree.

Conventions: positions in metres, world frame; **quaternions are wxyz** (scalar first, MuJoCo's
and gsplat's order), need not be unit (normalised where used). Capacity is fixed: ``valid (N,)``
marks the live rows; invalid rows never render and may hold any finite values (zeros included).

Colours are rendered as given (no activation, no spherical harmonics): RGB in [0, 1].

Semantic features are a *low-dimensional latent* ``features (N, F)`` (e.g. F = 16), not CLIP/DINO
vectors. A decoder elsewhere (1x1 convs / MLP on the rendered latent map) lifts it to the CLIP
(768) and DINO (384) widths. Reason: the cost of compositing is linear in the number of rendered
channels (every channel is accumulated for every Gaussian-pixel pair), gsplat itself is slow
above 32 channels (it renders in 32-channel chunks), and Feature Splatting does exactly this
(a 32- or 13-dim latent decoded by 1x1 convs). See /work/shared/research/splatting.md, section 3.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.precision import highest_precision
from jaxemg.robot.transforms import quat_to_rot


PARAM_FIELDS = ("means", "log_scales", "quats", "opacity_logits", "colors", "features")


@struct.dataclass
class Gaussians:
    """N Gaussians (fixed capacity).

    Fields:
      means: (N, 3) centres, world frame, m.
      log_scales: (N, 3) log of the standard deviations along the local axes, log m.
      quats: (N, 4) rotation local-to-world, **wxyz**, any non-zero norm (normalised when used).
      opacity_logits: (N,) logit of the opacity (opacity = sigmoid(logit)).
      colors: (N, 3) RGB in [0, 1], rendered as given.
      features: (N, F) low-dimensional semantic latent (F may be 0), rendered as given.
      valid: (N,) bool; False rows are ignored by every renderer.
    """
    means: jax.Array
    log_scales: jax.Array
    quats: jax.Array
    opacity_logits: jax.Array
    colors: jax.Array
    features: jax.Array
    valid: jax.Array

    @property
    def num(self) -> int:
        """Capacity N (static)."""
        return self.means.shape[0]

    @property
    def num_features(self) -> int:
        """Latent width F (static)."""
        return self.features.shape[-1]

    @property
    def num_valid(self) -> jax.Array:
        """() int32, number of valid rows."""
        return jnp.sum(self.valid.astype(jnp.int32))

    def params(self) -> dict:
        """The differentiable (float) fields as a dict; ``valid`` is bool, so differentiate
        ``lambda p: loss(g.replace(**p))`` at ``g.params()`` (or use ``allow_int=True``)."""
        return {name: getattr(self, name) for name in PARAM_FIELDS}

    def opacity(self) -> jax.Array:
        """(N,) opacity in (0, 1)."""
        return jax.nn.sigmoid(self.opacity_logits)

    def scales(self) -> jax.Array:
        """(N, 3) standard deviations, m."""
        return jnp.exp(self.log_scales)

    def covariance(self) -> jax.Array:
        """(N, 3, 3) world-frame covariance, m^2."""
        return covariance(self.quats, self.log_scales)


@highest_precision
def covariance(quats: jax.Array, log_scales: jax.Array) -> jax.Array:
    """Sigma = R S S^T R^T.

    Args:
      quats: (N, 4) wxyz, any non-zero norm.
      log_scales: (N, 3) log standard deviations, log m.
    Returns:
      (N, 3, 3) covariance, m^2 (symmetric positive semi-definite).
    """
    M = quat_to_rot(quats, dtype=None, zero_safe=True) * jnp.exp(log_scales)[..., None, :]  # R S
    return M @ jnp.swapaxes(M, -1, -2)




def make_gaussians(means, log_scales, quats, opacity_logits, colors, features=None,
                   valid=None, *, dtype=jnp.float32) -> Gaussians:
    """Validated constructor (eager inputs; value checks are skipped for tracers).

    Args:
      means (N, 3) m; log_scales (N, 3); quats (N, 4) wxyz; opacity_logits (N,); colors (N, 3);
      features (N, F) or None (-> (N, 0)); valid (N,) bool or None (-> all True);
      dtype: float dtype of the stored arrays.
    Raises:
      ValueError naming the field on a wrong shape, a non-finite value, or a zero quaternion
      in a valid row.
    """
    means_a = jnp.asarray(means)
    if means_a.ndim != 2 or means_a.shape[1] != 3:
        raise ValueError(f"means: expected shape (N, 3), got {tuple(means_a.shape)}")
    n = means_a.shape[0]
    if features is None:
        features = jnp.zeros((n, 0), dtype)
    if valid is None:
        valid = jnp.ones((n,), bool)
    arrays = dict(means=means, log_scales=log_scales, quats=quats,
                  opacity_logits=opacity_logits, colors=colors, features=features)
    expected = dict(means=(n, 3), log_scales=(n, 3), quats=(n, 4), opacity_logits=(n,),
                    colors=(n, 3), features=None)
    out = {}
    for name in PARAM_FIELDS:
        a = jnp.asarray(arrays[name])
        shape = expected[name]
        if name == "features":
            if a.ndim != 2 or a.shape[0] != n:
                raise ValueError(f"features: expected shape (N={n}, F), got {tuple(a.shape)}")
        elif a.shape != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {tuple(a.shape)}")
        if not isinstance(arrays[name], jax.core.Tracer) and not np.all(np.isfinite(np.asarray(a))):
            raise ValueError(f"{name}: contains non-finite values (NaN or inf)")
        out[name] = a.astype(dtype)
    valid_a = jnp.asarray(valid)
    if valid_a.shape != (n,):
        raise ValueError(f"valid: expected shape ({n},), got {tuple(valid_a.shape)}")
    if valid_a.dtype != jnp.bool_:
        raise ValueError(f"valid: expected a bool array, got dtype {valid_a.dtype}")
    if not isinstance(quats, jax.core.Tracer) and not isinstance(valid, jax.core.Tracer):
        qn = np.linalg.norm(np.asarray(out["quats"], np.float64), axis=-1)
        bad = np.asarray(valid_a) & (qn == 0)
        if bad.any():
            raise ValueError(f"quats: zero quaternion in valid rows {np.flatnonzero(bad)[:5].tolist()}")
    return Gaussians(valid=valid_a, **out)
