"""Training state of the scanned (on-device) training loops: parameters, optimizer state, their
exponential moving average and the step count (:mod:`jaxemg.policy.state_policy`,
:mod:`jaxemg.policy.device_train`); the EMA rule also serves :mod:`jaxemg.policy.training`."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct


@struct.dataclass
class TrainState:
    """Parameters, optimizer state and their exponential moving average (EMA; Diffusion Policy
    evaluates EMA weights), plus the step count."""

    params: dict
    opt_state: optax.OptState
    ema: dict
    step: jax.Array


def init_train_state(params: dict, tx: optax.GradientTransformation) -> TrainState:
    return TrainState(params=params, opt_state=tx.init(params), ema=params, step=jnp.zeros((), jnp.int32))


def ema_update(ema: dict, params: dict, step, decay: float) -> dict:
    """The EMA after update ``step`` (0-based) to ``params``: ``ema = d * ema + (1 - d) * params``
    with ``d = min(decay, (1 + k) / (10 + k))`` at step k (the usual warm-up; ``decay`` 0 gives
    ``params``). The one EMA rule of both training loops (PolicyTrainConfig.ema_decay).
    Computed as ``params + d * (ema - params)``: exactly ``params`` at ``d = 0``, and a leaf that
    equals its EMA (stage 2's frozen stage-1 weights) stays bitwise unchanged."""
    k = jnp.asarray(step).astype(jnp.float32)
    d = jnp.minimum(decay, (1.0 + k) / (10.0 + k))
    return jax.tree.map(lambda e, p: p + d * (e - p), ema, params)


def advance(ts: TrainState, params: dict, opt_state: optax.OptState, ema_decay: float) -> TrainState:
    """The state after one optimizer step to (params, opt_state), the EMA by :func:`ema_update`."""
    return TrainState(params=params, opt_state=opt_state, ema=ema_update(ts.ema, params, ts.step, ema_decay),
                      step=ts.step + 1)
