"""One PPO iteration: rollout, normalizer update, GAE, ``update_epochs`` x ``num_minibatches``
Adam steps and the iteration's metrics (module docstring of :mod:`jaxemg.rl.ppo`)."""
from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from jaxemg.rl import normalizer as N
from jaxemg.rl.collectives import explained_variance, mean
from jaxemg.rl.gae import gae
from jaxemg.rl.tree_util import all_finite, strong


def make_update(cfg, critic, rollout: Callable, sgd_step: Callable, norm_obs: Callable, schedule: Callable) -> Callable:
    """``update(state, axis_name=None) -> (state, metrics)`` of ``cfg`` (a PPOConfig), from the
    rollout and minibatch step functions (:mod:`jaxemg.rl.rollout`, :mod:`jaxemg.rl.ppo_loss`)."""
    T = cfg.unroll_length
    updates_per_iteration = cfg.update_epochs * cfg.num_minibatches

    def update(state, axis_name: str | None = None) -> tuple:
        rng, k_roll, k_perm = jax.random.split(state.rng, 3)
        if axis_name is not None:  # each shard its own rollout and shuffle keys
            shard = jax.lax.axis_index(axis_name)
            k_roll, k_perm = jax.random.fold_in(k_roll, shard), jax.random.fold_in(k_perm, shard)
        state, traj = rollout(state, k_roll)
        obs_stats = N.update(state.obs_stats, traj.obs, axis_name)
        priv_stats = N.update(state.priv_stats, traj.privileged_obs, axis_name)

        priv_n = norm_obs(priv_stats, traj.privileged_obs)
        values = critic.apply(state.critic_params, priv_n)
        next_values = critic.apply(state.critic_params, norm_obs(priv_stats, traj.final_privileged_obs))
        adv, ret = gae(traj.reward, values, next_values, traj.done, traj.truncated, cfg.gamma, cfg.gae_lambda)

        n = traj.reward.shape[0] * traj.reward.shape[1]  # this shard's samples
        if n % cfg.num_minibatches:
            raise ValueError(f"ppo.num_minibatches={cfg.num_minibatches} must divide the samples per shard "
                             f"{traj.reward.shape[1]} envs x {T} steps = {n}")
        flat = lambda x: x.reshape((n,) + x.shape[2:])  # noqa: E731
        data = {"obs": flat(norm_obs(obs_stats, traj.obs)), "priv": flat(priv_n), "raw": flat(traj.raw_action),
                "logp": flat(traj.log_prob), "adv": flat(adv), "ret": flat(ret), "value": flat(values)}

        def epoch(carry, k):
            perm = jax.random.permutation(k, n)
            mbs = jax.tree.map(lambda x: x[perm].reshape((cfg.num_minibatches, -1) + x.shape[1:]), data)
            return jax.lax.scan(functools.partial(sgd_step, axis_name=axis_name), carry, mbs)

        params = {"actor": state.actor_params, "critic": state.critic_params}
        (params, opt_state), losses = jax.lax.scan(epoch, (params, state.opt_state),
                                                   jax.random.split(k_perm, cfg.update_epochs))
        finite = jnp.all(losses.pop("finite")) & all_finite(params) & all_finite((obs_stats, priv_stats))
        if axis_name is not None:
            finite = jax.lax.pmin(finite.astype(jnp.int32), axis_name) > 0
            n = n * jax.lax.axis_size(axis_name)

        def total(x):
            return jnp.sum(x) if axis_name is None else jax.lax.psum(jnp.sum(x), axis_name)

        count = state.iteration * updates_per_iteration
        episodes = total(traj.done)
        metrics = {k: jnp.mean(v) for k, v in losses.items()}
        metrics.update({
            "reward": mean(traj.reward, axis_name),
            "episodes": episodes,
            "episode_return": jnp.where(episodes > 0, total(traj.finished_return) / jnp.maximum(episodes, 1.0),
                                        jnp.nan),
            "episode_length": jnp.where(episodes > 0, total(traj.finished_length) / jnp.maximum(episodes, 1.0),
                                        jnp.nan),
            "switch_prob": mean(traj.switch_prob, axis_name),
            "action_std": mean(traj.action_std, axis_name),
            "value_mean": mean(values, axis_name),
            "explained_variance": explained_variance(values, ret, axis_name),
            "learning_rate": jnp.asarray(schedule(count), jnp.float32),
            "nonfinite": ~finite,
        })
        metrics.update({f"env/{k}": mean(v, axis_name) for k, v in traj.metrics.items()})
        new = state.replace(
            actor_params=params["actor"], critic_params=params["critic"], opt_state=opt_state,
            obs_stats=obs_stats, priv_stats=priv_stats, rng=rng, iteration=state.iteration + 1,
            env_steps=state.env_steps + jnp.int32(n))
        return strong(new), metrics

    return update
