"""The VLA policy (tiny config): zero-init of stage 2 (outputs bitwise equal to stage 1 for every
injection mode), freezing through optax, a real learning check, determinism, configs and errors."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxemg import config as C
from jaxemg.policy import diffusion as D
from jaxemg.policy import model as M
from jaxemg.policy import normalizer as N
from jaxemg.policy.config import EXPERT_PRESETS, InjectorConfig, PolicyConfig, tiny_config
from jaxemg.policy.train import Batch, make_train_step

CFG = tiny_config()
B = 2


def _with(mode):
    return dataclasses.replace(CFG, injector=dataclasses.replace(CFG.injector, injected=mode)).validate()


def _inputs(batch=B, seed=0):
    return M.random_inputs(CFG, batch, jax.random.PRNGKey(seed))


def _xt():
    # normal(PRNGKey(4), (B, T, A)) drawn flat and reshaped: the same values, a cheaper compile
    # (M.flat_draw)
    shape = (B, CFG.expert.chunk, CFG.expert.action_dim)
    return M.flat_draw(jax.random.normal, jax.random.PRNGKey(4), shape), jnp.array([95, 7])


@pytest.fixture(scope="module")
def init1():
    return M.init_stage1(CFG, jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def stage1(init1):
    """Stage-1 parameters perturbed away from their init (AdaLN-Zero gates and the zero final
    layer would otherwise make every output 0), standing in for a trained stage-1 policy."""
    rng = np.random.default_rng(1)
    # in numpy (the same float32 sums as jnp's, without one small compile per leaf shape)
    return jax.tree_util.tree_map(
        lambda v: jnp.asarray(np.asarray(v) + (0.2 * rng.standard_normal(v.shape)).astype(v.dtype)), init1)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _outputs_jit(cfg, semantic, params, stats, obs, cues, key, x, t):
    return (M.sample_actions(cfg, semantic, params, stats, obs, cues, key),
            M.predict_eps(cfg, semantic, params, x, t, M.normalize_observation(stats, obs), cues))


def _outputs(cfg, semantic, params, obs, cues, key, x, t, stats=None):
    """(DDIM action chunk, eps) of one policy (statistics ``STATS`` unless given), in one
    compiled program per canonical config and statistics structure."""
    cfg, semantic = M.canonical(cfg, semantic)
    return _outputs_jit(cfg, semantic, params, STATS if stats is None else stats, obs,
                        cues if semantic else None, key, x, t)


STATS = M.PolicyStats(action=N.fit(np.stack([np.full(7, -0.5), np.linspace(0.1, 2.0, 7)])),
                      proprio=N.identity(CFG.obs.proprio_dim))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["none", "last5", "all", "first5_after_early"])
def test_stage2_starts_bitwise_equal_to_stage1(stage1, mode):
    cfg2 = _with(mode)
    p2 = M.init_stage2(cfg2, jax.random.PRNGKey(7), stage1)
    obs, cues = _inputs()
    key = jax.random.PRNGKey(3)
    x, t = _xt()
    a1, e1 = map(np.asarray, _outputs(CFG, False, stage1, obs, None, key, x, t))
    a2, e2 = map(np.asarray, _outputs(cfg2, True, p2, obs, cues, key, x, t))
    assert np.abs(a1).max() > 0 and np.all(np.isfinite(a1)) and np.abs(e1).max() > 0
    np.testing.assert_array_equal(a2, a1)        # full DDIM samples, same key
    np.testing.assert_array_equal(e2, e1)        # epsilon for the same noisy actions / t / observation
    blocks = cfg2.injected_blocks
    assert sorted(k for k in p2["expert"] if k.startswith("adapters_")) == sorted(f"adapters_{l}" for l in blocks)
    if blocks:
        assert not np.any(np.asarray(p2["expert"]["sem_proj"]["kernel"]))
        # The injection path is live: a nonzero Proj changes the output.
        moved = {**p2, "expert": {**p2["expert"], "sem_proj": jax.tree_util.tree_map(
            lambda v: v + 0.3, p2["expert"]["sem_proj"])}}
        e3 = np.asarray(_outputs(cfg2, True, moved, obs, cues, key, x, t)[1])
        assert np.abs(e3 - e1).max() > 1e-4


def test_untrained_expert_predicts_zero(init1):
    """AdaLN-Zero: zero gates and a zero final layer make the initial expert output exactly 0."""
    obs, _ = _inputs()
    _, eps = _outputs(CFG, False, init1, obs, None, jax.random.PRNGKey(3), *_xt())
    np.testing.assert_array_equal(np.asarray(eps), 0.0)


def test_sampling_is_deterministic_per_key(stage1):
    obs, _ = _inputs()
    a, _ = _outputs(CFG, False, stage1, obs, None, jax.random.PRNGKey(3), *_xt())
    b, _ = _outputs(CFG, False, stage1, obs, None, jax.random.PRNGKey(3), *_xt())
    c, _ = _outputs(CFG, False, stage1, obs, None, jax.random.PRNGKey(4), *_xt())
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.allclose(np.asarray(a), np.asarray(c))
    # Raw actions lie inside the demonstrations' range (DDIM clips x0 to [-1, 1]).
    lo, hi = np.asarray(STATS.action.min), np.asarray(STATS.action.max)
    assert np.all(np.asarray(a) >= lo - 1e-5) and np.all(np.asarray(a) <= hi + 1e-5)


def _toy_batch(n=8):
    obs, cues = _inputs(n, seed=5)
    # Chunks that depend on the observation: a ramp whose slope is the first proprio value.
    ramp = jnp.linspace(0.0, 1.0, CFG.expert.chunk)[None, :, None]
    actions = 0.8 * obs.proprio[:, None, :] * ramp + 0.1 * jnp.arange(7)[None, None, :] / 7
    return Batch(obs=obs, actions=actions, cues=cues)


@pytest.fixture(scope="module")
def stage2_run(stage1):
    """30 stage-2 steps (last five blocks injected, Adam through the freezing optimizer) on a
    fixed toy batch, with the loss at fixed evaluation keys before and after."""
    cfg2 = _with("last5")
    p2 = M.init_stage2(cfg2, jax.random.PRNGKey(7), stage1)
    stats = M.identity_stats(cfg2)
    batch = _toy_batch()
    tx = M.stage2_optimizer(optax.adam(3e-3), p2)
    step = make_train_step(cfg2, True, tx, M.stage2_labels(p2))
    eval_keys = jax.random.split(jax.random.PRNGKey(99), 4)

    def eval_loss(p, opt):
        # The step's "loss" is computed before its update: evaluate with the compiled step and
        # discard the update (no second compile).
        return float(np.mean([step(p, opt, stats, batch, k)[2]["loss"] for k in eval_keys]))

    params, opt = p2, tx.init(p2)
    first = eval_loss(params, opt)
    for i in range(30):
        params, opt, metrics = step(params, opt, stats, batch, jax.random.PRNGKey(i))
        assert np.isfinite(float(metrics["loss"]))
    return p2, params, first, eval_loss(params, opt)


@pytest.mark.slow
def test_training_reduces_the_loss_on_a_toy_batch(stage2_run):
    _, _, first, last = stage2_run
    assert first > 0.5 and last < 0.6 * first, (first, last)


def test_stage2_freezes_everything_but_injector_and_head(stage2_run):
    before, after, _, _ = stage2_run
    labels = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_flatten_with_path(M.stage2_labels(before))[0]}
    before = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_flatten_with_path(before)[0]}
    after = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_flatten_with_path(after)[0]}
    trained = [k for k, v in labels.items() if v == "train"]
    frozen = [k for k, v in labels.items() if v == "freeze"]
    assert any("semantic_encoder" in k for k in trained) and any("sem_proj" in k for k in trained)
    assert any("adapters_5" in k for k in trained) and any("final_layer" in k for k in trained)
    assert any("blocks_0" in k for k in frozen) and any("obs_encoder" in k for k in frozen)
    assert not any("adapter" in k or "semantic" in k for k in frozen)
    for k in frozen:
        np.testing.assert_array_equal(np.asarray(after[k]), np.asarray(before[k]), err_msg=k)
    unchanged = [k for k in trained if np.array_equal(np.asarray(after[k]), np.asarray(before[k]))]
    assert not unchanged, f"trainable parameters that did not move: {unchanged}"


def test_random_inputs_are_the_per_field_draws():
    """random_inputs draws each field flat in one program: the values of the plain draws of the
    field's shape (a rank-5, a bounded uniform and a normal field checked)."""
    obs, cues = _inputs()
    k = jax.random.split(jax.random.PRNGKey(0), 8)
    np.testing.assert_array_equal(obs.images, jax.random.uniform(k[0], obs.images.shape))
    np.testing.assert_array_equal(obs.proprio, jax.random.uniform(k[1], obs.proprio.shape, minval=-1.0, maxval=1.0))
    np.testing.assert_array_equal(cues.pose, jax.random.normal(k[6], cues.pose.shape))
    assert obs.images.shape == (B, CFG.obs.frames, 16, 16, 3) and cues.pca.shape == (B, 16, 16, 3)
    np.testing.assert_array_equal(cues.alpha, 1.0)


