"""The PPO rollout: ``unroll_length`` steps of the batched env under the current policy, with
auto-reset of the envs that are done (module docstring of :mod:`jaxemg.rl.ppo`)."""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxemg.rl import distributions as D
from jaxemg.rl.tree_util import like, strong


class Transition(NamedTuple):
    """One rollout, time-major (T, B, ...)."""

    obs: jax.Array
    privileged_obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    final_privileged_obs: jax.Array
    """Privileged obs after the step, before any auto-reset (bootstraps truncations)."""
    switch_prob: jax.Array
    action_std: jax.Array
    finished_return: jax.Array
    """Return of the episode that ended at this step (0 where none ended)."""
    finished_length: jax.Array
    metrics: dict


def make_rollout(v_reset: Callable, v_step: Callable, actor, norm_obs: Callable, unroll_length: int) -> Callable:
    """``rollout(state, key) -> (state, Transition)`` of the batched env functions ``v_reset`` /
    ``v_step``: ``unroll_length`` steps (time-major (T, B, ...)); the state's env state and
    episode accumulators move on, nothing else changes."""
    T = unroll_length

    def auto_reset(nxt, key):
        done = nxt.done > 0

        def reset(_):
            fresh = like(v_reset(jax.random.split(key, done.shape[0])), nxt)

            def pick(f, n):
                mask = done.reshape(done.shape + (1,) * (n.ndim - 1))
                return jnp.where(mask, f, n).astype(n.dtype)

            return jax.tree.map(pick, fresh, nxt)

        return jax.lax.cond(jnp.any(done), reset, lambda _: nxt, None)

    def rollout(state, key: jax.Array) -> tuple:
        def body(carry, k):
            env_state, ep_ret, ep_len = carry
            k_act, k_reset = jax.random.split(k)
            obs, priv = env_state.obs, env_state.privileged_obs
            dist = actor.apply(state.actor_params, norm_obs(state.obs_stats, obs))
            action, raw = D.sample(dist, k_act)
            logp = D.log_prob(dist, raw)
            nxt = strong(v_step(env_state, action))
            reward = nxt.reward.astype(jnp.float32)
            done = nxt.done.astype(jnp.float32)
            ep_ret = ep_ret + reward
            ep_len = ep_len + 1.0
            tr = Transition(
                obs=obs, privileged_obs=priv, raw_action=raw, log_prob=logp, reward=reward, done=done,
                truncated=nxt.info.truncated.astype(jnp.float32), final_privileged_obs=nxt.privileged_obs,
                switch_prob=D.switch_prob(dist), action_std=jnp.mean(dist.std, axis=-1),
                finished_return=ep_ret * done, finished_length=ep_len * done,
                metrics={k: v.astype(jnp.float32) for k, v in nxt.metrics.items()})
            new_env = auto_reset(nxt, k_reset)
            return (new_env, ep_ret * (1.0 - done), ep_len * (1.0 - done)), tr

        carry = (state.env_state, state.episode_return, state.episode_length)
        (env_state, ep_ret, ep_len), traj = jax.lax.scan(body, carry, jax.random.split(key, T))
        return state.replace(env_state=like(env_state, state.env_state), episode_return=ep_ret,
                             episode_length=ep_len), traj

    return rollout
