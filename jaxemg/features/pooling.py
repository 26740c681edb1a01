"""Mask-aware average pooling of feature maps (Feature Splatting's object-level CLIP pooling).

For each view v and each mask id m >= 0 of that view, every pixel of the mask gets the mean
feature vector over the mask's pixels; pixels with id -1 (in no mask) get zeros, which the
feature loss treats as "no target". Masks are one id per pixel (an extractor with
overlapping SAM masks resolves them first); ids are local to a view.

Vectorised: all (view, id) pairs become one flat segment id ``v * num_segments + m`` (pixels in
no mask go to an extra dump segment), and two ``jax.ops.segment_sum`` calls give the sums and
counts. ``mask_average_pool_reference`` is the plain loop it is tested against.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


def num_segments_of(masks) -> int:
    """Static segment count for concrete masks: max id + 1 (at least 1)."""
    m = np.asarray(masks)
    return max(int(m.max()) + 1, 1) if m.size else 1


def mask_average_pool(features: jax.Array, masks: jax.Array, num_segments: int | None = None) -> jax.Array:
    """Mean feature of each mask, written back to the mask's pixels.

    Args:
      features: (V, h, w, D) float feature maps.
      masks: (V, h, w) int ids, -1 = in no mask; ids >= ``num_segments`` are treated as -1.
      num_segments: static bound on the ids (ids in [0, num_segments)); None computes it from
        concrete ``masks`` (not possible under jit: pass it there).
    Returns:
      (V, h, w, D) pooled maps (zeros where masks == -1), dtype of ``features``.
    """
    features = jnp.asarray(features)
    masks = jnp.asarray(masks)
    if features.ndim != 4 or masks.shape != features.shape[:3]:
        raise ValueError(f"mask_average_pool: expected features (V,h,w,D) and masks (V,h,w), got "
                         f"{features.shape} and {masks.shape}")
    if num_segments is None:
        try:
            num_segments = num_segments_of(masks)
        except jax.errors.TracerArrayConversionError:
            raise ValueError("mask_average_pool: pass num_segments under jit (masks are traced)") from None
    return _pool(features, masks, int(num_segments))


@functools.partial(jax.jit, static_argnames=("S",))
def _pool(features: jax.Array, masks: jax.Array, S: int) -> jax.Array:
    V, h, w, D = features.shape
    inside = (masks >= 0) & (masks < S)
    view = jnp.arange(V, dtype=jnp.int32)[:, None, None]
    seg = jnp.where(inside, view * S + masks.astype(jnp.int32), V * S).reshape(-1)  # dump = V*S
    flat = features.reshape(-1, D)
    sums = jax.ops.segment_sum(flat, seg, num_segments=V * S + 1)
    counts = jax.ops.segment_sum(jnp.ones_like(seg, features.dtype), seg, num_segments=V * S + 1)
    means = sums / jnp.maximum(counts, 1.0)[:, None]
    pooled = means[seg].reshape(V, h, w, D)
    return jnp.where(inside[..., None], pooled, 0.0).astype(features.dtype)


def mask_average_pool_reference(features, masks) -> np.ndarray:
    """Slow plain-loop reference of :func:`mask_average_pool` (numpy, float64 accumulation)."""
    f = np.asarray(features, np.float64)
    m = np.asarray(masks)
    out = np.zeros_like(f)
    for v in range(f.shape[0]):
        for mid in np.unique(m[v]):
            if mid < 0:
                continue
            sel = m[v] == mid
            total = np.zeros(f.shape[-1])
            n = 0
            for i, j in zip(*np.nonzero(sel)):
                total += f[v, i, j]
                n += 1
            out[v][sel] = total / n
    return out.astype(np.asarray(features).dtype)
