"""Running observation statistics (mean, variance) merged batch by batch.

Pure and jit-able. Everything is float32, including ``count``. Rather than summing x and x^2
(catastrophic cancellation) or keeping M2 = count * var (grows without bound), the state keeps
``mean`` and the population ``var`` and merges a batch with Chan et al.'s parallel formula in
weight form:

    n   = n_a + n_b,   w_a = n_a / n,   w_b = n_b / n,   delta = mean_b - mean_a
    mean = mean_a + w_b * delta
    var  = w_a * var_a + w_b * var_b + w_a * w_b * delta^2

with the batch's own mean / var computed two-pass. All terms are O(var), so accuracy does not
degrade as the count grows (float32 counts stay exact up to 2^24 and, for power-of-two batch
sizes, far beyond; a relative error ~1e-7 in w_b is harmless anyway).

Data-parallel training (:mod:`jaxemg.rl.sharding`) passes ``axis_name``: each shard holds part
of the batch, and the batch's count, mean and var are those of the *global* batch, computed
exactly as one device would (two passes: ``psum`` of the counts and of the row sums gives
the global mean, then ``psum`` of the squared deviations from that global mean gives the
global population variance), so every shard ends with the same statistics.
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class RunningStats:
    """``count`` (), ``mean`` (size,), ``var`` (size,) population variance; all float32."""

    count: jax.Array
    mean: jax.Array
    var: jax.Array

    @property
    def std(self) -> jax.Array:
        return jnp.sqrt(self.var)


def init(size: int) -> RunningStats:
    """Empty statistics (count 0, mean 0, var 1: normalize is the identity until updated)."""
    return RunningStats(count=jnp.zeros((), jnp.float32), mean=jnp.zeros((size,), jnp.float32),
                        var=jnp.ones((size,), jnp.float32))


def update(stats: RunningStats, batch: jax.Array, axis_name: str | None = None) -> RunningStats:
    """Merges every row of ``batch`` (..., size) (all leading axes are samples) into ``stats``.

    With ``axis_name`` (inside ``shard_map``/``vmap`` over that axis), ``batch`` is this shard's
    part and the merged batch is the union of all shards' parts (module docstring).
    """
    size = stats.mean.shape[-1]
    x = jnp.asarray(batch, jnp.float32).reshape(-1, size)
    n_b = jnp.asarray(x.shape[0], jnp.float32)
    if axis_name is None:
        mean_b = jnp.mean(x, axis=0)
        var_b = jnp.mean(jnp.square(x - mean_b), axis=0)
    else:
        n_b = jax.lax.psum(n_b, axis_name)
        mean_b = jax.lax.psum(jnp.sum(x, axis=0), axis_name) / n_b
        var_b = jax.lax.psum(jnp.sum(jnp.square(x - mean_b), axis=0), axis_name) / n_b
    n = stats.count + n_b
    w_b = n_b / jnp.maximum(n, 1.0)
    w_a = 1.0 - w_b                     # = 0 when stats is empty: the batch replaces var = 1
    delta = mean_b - stats.mean
    mean = stats.mean + w_b * delta
    var = w_a * stats.var + w_b * var_b + w_a * w_b * jnp.square(delta)
    return RunningStats(count=n, mean=mean, var=var)


def normalize(stats: RunningStats, x: jax.Array, clip: float | None = 5.0, eps: float = 1e-8) -> jax.Array:
    """clip((x - mean) / sqrt(var + eps), -clip, clip); ``clip=None`` disables clipping."""
    z = (x - stats.mean) / jnp.sqrt(stats.var + eps)
    return z if clip is None else jnp.clip(z, -clip, clip)


def denormalize(stats: RunningStats, z: jax.Array, eps: float = 1e-8) -> jax.Array:
    """Inverse of :func:`normalize` (exact where it did not clip): z * sqrt(var + eps) + mean."""
    return z * jnp.sqrt(stats.var + eps) + stats.mean