def test_injected_blocks_per_mode_and_size():
    h = EXPERT_PRESETS["H"].depth
    assert InjectorConfig(injected="last5").blocks(h) == (27, 28, 29, 30, 31)      # paper: L-4..L (1-based 28..32)
    assert InjectorConfig(injected="first5_after_early").blocks(h) == (11, 12, 13, 14, 15)   # after PointVLA's 11
    assert InjectorConfig(injected="all").blocks(h) == tuple(range(32))
    assert InjectorConfig(injected="none").blocks(h) == ()
    assert InjectorConfig(injected="first5_after_early").blocks(12) == (4, 5, 6, 7, 8)        # ScaleDP-S / -B
    assert InjectorConfig(injected="first5_after_early", early_blocks=2).blocks(12) == (2, 3, 4, 5, 6)
    assert InjectorConfig(injected=(9, 3)).blocks(12) == (3, 9)
    # From override strings, as the ablation configs set them.
    cfg = C.apply_overrides(PolicyConfig(expert=EXPERT_PRESETS["H"]), ["injector.injected=all"])
    assert cfg.injected_blocks == tuple(range(32))
    cfg = C.apply_overrides(cfg, ["injector.injected=(11, 12, 13)"])
    assert cfg.injected_blocks == (11, 12, 13)


