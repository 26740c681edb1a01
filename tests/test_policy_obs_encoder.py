"""Image readouts of the policy's conv stacks (jaxemg.policy.obs_encoder) and old-run configs."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg import config as C
from jaxemg.policy import checkpoint as PC
from jaxemg.policy import obs_encoder as OE
from jaxemg.policy.config import PolicyConfig, tiny_config


def _reference_spatial_softmax(logits: np.ndarray) -> np.ndarray:
    """Loop over every (sample, channel, pixel): softmax weights times pixel-centre coordinates."""
    n, h, w, k = logits.shape
    out = np.zeros((n, 2 * k))
    for b in range(n):
        for c in range(k):
            z = logits[b, :, :, c].astype(np.float64)
            p = np.exp(z - z.max())
            p /= p.sum()
            for i in range(h):
                for j in range(w):
                    out[b, c] += p[i, j] * ((j + 0.5) / w * 2 - 1)
                    out[b, k + c] += p[i, j] * ((i + 0.5) / h * 2 - 1)
    return out


@pytest.mark.slow
def test_spatial_softmax_matches_the_loop_reference_and_finds_a_peak():
    logits = np.random.default_rng(0).normal(size=(2, 5, 7, 3)).astype(np.float32) * 2
    np.testing.assert_allclose(np.asarray(OE.spatial_softmax(jnp.asarray(logits))),
                               _reference_spatial_softmax(logits), atol=1e-6)
    peak = np.full((1, 6, 8, 1), -50.0, np.float32)
    peak[0, 1, 6, 0] = 50.0                                    # row 1, column 6
    xy = np.asarray(OE.spatial_softmax(jnp.asarray(peak)))[0]
    np.testing.assert_allclose(xy, [(6.5 / 8) * 2 - 1, (1.5 / 6) * 2 - 1], atol=1e-6)


def _blob(col: int) -> np.ndarray:
    img = np.zeros((1, 16, 24, 3), np.float32)
    img[0, 6:10, col:col + 4] = 1.0
    return img


@pytest.mark.slow
def test_spatial_softmax_readout_sees_where_a_blob_is():
    # A blob on a zero background (= the convs' zero padding; zero biases) moved by 8 px, a
    # multiple of the stack's total stride 4, both clear of the borders: the feature maps are the
    # same maps shifted, so a mean pool cannot tell the two images apart while the keypoints'
    # x coordinates move and their y stay.
    a, b = jnp.asarray(_blob(4)), jnp.asarray(_blob(12))
    mean_stack = OE.ConvStack((8, 8), 4, pool="mean")
    pm = mean_stack.init(jax.random.PRNGKey(0), a)
    assert "keypoints" not in pm["params"]
    np.testing.assert_allclose(np.asarray(mean_stack.apply(pm, a)), np.asarray(mean_stack.apply(pm, b)), atol=1e-6)
    stack = OE.ConvStack((8, 8), 4, pool="spatial_softmax")
    params = stack.init(jax.random.PRNGKey(0), a)
    coords = []
    for img in (a, b):
        _, inter = stack.apply(params, img, capture_intermediates=True, mutable=["intermediates"])
        coords.append(np.asarray(OE.spatial_softmax(inter["intermediates"]["keypoints"]["__call__"][0]))[0])
    dx, dy = coords[1][:8] - coords[0][:8], coords[1][8:] - coords[0][8:]
    assert np.max(np.abs(dx)) > 1e-3 and np.max(np.abs(dy)) < 1e-5
    assert not np.allclose(np.asarray(stack.apply(params, a)), np.asarray(stack.apply(params, b)), atol=1e-4)
    with pytest.raises(ValueError, match="pool"):
        OE.ConvStack((8,), 4, pool="max").init(jax.random.PRNGKey(0), a)


def test_bad_pool_is_a_config_error():
    cfg = tiny_config()
    with pytest.raises(C.ConfigError, match="obs.pool"):
        C.validate(dataclasses.replace(cfg, obs=dataclasses.replace(cfg.obs, pool="max")))
    with pytest.raises(C.ConfigError, match="injector.pool"):
        C.validate(dataclasses.replace(cfg, injector=dataclasses.replace(cfg.injector, pool="max")))


def test_configs_saved_before_the_pool_field_load_as_mean_pooling():
    saved = C.to_dict(tiny_config())
    del saved["obs"]["pool"], saved["injector"]["pool"]
    cfg = C.from_dict(PolicyConfig, PC.with_legacy_fields(saved))
    assert cfg.obs.pool == "mean" and cfg.injector.pool == "mean"
    assert "pool" not in saved["obs"]                          # the input is not modified
    now = C.to_dict(tiny_config())                             # a current config keeps its value
    assert C.from_dict(PolicyConfig, PC.with_legacy_fields(now)).obs.pool == "spatial_softmax"
