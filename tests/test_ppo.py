"""PPO trainer (jaxemg.rl.ppo) on a tiny pure-JAX env with the posture env's interface.

PointGoalEnv: a 2-D point starts at the origin and must reach a random goal in [-1, 1]^2 within
20 steps (then truncation). Velocity = 0.1 * (a[0:2] + a[2:4]) (residual channels 0-3 move it,
channels 4-11 only cost a small penalty); the switch channel a[12] earns +0.5 when its sign
matches the sign of the observed cue (resampled every step). Leaving [-1.5, 1.5]^2 terminates
with -1. Reward = 5 * (progress towards the goal) + 0.5 * switch match - 0.05 * mean(a[4:12]^2).
Actor obs (6,): goal - pos, cue, step / 20, pos; privileged obs (8,) = obs + goal.

A uniformly random policy scores about 5 per episode (switch 50 %, no net progress); a good one
about 13 (progress ~ 5 * 0.77 + 20 * 0.5 switch bonus).
"""
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from jaxemg import config as C
from jaxemg.rl import ppo

EPISODE = 20


@struct.dataclass
class PointInfo:
    rng: jax.Array
    step: jax.Array
    goal: jax.Array
    truncated: jax.Array


@struct.dataclass
class PointState:
    pos: jax.Array
    cue: jax.Array
    obs: jax.Array
    privileged_obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict
    info: PointInfo


class PointGoalEnv:
    action_size = 13
    observation_size = 6
    privileged_observation_size = 8

    def _obs(self, pos, cue, step, goal):
        obs = jnp.concatenate([goal - pos, cue[None], (step / EPISODE)[None].astype(jnp.float32), pos])
        return obs, jnp.concatenate([obs, goal])

    def reset(self, key):
        k_goal, k_cue, k_rng = jax.random.split(key, 3)
        goal = jax.random.uniform(k_goal, (2,), jnp.float32, -1.0, 1.0)
        cue = jax.random.uniform(k_cue, (), jnp.float32, -1.0, 1.0)
        pos = jnp.zeros(2, jnp.float32)
        step = jnp.int32(0)
        obs, priv = self._obs(pos, cue, step, goal)
        zero = jnp.zeros((), jnp.float32)
        return PointState(pos=pos, cue=cue, obs=obs, privileged_obs=priv, reward=zero, done=zero,
                          metrics={"switch_correct": zero, "distance": jnp.linalg.norm(goal)},
                          info=PointInfo(rng=k_rng, step=step, goal=goal, truncated=zero))

    def step(self, state, action):
        info = state.info
        rng, k_cue = jax.random.split(info.rng)
        a = jnp.clip(action[:12], -1.0, 1.0)
        pos = state.pos + 0.1 * (a[0:2] + a[2:4])
        d_prev = jnp.linalg.norm(info.goal - state.pos)
        d = jnp.linalg.norm(info.goal - pos)
        match = ((action[12] > 0) == (state.cue > 0)).astype(jnp.float32)
        out = jnp.any(jnp.abs(pos) > 1.5)
        reward = 5.0 * (d_prev - d) + 0.5 * match - 0.05 * jnp.mean(jnp.square(a[4:12])) - 1.0 * out
        step = info.step + 1
        truncated = (step >= EPISODE) & ~out
        cue = jax.random.uniform(k_cue, (), jnp.float32, -1.0, 1.0)
        obs, priv = self._obs(pos, cue, step, info.goal)
        return PointState(pos=pos, cue=cue, obs=obs, privileged_obs=priv, reward=reward.astype(jnp.float32),
                          done=(out | truncated).astype(jnp.float32),
                          metrics={"switch_correct": match, "distance": d},
                          info=info.replace(rng=rng, step=step, truncated=truncated.astype(jnp.float32)))


class SizelessPointEnv(PointGoalEnv):
    """Same env without the size attributes: the trainer must infer them via eval_shape."""

    action_size = None
    observation_size = None
    privileged_observation_size = None


CFG = ppo.PPOConfig(num_envs=64, unroll_length=10, num_minibatches=4, update_epochs=4, learning_rate=3e-3,
                    lr_schedule="constant", max_grad_norm=1.0, gamma=0.95, gae_lambda=0.9, clip_eps=0.2,
                    vf_coef=0.5, ent_coef=0.003, actor_hidden=(32, 32), critic_hidden=(32, 32),
                    activation="tanh", init_log_std=-0.5, num_iterations=60)
