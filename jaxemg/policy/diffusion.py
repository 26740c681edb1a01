"""DDPM noise schedule and the DDIM sampler (eta = 0) of the action expert.

The recipe is DexVLA's (``diffusers.DDIMScheduler(num_train_timesteps=100,
beta_schedule="squaredcos_cap_v2", clip_sample=True, set_alpha_to_one=True, steps_offset=0,
prediction_type="epsilon")``, 10 inference steps; ../shared/research/vla.md section 1):

* betas (float32): ``beta_i = min(1 - abar(i + 1) / abar(i), 0.999)``, ``i = 0..N-1``, with
  ``abar(k) = cos(((k / N) + 0.008) / 1.008 * pi / 2) ** 2`` (evaluated in float64, then cast:
  DexVLA's NaN at the last step came from low-precision betas); ``alphas_cumprod`` =
  float32 cumulative product of ``1 - beta``.
* training: ``x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps``, ``t ~ U{0..N-1}``, the expert
  predicts eps (MSE).
* DDIM timesteps: "leading" spacing (diffusers' default): ``r = N // S``,
  ``t_k = (S - 1 - k) r`` -> 90, 80, ..., 0 for N = 100, S = 10 (note: sampling never starts at
  t = 99); "trailing": ``round(N - k N / S) - 1`` -> 99, 89, ..., 9. The step from ``t`` goes
  to ``t - N // S`` (diffusers' rule for both spacings); below 0 it uses
  ``abar_prev = 1`` (``set_alpha_to_one``) or ``abar_0``.
* one step (eta = 0): ``x0 = (x - sqrt(1 - abar_t) eps) / sqrt(abar_t)``, clipped to
  ``[-c, c]`` when ``clip_sample``; ``x_prev = sqrt(abar_prev) x0 + sqrt(1 - abar_prev) eps``
  (eps is *not* re-derived from the clipped x0, as diffusers' ``use_clipped_model_output=False``).

The sampler starts from ``x_T ~ N(0, I)`` drawn from the key and runs the S steps in one
``lax.scan``; all schedule arithmetic is float32 whatever the expert's compute dtype.
"""
from __future__ import annotations

import math
from typing import Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.policy.config import DiffusionConfig

MAX_BETA = 0.999


def betas_squaredcos_cap_v2(num_steps: int, max_beta: float = MAX_BETA) -> np.ndarray:
    """(num_steps,) float32 betas of the capped squared-cosine schedule (module docstring)."""
    k = np.arange(num_steps + 1, dtype=np.float64) / num_steps
    abar = np.cos((k + 0.008) / 1.008 * math.pi / 2) ** 2
    return np.minimum(1.0 - abar[1:] / abar[:-1], max_beta).astype(np.float32)


def alphas_cumprod(betas: np.ndarray) -> np.ndarray:
    """(N,) float32 abar_t = prod_{i <= t} (1 - beta_i), accumulated in float32."""
    return np.cumprod(np.float32(1.0) - np.asarray(betas, np.float32), dtype=np.float32)


