"""Checkpoints: round trip of a mixed pytree with its meta, latest/named steps, retention,
interrupted writes leave the last good checkpoint usable, clear errors; damaged checkpoints
(fallback in one line, none readable, set aside on resume, never overwritten); the actor's
network saved beside its parameters (rl.saved_actor)."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from checkpoint_helpers import files_of, truncate_array_files
from jaxemg.rl import checkpoint as ckpt
from jaxemg.rl import saved_actor as SA
from jaxemg.rl.ppo import PPOConfig


def _state(x):
    return {"params": {"w": jnp.full((3, 2), x, jnp.float32)}, "count": jnp.int32(x),
            "rng": jax.random.PRNGKey(int(x)), "opt": (jnp.zeros(4), jnp.ones(2, jnp.int32))}


@pytest.mark.slow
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


# ---------------------------------------------------------------------------- damaged checkpoints
def _big_state(x):
    """A state whose array data lands in OCDBT data files (incompressible, not inlined in the manifest)."""
    w = jax.random.normal(jax.random.PRNGKey(int(x)), (64, 32))
    return {"w": w, "n": jnp.int32(x), "b": jnp.arange(300.0) * x}


@pytest.mark.slow
def test_damaged_latest_falls_back_in_one_line_and_is_kept(tmp_path, capfd):
    for s in (1, 2, 3):
        ckpt.save(tmp_path, s, _big_state(float(s)), {"step": s})
    bad_dir = ckpt.step_dir(tmp_path, 3)
    truncate_array_files(bad_dir)
    before = files_of(bad_dir)
    capfd.readouterr()
    lines = []
    state, meta = ckpt.restore(tmp_path, _big_state(0.0), warn=lines.append)
    assert meta["step"] == 2 and float(state["n"]) == 2
    np.testing.assert_array_equal(np.asarray(state["b"]), np.arange(300.0) * 2)
    assert len(lines) == 2
    assert lines[0].startswith(f"checkpoint 3 at {bad_dir} is damaged: ") and "\n" not in lines[0]
    assert lines[1] == f"using checkpoint 2 of {tmp_path}, the newest that reads"
    # orbax's concurrent reads of the damaged step print nothing of their own
    assert capfd.readouterr().err == ""
    # the other readers fall back alike; a named damaged step does not fall back
    fields, meta = ckpt.restore_fields(tmp_path, _big_state(0.0), ("b",), warn=None)
    assert meta["step"] == 2 and float(fields["b"][1]) == 2.0
    with pytest.raises(ckpt.DamagedCheckpoint, match=r"^checkpoint 3 at .* is damaged: ") as e:
        ckpt.restore(tmp_path, _big_state(0.0), step=3, warn=None)
    assert e.value.step == 3 and e.value.path == bad_dir
    # evaluation-style reads change nothing on disk
    assert ckpt.steps(tmp_path) == [1, 2, 3] and files_of(bad_dir) == before


def test_none_readable_is_one_error(tmp_path):
    for s in (1, 2):
        ckpt.save(tmp_path, s, _big_state(float(s)), {"step": s})
        truncate_array_files(ckpt.step_dir(tmp_path, s))
    lines = []
    with pytest.raises(ckpt.NoReadableCheckpoint) as e:
        ckpt.restore(tmp_path, _big_state(0.0), warn=lines.append)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"no checkpoint of run {str(tmp_path)!r} reads: all 2 are damaged")
    assert "steps 2, 1" in msg and lines == []  # the error says it all
    assert isinstance(e.value, ckpt.CheckpointError) and [d.step for d in e.value.damaged] == [2, 1]


@pytest.mark.slow
def test_resume_sets_damaged_aside_and_saves_never_overwrite(tmp_path):
    for s in (1, 2, 3):
        ckpt.save(tmp_path, s, _big_state(float(s)), {"step": s})
    truncate_array_files(ckpt.step_dir(tmp_path, 3))
    before = files_of(ckpt.step_dir(tmp_path, 3))
    lines = []
    _, meta = ckpt.restore(tmp_path, _big_state(0.0), warn=lines.append, set_aside_damaged=True)
    moved = os.path.join(tmp_path, ckpt.DAMAGED_DIR, "3")
    assert meta["step"] == 2 and len(lines) == 3
    assert lines[2] == f"moved damaged checkpoint 3 to {moved} (kept; this run will save step 3 afresh)"
    assert files_of(moved) == before and ckpt.steps(tmp_path) == [1, 2]
    # the continued run saves step 3 afresh; a step that exists is never written over
    ckpt.save(tmp_path, 3, _big_state(30.0), {"step": 3})
    assert ckpt.restore(tmp_path, _big_state(0.0), warn=None)[1]["step"] == 3
    with pytest.raises(FileExistsError, match="checkpoint 2 exists"):
        ckpt.save(tmp_path, 2, _big_state(20.0), {"step": 2})
    assert float(ckpt.restore(tmp_path, _big_state(0.0), step=2)[0]["n"]) == 2
    # a second damaged step 3 goes beside the first, not over it
    truncate_array_files(ckpt.step_dir(tmp_path, 3))
    ckpt.restore(tmp_path, _big_state(0.0), warn=None, set_aside_damaged=True)
    assert sorted(os.listdir(os.path.join(tmp_path, ckpt.DAMAGED_DIR))) == ["3", "3.1"]
    assert files_of(moved) == before


def test_unreadable_meta_is_damage_and_mismatch_is_not(tmp_path):
    ckpt.save(tmp_path, 1, _big_state(1.0), {"step": 1})
    ckpt.save(tmp_path, 2, _big_state(2.0), {"step": 2})
    meta_file = os.path.join(ckpt.step_dir(tmp_path, 2), "meta", "metadata")
    with open(meta_file, "r+b") as f:
        f.truncate(5)
    lines = []
    assert ckpt.restore_meta(tmp_path, warn=lines.append)["step"] == 1
    assert "checkpoint 2 at" in lines[0] and "JSONDecodeError" in lines[0]
    # a readable checkpoint of another structure is no damage: no fallback, the mismatch named
    with pytest.raises(ValueError, match="does not match the expected state") as e:
        ckpt.restore(tmp_path, {"w": jnp.ones(5)}, step=1)
    assert not isinstance(e.value, ckpt.DamagedCheckpoint)


# ---------------------------------------------------------------------------- the actor's network
def test_actor_spec_from_meta_and_legacy_config():
    ppo = PPOConfig(actor_hidden=(32, 16), activation="tanh", obs_clip=4.0, init_log_std=-1.0)
    meta = {"actor": SA.actor_meta(ppo, 58)}
    spec = SA.actor_spec(meta)
    assert spec == SA.ActorSpec(hidden=(32, 16), activation="tanh", obs_size=58, obs_clip=4.0, init_log_std=-1.0)
    shapes = spec.param_shapes()["params"]
    assert shapes["torso"]["hidden_0"]["kernel"].shape == (58, 32) and shapes["loc"]["kernel"].shape == (16, 12)
    # a checkpoint written before the actor entry: the resolved config's ppo section + the stored size
    legacy = {"config": {"ppo": {"actor_hidden": [32, 16], "activation": "tanh", "obs_clip": 4.0,
                                 "init_log_std": -1.0}}}
    assert SA.actor_spec(legacy, 58) == spec
    with pytest.raises(ckpt.CheckpointError, match=r"lacks config\.ppo\.actor_hidden, config\.ppo\.obs_clip, "
                                                   r"the actor normalizer"):
        SA.actor_spec({"config": {"ppo": {"activation": "elu"}}}, None, "checkpoint 5 of 'r'")
    with pytest.raises(ckpt.CheckpointError, match="'actor' entry lacks obs_size"):
        SA.actor_spec({"actor": {"hidden": [8], "activation": "elu", "obs_clip": 5.0}})
    # equal specs, equal (hash-alike) policy functions: one jit cache key per network
    assert SA.DeterministicActor(spec) == SA.DeterministicActor(SA.actor_spec(legacy, 58))
    assert hash(SA.DeterministicActor(spec)) == hash(SA.DeterministicActor(SA.actor_spec(legacy, 58)))