TINY = C.override(C.override(CFG, "num_envs=8"), "num_minibatches=2")


@pytest.fixture(scope="module")
def trainer():
    return ppo.make_train(PointGoalEnv(), CFG)


@pytest.fixture(scope="module")
def jit_update(trainer):
    return jax.jit(trainer.update)


@pytest.fixture(scope="module")
def jit_init(trainer):
    return jax.jit(trainer.init)


@pytest.mark.slow
def test_learns_point_goal(trainer):
    train = jax.jit(trainer.train, static_argnums=1)
    t0 = time.perf_counter()
    state, m = train(jax.random.PRNGKey(0), CFG.num_iterations)
    jax.block_until_ready(state)
    elapsed = time.perf_counter() - t0
    ret = np.asarray(m["episode_return"])
    acc = np.asarray(m["env/switch_correct"])
    first, last = np.nanmean(ret[:5]), np.nanmean(ret[-5:])
    print(f"\nPPO point-goal: {CFG.num_iterations} its x {CFG.batch_size} steps in {elapsed:.1f} s (incl. compile); "
          f"episode return first 5 its {first:.2f} -> last 5 its {last:.2f}; "
          f"switch accuracy {acc[:5].mean():.2f} -> {acc[-5:].mean():.2f}; "
          f"distance {np.asarray(m['env/distance'])[:5].mean():.2f} -> {np.asarray(m['env/distance'])[-5:].mean():.2f}")
    assert not np.any(np.asarray(m["nonfinite"]))
    assert int(state.iteration) == CFG.num_iterations
    assert int(state.env_steps) == CFG.num_iterations * CFG.batch_size
    assert last > first + 4.0, (first, last)
    assert acc[-5:].mean() > 0.8 and acc[:5].mean() < 0.65
    assert np.asarray(m["env/distance"])[-5:].mean() < 0.6 * np.asarray(m["env/distance"])[:5].mean()
    # The deterministic policy (normalizer folded in) also solves the switch.
    env = trainer.env
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(5), 256))
    act = trainer.policy_fn(state, deterministic=True)(s.obs)
    assert act.shape == (256, 13) and np.all(np.abs(np.asarray(act[:, :12])) <= 1.0)
    assert np.mean(np.sign(np.asarray(act[:, 12])) == np.sign(np.asarray(s.cue))) > 0.9
    stoch = trainer.policy_fn(state, deterministic=False)(s.obs, jax.random.PRNGKey(1))
    assert stoch.shape == (256, 13)


@pytest.mark.slow
def test_update_determinism_and_no_recompile(jit_init, jit_update):
    def two_iterations(seed):
        s = jit_init(jax.random.PRNGKey(seed))
        s, m1 = jit_update(s)
        s, m2 = jit_update(s)
        return s, m2

    a, m = two_iterations(3)
    assert jit_update._cache_size() == 1  # second call reused the first compilation
    b, _ = two_iterations(3)
    c, _ = two_iterations(4)
    assert jit_update._cache_size() == 1
    assert int(a.iteration) == 2 and int(a.env_steps) == 2 * CFG.batch_size
    same = jax.tree.map(lambda x, y: bool(np.array_equal(np.asarray(x), np.asarray(y))),
                        (a.actor_params, a.critic_params, a.obs_stats), (b.actor_params, b.critic_params, b.obs_stats))
    assert all(jax.tree.leaves(same))
    diff = jax.tree.leaves(jax.tree.map(lambda x, y: float(np.max(np.abs(np.asarray(x) - np.asarray(y)))),
                                        a.actor_params, c.actor_params))
    assert max(diff) > 1e-4
    # metrics: every documented key, finite where expected
    for k in ("reward", "episode_return", "episode_length", "episodes", "policy_loss", "value_loss", "entropy",
              "total_loss", "approx_kl", "clip_fraction", "grad_norm", "switch_prob", "learning_rate",
              "explained_variance", "env/switch_correct", "env/distance", "nonfinite"):
        assert k in m, k
    assert not bool(m["nonfinite"]) and 0.0 < float(m["switch_prob"]) < 1.0
    assert float(m["episode_length"]) == EPISODE  # nothing leaves the arena at init


