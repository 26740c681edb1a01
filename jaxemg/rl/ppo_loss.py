"""The PPO loss (clipped surrogate, clipped value loss, entropy bonus) and one Adam step on a
minibatch, optionally data-parallel (module docstring of :mod:`jaxemg.rl.ppo`)."""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import optax

from jaxemg.rl import distributions as D
from jaxemg.rl.collectives import mean, var
from jaxemg.rl.tree_util import all_finite


def make_sgd_step(actor, critic, optimizer: optax.GradientTransformation, cfg) -> tuple[Callable, Callable]:
    """``(loss_fn(params, mb, axis_name=None) -> (total, aux), sgd_step((params, opt_state), mb,
    axis_name=None) -> ((params, opt_state), aux))`` for ``cfg`` (a PPOConfig)."""

    def loss_fn(params, mb, axis_name=None):
        dist = actor.apply(params["actor"], mb["obs"])
        logp = D.log_prob(dist, mb["raw"])
        log_ratio = logp - mb["logp"]
        ratio = jnp.exp(log_ratio)
        adv = mb["adv"]
        if cfg.normalize_advantage:
            if axis_name is None:
                adv = (adv - jnp.mean(adv)) / (jnp.std(adv) + 1e-8)
            else:  # the global minibatch's statistics (constants: no gradient flows through them)
                adv = (adv - mean(adv, axis_name)) / (jnp.sqrt(var(adv, axis_name)) + 1e-8)
        pg = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps) * adv))
        value = critic.apply(params["critic"], mb["priv"])
        v_err = jnp.square(value - mb["ret"])
        if cfg.clip_value_loss:
            v_clip = mb["value"] + jnp.clip(value - mb["value"], -cfg.clip_eps, cfg.clip_eps)
            v_err = jnp.maximum(v_err, jnp.square(v_clip - mb["ret"]))
        v_loss = 0.5 * jnp.mean(v_err)
        ent = jnp.mean(D.entropy(dist))
        total = pg + cfg.vf_coef * v_loss - cfg.ent_coef * ent
        aux = {"policy_loss": pg, "value_loss": v_loss, "entropy": ent, "total_loss": total,
               "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
               "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > cfg.clip_eps).astype(jnp.float32))}
        return total, aux

    def sgd_step(carry, mb, axis_name=None):
        params, opt_state = carry
        (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb, axis_name)
        if axis_name is not None:
            # Every shard's loss is the mean over its equal-sized slice: the gradient of the global
            # minibatch loss is the mean of the shards' gradients (and likewise the aux means).
            grads, aux = jax.lax.pmean((grads, aux), axis_name)
        gnorm = optax.global_norm(grads)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        aux["grad_norm"] = gnorm
        aux["finite"] = all_finite(aux)
        return (params, opt_state), aux

    return loss_fn, sgd_step
