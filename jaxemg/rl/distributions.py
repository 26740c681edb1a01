"""Hybrid action distribution of the posture policy: 12 continuous leg residuals + 1 binary
stand/crouch switch.

Continuous part: a **plain diagonal Gaussian** N(loc, exp(log_std)^2) over the 12 residuals.
Samples are *not* squashed; the env applies ``clip(a[:12], -1, 1)`` (``PostureEnv.step``). Why not
tanh-squashed:

- log-prob and entropy are exact and closed-form (tanh has no closed-form entropy, and its
  log-det-Jacobian blows up as |tanh| -> 1, which makes PPO ratios noisy at the action bounds);
- the env already clips, so the executed action is identical in distribution to a clipped
  Gaussian; the PPO ratio is computed on the unclipped sample, which is the standard treatment
  for legged-locomotion PPO and keeps gradients alive at the bounds;
- the KL between two policies (for an adaptive learning-rate schedule) is closed-form too.

Discrete part: Bernoulli(sigmoid(switch_logit)); bit b in {0, 1} (1 = crouch) is sent to the env
as ``2b - 1`` (+1 crouch / -1 stand), matching ``switch_threshold = 0``.

What PPO stores: the ``raw`` array returned by :func:`sample`, shape (..., 13) =
``concat(unclipped residual sample, [2b - 1])``. :func:`log_prob` takes exactly that array
(the bit is decoded as ``raw[..., 12] > 0``). ``raw`` is itself a valid env action (the env clips
the residuals); the ``action`` returned next to it is the same array with the residuals already
clipped to [-1, 1] (what the env executes). Do not pass the clipped ``action`` to
:func:`log_prob` -- at clipped coordinates it would give the density of the bound, not of the
sample.

All functions are pure and batched over any leading axes.
"""
from __future__ import annotations

import math

import flax.struct
import jax
import jax.numpy as jnp

NUM_RESIDUALS = 12
ACTION_SIZE = NUM_RESIDUALS + 1
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@flax.struct.dataclass
class HybridParams:
    """Distribution parameters. ``loc``, ``log_std``: (..., 12); ``switch_logit``: (...,)."""

    loc: jax.Array
    log_std: jax.Array
    switch_logit: jax.Array

    @property
    def std(self) -> jax.Array:
        return jnp.exp(self.log_std)


def from_std(loc: jax.Array, std: jax.Array, switch_logit: jax.Array) -> HybridParams:
    """Builds :class:`HybridParams` from a standard deviation instead of its log."""
    return HybridParams(loc=loc, log_std=jnp.log(std), switch_logit=switch_logit)


def switch_prob(params: HybridParams) -> jax.Array:
    """P(crouch) = sigmoid(switch_logit), shape (...,)."""
    return jax.nn.sigmoid(params.switch_logit)


def _bits_to_channel(bit: jax.Array, dtype) -> jax.Array:
    return (2.0 * bit.astype(dtype) - 1.0)[..., None]


def sample(params: HybridParams, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Draws one action per batch element.

    Returns ``(action, raw)``, both (..., 13): ``raw`` = concat(unclipped Gaussian sample, [2b-1])
    is what PPO stores and :func:`log_prob` takes; ``action`` = the same with the residuals
    clipped to [-1, 1].
    """
    k_gauss, k_bit = jax.random.split(key)
    loc = params.loc
    eps = jax.random.normal(k_gauss, loc.shape, loc.dtype)
    residual = loc + jnp.exp(params.log_std) * eps
    u = jax.random.uniform(k_bit, params.switch_logit.shape, loc.dtype)
    bit = u < jax.nn.sigmoid(params.switch_logit)
    raw = jnp.concatenate([residual, _bits_to_channel(bit, loc.dtype)], axis=-1)
    action = jnp.concatenate([jnp.clip(residual, -1.0, 1.0), raw[..., NUM_RESIDUALS:]], axis=-1)
    return action, raw


def _switch_sign(raw: jax.Array) -> jax.Array:
    """+1 where the stored switch channel says crouch (bit 1), -1 for stand."""
    return jnp.where(raw[..., NUM_RESIDUALS] > 0, 1.0, -1.0).astype(raw.dtype)


def log_prob(params: HybridParams, raw: jax.Array) -> jax.Array:
    """log N(raw[..., :12]; loc, std) summed over 12 dims + log Bernoulli(bit), shape (...,).

    ``raw`` is the (..., 13) array returned by :func:`sample` (unclipped residuals, switch +-1).
    log Bernoulli(b) = log_sigmoid((2b - 1) * logit), stable for any logit.
    """
    residual = raw[..., :NUM_RESIDUALS]
    z = (residual - params.loc) * jnp.exp(-params.log_std)
    gauss = jnp.sum(-0.5 * z * z - params.log_std - _HALF_LOG_2PI, axis=-1)
    bern = jax.nn.log_sigmoid(_switch_sign(raw) * params.switch_logit)
    return gauss + bern


def entropy(params: HybridParams) -> jax.Array:
    """Exact entropy, shape (...,): sum(0.5 log(2 pi e) + log_std) + H(Bernoulli).

    H(Bernoulli(sigmoid(l))) = softplus(l) - l * sigmoid(l) (stable for any l).
    """
    log_std = jnp.broadcast_to(params.log_std, params.loc.shape)
    gauss = jnp.sum(log_std + 0.5 + _HALF_LOG_2PI, axis=-1)
    l = params.switch_logit
    bern = jax.nn.softplus(l) - l * jax.nn.sigmoid(l)
    return gauss + bern


def kl_divergence(p: HybridParams, q: HybridParams) -> jax.Array:
    """Exact KL(p || q), shape (...,): Gaussian part summed over 12 dims + Bernoulli part."""
    var_ratio = jnp.exp(2.0 * (p.log_std - q.log_std))
    diff = (p.loc - q.loc) * jnp.exp(-q.log_std)
    gauss = jnp.sum(0.5 * (var_ratio + diff * diff - 1.0) - (p.log_std - q.log_std), axis=-1)
    pp = jax.nn.sigmoid(p.switch_logit)
    lp1, lp0 = jax.nn.log_sigmoid(p.switch_logit), jax.nn.log_sigmoid(-p.switch_logit)
    lq1, lq0 = jax.nn.log_sigmoid(q.switch_logit), jax.nn.log_sigmoid(-q.switch_logit)
    bern = pp * (lp1 - lq1) + (1.0 - pp) * (lp0 - lq0)
    return gauss + bern


def mode(params: HybridParams) -> jax.Array:
    """Deterministic action (..., 13): clip(loc, -1, 1) and switch = +1 iff logit > 0."""
    bit = params.switch_logit > 0
    return jnp.concatenate([jnp.clip(params.loc, -1.0, 1.0), _bits_to_channel(bit, params.loc.dtype)], axis=-1)