def ddim_timesteps(cfg: DiffusionConfig) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps, previous timesteps), both (S,) int32, in sampling order; a previous
    timestep of -1 means "the clean sample" (abar_prev = 1 or abar_0)."""
    n, s = cfg.train_steps, cfg.sample_steps
    ratio = n // s
    if cfg.spacing == "leading":
        ts = (np.arange(s)[::-1] * ratio).astype(np.int64)
    else:
        ts = np.round(np.arange(n, 0, -n / s)).astype(np.int64) - 1
    prev = ts - ratio
    return ts.astype(np.int32), np.maximum(prev, -1).astype(np.int32)


@flax.struct.dataclass
class Schedule:
    """Float32 constants of one :class:`DiffusionConfig`: ``alphas_cumprod`` (N,), and per DDIM
    step (S,) in sampling order: ``timesteps`` int32, ``abar_t``, ``abar_prev``."""

    alphas_cumprod: jax.Array
    timesteps: jax.Array
    abar_t: jax.Array
    abar_prev: jax.Array


def make_schedule(cfg: DiffusionConfig) -> Schedule:
    """The schedule of ``cfg`` (numpy constants; become jit constants inside a trace)."""
    cfg.validate()
    acp = alphas_cumprod(betas_squaredcos_cap_v2(cfg.train_steps))
    ts, prev = ddim_timesteps(cfg)
    final = np.float32(1.0) if cfg.set_alpha_to_one else acp[0]
    abar_prev = np.where(prev >= 0, acp[np.maximum(prev, 0)], final).astype(np.float32)
    return Schedule(alphas_cumprod=acp, timesteps=ts, abar_t=acp[ts], abar_prev=abar_prev)


def add_noise(acp: jax.Array, x0: jax.Array, noise: jax.Array, t: jax.Array) -> jax.Array:
    """q(x_t | x_0): ``sqrt(abar_t) x0 + sqrt(1 - abar_t) noise``.

    Args:
      acp: (N,) alphas_cumprod; x0, noise: (B, ...) float; t: (B,) int timesteps in [0, N).
    """
    a = jnp.asarray(acp, jnp.float32)[t].reshape((-1,) + (1,) * (x0.ndim - 1))
    return jnp.sqrt(a) * x0 + jnp.sqrt(1.0 - a) * noise


def ddim_step(x: jax.Array, eps: jax.Array, abar_t, abar_prev, clip: float | None) -> jax.Array:
    """One deterministic DDIM update x_t -> x_prev (float32; ``clip=None`` disables clipping)."""
    x = jnp.asarray(x, jnp.float32)
    eps = jnp.asarray(eps, jnp.float32)
    x0 = (x - jnp.sqrt(1.0 - abar_t) * eps) / jnp.sqrt(abar_t)
    if clip is not None:
        x0 = jnp.clip(x0, -clip, clip)
    return jnp.sqrt(abar_prev) * x0 + jnp.sqrt(1.0 - abar_prev) * eps


EpsFn = Callable[..., jax.Array]
"""``eps_fn(x_t (B, ...), t (B,) int32, *args) -> eps (B, ...)``."""


def sample_from(eps_fn: EpsFn, x_T: jax.Array, cfg: DiffusionConfig, *args, per_step=None) -> jax.Array:
    """DDIM from a given x_T (B, ...) over ``cfg.sample_steps`` steps (``lax.scan``); float32.

    ``per_step``: optional pytree whose leaves have a leading axis S = ``cfg.sample_steps`` (one
    slice per step, in sampling order, e.g. conditioning precomputed for every timestep of
    :func:`ddim_timesteps`); when given, ``eps_fn(x, t, step_slice, *args)`` is called instead.
    """
    sched = make_schedule(cfg)
    clip = cfg.clip_range if cfg.clip_sample else None
    batch = x_T.shape[0]

    def body(x, step):
        t, a_t, a_prev, ps = step
        tb = jnp.full((batch,), t, jnp.int32)
        eps = eps_fn(x, tb, *args) if per_step is None else eps_fn(x, tb, ps, *args)
        return ddim_step(x, eps, a_t, a_prev, clip), None

    steps = (jnp.asarray(sched.timesteps), jnp.asarray(sched.abar_t), jnp.asarray(sched.abar_prev), per_step)
    x0, _ = jax.lax.scan(body, jnp.asarray(x_T, jnp.float32), steps)
    return x0


def sample(eps_fn: EpsFn, key: jax.Array, shape: tuple[int, ...], cfg: DiffusionConfig, *args,
           per_step=None) -> jax.Array:
    """DDIM sample of ``shape`` (B, ...) starting from ``x_T = normal(key, shape)``; traceable
    (call it inside jit, or use :data:`sample_jit`). Same key, same result. ``per_step``: see
    :func:`sample_from`."""
    return sample_from(eps_fn, jax.random.normal(key, shape, jnp.float32), cfg, *args, per_step=per_step)


sample_jit = jax.jit(sample, static_argnums=(0, 2, 3))
"""Jitted :func:`sample` (``eps_fn``, ``shape`` and ``cfg`` static; ``*args`` traced)."""

