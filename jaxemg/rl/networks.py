"""Actor and critic MLPs (flax.linen) for the posture policy.

- :class:`Actor` maps the *normalized* actor observation (..., N) to
  :class:`jaxemg.rl.distributions.HybridParams` (12 residual locs, 12 log-stds, 1 switch logit).
- :class:`Critic` maps the (normalized, privileged) critic observation (..., M) to V (...,).

Initialization: orthogonal kernels with gain sqrt(2) for hidden layers, 0.01 for the policy heads
(so the initial policy is ~ N(0, exp(init_log_std)) with P(crouch) ~ 0.5), 1.0 for the value head;
zero biases. With ``state_dependent_std=False`` the log-std is a free (12,) parameter initialized
to ``init_log_std``; with ``True`` it is a head (gain 0.01) whose *bias* starts at
``init_log_std`` and whose output is clipped to [LOG_STD_MIN, LOG_STD_MAX].

Precision: the MLPs keep JAX's default matmul precision on purpose (TF32 on Hopper GPUs, exact
float32 on CPUs): they are learned functions under policy noise, not geometry. The env they act
in runs its physics and geometry at full precision (``jaxemg.precision``).
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxemg.rl.distributions import NUM_RESIDUALS, HybridParams

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "elu": nn.elu, "swish": nn.swish, "silu": nn.swish, "tanh": jnp.tanh, "relu": nn.relu,
}


def _activation(name: str) -> Callable[[jax.Array], jax.Array]:
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"unknown activation {name!r}; choose from {sorted(ACTIVATIONS)}") from None


def _dense(features: int, gain: float, name: str | None = None, bias_init=nn.initializers.zeros) -> nn.Dense:
    return nn.Dense(features, kernel_init=nn.initializers.orthogonal(gain), bias_init=bias_init, name=name)


class _Torso(nn.Module):
    hidden: Sequence[int]
    activation: str

    @nn.compact
    def __call__(self, x):
        act = _activation(self.activation)
        for i, h in enumerate(self.hidden):
            x = act(_dense(h, math.sqrt(2.0), name=f"hidden_{i}")(x))
        return x


class Actor(nn.Module):
    """Normalized obs (..., N) -> HybridParams(loc (..., 12), log_std (..., 12), switch_logit (...,))."""

    hidden: Sequence[int] = (256, 128, 64)
    activation: str = "elu"
    init_log_std: float = -0.5
    state_dependent_std: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> HybridParams:
        x = _Torso(tuple(self.hidden), self.activation, name="torso")(jnp.asarray(obs, jnp.float32))
        loc = _dense(NUM_RESIDUALS, 0.01, name="loc")(x)
        logit = _dense(1, 0.01, name="switch")(x)[..., 0]
        if self.state_dependent_std:
            log_std = _dense(NUM_RESIDUALS, 0.01, name="log_std",
                             bias_init=nn.initializers.constant(self.init_log_std))(x)
            log_std = jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)
        else:
            log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (NUM_RESIDUALS,))
            log_std = jnp.broadcast_to(log_std, loc.shape)
        return HybridParams(loc=loc, log_std=log_std, switch_logit=logit)


class Critic(nn.Module):
    """Normalized (privileged) obs (..., M) -> value (...,)."""

    hidden: Sequence[int] = (256, 128, 64)
    activation: str = "elu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = _Torso(tuple(self.hidden), self.activation, name="torso")(jnp.asarray(obs, jnp.float32))
        return _dense(1, 1.0, name="value")(x)[..., 0]


def init_networks(key: jax.Array, obs_size: int, priv_size: int, *,
                  actor_hidden: Sequence[int] = (256, 128, 64), critic_hidden: Sequence[int] = (256, 128, 64),
                  activation: str = "elu", init_log_std: float = -0.5, state_dependent_std: bool = False,
                  ) -> tuple[Actor, Critic, dict, dict]:
    """Builds both modules and initializes their parameters from ``key`` (deterministic).

    Returns ``(actor, critic, actor_params, critic_params)``; call ``actor.apply(actor_params, obs)``.
    """
    actor = Actor(hidden=tuple(actor_hidden), activation=activation, init_log_std=init_log_std,
                  state_dependent_std=state_dependent_std)
    critic = Critic(hidden=tuple(critic_hidden), activation=activation)
    k_actor, k_critic = jax.random.split(key)
    actor_params = jax.jit(actor.init)(k_actor, jnp.zeros((1, obs_size), jnp.float32))
    critic_params = jax.jit(critic.init)(k_critic, jnp.zeros((1, priv_size), jnp.float32))
    return actor, critic, actor_params, critic_params
