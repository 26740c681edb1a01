"""A tiny run directory for the export tests, written without training (seconds, not minutes).

The checkpoint holds a full TrainState of tests/test_train.py's tiny config (C MuJoCo backend,
actor [16]); everything but the actor parameters and the actor normalizer is zeros. The actor
is made non-trivial on purpose: its residual head is scaled up (so many residuals hit the
[-1, 1] clip and the switch logit takes both signs) and its normalizer has absorbed data with
a non-zero mean and per-dimension scales, so the folded normalization is actually checked.
"""
from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg import config as C
from jaxemg.posture.env import PostureEnv
from jaxemg.posture.train_config import TrainConfig
from jaxemg.rl import checkpoint as ckpt
from jaxemg.rl import normalizer as N
from jaxemg.rl.ppo import make_train

TINY = ["env.physics.backend=mujoco", "env.episode_length=20", "ppo.num_envs=4", "ppo.unroll_length=8",
        "ppo.num_minibatches=2", "ppo.update_epochs=1", "ppo.actor_hidden=[16]", "ppo.critic_hidden=[16]",
        "ppo.num_iterations=4", "run.checkpoint_every=2", "run.tensorboard=false"]
STEP = 3


@dataclasses.dataclass
class TinyRun:
    run_dir: str
    cfg: TrainConfig
    env: PostureEnv
    trainer: object
    state: object


def _scale_heads(params, loc: float, switch: float):
    def f(path, x):
        name = jax.tree_util.keystr(path)
        if "'loc'" in name:
            return x * loc if "kernel" in name else x + 0.3
        if "'switch'" in name:
            return x * switch if "kernel" in name else x - 0.1
        return x
    return jax.tree_util.tree_map_with_path(f, params)


def make_tiny_run(run_dir: str, seed: int = 0) -> TinyRun:
    cfg = C.apply_overrides(TrainConfig(), TINY)
    env = PostureEnv(cfg.env)
    trainer = make_train(env, cfg.ppo)
    like = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    state = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), like)
    k_actor, k_critic = jax.random.split(jax.random.PRNGKey(seed + 1))
    actor = trainer.actor.init(k_actor, jnp.zeros((1, env.observation_size), jnp.float32))
    critic = trainer.critic.init(k_critic, jnp.zeros((1, env.privileged_observation_size), jnp.float32))
    actor = _scale_heads(actor, loc=60.0, switch=30.0)
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=env.observation_size)
    scale = np.exp(rng.uniform(-2.0, 1.5, env.observation_size))
    data = (mean + scale * rng.normal(size=(512, env.observation_size))).astype(np.float32)
    stats = N.update(N.update(N.init(env.observation_size), data[:256]), data[256:])
    state = state.replace(actor_params=actor, critic_params=critic, obs_stats=stats,
                          iteration=np.int32(STEP), env_steps=np.int32(STEP * cfg.ppo.batch_size))
    os.makedirs(run_dir, exist_ok=True)
    C.save_json(cfg, os.path.join(run_dir, "config.json"))
    ckpt.save(run_dir, STEP, state, {"config": C.to_dict(cfg), "iteration": STEP,
                                     "env_steps": STEP * cfg.ppo.batch_size, "jax": jax.__version__})
    return TinyRun(run_dir=run_dir, cfg=cfg, env=env, trainer=trainer, state=state)


def random_observations(state, n: int = 1000, seed: int = 0) -> np.ndarray:
    """Observations around the normalizer's mean: 1, 2, 4 std, and 10 % far outside (20 std)."""
    rng = np.random.default_rng(seed)
    mean, std = np.asarray(state.obs_stats.mean), np.sqrt(np.asarray(state.obs_stats.var))
    k = np.array([1.0, 2.0, 4.0, 20.0])[rng.choice(4, size=(n, 1), p=[0.4, 0.3, 0.2, 0.1])]
    return (mean + std * k * rng.normal(size=(n, mean.size))).astype(np.float32)
