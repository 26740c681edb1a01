"""ScaleDP action expert: DiT blocks with AdaLN-Zero over the noisy action chunk (flax.linen).

Inputs ``x`` (B, T, A) noisy normalised actions (T = chunk 15, A = 7: 6 arm joint targets +
gripper), ``t`` (B,) int diffusion timesteps, ``cond`` (B, C) the observation embedding, and in
stage 2 ``sem`` (B, S) the semantic token z_sem; output eps (B, T, A) float32.

    h = x_embed(x) + pos_embed                              (B, T, d), learned (1, T, d) positions
    c = t_embed(t) + cond_embed(cond)                       (B, d): ONE conditioning vector
    p = sem_proj(sem)                                       (B, d), zero-initialised (stage 2)
    for l in 0..L-1:
        h = blocks_l(h, c)                                  AdaLN-Zero DiT block (below)
        if l injected: h = h + adapters_l(p)[:, None, :]    PointVLA-style residual, all T tokens
    eps = final_layer(h, c)                                 adaLN (shift, scale) + Linear(d -> A)

Block (ScaleDP / DiT; vla.md "JAX-port notes"): ``(shift1, scale1, gate1, shift2, scale2, gate2)
= Linear(d -> 6d)(SiLU(c))`` (zero-initialised, so every block starts as the identity),
``h += gate1 * Attn(LN(h) (1 + scale1) + shift1)``, ``h += gate2 * MLP(LN(h) (1 + scale2) +
shift2)``; LayerNorm without affine parameters, eps 1e-6 (:func:`layer_norm`); attention is non-causal multi-head
self-attention over the T action tokens (fused qkv Linear(d -> 3d), output Linear(d -> d));
MLP = Linear(d -> r d), GELU (tanh), Linear(r d -> d). Timestep features: 256-d
``[cos(t f_k), sin(t f_k)]``, ``f_k = 10000^(-k / 128)``, then Linear-SiLU-Linear (normal 0.02
init); other Linear kernels Xavier-uniform, biases 0; the final layer's modulation and output
Linear are zero-initialised (DiT), so an untrained expert predicts eps = 0.

``dtype`` is the compute dtype (float32 or bfloat16); LayerNorm statistics and the attention
softmax run in float32 either way, and eps is returned in float32. Matmuls keep JAX's default
precision on purpose (TF32 on Hopper GPUs for float32; bfloat16 where chosen): a learned network,
not geometry (``jaxemg.precision`` is for the latter).
"""
from __future__ import annotations

import functools
import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxemg.policy.config import ExpertConfig
from jaxemg.policy.injector import Adapter
from jaxemg.policy.layers import compute_dtype as _dtype
from jaxemg.policy.layers import flat2d

_xavier = nn.initializers.xavier_uniform()
_zeros = nn.initializers.zeros


def timestep_features(t: jax.Array, dim: int, max_period: float = 10000.0) -> jax.Array:
    """(B,) timesteps -> (B, dim) float32 ``[cos(t f), sin(t f)]`` (DiT's order)."""
    half = dim // 2
    freqs = jnp.exp(-math.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    args = jnp.asarray(t, jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.cos(args), jnp.sin(args)], axis=-1)


def modulate(x: jax.Array, shift: jax.Array, scale: jax.Array) -> jax.Array:
    """x (B, T, d) * (1 + scale (B, d)) + shift (B, d)."""
    return x * (1 + scale[:, None, :]) + shift[:, None, :]


def ordered_sum(x: jax.Array) -> jax.Array:
    """Sum over the last axis in a fixed order: halve while the length is even (pairwise adds
    of the two halves), then add the remaining odd number of columns left to right.

    Only elementwise adds of slices, so the result does not depend on how XLA fuses the
    producer of ``x`` into the reduction (a plain ``reduce`` is emitted differently inside and
    outside a fusion, which changes float32 rounding)."""
    n = x.shape[-1]
    while n > 1 and n % 2 == 0:
        n //= 2
        x = x[..., :n] + x[..., n:]
    s = x[..., 0]
    for i in range(1, n):
        s = s + x[..., i]
    return s


def layer_norm(x: jax.Array, eps: float = 1e-6, ordered: bool = True) -> jax.Array:
    """LayerNorm over the last axis without affine parameters, statistics in float32 (two-pass:
    mean, then the mean of squared deviations); returns x's dtype.

    ``ordered``: the sums use :func:`ordered_sum`, whose rounding does not depend on XLA's
    fusion decisions (the stage-2 zero-init test compares two differently fused programs
    bitwise: with a plain reduce, an adapter add fused into the next block's LayerNorm changed
    its float32 reduction order, ~3e-7 on CPU). ``False``: ``jnp.sum`` (XLA's reduce)."""
    xf = x.astype(jnp.float32)
    total = ordered_sum if ordered else (lambda v: jnp.sum(v, axis=-1))
    inv_n = 1.0 / x.shape[-1]
    xc = xf - (total(xf) * inv_n)[..., None]
    var = total(xc * xc) * inv_n
    return (xc * jax.lax.rsqrt(var + eps)[..., None]).astype(x.dtype)


