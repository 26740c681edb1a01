"""Image augmentation of policy training: random shifts (DrQ, Kostrikov et al. 2020; Diffusion
Policy's random crop), applied to the observation frames of a training batch only; trials and
inference see the images as rendered."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def random_shift(images: jax.Array, key: jax.Array, pad: int) -> jax.Array:
    """(B, F, H, W, C) images, each sample's F frames moved by one random offset (dy, dx) in
    [-pad, pad]^2 pixels with the border replicated (output pixel (i, j) = input pixel
    (clip(i + dy), clip(j + dx))); ``pad`` 0 returns the images unchanged."""
    if pad <= 0:
        return images
    b, _, h, w, _ = images.shape
    off = jax.random.randint(key, (b, 2), -pad, pad + 1)
    rows = jnp.clip(jnp.arange(h)[None] + off[:, :1], 0, h - 1)                              # (B, H)
    cols = jnp.clip(jnp.arange(w)[None] + off[:, 1:], 0, w - 1)                              # (B, W)
    bi = jnp.arange(b)[:, None, None]
    moved = jnp.moveaxis(images, 1, 3)                                                       # (B, H, W, F, C)
    out = moved[bi, rows[:, :, None], cols[:, None, :]]
    return jnp.moveaxis(out, 3, 1)


def random_shift_cues(cues, key: jax.Array, pad: int):
    """``cues`` (:class:`jaxemg.grounding.cues.Cues` of a batch: heatmap / occupancy / alpha
    (B, H, W), pca (B, H, W, 3)) moved by the offsets :func:`random_shift` draws for the same
    ``key`` and batch size, so that cue maps stay aligned with the frames they were rendered
    with; r_t (pose) is unchanged. None or ``pad`` 0 returns ``cues`` unchanged."""
    if cues is None or pad <= 0:
        return cues

    def move(x):
        one = x[:, None, ..., None] if x.ndim == 3 else x[:, None]                         # (B, 1, H, W, C)
        out = random_shift(one, key, pad)[:, 0]
        return out[..., 0] if x.ndim == 3 else out

    return cues.replace(heatmap=move(cues.heatmap), occupancy=move(cues.occupancy), pca=move(cues.pca),
                        alpha=move(cues.alpha))