def test_config_errors_name_the_bad_value():
    with pytest.raises(C.ConfigError, match="'late5'"):
        InjectorConfig(injected="late5").validate()
    with pytest.raises(C.ConfigError, match=r"out of range for depth 8"):
        PolicyConfig(injector=InjectorConfig(injected=(3, 8))).validate()      # ScaleDP-Ti: 8 blocks
    with pytest.raises(C.ConfigError, match="repeated"):
        InjectorConfig(injected=(1, 1)).validate()
    with pytest.raises(C.ConfigError, match="needs depth >= early_blocks"):
        InjectorConfig(injected="first5_after_early", early_blocks=6).blocks(8)
    with pytest.raises(C.ConfigError, match="divisible"):
        dataclasses.replace(EXPERT_PRESETS["Ti"], heads=3).validate()


def test_shape_errors_are_clear(stage1):
    obs, cues = _inputs()
    x = jnp.zeros((B, 15, 7))
    nobs = M.normalize_observation(STATS, obs)
    with pytest.raises(ValueError, match=r"noisy actions: expected \(B, 15, 7\)"):
        M.predict_eps(CFG, False, stage1, jnp.zeros((B, 16, 7)), jnp.zeros((B,), jnp.int32), nobs)
    with pytest.raises(ValueError, match="images: expected"):
        M.predict_eps(CFG, False, stage1, x, jnp.zeros((B,), jnp.int32), nobs.replace(images=nobs.images[:, :1]))
    cfg2 = _with("last5")
    p2 = M.init_stage2(cfg2, jax.random.PRNGKey(7), stage1)
    with pytest.raises(ValueError, match="needs the grounding cues"):
        M.predict_eps(cfg2, True, p2, x, jnp.zeros((B,), jnp.int32), nobs)
    with pytest.raises(ValueError, match=r"cues.heatmap: expected \(2, 16, 16\)"):
        M.predict_eps(cfg2, True, p2, x, jnp.zeros((B,), jnp.int32), nobs, cues.replace(heatmap=cues.heatmap[:, :8]))
    with pytest.raises(ValueError, match="different config"):
        M.init_stage2(dataclasses.replace(cfg2, expert=dataclasses.replace(cfg2.expert, width=64, heads=4)),
                      jax.random.PRNGKey(0), stage1)


