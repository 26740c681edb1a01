"""Statistics over all shards of a data-parallel axis (``axis_name``; None = one device): the
means and variances the PPO update reports and normalizes advantages with."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def mean(x: jax.Array, axis_name: str | None) -> jax.Array:
    """Mean over all elements of ``x`` on every shard of ``axis_name`` (shards hold equal sizes)."""
    m = jnp.mean(x)
    return m if axis_name is None else jax.lax.pmean(m, axis_name)


def var(x: jax.Array, axis_name: str | None) -> jax.Array:
    """Population variance over all shards (two-pass: global mean, then global mean square)."""
    if axis_name is None:
        return jnp.var(x)
    return mean(jnp.square(x - mean(x, axis_name)), axis_name)


def explained_variance(pred: jax.Array, target: jax.Array, axis_name: str | None = None) -> jax.Array:
    """1 - Var(target - pred) / Var(target) over all shards (NaN when the target is constant)."""
    v = var(target, axis_name)
    return jnp.where(v > 0, 1.0 - var(target - pred, axis_name) / jnp.where(v > 0, v, 1.0), jnp.nan)
