"""Checkpoints: round trip of a mixed pytree with its meta, latest/named steps, retention,
interrupted writes leave the last good checkpoint usable, clear errors."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.rl import checkpoint as ckpt


def _state(x):
    return {"params": {"w": jnp.full((3, 2), x, jnp.float32)}, "count": jnp.int32(x),
            "rng": jax.random.PRNGKey(int(x)), "opt": (jnp.zeros(4), jnp.ones(2, jnp.int32))}


def test_roundtrip_latest_and_named(tmp_path):
    for s in (1, 2, 3, 4):
        ckpt.save(tmp_path, s, _state(float(s)), {"step": s, "config": {"a": [1, 2]}}, max_to_keep=3)
    assert ckpt.steps(tmp_path) == [2, 3, 4]  # retention keeps the newest three
    state, meta = ckpt.restore(tmp_path, _state(0.0))
    assert meta == {"step": 4, "config": {"a": [1, 2]}}
    np.testing.assert_array_equal(np.asarray(state["params"]["w"]), 4.0)
    np.testing.assert_array_equal(np.asarray(state["rng"]), np.asarray(jax.random.PRNGKey(4)))
    assert state["opt"][1].dtype == jnp.int32
    old, meta2 = ckpt.restore(tmp_path, _state(0.0), step=2)
    assert meta2["step"] == 2 and float(old["count"]) == 2
    assert ckpt.restore_meta(tmp_path)["step"] == 4


def test_interrupted_write_keeps_last_good(tmp_path):
    ckpt.save(tmp_path, 10, _state(1.0), {"step": 10})
    # A save killed mid-write leaves orbax's temporary directory behind, never a step directory.
    partial = os.path.join(tmp_path, "checkpoints", "20.orbax-checkpoint-tmp-1234")
    os.makedirs(os.path.join(partial, "state"))
    with open(os.path.join(partial, "state", "junk"), "w") as f:
        f.write("half a checkpoint")
    assert ckpt.latest_step(tmp_path) == 10
    state, meta = ckpt.restore(tmp_path, _state(0.0))
    assert meta["step"] == 10 and float(state["count"]) == 1


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="no finished checkpoint"):
        ckpt.restore(tmp_path, _state(0.0))
    ckpt.save(tmp_path, 5, _state(1.0), {"step": 5})
    with pytest.raises(FileNotFoundError, match=r"no checkpoint 7; available: \[5\]"):
        ckpt.restore(tmp_path, _state(0.0), step=7)


def test_zero_size_leaves_and_structure_mismatch(tmp_path):
    state = {"a": jnp.ones(3), "empty": jnp.zeros((4, 0)), "b": [jnp.int32(2)]}
    ckpt.save(tmp_path, 1, state, {"step": 1})
    back, _ = ckpt.restore(tmp_path, state)
    assert back["empty"].shape == (4, 0)
    np.testing.assert_array_equal(np.asarray(back["a"]), 1.0)
    with pytest.raises(ValueError, match="does not match the expected state"):
        ckpt.restore(tmp_path, {"a": jnp.ones(5), "b": [jnp.int32(0)]})