@pytest.mark.slow
def test_hoisted_sampler_matches_the_plain_loop(stage1):
    """sample_actions precomputes the AdaLN vectors of all DDIM steps and the adapter outputs;
    the reference runs the whole expert (conditioning included) inside every step."""
    cfg2 = _with("last5")
    p2 = M.init_stage2(cfg2, jax.random.PRNGKey(7), stage1)
    p2["expert"]["sem_proj"] = jax.tree_util.tree_map(lambda v: v + 0.3, p2["expert"]["sem_proj"])
    obs, cues = _inputs()
    key = jax.random.PRNGKey(3)

    @jax.jit
    def reference(params, obs, cues, key):
        model = M.Policy(cfg2, True)
        nobs = M.normalize_observation(STATS, obs)
        cond, sem = model.apply({"params": params}, nobs, cues, method=M.Policy.encode)
        eps_fn = lambda x, t: model.apply({"params": params}, x, t, cond, sem, method=M.Policy.denoise)  # noqa: E731
        z = D.sample(eps_fn, key, (B, CFG.expert.chunk, CFG.expert.action_dim), cfg2.diffusion)
        return N.denormalize(STATS.action, z)

    fast = np.asarray(_outputs(cfg2, True, p2, obs, cues, key, *_xt())[0])
    np.testing.assert_allclose(fast, np.asarray(reference(p2, obs, cues, key)), rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_pose_normaliser_is_applied_once_in_sampling_and_loss(stage1):
    """With ``stats.pose`` set, the sampler and the training loss see r_t min-max normalised:
    the same outputs as raw-pose statistics (pose None) fed a hand-normalised r_t, and other
    outputs than the raw r_t (so the normaliser is neither skipped nor applied twice)."""
    from jaxemg.policy.train import Batch, diffusion_loss

    cfg2 = _with("last5")
    p2 = M.init_stage2(cfg2, jax.random.PRNGKey(7), stage1)
    p2["expert"]["sem_proj"] = jax.tree_util.tree_map(lambda v: v + 0.3, p2["expert"]["sem_proj"])
    obs, cues = _inputs()
    lo, hi = np.array([0.3, -0.2, 0.0, 0.0], np.float32), np.array([0.6, 0.2, 0.4, 0.0], np.float32)
    raw_pose = np.array([[0.45, 0.1, 0.2, 0.0], [0.35, -0.15, 0.05, 0.0]], np.float32)
    cues = cues.replace(pose=jnp.asarray(raw_pose))
    with_pose = STATS.replace(pose=N.fit(np.stack([lo, hi])))
    by_hand = cues.replace(pose=jnp.asarray((raw_pose - (lo + hi) / 2) / np.where(hi - lo < 1e-4, 1.0, (hi - lo) / 2)))
    key = jax.random.PRNGKey(3)
    # raw-pose statistics: the program of test_stage2_starts_bitwise_equal_to_stage1[last5]
    a_hand = np.asarray(_outputs(cfg2, True, p2, obs, by_hand, key, *_xt())[0])
    a_raw = np.asarray(_outputs(cfg2, True, p2, obs, cues, key, *_xt())[0])
    batch = Batch(obs=obs, actions=jnp.asarray(a_raw), cues=cues)

    @jax.jit
    def with_pose_stats(p2, with_pose, batch, by_hand, key):
        """The sampler with r_t statistics and both losses, in one compiled program."""
        return (M.sample_actions(cfg2, True, p2, with_pose, batch.obs, batch.cues, key),
                diffusion_loss(cfg2, True, p2, with_pose, batch, key),
                diffusion_loss(cfg2, True, p2, STATS, batch.replace(cues=by_hand), key))

    a_norm, l_norm, l_hand = with_pose_stats(p2, with_pose, batch, by_hand, key)
    a_norm = np.asarray(a_norm)
    np.testing.assert_allclose(a_norm, a_hand, rtol=1e-6, atol=1e-6)
    assert np.max(np.abs(a_norm - a_raw)) > 1e-4
    np.testing.assert_allclose(float(l_norm), float(l_hand), rtol=1e-6)
    assert M.normalize_cues(STATS, cues) is cues and M.normalize_cues(with_pose, None) is None
