"""Batched uniform draws: several ``jax.random.uniform`` calls, each from its own key, as one.

XLA compiles every ``jax.random`` call as its own threefry block, and on CPU that dominates the
compile time of code that makes many small draws (the posture env's reset makes ~30; docs/decisions.md,
"Batched uniform draws").

:func:`uniform_many` vmaps one draw over the stacked keys, so XLA sees a single threefry block, and
returns **bitwise the numbers of the separate calls** when the bounds are constants (as in the
posture env, whose reset and step outputs are bitwise those of the separate calls; with traced
bounds XLA may contract the affine map into a multiply-add in one program and not the other:
within 1 ulp). That rests on threefry's partitionable
mode (JAX's default, ``jax_threefry_partitionable``): element i of ``uniform(key, shape)`` depends
only on the key and i, so a draw is the prefix of a longer draw from the same key, reshaped.
With that flag off, the function makes the separate calls instead (same numbers, slower compile).
tests/test_rng.py checks the equality against the plain calls, under jit and vmap.
"""
from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp

Spec = tuple[tuple[int, ...], object, object]
"""(shape, minval, maxval) of one draw; minval / maxval: Python floats or float32 scalars."""


def uniform_many(keys: Sequence[jax.Array], specs: Sequence[Spec]) -> list[jax.Array]:
    """[jax.random.uniform(k, shape, float32, lo, hi) for k, (shape, lo, hi) in zip(keys, specs)].

    Args:
      keys: n PRNG keys (raw uint32 (2,) keys or typed keys), one per draw.
      specs: n (shape, minval, maxval); shapes may differ (they are cut from one (n, max size) draw).
    Returns:
      n float32 arrays of the given shapes, equal to the separate calls (bitwise for constant
      bounds, within 1 ulp for traced ones).
    """
    if len(keys) != len(specs):
        raise ValueError(f"uniform_many: {len(keys)} keys for {len(specs)} draws")
    if not specs:
        return []
    if not jax.config.jax_threefry_partitionable or len(specs) == 1:
        return [jax.random.uniform(k, tuple(s), jnp.float32, lo, hi) for k, (s, lo, hi) in zip(keys, specs)]
    sizes = [math.prod(s) for s, _, _ in specs]
    width = max(max(sizes), 1)
    lo = jnp.stack([jnp.asarray(lo, jnp.float32) for _, lo, _ in specs])
    hi = jnp.stack([jnp.asarray(hi, jnp.float32) for _, _, hi in specs])
    rows = jax.vmap(lambda k, a, b: jax.random.uniform(k, (width,), jnp.float32, a, b))(jnp.stack(list(keys)), lo, hi)
    return [rows[j, :n].reshape(tuple(s)) for j, (n, (s, _, _)) in enumerate(zip(sizes, specs))]
