"""Generalized advantage estimation with separate termination and truncation.

Time-major arrays, all (T, B):

- ``rewards[t]``      reward of the transition s_t -> s_{t+1}.
- ``values[t]``       V(s_t).
- ``next_values[t]``  V(s_{t+1}) of the *true* next state. After an auto-reset the env's state is
  already the new episode's first state; for such a step the caller must pass the value of the
  final state of the old episode (the pre-reset observation), not of the reset one. For a
  terminated step the value is ignored (it may be anything, even NaN).
- ``dones[t]``        1 if the episode ended at step t (terminated *or* truncated).
- ``truncations[t]``  1 if it ended because of the time limit (not a failure).

Definitions (boundary = dones or truncations, termination = dones and not truncations, so a
truncation counts as an episode end whether or not the caller also set ``dones``):

    delta_t = r_t + gamma * (1 - termination_t) * next_values[t] - values[t]
    A_t     = delta_t + gamma * lam * (1 - boundary_t) * A_{t+1},     A_T = 0
    R_t     = A_t + values[t]           (the critic's regression target, TD(lambda) return)

So a termination cuts the bootstrap (the value of a terminal state is 0); a truncation keeps the
bootstrap from ``next_values`` (the episode could have continued) but cuts the recursion, since
A_{t+1} belongs to the next episode. The last step t = T-1 bootstraps from next_values[T-1].
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def gae(rewards: jax.Array, values: jax.Array, next_values: jax.Array, dones: jax.Array,
        truncations: jax.Array, gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
    """Returns ``(advantages, returns)``, both (T, B) like ``rewards`` (see the module doc)."""
    dtype = jnp.result_type(rewards, values, next_values)
    rewards, values, next_values = (jnp.asarray(x, dtype) for x in (rewards, values, next_values))
    done_b = jnp.asarray(dones).astype(bool)
    trunc_b = jnp.asarray(truncations).astype(bool)
    boundary = (done_b | trunc_b).astype(dtype)
    terminal = (done_b & ~trunc_b).astype(dtype)

    # where(), not a multiply: next_values of a terminated step may be anything (even NaN).
    bootstrap = jnp.where(terminal > 0, jnp.zeros_like(next_values), next_values)
    deltas = rewards + gamma * bootstrap - values
    decay = gamma * lam * (1.0 - boundary)

    def body(next_adv, xs):
        delta, d = xs
        adv = delta + d * next_adv
        return adv, adv

    _, advantages = jax.lax.scan(body, jnp.zeros_like(deltas[0]), (deltas, decay), reverse=True)
    return advantages, advantages + values
