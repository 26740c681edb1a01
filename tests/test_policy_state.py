"""The privileged-state diffusion policy (issue 31's first rung): samples from demos, training
learns a constant chunk, and a trial actor that acts on proprio + object poses without images.

The tests that compile the network use :data:`SMALL` (the default config with a 1-block expert,
cheaper compiles): they test the sampler, the training step / loop and the actor, not the
network's depth."""
import dataclasses

import jax
import numpy as np
import optax
import pytest

from jaxemg.policy import state_policy as SP
from jaxemg.policy.train_state import init_train_state
from jaxemg.sim import expert as E
from jaxemg.trials import rollout as R

CFG = SP.StatePolicyConfig()
SMALL = dataclasses.replace(CFG, expert=dataclasses.replace(CFG.expert, depth=1)).validate()
"""CFG with a 1-block expert (cheap compiles; chunk, action size and diffusion unchanged)."""


def _episodes(n=2, T=20, K=2, seed=0):
    rng = np.random.default_rng(seed)
    return [{"proprio": rng.uniform(-1, 1, (T, 7)).astype(np.float32),
             "object_poses": rng.uniform(-1, 1, (T, K, 7)).astype(np.float32),
             "actions": rng.uniform(-1, 1, (T, 7)).astype(np.float32)} for _ in range(n)]


def test_samples_chunk_the_actions_and_repeat_the_last():
    eps = _episodes()
    d = SP.samples(eps, CFG.expert.chunk)
    assert d["proprio"].shape == (40, 7) and d["state"].shape == (40, 14)
    assert d["actions"].shape == (40, CFG.expert.chunk, 7)
    a = eps[0]["actions"]
    np.testing.assert_array_equal(d["actions"][3, :5], a[3:8])
    np.testing.assert_array_equal(d["actions"][19], np.broadcast_to(a[-1], (CFG.expert.chunk, 7)))
    np.testing.assert_array_equal(d["state"][20], eps[1]["object_poses"][0].reshape(-1))


@pytest.mark.slow
def test_training_learns_a_constant_chunk():
    """Every sample's chunk is the same action c: after 150 steps (1-block expert), sampled chunks
    are near c (measured: loss ratio 0.11, median |chunk - c| 0.037; after 200 steps 0.11, 0.084)."""
    d = SP.samples(_episodes(T=30), CFG.expert.chunk)
    c = np.linspace(-0.5, 0.5, 7).astype(np.float32)
    d["actions"][:] = c
    d["actions"][0, 0] = c + 0.5          # a range for the min-max normaliser
    stats = SP.fit_stats(d)
    params = SP.init(SMALL, d["state"].shape[1], jax.random.PRNGKey(0))
    tx = optax.adam(3e-3)
    opt, step = tx.init(params), SP.make_train_step(SMALL, tx)
    losses = []
    for s in range(150):
        b = {k: v[(np.arange(32) + 7 * s) % len(v)] for k, v in d.items()}
        params, opt, loss = step(params, opt, stats, b, jax.random.PRNGKey(s))
        losses.append(float(loss))
    assert np.mean(losses[-20:]) < 0.3 * np.mean(losses[:20])
    out = SP.make_sampler(SMALL)(params, stats, d["proprio"][:4], d["state"][:4], jax.random.PRNGKey(9))
    assert out.shape == (4, CFG.expert.chunk, 7)
    assert float(np.median(np.abs(np.asarray(out) - c))) < 0.1


@pytest.mark.slow
def test_state_actor_runs_a_trial_without_images():
    ep = E.run_episode("banana_to_bowl", 0, E.ScriptedExpertConfig(image_size=(0, 0)), max_steps=40)
    d = SP.samples([{"proprio": ep.proprio, "object_poses": ep.object_poses, "actions": ep.actions}],
                   CFG.expert.chunk)
    stats = SP.fit_stats(d)
    actor = SP.StateActor(SMALL, SP.init(SMALL, d["state"].shape[1], jax.random.PRNGKey(1)), stats)
    res, rec = R.run_trial(actor, "banana_to_bowl", 3, R.RolloutConfig(time_budget=0.5), record=True)
    assert res.steps == 15 and res.chunks == 2 and not res.success
    assert rec["images"].shape == (15, 0, 0, 3) and np.all(np.isfinite(rec["actions"]))


