"""Expert building blocks against slow references: the fixed-order sum and LayerNorm, the
timestep features."""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.policy import dit


@pytest.mark.parametrize("n", [1, 7, 384])
@pytest.mark.slow
def test_ordered_sum_and_layer_norm_match_numpy(n):
    x = np.random.default_rng(n).normal(2.0, 3.0, (3, 5, n)).astype(np.float32)
    np.testing.assert_allclose(np.asarray(jax.jit(dit.ordered_sum)(jnp.asarray(x))), x.astype(np.float64).sum(-1),
                               rtol=1e-5, atol=1e-4)
    if n == 1:
        return
    x64 = x.astype(np.float64)
    ref = (x64 - x64.mean(-1, keepdims=True)) / np.sqrt(x64.var(-1, keepdims=True) + 1e-6)
    for ordered in (True, False):
        ln = jax.jit(functools.partial(dit.layer_norm, ordered=ordered))
        np.testing.assert_allclose(np.asarray(ln(jnp.asarray(x))), ref,
                                   rtol=1e-4, atol=1e-4)
    assert dit.layer_norm(jnp.asarray(x, jnp.bfloat16)).dtype == jnp.bfloat16


def test_timestep_features():
    t = jnp.array([0, 7, 99])
    f = np.asarray(dit.timestep_features(t, 8))
    freqs = [math.exp(-math.log(10000.0) * k / 4) for k in range(4)]
    ref = [[math.cos(tt * w) for w in freqs] + [math.sin(tt * w) for w in freqs] for tt in (0, 7, 99)]
    np.testing.assert_allclose(f, np.asarray(ref), rtol=1e-5, atol=1e-5)
