"""Training of the image VLA (stage 1, or stage 2 with ``semantic``: the demos then carry their
cues, and ``tx`` is :func:`jaxemg.policy.model.stage2_optimizer`'s, which leaves the frozen stage-1
weights bitwise unchanged) in jitted ``lax.scan`` blocks with the demos on the device
(the GPU recipe of issue 31; :mod:`jaxemg.policy.training` is the step-per-call loop of
``train.py``, whose batches numpy gathers on the host).

Each step draws ``batch`` sample indices uniformly (with replacement) from the packed demos
(:func:`jaxemg.policy.device_data.gather`), moves every sample's frames by a random shift of at
most ``shift_pad`` pixels (:func:`jaxemg.policy.augment.random_shift`; trials see the
unshifted images) and, in stage 2, its cue maps by the same shift, takes one optimizer step on
the diffusion loss of :func:`jaxemg.policy.train.diffusion_loss` and updates the EMA weights
(:func:`jaxemg.policy.train_state.advance`). The networks run at JAX's default matmul precision
(TF32 on Hopper GPUs: networks, not geometry; jaxemg/policy/dit.py).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jaxemg.policy.config import PolicyConfig
from jaxemg.policy.augment import random_shift, random_shift_cues
from jaxemg.policy.device_data import DeviceDemos, gather
from jaxemg.policy.model import PolicyStats
from jaxemg.policy.train import diffusion_loss
from jaxemg.policy.train_state import TrainState, advance


def make_update(cfg: PolicyConfig, tx: optax.GradientTransformation, batch: int, shift_pad: int = 0,
                ema_decay: float = 0.0, semantic: bool = False):
    """``update(ts, stats, demos, key) -> (ts, loss)`` (not jitted): one step (module docstring)."""

    def update(ts: TrainState, stats: PolicyStats, demos: DeviceDemos, key: jax.Array):
        k_i, k_s, k_l = jax.random.split(key, 3)
        b = gather(cfg, demos, jax.random.randint(k_i, (batch,), 0, demos.actions.shape[0]))
        if shift_pad > 0 and b.cues is not None and b.cues.heatmap.shape[1:3] != b.obs.images.shape[2:4]:
            raise ValueError(f"shift_pad {shift_pad}: the cue maps {b.cues.heatmap.shape[1:3]} are not at the "
                             f"frames' size {b.obs.images.shape[2:4]}, so one pixel shift cannot move both")
        b = b.replace(obs=b.obs.replace(images=random_shift(b.obs.images, k_s, shift_pad)),
                      cues=random_shift_cues(b.cues, k_s, shift_pad))
        loss, grads = jax.value_and_grad(lambda p: diffusion_loss(cfg, semantic, p, stats, b, k_l))(ts.params)
        updates, opt_state = tx.update(grads, ts.opt_state, ts.params)
        return advance(ts, optax.apply_updates(ts.params, updates), opt_state, ema_decay), loss

    return update


def make_train_loop(cfg: PolicyConfig, tx: optax.GradientTransformation, batch: int, steps: int,
                    shift_pad: int = 0, ema_decay: float = 0.0, scan: bool | None = None, semantic: bool = False):
    """``loop(ts, stats, demos, key) -> (ts, losses (steps,))``: ``steps`` updates of
    :func:`make_update` (step k's key: ``split(key, steps)[k]``), in one jitted ``lax.scan``
    (``scan`` True) or as a host loop over the jitted update (False). None picks the scan on
    accelerators and the host loop on the CPU, where XLA runs this scan body ~2x slower than
    the same update called step by step (52 vs 108 ms per step, EPYC 2 cores; the results are
    the same either way)."""
    update = make_update(cfg, tx, batch, shift_pad, ema_decay, semantic)
    if scan is None:
        scan = jax.default_backend() != "cpu"
    if scan:
        @jax.jit
        def loop(ts, stats, demos, key):
            return jax.lax.scan(lambda c, k: update(c, stats, demos, k), ts, jax.random.split(key, steps))
        return loop
    step = jax.jit(update)

    def host_loop(ts, stats, demos, key):
        losses = []
        for k in jax.random.split(key, steps):
            ts, loss = step(ts, stats, demos, k)
            losses.append(loss)
        return ts, jnp.stack(losses)

    return host_loop
