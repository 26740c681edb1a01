"""Min-max normalisation of actions (and proprioception) to [-1, 1], per dimension.

``z = (x - centre) / half``, ``centre = (max + min) / 2``, ``half = (max - min) / 2`` with the
statistics of the demonstration data (Diffusion Policy's and DexVLA's "limits" normaliser), so
the data's range maps exactly onto the DDIM sampler's clip range [-1, 1]. A dimension whose
range is below ``range_eps`` (e.g. a joint the demonstrations never move) gets ``half = 1``:
it is only centred, and its data normalise to 0 (no division by ~0, and the inverse is still
exact up to rounding). The statistics are a pytree (:class:`MinMaxStats`) stored in the policy
checkpoint beside the parameters (jaxemg.rl.checkpoint), as DexVLA / DP / Octo all do.
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

DEFAULT_RANGE_EPS = 1e-4
"""Ranges below this are treated as constant (Diffusion Policy's ``range_eps``)."""


@flax.struct.dataclass
class MinMaxStats:
    """Per-dimension ``min`` (D,) and ``max`` (D,), and the scalar ``range_eps`` (), float32
    (all three are leaves, so a checkpoint restores them exactly)."""

    min: jax.Array
    max: jax.Array
    range_eps: jax.Array

    @property
    def centre(self) -> jax.Array:
        return 0.5 * (self.max + self.min)

    @property
    def half_range(self) -> jax.Array:
        """(max - min) / 2, replaced by 1 where max - min < range_eps."""
        span = self.max - self.min
        return jnp.where(span < self.range_eps, 1.0, 0.5 * span)


def fit(data: jax.Array, range_eps: float = DEFAULT_RANGE_EPS) -> MinMaxStats:
    """Statistics of ``data`` (..., D): every leading axis is a sample (e.g. (episodes, T, D))."""
    x = jnp.asarray(data, jnp.float32)
    if x.ndim < 1 or x.shape[-1] < 1 or x.size == 0:
        raise ValueError(f"data: expected (..., D) with at least one sample, got shape {x.shape}")
    x = x.reshape(-1, x.shape[-1])
    if not bool(jnp.all(jnp.isfinite(x))):
        raise ValueError("data: contains non-finite values")
    return MinMaxStats(min=jnp.min(x, axis=0), max=jnp.max(x, axis=0), range_eps=jnp.float32(range_eps))


def _check(stats: MinMaxStats, x: jax.Array, name: str) -> None:
    if x.shape[-1:] != stats.min.shape:
        raise ValueError(f"{name}: last axis {x.shape[-1:]} does not match the statistics' {stats.min.shape}")


def normalize(stats: MinMaxStats, x: jax.Array) -> jax.Array:
    """(..., D) raw -> (..., D) in [-1, 1] on the fitted data (not clipped outside it)."""
    x = jnp.asarray(x, jnp.float32)
    _check(stats, x, "x")
    return (x - stats.centre) / stats.half_range


def denormalize(stats: MinMaxStats, z: jax.Array) -> jax.Array:
    """Inverse of :func:`normalize`: ``z * half + centre``."""
    z = jnp.asarray(z, jnp.float32)
    _check(stats, z, "z")
    return z * stats.half_range + stats.centre


def identity(dim: int) -> MinMaxStats:
    """Statistics that map [-1, 1] onto itself (for tests and untrained policies)."""
    return MinMaxStats(min=-jnp.ones((dim,), jnp.float32), max=jnp.ones((dim,), jnp.float32),
                       range_eps=jnp.float32(DEFAULT_RANGE_EPS))
