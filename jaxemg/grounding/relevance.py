"""Per-Gaussian language relevance s_k (paper, "Open-Vocabulary 3D Localization").

    c_k = [cos(f_k, e+), cos(f_k, e-_1), ..., cos(f_k, e-_m)]           (m + 1,)
    s_k = softmax(tau * c_k)_0                                          ("softmax", the paper)
    s_k = min_j softmax([tau cos(f_k, e+), tau cos(f_k, e-_j)])_0        ("pairwise_min", LERF)
        = sigmoid(tau * (cos(f_k, e+) - max_j cos(f_k, e-_j)))

(the paper indexes the positive as entry 1; here it is entry 0). Both are in (0, 1); invalid
Gaussians get exactly 0. Cosines normalise every vector (a zero vector has cosine 0 with
everything). Inputs are per-Gaussian CLIP-space vectors, e.g. ``decode_gaussians(params, g)[0]``;
text embeddings come from the caller's encoder (the simulation oracle:
:func:`jaxemg.features.oracle.text_embedding`, see :func:`embed_phrases`).
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.grounding.config import DEFAULT_NEGATIVES
from jaxemg.precision import highest_precision

_EPS = 1e-12


def _normalize(x: jax.Array) -> jax.Array:
    n2 = jnp.sum(x * x, axis=-1, keepdims=True)
    return x * jax.lax.rsqrt(jnp.maximum(n2, _EPS))


@highest_precision
def cosines(f_clip: jax.Array, e_pos: jax.Array, e_neg: jax.Array) -> jax.Array:
    """(N, 1 + M) cosines [cos(f_k, e+), cos(f_k, e-_1..M)].

    Args:
      f_clip: (N, D) per-Gaussian CLIP-space vectors (any norm).
      e_pos: (D,) positive text embedding.
      e_neg: (M, D) negative text embeddings.
    """
    phrases = jnp.concatenate([e_pos[None, :], e_neg], axis=0)
    return _normalize(f_clip) @ _normalize(phrases).T


def relevance(f_clip: jax.Array, e_pos: jax.Array, e_neg: jax.Array, valid: jax.Array | None = None,
              tau: float = 10.0, mode: str = "softmax") -> jax.Array:
    """(N,) relevance s_k in [0, 1) (module docstring); 0 where ``valid`` is False.

    Args:
      f_clip: (N, D); e_pos: (D,); e_neg: (M, D), M >= 1; valid: (N,) bool or None (all valid);
      tau: temperature (GroundingConfig.tau); mode: "softmax" or "pairwise_min" (static).
    """
    c = cosines(f_clip, e_pos, e_neg) * tau
    if mode == "softmax":
        s = jax.nn.softmax(c, axis=-1)[:, 0]
    elif mode == "pairwise_min":
        s = jax.nn.sigmoid(c[:, 0] - jnp.max(c[:, 1:], axis=-1))
    else:
        raise ValueError(f"mode: expected 'softmax' or 'pairwise_min', got {mode!r}")
    if valid is not None:
        s = jnp.where(valid, s, 0.0)
    return s


def embed_phrases(encode: Callable[[str], np.ndarray],
                  phrases: Sequence[str] = DEFAULT_NEGATIVES) -> np.ndarray:
    """(M, D) float32 stack of ``encode(p)`` for each phrase (host side; e.g. the negatives).

    ``encode`` is any text encoder str -> (D,), e.g. ``lambda p: text_embedding(p, 512)``.
    """
    if len(phrases) == 0:
        raise ValueError("phrases: expected at least one phrase")
    return np.stack([np.asarray(encode(p), np.float32) for p in phrases])
