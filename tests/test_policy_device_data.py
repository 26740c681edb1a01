"""The on-device demo batches and the scanned stage-1 loop (jaxemg.policy.device_data,
jaxemg.policy.device_train) against the host dataset and plain per-step updates."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxemg.grounding.cues import Cues
from jaxemg.policy import augment as AUG
from jaxemg.policy import dataset as DS
from jaxemg.policy import device_data as DD
from jaxemg.policy import device_train as DT
from jaxemg.policy import model as M
from jaxemg.policy.dataset import DemoDataset, fit_stats
from jaxemg.policy.train_state import init_train_state
from jaxemg.policy.training import cpu_policy
from jaxemg.sim import demos as DM


def _episodes(lengths=(5, 20, 3), seed=0, depth=None):
    """(config, episodes): cpu_policy (its expert cut to ``depth`` blocks, every block injected:
    cheaper compiles for the training tests), random episodes of ``lengths`` steps at its image
    size."""
    cfg = cpu_policy()
    if depth is not None:
        cfg = dataclasses.replace(cfg, expert=dataclasses.replace(cfg.expert, depth=depth),
                                  injector=dataclasses.replace(cfg.injector, injected="all")).validate()
    h, w = cfg.obs.image_size
    rng = np.random.default_rng(seed)
    out = []
    for i, T in enumerate(lengths):
        inst = ("put the banana in the bowl", "put the bottle in the basket")[i % 2]
        out.append({"images": rng.integers(0, 256, (T, h, w, 3), dtype=np.uint8),
                    "proprio": rng.normal(size=(T, 7)).astype(np.float32),
                    "actions": rng.normal(size=(T, 7)).astype(np.float32),
                    "instruction_embedding": DM.instruction_embedding(inst, 512),   # recomputed at 16
                    "meta": {"instruction": inst, "task": "t", "seed": i}})
    return cfg, out


def test_gather_equals_the_host_dataset_at_every_boundary():
    cfg, eps = _episodes()
    ds = DemoDataset.build(cfg, eps)
    dev = jax.device_put(DD.pack(cfg, eps))
    idx = np.arange(len(ds))                      # every sample: episode starts, ends, short episodes
    ref, got = ds.samples(idx), jax.jit(lambda d, i: DD.gather(cfg, d, i))(dev, idx)
    for a, b in ((ref.obs.images, got.obs.images), (ref.obs.proprio, got.obs.proprio),
                 (ref.obs.instruction, got.obs.instruction), (ref.actions, got.actions), (ref.mask, got.mask)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _with_cues(eps, seed=1):
    """The episodes with random oracle cue arrays and Gaussian-field cue arrays (both sources)."""
    rng = np.random.default_rng(seed)
    for ep in eps:
        T, H, W = ep["images"].shape[:3]
        ep["target_mask"] = rng.integers(0, 2, (T, H, W), dtype=np.uint8)
        ep["object_mask"] = rng.integers(0, 2, (T, H, W), dtype=np.uint8)
        ep["class_map"] = rng.integers(0, 9, (T, H, W)).astype(np.int32)
        ep["target_pose"] = rng.normal(size=(T, 4)).astype(np.float32)
        for k, shape in zip(DS.FIELD_ARRAYS, ((H, W), (H, W), (H, W, 3), (H, W), (4,))):
            ep[k] = rng.random((T, *shape)).astype(np.float32)
    return eps


@pytest.mark.parametrize("cues", ["oracle", "field"])
def test_gather_with_cues_equals_the_host_dataset(cues):
    cfg, eps = _episodes()
    eps = _with_cues(eps)
    ds = DemoDataset.build(cfg, eps, semantic=True, cues=cues)
    dev = jax.device_put(DD.pack(cfg, eps, cues=cues))
    idx = np.arange(len(ds))
    ref, got = ds.samples(idx), jax.jit(lambda d, i: DD.gather(cfg, d, i))(dev, idx)
    np.testing.assert_array_equal(np.asarray(ref.obs.images), np.asarray(got.obs.images))
    for k in DS.CUE_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(ref.cues, k)), np.asarray(getattr(got.cues, k)), err_msg=k)
    del eps[1]["class_map"]
    with pytest.raises(ValueError, match="episode 1.*class_map"):
        DD.pack(cfg, eps, cues="oracle")


@pytest.mark.slow
def test_stage2_scanned_steps_train_the_injector_and_freeze_the_prior():
    """Two stage-2 updates in one scan with the stage-2 optimizer (a 1-block expert, injected):
    every frozen stage-1 leaf bitwise unchanged, the injector moved, the losses finite; a scan
    equals the host loop."""
    cfg, eps = _episodes((12, 16), depth=1)
    eps = _with_cues(eps)
    params = M.init_stage2(cfg, jax.random.PRNGKey(1), M.init_stage1(cfg, jax.random.PRNGKey(0)))
    tx = M.stage2_optimizer(optax.adam(1e-3), params)
    ts0 = init_train_state(params, tx)
    stats = fit_stats(eps).replace(pose=DS.fit_pose_stats(eps))
    dev = jax.device_put(DD.pack(cfg, eps, cues="oracle"))
    key = jax.random.PRNGKey(5)
    ts, ls = DT.make_train_loop(cfg, tx, 8, 2, semantic=True, scan=True)(ts0, stats, dev, key)
    _, ls_host = DT.make_train_loop(cfg, tx, 8, 2, semantic=True, scan=False)(ts0, stats, dev, key)
    np.testing.assert_allclose(np.asarray(ls), np.asarray(ls_host), rtol=1e-5, atol=1e-6)
    assert np.all(np.isfinite(np.asarray(ls)))
    labels = jax.tree_util.tree_leaves(M.stage2_labels(params))
    pairs = list(zip(labels, jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(ts.params)))
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for lab, a, b in pairs if lab == "freeze")
    assert any(not np.array_equal(np.asarray(a), np.asarray(b)) for lab, a, b in pairs if lab == "train")


def test_pack_rejects_wrong_image_sizes():
    cfg, eps = _episodes()
    eps[1]["images"] = eps[1]["images"][:, :-1]
    try:
        DD.pack(cfg, eps)
    except ValueError as e:
        assert "episode 1" in str(e)
    else:
        raise AssertionError("no error")


def test_random_shift_matches_an_edge_padded_crop():
    rng = np.random.default_rng(1)
    imgs = rng.random((4, 2, 6, 7, 3)).astype(np.float32)
    key, pad = jax.random.PRNGKey(3), 2
    out = np.asarray(AUG.random_shift(jnp.asarray(imgs), key, pad))
    off = np.asarray(jax.random.randint(key, (4, 2), -pad, pad + 1))
    assert np.abs(off).max() > 0
    for b in range(4):
        dy, dx = off[b]
        for f in range(2):                        # one shift for both frames of a sample
            padded = np.pad(imgs[b, f], ((pad, pad), (pad, pad), (0, 0)), mode="edge")
            np.testing.assert_array_equal(out[b, f], padded[pad + dy:pad + dy + 6, pad + dx:pad + dx + 7])
    np.testing.assert_array_equal(np.asarray(AUG.random_shift(jnp.asarray(imgs), key, 0)), imgs)


def test_random_shift_cues_moves_the_cue_maps_with_the_frames():
    """Cue maps shifted with the same key move by the frames' offsets (an edge-padded crop of
    each map); r_t and a zero pad leave them unchanged."""
    rng = np.random.default_rng(2)
    b, h, w, pad, key = 3, 5, 6, 2, jax.random.PRNGKey(7)
    maps = {k: rng.random((b, h, w)).astype(np.float32) for k in ("heatmap", "occupancy", "alpha")}
    cues = Cues(pca=jnp.asarray(rng.random((b, h, w, 3)).astype(np.float32)),
                pose=jnp.asarray(rng.random((b, 4)).astype(np.float32)), **{k: jnp.asarray(v) for k, v in maps.items()})
    out = AUG.random_shift_cues(cues, key, pad)
    off = np.asarray(jax.random.randint(key, (b, 2), -pad, pad + 1))
    assert np.abs(off).max() > 0
    for i in range(b):
        dy, dx = off[i]
        crop = lambda x: np.pad(x, ((pad, pad), (pad, pad)) + ((0, 0),) * (x.ndim - 2), mode="edge")[
            pad + dy:pad + dy + h, pad + dx:pad + dx + w]
        for k, v in maps.items():
            np.testing.assert_array_equal(np.asarray(getattr(out, k))[i], crop(v[i]))
        np.testing.assert_array_equal(np.asarray(out.pca)[i], crop(np.asarray(cues.pca)[i]))
    np.testing.assert_array_equal(np.asarray(out.pose), np.asarray(cues.pose))
    imgs = jnp.asarray(rng.random((b, 2, h, w, 3)).astype(np.float32))       # the frames move the same way
    np.testing.assert_array_equal(np.asarray(AUG.random_shift(imgs, key, pad))[:, 0, ..., 0],
                                  np.asarray(AUG.random_shift_cues(cues.replace(heatmap=imgs[:, 0, ..., 0]), key,
                                                                   pad).heatmap))
    assert AUG.random_shift_cues(cues, key, 0) is cues and AUG.random_shift_cues(None, key, pad) is None


@pytest.fixture(scope="module")
def stage1_loops():
    """(policy config, stats, packed demos on the device, initial TrainState, {scan: loop}) of two
    random episodes and a 1-block expert: the stage-1 loop of 3 updates (batch 8, 2-px shifts,
    EMA 0.9) as one ``lax.scan`` (True) and as the host loop over the jitted update (False),
    each compiled once and shared by the tests below."""
    cfg, eps = _episodes((12, 16), depth=1)
    tx = optax.adam(1e-3)
    loops = {scan: DT.make_train_loop(cfg, tx, 8, 3, shift_pad=2, ema_decay=0.9, scan=scan) for scan in (True, False)}
    return (cfg, fit_stats(eps), jax.device_put(DD.pack(cfg, eps)),
            init_train_state(M.init_stage1(cfg, jax.random.PRNGKey(0)), tx), loops)


@pytest.mark.slow
def test_scanned_loop_equals_step_by_step_updates(stage1_loops):
    cfg, stats, dev, ts0, loops = stage1_loops
    key = jax.random.PRNGKey(5)
    ts_scan, losses = loops[True](ts0, stats, dev, key)
    ts, manual = loops[False](ts0, stats, dev, key)
    np.testing.assert_allclose(np.asarray(losses), manual, rtol=1e-5, atol=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves((ts_scan.params, ts_scan.ema)), jax.tree_util.tree_leaves((ts.params, ts.ema))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
    assert int(ts_scan.step) == 3
    moved = [np.abs(np.asarray(e) - np.asarray(p)).max() for e, p in
             zip(jax.tree_util.tree_leaves(ts_scan.ema), jax.tree_util.tree_leaves(ts_scan.params))]
    assert max(moved) > 0                         # the EMA lags the parameters


@pytest.mark.slow
def test_scanned_loop_learns(stage1_loops):
    """120 updates (40 calls of the 3-update loop that ``scan=None`` picks on this backend: the
    host loop on the CPU) reduce the loss."""
    cfg, stats, dev, ts, loops = stage1_loops
    loop, ls = loops[jax.default_backend() != "cpu"], []
    for i in range(40):
        ts, l3 = loop(ts, stats, dev, jax.random.fold_in(jax.random.PRNGKey(5), i))
        ls += [float(x) for x in np.asarray(l3)]
    assert int(ts.step) == 120
    assert float(np.mean(ls[-30:])) < 0.7 * float(np.mean(ls[:30])), (np.mean(ls[:30]), np.mean(ls[-30:]))
