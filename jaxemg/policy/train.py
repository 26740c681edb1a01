"""Diffusion training step of the policy (both stages).

Loss (DexVLA / Diffusion Policy): for a batch of raw demonstration chunks ``actions`` (B, T, A)
normalised to [-1, 1], ``t ~ U{0..N-1}`` and ``eps ~ N(0, I)`` per sample,
``x_t = sqrt(abar_t) a + sqrt(1 - abar_t) eps`` and ``loss = mean((eps_theta(x_t, t, obs) - eps)^2)``
over the valid steps (``mask`` (B, T), 1 = real step, 0 = padding past an episode's end).
Stage 2 uses the same loss with :func:`jaxemg.policy.model.stage2_optimizer`.
"""
from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from jaxemg.policy import diffusion as D
from jaxemg.policy.augment import random_shift
from jaxemg.policy import normalizer as N
from jaxemg.policy.config import PolicyConfig
from jaxemg.policy.model import Observation, Policy, PolicyStats, normalize_cues, normalize_observation


@flax.struct.dataclass
class Batch:
    """``obs`` raw Observation (B, ...); ``actions`` (B, T, A) raw; ``cues`` batched
    jaxemg.grounding.cues.Cues (stage 2) or None; ``mask`` (B, T) or None (all valid)."""

    obs: Observation
    actions: jax.Array
    cues: Any = None
    mask: Any = None


def diffusion_loss(cfg: PolicyConfig, semantic: bool, params: dict, stats: PolicyStats, batch: Batch,
                   key: jax.Array) -> jax.Array:
    """Scalar epsilon-prediction MSE (module docstring)."""
    a = N.normalize(stats.action, batch.actions)
    b = a.shape[0]
    k_t, k_n = jax.random.split(key)
    t = jax.random.randint(k_t, (b,), 0, cfg.diffusion.train_steps)
    noise = jax.random.normal(k_n, a.shape, jnp.float32)
    x_t = D.add_noise(D.make_schedule(cfg.diffusion).alphas_cumprod, a, noise, t)
    eps = Policy(cfg, semantic).apply({"params": params}, x_t, t, normalize_observation(stats, batch.obs),
                                      normalize_cues(stats, batch.cues))
    err = jnp.mean(jnp.square(eps - noise), axis=-1)            # (B, T)
    if batch.mask is None:
        return jnp.mean(err)
    m = jnp.asarray(batch.mask, jnp.float32)
    return jnp.sum(err * m) / jnp.maximum(jnp.sum(m), 1.0)


SHIFT_STREAM = 0x5317
"""fold_in index of a step's key that draws its image shifts (the loss keeps the step's key, so
runs without shifts are as before)."""


def make_train_step(cfg: PolicyConfig, semantic: bool, tx: optax.GradientTransformation, labels=None,
                    shift_pad: int = 0):
    """Jitted ``step(params, opt_state, stats, batch, key) -> (params, opt_state, metrics)``
    (metrics: ``loss`` before the update, ``grad_norm`` over the trained parameters).

    ``shift_pad`` > 0 moves each sample's observation frames by a random offset of up to that many
    pixels first (:func:`jaxemg.policy.augment.random_shift`, key ``fold_in(key, SHIFT_STREAM)``).

    ``labels``: for stage 2, the "train" / "freeze" pytree of
    :func:`jaxemg.policy.model.stage2_labels` (with ``tx`` from ``stage2_optimizer``). The frozen
    leaves' gradients are then used by nothing (set_to_zero ignores them and ``grad_norm``
    skips them), so XLA drops their computation: no weight gradients of the frozen blocks and
    no backward pass through the observation encoder.
    """
    label_leaves = None if labels is None else jax.tree_util.tree_leaves(labels)

    @jax.jit
    def step(params, opt_state, stats, batch, key):
        if shift_pad > 0:
            shifted = random_shift(batch.obs.images, jax.random.fold_in(key, SHIFT_STREAM), shift_pad)
            batch = batch.replace(obs=batch.obs.replace(images=shifted))
        loss, grads = jax.value_and_grad(
            lambda p: diffusion_loss(cfg, semantic, p, stats, batch, key))(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        g = jax.tree_util.tree_leaves(grads)
        if label_leaves is not None:
            g = [x for x, l in zip(g, label_leaves) if l == "train"]
        return params, opt_state, {"loss": loss, "grad_norm": optax.global_norm(g)}

    return step