class TimestepEmbedder(nn.Module):
    """(B,) int timesteps -> (B, width)."""

    width: int
    freq_dim: int = 256
    dtype: str = "float32"

    @nn.compact
    def __call__(self, t: jax.Array) -> jax.Array:
        dt = _dtype(self.dtype)
        init = nn.initializers.normal(0.02)
        h = nn.Dense(self.width, dtype=dt, kernel_init=init, name="fc1")(timestep_features(t, self.freq_dim))
        return nn.Dense(self.width, dtype=dt, kernel_init=init, name="fc2")(nn.silu(h))


class SelfAttention(nn.Module):
    """Non-causal multi-head self-attention over the tokens of (B, T, d)."""

    width: int
    heads: int
    dtype: str = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        dt = _dtype(self.dtype)
        b, t, _ = x.shape
        hd = self.width // self.heads
        qkv = nn.Dense(3 * self.width, dtype=dt, kernel_init=_xavier, name="qkv")(x)
        q, k, v = jnp.split(qkv.reshape(b, t, 3, self.heads, hd), 3, axis=2)
        out = jax.nn.dot_product_attention(q[:, :, 0], k[:, :, 0], v[:, :, 0])   # (B, T, heads, hd)
        return nn.Dense(self.width, dtype=dt, kernel_init=_xavier, name="proj")(out.reshape(b, t, self.width))


class DiTBlock(nn.Module):
    """AdaLN-Zero DiT block (module docstring). ``modulation(c)`` (B, 6d) depends only on the
    conditioning vector; ``__call__(x, mod)`` (B, T, d) -> (B, T, d)."""

    width: int
    heads: int
    mlp_ratio: float = 4.0
    dtype: str = "float32"
    ordered_ln: bool = True

    def setup(self):
        dt = _dtype(self.dtype)
        self.adaLN_modulation = nn.Dense(6 * self.width, dtype=dt, kernel_init=_zeros)
        self.attn = SelfAttention(self.width, self.heads, self.dtype)
        self.fc1 = nn.Dense(int(round(self.mlp_ratio * self.width)), dtype=dt, kernel_init=_xavier)
        self.fc2 = nn.Dense(self.width, dtype=dt, kernel_init=_xavier)

    def modulation(self, c: jax.Array) -> jax.Array:
        return self.adaLN_modulation(nn.silu(c))

    def __call__(self, x: jax.Array, mod: jax.Array) -> jax.Array:
        shift1, scale1, gate1, shift2, scale2, gate2 = jnp.split(mod, 6, axis=-1)
        ln = functools.partial(layer_norm, ordered=self.ordered_ln)
        x = x + gate1[:, None, :] * self.attn(modulate(ln(x), shift1, scale1))
        h = self.fc2(nn.gelu(self.fc1(modulate(ln(x), shift2, scale2)), approximate=True))
        return x + gate2[:, None, :] * h


class FinalLayer(nn.Module):
    """adaLN (shift, scale) + Linear(d -> A), both zero-initialised: (B, T, d) -> (B, T, A)."""

    width: int
    out_dim: int
    dtype: str = "float32"
    ordered_ln: bool = True

    def setup(self):
        dt = _dtype(self.dtype)
        self.adaLN_modulation = nn.Dense(2 * self.width, dtype=dt, kernel_init=_zeros)
        self.linear = nn.Dense(self.out_dim, dtype=dt, kernel_init=_zeros)

    def modulation(self, c: jax.Array) -> jax.Array:
        return self.adaLN_modulation(nn.silu(c))

    def __call__(self, x: jax.Array, mod: jax.Array) -> jax.Array:
        shift, scale = jnp.split(mod, 2, axis=-1)
        return self.linear(modulate(layer_norm(x, ordered=self.ordered_ln), shift, scale))


