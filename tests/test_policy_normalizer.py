"""Min-max action normaliser: round trip, [-1, 1] on the data, constant dimensions, errors, and
the statistics stored in / restored from a policy checkpoint."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.policy import checkpoint as PCK
from jaxemg.policy import model as M
from jaxemg.policy import normalizer as N
from jaxemg.policy.config import tiny_config


def _data():
    rng = np.random.default_rng(0)
    x = rng.uniform(-2.0, 3.0, (10, 15, 7)).astype(np.float32)
    x[..., 3] = 0.25                     # a joint the demonstrations never move
    x[..., 6] = np.where(rng.random((10, 15)) < 0.5, 0.0, 0.04)    # binary gripper
    return x


def test_roundtrip_and_range():
    x = _data()
    stats = N.fit(x)
    z = N.normalize(stats, x)
    assert z.shape == x.shape
    np.testing.assert_allclose(np.asarray(N.denormalize(stats, z)), x, rtol=1e-6, atol=1e-6)
    zz = np.asarray(z).reshape(-1, 7)
    live = [0, 1, 2, 4, 5, 6]
    np.testing.assert_allclose(zz[:, live].min(0), -1.0, atol=1e-6)
    np.testing.assert_allclose(zz[:, live].max(0), 1.0, atol=1e-6)
    np.testing.assert_array_equal(zz[:, 3], 0.0)            # constant dim: centred, not divided by ~0
    assert np.all(np.isfinite(zz))
    # Values outside the data range map outside [-1, 1] and still invert.
    y = jnp.asarray(x[0] * 2.0)
    np.testing.assert_allclose(np.asarray(N.denormalize(stats, N.normalize(stats, y))), np.asarray(y),
                               rtol=1e-5, atol=1e-5)


def test_errors():
    with pytest.raises(ValueError, match="non-finite"):
        N.fit(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="at least one sample"):
        N.fit(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="last axis"):
        N.normalize(N.fit(_data()), jnp.zeros((2, 5)))


@pytest.mark.slow
def test_stats_travel_with_the_checkpoint(tmp_path):
    cfg = tiny_config()
    stats = M.PolicyStats(action=N.fit(_data(), range_eps=1e-3),
                          proprio=N.fit(np.random.default_rng(1).normal(size=(50, cfg.obs.proprio_dim))))
    # Stage-2 parameter structure without compiling an init: shapes from eval_shape, seeded values.
    shapes = M.param_shapes(cfg, True)
    rng = np.random.default_rng(2)
    params = jax.tree_util.tree_map(lambda s: jnp.asarray(rng.normal(size=s.shape), s.dtype), shapes)
    PCK.save(tmp_path, 7, cfg, 2, params, stats, meta={"note": "test"})
    cfg2, stage, params2, stats2, meta = PCK.restore(tmp_path)
    assert cfg2 == cfg and stage == 2 and meta["note"] == "test"
    assert "semantic_encoder" in params2 and "sem_proj" in params2["expert"]
    for a, b in zip(jax.tree_util.tree_leaves((params, stats)), jax.tree_util.tree_leaves((params2, stats2))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(stats2.action.range_eps) == np.float32(1e-3)
    x = _data()
    np.testing.assert_array_equal(np.asarray(N.normalize(stats2.action, x)), np.asarray(N.normalize(stats.action, x)))