@pytest.mark.slow
def test_relative_actions_are_offsets_from_the_chunk_start_and_the_sampler_adds_them_back():
    eps = _episodes()
    a, r = SP.samples(eps, CFG.expert.chunk), SP.samples(eps, CFG.expert.chunk, "relative")
    np.testing.assert_allclose(r["actions"][..., :6], a["actions"][..., :6] - a["proprio"][:, None, :6], atol=1e-6)
    np.testing.assert_array_equal(r["actions"][..., 6], a["actions"][..., 6])
    cfg = dataclasses.replace(SMALL, actions="relative").validate()
    stats = SP.fit_stats(r)
    params = SP.init(cfg, r["state"].shape[1], jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(4)
    p = r["proprio"][:3]
    out_rel = np.asarray(SP.make_sampler(cfg)(params, stats, p, r["state"][:3], key))
    out_abs = np.asarray(SP.make_sampler(SMALL)(params, stats, p, r["state"][:3], key))
    np.testing.assert_allclose(out_rel[..., :6], out_abs[..., :6] + p[:, None, :6], atol=1e-5)
    np.testing.assert_allclose(out_rel[..., 6], out_abs[..., 6], atol=1e-6)
    with pytest.raises(ValueError, match="actions"):
        SP.StatePolicyConfig(actions="delta").validate()


@pytest.mark.slow
def test_train_loop_runs_on_device_and_ema_lags_the_params():
    """The scanned loop's EMA with decay 0 equals the params; with decay it differs from them."""
    d = SP.samples(_episodes(T=30), CFG.expert.chunk)
    stats = SP.fit_stats(d)
    tx = optax.adam(1e-3)
    dev = {k: jax.numpy.asarray(v) for k, v in d.items()}
    p0 = SP.init(SMALL, d["state"].shape[1], jax.random.PRNGKey(0))
    ts0, losses0 = SP.make_train_loop(SMALL, tx, 16, 5, 0.0)(init_train_state(p0, tx), stats, dev, jax.random.PRNGKey(1))
    ts1, losses1 = SP.make_train_loop(SMALL, tx, 16, 5, 0.99)(init_train_state(p0, tx), stats, dev, jax.random.PRNGKey(1))
    assert losses0.shape == (5,) and np.all(np.isfinite(losses0)) and int(ts0.step) == 5
    np.testing.assert_array_equal(losses0, losses1)                      # EMA does not touch training
    same = jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), ts0.ema, ts0.params)
    assert all(jax.tree.leaves(same))
    diff = jax.tree.map(lambda a, b, c: float(np.max(np.abs(a - b))), ts1.ema, ts1.params, p0)
    assert max(jax.tree.leaves(diff)) > 0


def test_gripper_state_adds_the_pad_midpoint_and_object_offsets_from_it():
    rng = np.random.default_rng(3)
    poses, pad = rng.normal(size=(5, 2, 7)), rng.normal(size=(5, 3))
    w, g = SP.state_vector(poses, None, "world"), SP.state_vector(poses, pad, "gripper")
    assert w.shape == (5, 14) and g.shape == (5, 14 + 3 + 6)
    np.testing.assert_allclose(g[:, :14], w)
    np.testing.assert_allclose(g[:, 14:17], pad, rtol=1e-6)
    np.testing.assert_allclose(g[:, 20:23], poses[:, 1, :3] - pad, rtol=1e-5, atol=1e-6)
    eps = _episodes()
    for e in eps:
        e["pad_pos"] = np.zeros((len(e["actions"]), 3), np.float32)
    assert SP.samples(eps, CFG.expert.chunk, state="gripper")["state"].shape == (40, 23)
    with pytest.raises(ValueError, match="state"):
        SP.StatePolicyConfig(state="tcp").validate()