@pytest.mark.slow
def test_rollout_bootstraps_from_pre_reset_obs(trainer, jit_init, jit_update):
    rollout = jax.jit(trainer.rollout)
    s0 = jit_init(jax.random.PRNGKey(0))
    s1, _ = rollout(s0)
    s2, tr = rollout(s1)  # steps 10..19: every episode truncates at the last step
    T, B = CFG.unroll_length, CFG.num_envs
    assert tr.obs.shape == (T, B, 6) and tr.final_privileged_obs.shape == (T, B, 8)
    assert tr.raw_action.shape == (T, B, 13) and tr.log_prob.shape == (T, B)
    trunc = np.asarray(tr.truncated) > 0
    assert trunc[-1].all() and np.asarray(tr.done)[-1].all() and not trunc[:-1].any()
    # pre-reset observation: step / 20 == 1 where truncated; the carried state is the reset one (step 0)
    np.testing.assert_allclose(np.asarray(tr.final_privileged_obs)[-1, :, 3], 1.0)
    np.testing.assert_allclose(np.asarray(s2.env_state.obs)[:, 3], 0.0)
    np.testing.assert_allclose(np.asarray(tr.finished_length)[-1], EPISODE)
    np.testing.assert_allclose(np.asarray(s2.episode_return), 0.0)
    # non-final steps: the final obs is the next step's obs
    np.testing.assert_array_equal(np.asarray(tr.final_privileged_obs)[:-1], np.asarray(tr.privileged_obs)[1:])
    # rollout(state) is exactly the rollout update(state) trains on
    _, m = jit_update(s1)
    np.testing.assert_allclose(float(m["reward"]), float(np.mean(np.asarray(tr.reward))), rtol=1e-6)
    np.testing.assert_allclose(float(m["episode_return"]), float(np.mean(np.asarray(tr.finished_return)[-1])),
                               rtol=1e-5)


@pytest.mark.slow
def test_vmap_train_over_seeds_and_size_inference():
    t = ppo.make_train(SizelessPointEnv(), TINY)
    assert (t.obs_size, t.privileged_obs_size, t.action_size) == (6, 8, 13)
    states, m = jax.jit(jax.vmap(lambda k: t.train(k, 2)))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert m["episode_return"].shape == (2, 2) and states.iteration.shape == (2,)
    assert np.all(np.asarray(states.iteration) == 2) and not np.any(np.asarray(m["nonfinite"]))
    k = np.asarray(states.actor_params["params"]["loc"]["kernel"])
    assert k.shape[0] == 2 and not np.array_equal(k[0], k[1])


def test_nonfinite_flag(jit_init, jit_update):
    state = jit_init(jax.random.PRNGKey(0))
    goal = state.env_state.info.goal.at[0, 0].set(jnp.nan)  # one env's reward turns NaN
    bad = state.replace(env_state=state.env_state.replace(info=state.env_state.info.replace(goal=goal)))
    _, m = jit_update(bad)  # no exception inside jit; the flag reports it
    assert bool(m["nonfinite"])
    assert jit_update._cache_size() == 1


@pytest.mark.parametrize("override, field", [
    ("num_minibatches=3", "num_minibatches"),
    ("num_envs=0", "num_envs"),
    ("learning_rate=-1.0", "learning_rate"),
    ("lr_schedule=cosine", "lr_schedule"),
    ("gamma=1.5", "gamma"),
    ("gae_lambda=-0.1", "gae_lambda"),
    ("clip_eps=0.0", "clip_eps"),
    ("max_grad_norm=0.0", "max_grad_norm"),
    ("activation=gelu", "activation"),
    ("actor_hidden=[32, 0]", "actor_hidden"),
    ("init_log_std=9.0", "init_log_std"),
    ("obs_clip=0.0", "obs_clip"),
])
def test_config_validation_names_field(override, field):
    with pytest.raises(C.ConfigError, match=field):
        C.override(CFG, override)


def test_config_direct_and_docs():
    with pytest.raises(C.ConfigError, match="num_minibatches"):
        ppo.make_train(PointGoalEnv(), ppo.PPOConfig(num_envs=5, unroll_length=3, num_minibatches=2))
    docs = C.field_docs(ppo.PPOConfig)
    import dataclasses
    assert {f.name for f in dataclasses.fields(ppo.PPOConfig)} <= set(docs)
    ppo.PPOConfig().validate()
