"""Policy dataset, two-stage training loops and checkpoints (issue 7 item 4), on one tiny
recorded episode (24x32 banana-to-bowl, cues recorded, 40 steps)."""
import dataclasses
import json
import os

import jax
import numpy as np
import pytest

from jaxemg import config as C
from jaxemg.rl.run_config import RunConfig
from jaxemg.policy import checkpoint as PC
from jaxemg.policy import dataset as DS
from jaxemg.sim import demos as DM
from jaxemg.sim import expert as E
from jaxemg.policy import model as M
from jaxemg.policy import training as TR
from jaxemg.rl import checkpoint as RC

STEPS = 40


@pytest.fixture(scope="module")
def episode_file(tmp_path_factory):
    ep = E.run_episode("banana_to_bowl", 0, E.ScriptedExpertConfig(image_size=(24, 32), record_cues=True),
                       max_steps=STEPS)
    return DM.save_episode(tmp_path_factory.mktemp("demos") / "banana_to_bowl" / "ep000_seed0.npz", ep)


@pytest.fixture(scope="module")
def episode(episode_file):
    return DM.load_episode(episode_file)


def _cfg(tmp, log_every=10, checkpoint_every=30, **kw):
    base = dict(run=RunConfig(name="t", runs_dir=str(tmp), log_every=log_every, checkpoint_every=checkpoint_every,
                              tensorboard=False),
                policy=TR.cpu_policy(), tasks=("banana_to_bowl",), stage1_demos=1,
                stage2_demos=1, steps=30, batch_size=8, learning_rate=3e-3)
    return TR.PolicyTrainConfig(**{**base, **kw})


def test_cue_recording_is_optional_and_consistent(episode):
    assert episode["target_mask"].shape == (STEPS, 24, 32) and episode["target_pose"].shape == (STEPS, 4)
    tm, om, cm = episode["target_mask"], episode["object_mask"], episode["class_map"]
    assert tm.any() and om.any() and not (tm & om).any()
    assert np.all((cm > 0) == ((tm | om) > 0))            # class map covers exactly the task objects
    assert np.all(cm[tm > 0] == 1 + E.CUE_CLASSES.index("banana"))
    assert np.all(episode["target_pose"][:, 3] == 0) and 0.05 < episode["target_pose"][0, 0] < 1.0
    short = E.run_episode("banana_to_bowl", 0, E.ScriptedExpertConfig(image_size=(24, 32)), max_steps=3)
    assert short.cues is None and "target_mask" not in DM.episode_arrays(short)
    np.testing.assert_array_equal(short.images, episode["images"][:3])   # recording unchanged


def _reference_sample(ds, e, t):
    """One sample of episode e at step t, written out per sample (the obviously correct twin of
    DemoDataset.samples' packed gather)."""
    ep, F, T = ds.episodes[e], ds.cfg.obs.frames, ds.cfg.expert.chunk
    L = len(ep["actions"])
    steps = np.arange(t, t + T)
    cues = DS.SC.cue_fields(*(ep[k][t] for k in DS.CUE_ARRAYS))
    return (ep["images"][np.clip(np.arange(t - F + 1, t + 1), 0, None)].astype(np.float32) / 255, ep["proprio"][t],
            ds.instructions[e], ep["actions"][np.minimum(steps, L - 1)], (steps < L).astype(np.float32), cues)


def test_dataset_samples_equal_a_per_sample_reference(episode):
    """Two episodes of different lengths (the second a shorter, edited copy): every field of a batch
    that crosses episode starts and ends equals the per-sample reference."""
    other = {k: (v[:17].copy() if isinstance(v, np.ndarray) and len(v) == STEPS else v) for k, v in episode.items()}
    other["images"] = 255 - other["images"]
    other["actions"] = other["actions"] + 0.5
    other["target_mask"] = other["object_mask"].copy()
    ds = DS.DemoDataset.build(TR.cpu_policy(), [episode, other], semantic=True)
    idx = np.array([0, 1, STEPS - 1, STEPS, STEPS + 1, STEPS + 16, 7, STEPS + 9])
    b = ds.samples(idx)
    for n, i in enumerate(idx):
        imgs, prop, inst, acts, mask, cues = _reference_sample(ds, *ds.index[i])
        np.testing.assert_allclose(b.obs.images[n], imgs, rtol=1e-6)     # x / 255 in jnp vs numpy
        np.testing.assert_array_equal(b.obs.proprio[n], prop)
        np.testing.assert_array_equal(b.obs.instruction[n], inst)
        np.testing.assert_array_equal(b.actions[n], acts)
        np.testing.assert_array_equal(b.mask[n], mask)
        for k, v in cues.items():
            np.testing.assert_array_equal(getattr(b.cues, k)[n], v)


