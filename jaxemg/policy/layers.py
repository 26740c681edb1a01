"""Small helpers shared by the policy modules: compute dtypes and initialisers."""
from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def compute_dtype(name: str):
    """jnp dtype of a config's dtype name ("float32" / "bfloat16")."""
    try:
        return DTYPES[name]
    except KeyError:
        raise ValueError(f"dtype: {name!r} is not one of {sorted(DTYPES)}") from None


def flat2d(init):
    """``init`` drawn on the 2-D view (prod(shape[:-1]), shape[-1]) of a >2-D parameter, then
    reshaped. Same distribution for fan-in scaled and shape-free initialisers (a conv kernel's
    fan-in is prod(shape[:-1]) either way), but XLA compiles a rank-4 threefry draw ~8x slower
    than a rank-2 one on CPU (1.7 s vs 0.2 s for a 3x3x3x8 kernel), which dominated init time."""
    def f(key: jax.Array, shape, dtype=jnp.float32):
        shape = tuple(shape)
        if len(shape) <= 2:
            return init(key, shape, dtype)
        return init(key, (math.prod(shape[:-1]), shape[-1]), dtype).reshape(shape)
    return f


LECUN_UNIFORM = flat2d(nn.initializers.variance_scaling(1.0, "fan_in", "uniform"))
"""Kernel init of the encoders and adapters: LeCun-uniform (variance 1 / fan_in)."""
