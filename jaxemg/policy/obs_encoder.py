"""Observation encoder: the stand-in for the frozen VLM backbone (Qwen2-VL in DexVLA).

Pretrained VLM weights cannot be loaded here (no model hubs; ../shared/research/vla.md
section 0.5), so stage 1 trains this small encoder together with the expert and stage 2
freezes both, which is how the paper's "frozen backbone + frozen expert" is emulated.

Inputs (batch B):

* ``images`` (B, F, H, W, 3) float32 in [0, 1]: the F = 2 most recent wrist RGB frames,
  oldest first (``images[:, -1]`` is the current frame I_t);
* ``proprio`` (B, P): 6 arm joint positions + gripper, min-max normalised
  (:mod:`jaxemg.policy.normalizer`);
* ``instruction`` (B, E): the instruction's text embedding, computed offline once per
  instruction: the CLIP text tower of :mod:`jaxemg.features.clip` (``text_embed`` of the
  instruction's token ids, made with the model's own tokenizer as jaxemg.features.extract
  describes, divided by its norm; E = 512 for ViT-B/16). In simulation and tests the oracle's
  fixed per-phrase table :func:`jaxemg.features.oracle.text_embedding` plays that role (a unit
  vector per target phrase), so no tokenizer is needed.

Each frame goes through the same conv stack (:class:`ConvStack`: 3x3 stride-2 convs with GELU,
then a readout, then Linear), the F frame features are concatenated (Diffusion Policy's
multi-frame fusion), proprio and instruction get their own MLP / Linear, and a fusion MLP +
LayerNorm gives the condition ``cond`` (B, C). The expert adds ``Linear(cond)`` to its timestep
embedding (DexVLA's ``cond_obs_emb``).

Readouts (:data:`POOLS`, ``ObsEncoderConfig.pool`` / ``InjectorConfig.pool``):

* "spatial_softmax" (default; Diffusion Policy / robomimic's keypoint readout): a 1x1 conv to
  K = last-stage channels keypoint maps, a softmax over the h x w positions of each, and their
  expected image coordinates (x, y) in [-1, 1] (x right, y down; pixel centres), concatenated
  with the mean-pooled features: (N, 3K). Where a thing is in the image survives the readout.
* "mean": global average pooling only (N, K). It keeps what is in the image but throws away
  where (only padding effects leak position). Runs saved before the readout existed use it.
  The closed-loop comparison: docs/history/results_notebook.md, "VLA policy: closed-loop
  injection comparison" (second comparison).
"""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxemg.policy.config import POOLS, ObsEncoderConfig
from jaxemg.policy.layers import LECUN_UNIFORM
from jaxemg.policy.layers import compute_dtype as _dtype


def spatial_softmax(logits: jax.Array) -> jax.Array:
    """(N, h, w, K) keypoint logits -> (N, 2K) expected coordinates [x_1..x_K, y_1..y_K] in
    [-1, 1] of the per-channel softmax over the h x w positions (x right, y down, at the pixel
    centres of the h x w map), computed in float32."""
    n, h, w, k = logits.shape
    prob = jax.nn.softmax(logits.astype(jnp.float32).reshape(n, h * w, k), axis=1)
    xs = (jnp.arange(w, dtype=jnp.float32) + 0.5) / w * 2 - 1
    ys = (jnp.arange(h, dtype=jnp.float32) + 0.5) / h * 2 - 1
    gx = jnp.tile(xs, h)                      # (h*w,), row-major: x varies fastest
    gy = jnp.repeat(ys, w)
    return jnp.concatenate([jnp.einsum("npk,p->nk", prob, gx), jnp.einsum("npk,p->nk", prob, gy)], axis=-1)


class ConvStack(nn.Module):
    """(N, H, W, C) images -> (N, out_dim): 3x3 stride-2 conv + GELU per stage, a readout
    (``pool``, :data:`POOLS`), Linear."""

    channels: Sequence[int]
    out_dim: int
    dtype: str = "float32"
    pool: str = "spatial_softmax"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        dt = _dtype(self.dtype)
        if self.pool not in POOLS:
            raise ValueError(f"pool: expected one of {POOLS}, got {self.pool!r}")
        for i, c in enumerate(self.channels):
            conv = nn.Conv(c, (3, 3), strides=(2, 2), padding="SAME", dtype=dt, kernel_init=LECUN_UNIFORM,
                           name=f"conv_{i}")
            x = nn.gelu(conv(x))
        feat = jnp.mean(x, axis=(1, 2))
        if self.pool == "spatial_softmax":
            kp = nn.Conv(self.channels[-1], (1, 1), dtype=dt, kernel_init=LECUN_UNIFORM, name="keypoints")(x)
            feat = jnp.concatenate([feat, spatial_softmax(kp).astype(feat.dtype)], axis=-1)
        return nn.Dense(self.out_dim, dtype=dt, kernel_init=LECUN_UNIFORM, name="out")(feat)


class ObsEncoder(nn.Module):
    """(images, proprio, instruction) -> cond (B, cfg.cond_dim) float32 (module docstring)."""

    cfg: ObsEncoderConfig
    dtype: str = "float32"

    @nn.compact
    def __call__(self, images: jax.Array, proprio: jax.Array, instruction: jax.Array) -> jax.Array:
        cfg = self.cfg
        dt = _dtype(self.dtype)
        h, w = cfg.image_size
        if images.ndim != 5 or images.shape[1:] != (cfg.frames, h, w, 3):
            raise ValueError(f"images: expected (B, {cfg.frames}, {h}, {w}, 3) (frames oldest first, RGB in "
                             f"[0, 1]), got {images.shape}")
        b = images.shape[0]
        if proprio.shape != (b, cfg.proprio_dim):
            raise ValueError(f"proprio: expected ({b}, {cfg.proprio_dim}), got {proprio.shape}")
        if instruction.shape != (b, cfg.instruction_dim):
            raise ValueError(f"instruction: expected ({b}, {cfg.instruction_dim}) text embeddings, "
                             f"got {instruction.shape}")
        x = images.reshape((b * cfg.frames, h, w, 3)).astype(dt) * 2 - 1
        f = ConvStack(cfg.channels, cfg.hidden, self.dtype, cfg.pool, name="frames")(x).reshape(b, cfg.frames * cfg.hidden)
        p = nn.Dense(cfg.hidden, dtype=dt, kernel_init=LECUN_UNIFORM, name="proprio_fc1")(proprio.astype(dt))
        p = nn.Dense(cfg.hidden, dtype=dt, kernel_init=LECUN_UNIFORM, name="proprio_fc2")(nn.gelu(p))
        l = nn.Dense(cfg.hidden, dtype=dt, kernel_init=LECUN_UNIFORM, name="instruction")(instruction.astype(dt))
        z = jnp.concatenate([f, p, l], axis=-1)
        z = nn.gelu(nn.Dense(cfg.hidden, dtype=dt, kernel_init=LECUN_UNIFORM, name="fuse_fc1")(z))
        z = nn.Dense(cfg.cond_dim, dtype=dt, kernel_init=LECUN_UNIFORM, name="fuse_fc2")(z)
        return nn.LayerNorm(dtype=dt, name="norm")(z).astype(jnp.float32)