def test_dataset_shapes_padding_and_stats(episode):
    cfg = TR.cpu_policy()
    ds = DS.DemoDataset.build(cfg, [episode], semantic=True)
    assert len(ds) == STEPS
    b = ds.samples([0, STEPS - 5, STEPS - 1])
    assert b.obs.images.shape == (3, 2, 24, 32, 3) and b.obs.proprio.shape == (3, 7)
    assert b.obs.instruction.shape == (3, 16) and b.actions.shape == (3, 15, 7)
    imgs = episode["images"].astype(np.float32) / 255
    np.testing.assert_allclose(b.obs.images[0, 0], imgs[0]); np.testing.assert_allclose(b.obs.images[0, 1], imgs[0])
    np.testing.assert_allclose(b.obs.images[1, 0], imgs[STEPS - 6]); np.testing.assert_allclose(b.obs.images[1, 1], imgs[STEPS - 5])
    np.testing.assert_array_equal(b.mask[0], 1)
    np.testing.assert_array_equal(b.mask[1], [1] * 5 + [0] * 10)
    np.testing.assert_array_equal(b.actions[1, :5], episode["actions"][STEPS - 5:])
    np.testing.assert_array_equal(b.actions[1, 5:], np.repeat(episode["actions"][-1:], 10, 0))   # last repeated
    np.testing.assert_array_equal(b.mask[2], [1] + [0] * 14)
    assert b.cues.heatmap.shape == (3, 24, 32) and b.cues.pca.shape == (3, 24, 32, 3) and b.cues.pose.shape == (3, 4)
    np.testing.assert_array_equal(b.cues.heatmap[1], episode["target_mask"][STEPS - 5])
    stats = DS.fit_stats([episode])
    np.testing.assert_array_equal(stats.action.max, episode["actions"].max(0))
    np.testing.assert_array_equal(stats.proprio.min, episode["proprio"].min(0))
    # seeded batches: the same (seed, step) -> the same indices, distinct within a batch
    i1, i2 = ds.batch_indices(8, 3, 5), ds.batch_indices(8, 3, 5)
    np.testing.assert_array_equal(i1, i2)
    assert len(set(i1.tolist())) == 8 and not np.array_equal(i1, ds.batch_indices(8, 3, 6))
    with pytest.raises(ValueError, match="image_size"):
        DS.DemoDataset.build(dataclasses.replace(cfg, obs=dataclasses.replace(cfg.obs, image_size=(16, 16))), [episode])
    no_cues = {k: v for k, v in episode.items() if k not in DS.CUE_ARRAYS}
    with pytest.raises(ValueError, match="record_cues"):
        DS.DemoDataset.build(cfg, [no_cues], semantic=True)


@pytest.fixture(scope="module")
def stage1_run(tmp_path_factory, episode_file):
    tmp = tmp_path_factory.mktemp("runs")
    cfg = _cfg(tmp, demos_dir=str(episode_file.parent.parent), steps=60, checkpoint_every=30)
    state, run_dir = TR.train(cfg, os.path.join(tmp, "s1"), progress=False)
    return cfg, state, run_dir


@pytest.mark.slow
def test_stage1_reduces_the_loss_and_writes_the_run(stage1_run):
    cfg, state, run_dir = stage1_run
    import csv
    rows = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [int(r["step"]) for r in rows] == [10, 20, 30, 40, 50, 60]
    first, last = float(rows[0]["loss"]), float(rows[-1]["loss"])
    assert last < 0.7 * first, (first, last)
    saved = json.load(open(os.path.join(run_dir, "config.json")))
    assert saved["kind"] == "policy" and C.from_dict(TR.PolicyTrainConfig, saved["config"]) == cfg


