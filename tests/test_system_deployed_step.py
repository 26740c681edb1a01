"""The deployed control step (jaxemg.system.deployed_step), one jitted function, against its
references: the export's numpy controller (observation, actor, blend, leg targets) step by step,
and the VLA's chunks as the trial actor samples them (same keys), executed at the VLA's rate."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.export.runtime import PostureController
from jaxemg.grounding.cues import Cues
from jaxemg.policy import model as M
from jaxemg.policy.config import tiny_config
from jaxemg.system import deployed_step as D
from jaxemg.system.posture_driver import PostureExport


def _sensors(rng, mode_bias: float) -> D.Sensors:
    f = lambda n, s=1.0: (s * rng.standard_normal(n)).astype(np.float32)  # noqa: E731
    g = f(3, 0.1) + np.float32([0, 0, -1])
    return D.Sensors(gravity=g / np.linalg.norm(g), gyro=f(3, 0.3), leg_pos=f(12, 0.5), leg_vel=f(12, 1.0),
                     arm_pos=f(6, 0.5), target=f(3, 0.3), stance_err=f(3, 0.1),
                     target_height=np.float32(abs(rng.standard_normal()) * 0.5),
                     stance_mode=np.float32(rng.random() < mode_bias))


def _tiny_vla(seed: int = 0):
    cfg = tiny_config()
    shapes = M.param_shapes(cfg, True)
    leaves, tree = jax.tree_util.tree_flatten(shapes)
    rng = np.random.default_rng(seed)
    params = jax.tree_util.tree_unflatten(tree, [(0.3 * rng.standard_normal(s.shape)).astype(s.dtype) for s in leaves])
    return cfg, params, M.identity_stats(cfg)


def _arm_obs(cfg, rng) -> D.ArmObs:
    H, W = cfg.obs.image_size
    u = lambda *shape: rng.random(shape).astype(np.float32)  # noqa: E731
    cues = Cues(heatmap=u(H, W), occupancy=u(H, W), pca=u(H, W, 3), alpha=u(H, W), pose=u(4))
    return D.ArmObs(images=rng.random((cfg.obs.frames, H, W, 3)).astype(np.float32),
                    proprio=rng.standard_normal(7).astype(np.float32),
                    instruction=rng.standard_normal(cfg.obs.instruction_dim).astype(np.float32), cues=cues)


@pytest.mark.parametrize("method", ["policy", "rule_switch"])
@pytest.mark.slow
def test_the_posture_part_equals_the_export_s_numpy_controller(export_dir, method):
    export = PostureExport.load(export_dir, method)
    net = D.PostureNet.from_export(export)
    cfg, params, stats = _tiny_vla()
    step = D.make_deployed_step(net, cfg, True, params, stats, execute=4, vla_dt=1 / 30)
    ref = PostureController(export.manifest, export.policy)
    ref.reset(1)
    state = D.initial_state(1, cfg.expert.chunk, jax.random.PRNGKey(0))
    rng = np.random.default_rng(3)
    arm = _arm_obs(cfg, rng)
    modes = set()
    for t in range(25):
        s = _sensors(rng, mode_bias=0.3 if t < 12 else 0.8)
        obs = ref.observation(s.gravity, s.gyro, s.leg_pos, s.leg_vel, s.arm_pos, s.target, s.stance_err,
                              target_height=s.target_height, stance_mode=s.stance_mode)
        np.testing.assert_allclose(D.posture_observation(net, state.blend, state.last, s), obs, atol=1e-6)
        want = ref.act(obs) if method == "policy" else ref.apply(
            np.r_[np.zeros(12, np.float32), 1.0 if s.stance_mode > 0.5 else -1.0])
        state, out = step(state, s, arm)
        np.testing.assert_allclose(out.legs, want.targets_mujoco, atol=2e-5, err_msg=f"tick {t}")
        assert int(out.mode) == int(want.mode) and float(out.blend) == pytest.approx(float(want.blend), abs=1e-6)
        np.testing.assert_allclose(state.last, want.action, atol=2e-5)
        modes.add(int(out.mode))
    assert modes == {0, 1}          # both modes and the blend between them were exercised


@pytest.mark.slow
def test_the_arm_executes_the_actor_s_chunks_at_the_vla_rate():
    """50 Hz posture ticks, 30 Hz VLA actions, 8 executed per chunk: a chunk every 14 ticks, each
    the chunk the trial actor samples with the same key (fold_in(key, k)), its action
    floor(tick * 0.6) at each tick."""
    cfg, params, stats = _tiny_vla(1)
    net = D.PostureNet(hidden=(), loc=None, switch=None, obs_mean=jnp.zeros(1), obs_std=jnp.ones(1),
                       nominal=jnp.zeros((2, 12)), targets=jnp.zeros((2, 12)), lo=-jnp.ones(12), hi=jnp.ones(12),
                       slices=(("gravity", 0, 3),), ctrl_dt=0.02)
    execute, vla_dt = 8, 1 / 30
    step = D.make_deployed_step(net, cfg, True, params, stats, execute, vla_dt)
    assert D.chunk_period(0.02, vla_dt, execute) == 14
    rng = np.random.default_rng(5)
    key = jax.random.PRNGKey(7)
    state = D.initial_state(0, cfg.expert.chunk, key)
    s = _sensors(rng, 0.0)
    arms = [_arm_obs(cfg, rng) for _ in range(3)]
    starts, k = [], 0
    for t in range(30):
        arm = arms[min(len(starts), 2)] if t in (0, 14, 28) else _arm_obs(cfg, rng)   # only sampled obs matter
        state, out = step(state, s, arm)
        if bool(out.new_chunk):
            starts.append(t)
            o = M.Observation(images=jnp.asarray(arm.images)[None], proprio=jnp.asarray(arm.proprio)[None],
                              instruction=jnp.asarray(arm.instruction)[None])
            cues = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], arm.cues)
            ref = np.asarray(M.sample_actions(cfg, True, params, stats, o, cues, jax.random.fold_in(key, k))[0])
            k += 1
        j = int(np.floor((t - starts[-1]) * 0.02 / vla_dt + 1e-6))
        np.testing.assert_allclose(out.arm, ref[j, :6], atol=1e-5, err_msg=f"tick {t}")
        assert float(out.gripper) == pytest.approx(float(ref[j, 6]), abs=1e-5)
    assert starts == [0, 14, 28] and int(state.chunks) == 3
    with pytest.raises(ValueError, match="execute must be"):
        D.make_deployed_step(net, cfg, True, params, stats, cfg.expert.chunk + 1, vla_dt)
