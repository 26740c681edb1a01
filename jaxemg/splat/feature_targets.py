"""The feature side of the fit: CLIP / DINO targets and the decoded rendered latent.

:func:`prepare_targets` turns FeatureMaps into the fit's targets (mask-pooled CLIP, DINO, both
L2-normalised, optionally resampled, with their loss-pixel masks); :func:`decode_maps` turns a
render's latent (and alpha) into CLIP / DINO maps at the targets' resolution. Used by the fit
loop and by the evaluation of held-out views.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.features.pooling import mask_average_pool, num_segments_of
from jaxemg.features.types import FeatureMaps, nearest_pixel_index
from jaxemg.splat import decoder as dec_mod
from jaxemg.splat.render_output import RenderOutput


def area_resize(x: jax.Array, h: int, w: int) -> jax.Array:
    """(..., H, W, C) -> (..., h, w, C): box average for integer factors, else antialiased linear."""
    H, W = x.shape[-3], x.shape[-2]
    if (H, W) == (h, w):
        return x
    if H % h == 0 and W % w == 0:
        fh, fw = H // h, W // w
        y = x.reshape(x.shape[:-3] + (h, fh, w, fw, x.shape[-1]))
        return jnp.mean(y, axis=(-4, -2))
    return jax.image.resize(x, x.shape[:-3] + (h, w, x.shape[-1]), "linear", antialias=True)


def _nearest_masks(masks: np.ndarray, h: int, w: int) -> np.ndarray:
    ri, ci = nearest_pixel_index(masks.shape[1], masks.shape[2], h, w)
    return masks[:, ri][:, :, ci]


def _unit(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(n > 1e-12, x / np.maximum(n, 1e-12), 0.0).astype(np.float32)


def prepare_targets(features: FeatureMaps, num_views: int, size: tuple[int, int] | None = None) -> dict:
    """Feature targets of the fit: {"clip", "clip_mask", "dino", "dino_mask"} numpy arrays.

    clip = mask-average-pooled CLIP, L2-normalised, mask = masks >= 0 with a non-zero pooled
    vector; dino = L2-normalised DINO, mask = non-zero vector. ``size`` (h, w) resamples first
    (vectors: antialiased linear; masks: nearest).
    """
    features.validate(num_views)
    clip = np.asarray(features.clip, np.float32)
    dino = np.asarray(features.dino, np.float32)
    masks = np.asarray(features.masks)
    if size is not None and tuple(size) != clip.shape[1:3]:
        h, w = size
        clip = np.asarray(area_resize(jnp.asarray(clip), h, w))
        dino = np.asarray(area_resize(jnp.asarray(dino), h, w))
        masks = _nearest_masks(masks, h, w)
    pooled = np.asarray(mask_average_pool(jnp.asarray(clip), jnp.asarray(masks), num_segments_of(masks)))
    clip_t, dino_t = _unit(pooled), _unit(dino)
    return {"clip": clip_t, "clip_mask": (masks >= 0) & (np.linalg.norm(pooled, axis=-1) > 1e-12),
            "dino": dino_t, "dino_mask": np.linalg.norm(dino, axis=-1) > 1e-12}


def decode_maps(decoder, out: RenderOutput, h: int, w: int, normalize: bool):
    """Rendered latent (V, H, W, F) + alpha -> decoded (clip, dino) at (V, h, w, .)."""
    lat = area_resize(out.features, h, w)
    if normalize:
        a = area_resize(out.alpha[..., None], h, w)
        lat = lat / jnp.maximum(a, 1e-2)
    return dec_mod.decode(decoder, lat)