@pytest.mark.slow
def test_checkpoint_round_trip_restores_config_stats_and_train_state(stage1_run):
    cfg, state, run_dir = stage1_run
    pcfg, stage, params, stats, meta = PC.restore(run_dir)
    assert pcfg == cfg.policy and stage == 1 and meta["step"] == 60
    assert C.from_dict(TR.PolicyTrainConfig, meta["train_config"]) == cfg
    for a, b in zip(jax.tree_util.tree_leaves((params, stats)), jax.tree_util.tree_leaves((state["params"], state["stats"]))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    like = {"opt_state": state["opt_state"], "rng": state["rng"]}
    back = PC.restore_train_state(run_dir, like)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(like)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert PC.restore(run_dir, 30)[4]["step"] == 30


@pytest.mark.slow
def test_resume_continues_bitwise(stage1_run, monkeypatch, capsys):
    """30 steps, stop, then ``train.py --resume`` for 30 more == the 60-step run."""
    cfg, state, run_dir = stage1_run
    two = os.path.join(os.path.dirname(run_dir), "two")
    _, _ = TR.train(cfg, two, progress=False, stop_after=30)
    assert PC.restore(two)[4]["step"] == 30
    with open(os.path.join(two, "metrics.csv"), "a") as f:   # a row logged after the checkpoint
        f.write("40,9,9,9,9\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    monkeypatch.syspath_prepend(root)
    import train

    assert train.main(["--resume", two]) == 0
    _, _, params, stats, meta = PC.restore(two)
    assert meta["step"] == 60
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(state["params"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    import csv
    rows = list(csv.DictReader(open(os.path.join(two, "metrics.csv"))))
    assert [int(r["step"]) for r in rows] == [10, 20, 30, 40, 50, 60]
    ref = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [r["loss"] for r in rows] == [r["loss"] for r in ref]
    assert train.main(["--resume", two, "--set", "stage=2"]) == 2       # stage 2 without init_from
    capsys.readouterr()


@pytest.mark.slow
def test_recipe_options_ema_shift_cosine_resume_bitwise(tmp_path, episode_file):
    """ema_decay + image_shift + lr_schedule="cosine": checkpoints hold the EMA as params (what
    evaluation and stage 2 read), 20 + 20 steps with a stop == 40 in one run (raw weights, EMA,
    losses), and the shifts change the training (same seed, image_shift 0 gives other weights after
    the same 20 steps)."""
    demos = str(episode_file.parent.parent)
    small = TR.cpu_policy()                 # a 1-block expert: the options, not the network, are tested
    small = dataclasses.replace(small, expert=dataclasses.replace(small.expert, depth=1),
                                injector=dataclasses.replace(small.injector, injected="all"))
    cfg = _cfg(tmp_path, demos_dir=demos, steps=40, checkpoint_every=20, ema_decay=0.9, image_shift=2,
               lr_schedule="cosine", warmup_steps=5, policy=small)
    full, run = TR.train(cfg, str(tmp_path / "full"), progress=False)
    _, _, params, _, _ = PC.restore(run)
    leaves = lambda t: [np.asarray(x) for x in jax.tree_util.tree_leaves(t)]   # noqa: E731
    for a, b in zip(leaves(params), leaves(full["ema"])):
        np.testing.assert_array_equal(a, b)
    assert max(float(np.abs(a - b).max()) for a, b in zip(leaves(full["ema"]), leaves(full["params"]))) > 0
    part, two = TR.train(cfg, str(tmp_path / "two"), progress=False, stop_after=20)
    resumed, _ = TR.train(cfg, two, progress=False, resume=True)
    for key in ("params", "ema"):
        for a, b in zip(leaves(resumed[key]), leaves(full[key])):
            np.testing.assert_array_equal(a, b)
    noshift, _ = TR.train(dataclasses.replace(cfg, image_shift=0), str(tmp_path / "noshift"), progress=False,
                          stop_after=20)
    assert max(float(np.abs(a - b).max()) for a, b in zip(leaves(noshift["params"]), leaves(part["params"]))) > 0
    lr = TR.learning_rate(cfg)
    assert float(lr(0)) == 0.0 and float(lr(5)) == pytest.approx(cfg.learning_rate) and float(lr(40)) == 0.0
    with pytest.raises(C.ConfigError, match="lr_schedule"):
        dataclasses.replace(cfg, lr_schedule="step").validate()


@pytest.mark.slow
def test_stage2_starts_equal_and_freezes_the_prior(stage1_run, episode):
    cfg1, s1, run1 = stage1_run
    tmp = os.path.dirname(run1)
    # 0 steps is not a run; sample from init_stage2 directly for the step-0 equality
    cfg2 = _cfg(tmp, stage=2, init_from=run1, steps=10, log_every=5, checkpoint_every=10)
    pcfg, p2_init, stats = TR.stage2_start(cfg2, jax.random.split(jax.random.PRNGKey(cfg2.run.seed))[0])
    # with the r_t normaliser of the stage-2 demos, as train() starts stage 2 (Proj is zero, so
    # the outputs still equal stage 1's), and uncommitted arrays from numpy as restored checkpoints
    # are (rl.checkpoint.subtrees): offline_action_mse / cue_reliance below reuse these compiles
    stats = stats.replace(pose=DS.fit_pose_stats([episode]))
    p2_init, stats = jax.tree.map(lambda x: jax.numpy.asarray(np.asarray(x)), (p2_init, stats))
    ds = DS.DemoDataset.build(pcfg, [episode], semantic=True)
    b = ds.samples([0, 10, 30])
    key = jax.random.PRNGKey(4)
    a1 = M.sample_actions(pcfg, False, s1["params"], s1["stats"], b.obs, None, key)
    a2 = M.sample_actions(pcfg, True, p2_init, stats, b.obs, b.cues, key)
    np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
    own, other = TR.cue_reliance_losses(pcfg, p2_init, stats, b, key)
    assert own == other                               # the zero-initialised Proj ignores the cues
    s2, run2 = TR.train(cfg2, os.path.join(tmp, "s2"), progress=False, episodes=[episode])
    labels = jax.tree_util.tree_leaves(M.stage2_labels(s2["params"]))
    before = jax.tree_util.tree_leaves(p2_init)
    after = jax.tree_util.tree_leaves(s2["params"])
    moved = [not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(before, after)]
    assert all(not m for m, l in zip(moved, labels) if l == "freeze")
    assert any(m for m, l in zip(moved, labels) if l == "train")
    np.testing.assert_array_equal(np.asarray(s2["stats"].action.max), np.asarray(s1["stats"].action.max))
    assert s1["stats"].pose is None                   # stage 1 has no token, so no r_t normaliser
    poses = np.asarray(episode["target_pose"], np.float32)
    np.testing.assert_array_equal(np.asarray(s2["stats"].pose.min), poses.min(0))
    np.testing.assert_array_equal(np.asarray(s2["stats"].pose.max), poses.max(0))
    pcfg2, stage, p_back, stats_back, meta = PC.restore(run2)
    assert stage == 2 and pcfg2 == pcfg and meta["step"] == 10
    np.testing.assert_array_equal(np.asarray(stats_back.pose.max), poses.max(0))
    r = TR.offline_action_mse(run2, [episode], samples=3)   # batch 3: the sampler compiled above
    assert r["stage"] == 2 and np.isfinite(r["action_mse"]) and len(r["action_mse_per_dim"]) == 7
    rel = TR.cue_reliance(run2, [episode], samples=3)   # after 10 steps the token reaches the output
    assert rel["samples"] == 3 and rel["loss_own_cues"] != rel["loss_other_cues"]
    with pytest.raises(ValueError, match="stage-2 metric"):
        TR.cue_reliance(run1, [episode], samples=3)


@pytest.mark.slow
def test_stage2_trains_every_parameter_on_request_and_continues_a_stage2_run(stage1_run, episode):
    """stage2_trainable=("*",) moves the stage-1 weights too; a stage 2 from that stage-2 run starts
    from its parameters and r_t statistics unchanged and freezes as configured; a differing
    injector or an empty pattern list is a ConfigError."""
    _, _, run1 = stage1_run
    tmp = os.path.dirname(run1)
    cfg_a = _cfg(tmp, stage=2, init_from=run1, steps=10, log_every=5, checkpoint_every=10,
                 stage2_trainable=("*",))
    pcfg, p_init, _ = TR.stage2_start(cfg_a, jax.random.PRNGKey(0))
    sa, run_a = TR.train(cfg_a, os.path.join(tmp, "s2_all"), progress=False, episodes=[episode])
    default = jax.tree_util.tree_leaves(M.stage2_labels(p_init))
    moved = [not np.array_equal(np.asarray(x), np.asarray(y))
             for x, y in zip(jax.tree_util.tree_leaves(p_init), jax.tree_util.tree_leaves(sa["params"]))]
    assert sum(m for m, lab in zip(moved, default) if lab == "freeze") > len(default) // 4
    cfg_b = dataclasses.replace(cfg_a, init_from=run_a, stage2_trainable=M.STAGE2_TRAINABLE)
    pcfg_b, p_b, stats_b = TR.stage2_start(cfg_b, jax.random.PRNGKey(1))
    _, _, p_a, stats_a, _ = PC.restore(run_a)
    assert pcfg_b == pcfg
    for x, y in zip(jax.tree_util.tree_leaves((p_a, stats_a)), jax.tree_util.tree_leaves((p_b, stats_b))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert TR.stage2_stats(cfg_b, stats_b, [episode]) is stats_b        # r_t statistics kept
    sb, _ = TR.train(cfg_b, os.path.join(tmp, "s2_cont"), progress=False, episodes=[episode])
    pairs = zip(default, jax.tree_util.tree_leaves(p_b), jax.tree_util.tree_leaves(sb["params"]))
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for lab, x, y in pairs if lab == "freeze")
    other = dataclasses.replace(cfg_b.policy, injector=dataclasses.replace(cfg_b.policy.injector, injected="all"))
    with pytest.raises(C.ConfigError, match="injector differs"):
        TR.stage2_start(dataclasses.replace(cfg_b, policy=other), jax.random.PRNGKey(1))
    with pytest.raises(C.ConfigError, match="stage2_trainable"):
        dataclasses.replace(cfg_b, stage2_trainable=()).validate()


@pytest.mark.slow
def test_pose_statistics_round_trip_and_legacy_checkpoints(tmp_path, episode):
    """A checkpoint with r_t statistics restores them; one without (stage 1, normalize_pose=False,
    or written before the option existed: no "pose_stats" in its meta) restores ``pose=None``."""
    cfg = TR.cpu_policy()
    params = M.init_stage1(cfg, jax.random.PRNGKey(0))
    fitted = DS.fit_stats([episode]).replace(pose=DS.fit_pose_stats([episode]))
    PC.save(tmp_path / "with", 0, cfg, 1, params, fitted, {"step": 0})
    back = PC.restore(tmp_path / "with")[3]
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(fitted)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    PC.save(tmp_path / "without", 0, cfg, 1, params, DS.fit_stats([episode]), {"step": 0})
    assert PC.restore(tmp_path / "without")[3].pose is None
    # as PC.save wrote checkpoints before pose_stats existed: no such key in the meta
    legacy_meta = {"config": C.to_dict(cfg), "stage": 1, "step": 0}
    RC.save(tmp_path / "legacy", 0, {"params": params, "stats": DS.fit_stats([episode])}, legacy_meta)
    assert PC.restore(tmp_path / "legacy")[3].pose is None
    # the key follows the statistics saved, whatever the caller's meta says
    PC.save(tmp_path / "override", 0, cfg, 1, params, fitted, {"step": 0, "pose_stats": False})
    np.testing.assert_array_equal(np.asarray(PC.restore(tmp_path / "override")[3].pose.max),
                                  np.asarray(fitted.pose.max))
    no_cues = {k: v for k, v in episode.items() if k != "target_pose"}
    with pytest.raises(ValueError, match="no target_pose"):
        DS.fit_pose_stats([episode, no_cues])


def test_train_cli_detects_policy_configs(capsys, monkeypatch):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    monkeypatch.syspath_prepend(root)
    import train

    cfg = os.path.join(root, "configs", "policy_cpu.py")
    assert train.main(["--config", cfg, "--help-config"]) == 0
    out = capsys.readouterr().out
    assert "stage = 1" in out and "stage2_demos = 2" in out and "policy.expert.depth = 6" in out
    assert train.main(["--config", cfg, "--set", "stage=2"]) == 2          # no init_from
    assert "init_from" in capsys.readouterr().err
    assert train.main(["--config", cfg, "--set", "stage=3"]) == 2


def test_runs_saved_with_flat_run_fields_still_load(tmp_path):
    """Policy runs saved before the shared RunConfig (name, runs_dir, seed, log_every,
    checkpoint_every, max_to_keep at the top level) load into ``run``."""
    cfg = _cfg(tmp_path, log_every=7, checkpoint_every=21)
    blob = C.to_dict(cfg)
    run = blob.pop("run")
    blob.update(name=run["name"], runs_dir=run["runs_dir"], seed=run["seed"], log_every=7, checkpoint_every=21,
                max_to_keep=run["keep_checkpoints"])
    (tmp_path / "config.json").write_text(json.dumps({"type": "x", "kind": "policy", "config": blob}))
    loaded = TR.load_run_config(str(tmp_path))
    assert loaded == cfg and loaded.run.log_every == 7 and loaded.run.checkpoint_every == 21