class ActionExpert(nn.Module):
    """The ScaleDP expert (module docstring) with optional adapters after ``injected`` blocks.

    ``__call__(x, t, cond, sem)`` is the whole forward pass (training, init). Its three parts are
    separate methods so that the sampler can hoist what does not change between DDIM steps:
    ``condition(t, cond)`` -> c, ``modulations(c)`` -> every block's AdaLN vectors (computed for
    all sampling steps in one batched matmul per block), ``injections(sem)`` -> every adapter's
    output A_l(Proj(z_sem)) (once per chunk), and ``trunk(x, mods, inj)`` -> eps.
    Parameter names: ``x_embed``, ``pos_embed``, ``t_embed``, ``cond_embed``, ``blocks_<l>``,
    ``final_layer``, and with injection ``sem_proj`` and ``adapters_<l>`` (l = block index).
    """

    cfg: ExpertConfig
    injected: tuple[int, ...] = ()
    """0-based indices of blocks followed by an adapter (empty: the stage-1 expert)."""
    adapter_hidden: int = 0
    """Adapter hidden width (0: width // 4)."""
    dtype: str = "float32"

    def setup(self):
        cfg = self.cfg
        dt = _dtype(self.dtype)
        bad = [l for l in self.injected if not 0 <= l < cfg.depth]
        if bad:
            raise ValueError(f"injected blocks {bad} out of range for depth {cfg.depth}")
        self.x_embed = nn.Dense(cfg.width, dtype=dt, kernel_init=_xavier)
        self.pos_embed = self.param("pos_embed", flat2d(nn.initializers.normal(0.02)), (1, cfg.chunk, cfg.width))
        self.t_embed = TimestepEmbedder(cfg.width, cfg.time_freq_dim, self.dtype)
        self.cond_embed = nn.Dense(cfg.width, dtype=dt, kernel_init=_xavier)
        ordered = cfg.layer_norm == "ordered"
        self.blocks = [DiTBlock(cfg.width, cfg.heads, cfg.mlp_ratio, self.dtype, ordered) for _ in range(cfg.depth)]
        self.final_layer = FinalLayer(cfg.width, cfg.action_dim, self.dtype, ordered)
        if self.injected:
            self.sem_proj = nn.Dense(cfg.width, dtype=dt, kernel_init=_zeros, bias_init=_zeros)
            hidden = self.adapter_hidden or max(1, cfg.width // 4)
            self.adapters = {str(l): Adapter(cfg.width, hidden, self.dtype) for l in sorted(self.injected)}

    def condition(self, t: jax.Array, cond: jax.Array) -> jax.Array:
        """c (N, d) = t_embed(t (N,)) + cond_embed(cond (N, C))."""
        return self.t_embed(t) + self.cond_embed(cond)

    def modulations(self, c: jax.Array) -> tuple[jax.Array, ...]:
        """(blocks_0 (N, 6d), ..., blocks_{L-1} (N, 6d), final_layer (N, 2d))."""
        return tuple(b.modulation(c) for b in self.blocks) + (self.final_layer.modulation(c),)

    def injections(self, sem) -> dict:
        """{str(l): A_l(Proj(sem)) (B, d)} for the injected blocks ({} without injection)."""
        if not self.injected:
            return {}
        p = self.sem_proj(sem)
        return {k: a(p) for k, a in self.adapters.items()}

    def trunk(self, x: jax.Array, mods: tuple[jax.Array, ...], inj: dict) -> jax.Array:
        """eps (B, T, A) float32 from noisy actions x (B, T, A), :meth:`modulations` and
        :meth:`injections`."""
        h = self.x_embed(x) + self.pos_embed.astype(_dtype(self.dtype))
        for l, block in enumerate(self.blocks):
            h = block(h, mods[l])
            if str(l) in inj:
                h = h + inj[str(l)][:, None, :].astype(h.dtype)
        return self.final_layer(h, mods[-1]).astype(jnp.float32)

    def __call__(self, x: jax.Array, t: jax.Array, cond: jax.Array, sem: jax.Array | None = None) -> jax.Array:
        cfg = self.cfg
        if x.ndim != 3 or x.shape[1:] != (cfg.chunk, cfg.action_dim):
            raise ValueError(f"noisy actions: expected (B, {cfg.chunk}, {cfg.action_dim}), got {x.shape}")
        b = x.shape[0]
        if jnp.shape(t) != (b,):
            raise ValueError(f"t: expected ({b},) timesteps, got shape {jnp.shape(t)}")
        if cond.ndim != 2 or cond.shape[0] != b:
            raise ValueError(f"cond: expected ({b}, C), got {cond.shape}")
        if self.injected and (sem is None or sem.ndim != 2 or sem.shape[0] != b):
            raise ValueError(f"sem: blocks {tuple(self.injected)} are injected, so a ({b}, S) semantic token is "
                             f"required, got {None if sem is None else sem.shape}")
        return self.trunk(x, self.modulations(self.condition(t, cond)), self.injections(sem))
