"""Pytree helpers of the trainer: strong dtypes (so a jitted update's outputs match its inputs and
it never retraces) and a finiteness check over every inexact leaf."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def is_key(x) -> bool:
    return jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def strong(tree):
    """Same values, weak types removed: update's output avals then equal its input's (no retrace)."""
    return jax.tree.map(lambda x: x if is_key(x) else jnp.asarray(x, dtype=x.dtype), tree)


def like(tree, ref):
    """``tree`` cast leaf by leaf to ``ref``'s dtypes (strong types)."""
    return jax.tree.map(lambda x, r: x if is_key(x) else jnp.asarray(x, dtype=r.dtype), tree, ref)


def all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)
