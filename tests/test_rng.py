"""jaxemg.rng.uniform_many: bitwise the numbers of separate jax.random.uniform calls (mixed
shapes, ranges and key kinds; eager, jit and vmap), clear errors; the env's batched draws keep
its randomization inside the configured ranges."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.rng import uniform_many

SPECS = [((), 0.0, 1.0), ((3,), -0.5, 0.25), ((12,), 0.8, 1.2), ((2, 3), -1.0, 1.0), ((17,), 0.0, 2.0 * np.pi),
         ((1,), -0.02, 0.02)]


def _plain(keys, specs):
    return [jax.random.uniform(k, s, jnp.float32, lo, hi) for k, (s, lo, hi) in zip(keys, specs)]


@pytest.mark.parametrize("typed", [False, True])
@pytest.mark.slow
def test_equals_separate_calls_eager_and_jit(typed):
    root = jax.random.key(4) if typed else jax.random.PRNGKey(4)
    keys = list(jax.random.split(root, len(SPECS)))
    for got, want in zip(uniform_many(keys, SPECS), _plain(keys, SPECS)):
        assert got.shape == want.shape and got.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    jitted = jax.jit(lambda k: uniform_many(list(jax.random.split(k, len(SPECS))), SPECS))(root)
    for got, want in zip(jitted, _plain(keys, SPECS)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.slow
def test_equals_separate_calls_under_vmap():
    """Constant bounds (the env's case): bitwise. Traced bounds: XLA may fuse the affine map of
    the two programs differently (one multiply-add contracted, the other not), so within 1 ulp."""
    roots = jax.random.split(jax.random.PRNGKey(9), 64)

    def const(k):
        ks = list(jax.random.split(k, len(SPECS)))
        return uniform_many(ks, SPECS), _plain(ks, SPECS)

    got, want = jax.jit(jax.vmap(const))(roots)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    # a real draw: spread over the range, not one repeated value
    assert np.unique(np.asarray(got[2])).size == 64 * 12

    def traced(k, hi):
        ks = list(jax.random.split(k, 3))
        specs = [((), 0.0, hi), ((5,), -hi, hi), ((), 1.0, 1.0 + hi)]
        return uniform_many(ks, specs), _plain(ks, specs)

    got, want = jax.jit(jax.vmap(traced))(roots, jnp.linspace(0.1, 3.0, 64))
    for g, w in zip(got, want):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1.2e-7, atol=0)


def test_errors_and_trivial_cases():
    keys = list(jax.random.split(jax.random.PRNGKey(0), 2))
    with pytest.raises(ValueError, match="2 keys for 1 draws"):
        uniform_many(keys, SPECS[:1])
    assert uniform_many([], []) == []
    (one,) = uniform_many(keys[:1], [((4,), 2.0, 3.0)])
    np.testing.assert_array_equal(np.asarray(one), np.asarray(jax.random.uniform(keys[0], (4,), jnp.float32, 2.0, 3.0)))
