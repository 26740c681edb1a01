"""Feature decoder: the rendered low-dim latent -> CLIP (Dc) and DINO (Dd) spaces.

Feature Splatting style (its gsplat version's ``two_layer_mlp``): a per-pixel MLP, i.e. 1 x 1
convolutions = Dense layers over the channel axis,

    h = relu(W1 f + b1)            (F -> hidden)
    clip = Wc h + bc               (hidden -> Dc)
    dino = Wd h + bd               (hidden -> Dd)

as pure functions over a params pytree (a dict of arrays, optax-friendly). ``decode`` works on
any leading axes, so the same parameters decode rendered maps (V, h, w, F) and per-Gaussian
latents (N, F) (``decode_gaussians``: per-Gaussian CLIP vectors for 3D queries). The fit
decodes the alpha-normalised rendered latent (sum_i w_i f_i / sum_i w_i, see
jaxemg.splat.fit), so in a region covered by Gaussians sharing one latent the pixel decode and
the per-Gaussian decode agree.

Initialisation: weights N(0, 1/fan_in); biases U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (PyTorch's
conv/linear default, what Feature Splatting's decoder starts from). The hidden bias must not be
zero: the latent starts at zero, and relu'(0) = 0 would give the latent no gradient at all.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxemg.precision import highest_precision
from jaxemg.splat.gaussians import Gaussians


def init_decoder(key: jax.Array, latent_dim: int, clip_dim: int, dino_dim: int, hidden: int = 64,
                 dtype=jnp.float32) -> dict:
    """Params {"hidden", "clip", "dino"} each {"w": (in, out), "b": (out,)}."""
    for name, v in (("latent_dim", latent_dim), ("clip_dim", clip_dim), ("dino_dim", dino_dim),
                    ("hidden", hidden)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name}: expected a positive int, got {v!r}")
    return _init(key, latent_dim, clip_dim, dino_dim, hidden, jnp.dtype(dtype))


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4, 5))
def _init(key, latent_dim, clip_dim, dino_dim, hidden, dtype):
    k1, k2, k3 = jax.random.split(key, 3)

    def dense(k, n_in, n_out):
        kw, kb = jax.random.split(k)
        bound = 1.0 / float(n_in) ** 0.5
        return {"w": jax.random.normal(kw, (n_in, n_out), dtype) * bound,
                "b": jax.random.uniform(kb, (n_out,), dtype, -bound, bound)}

    return {"hidden": dense(k1, latent_dim, hidden), "clip": dense(k2, hidden, clip_dim),
            "dino": dense(k3, hidden, dino_dim)}


@highest_precision
def decode(params: dict, latent: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(clip (..., Dc), dino (..., Dd)) of latents (..., F)."""
    h = jax.nn.relu(latent @ params["hidden"]["w"] + params["hidden"]["b"])
    return h @ params["clip"]["w"] + params["clip"]["b"], h @ params["dino"]["w"] + params["dino"]["b"]


def decode_gaussians(params: dict, gaussians: Gaussians) -> tuple[jax.Array, jax.Array]:
    """Per-Gaussian (clip (N, Dc), dino (N, Dd)) of ``gaussians.features`` (invalid rows too)."""
    return decode(params, gaussians.features)


def decoder_dims(params: dict) -> tuple[int, int, int, int]:
    """(latent_dim, hidden, clip_dim, dino_dim) of decoder params."""
    F, hid = params["hidden"]["w"].shape
    return int(F), int(hid), int(params["clip"]["w"].shape[1]), int(params["dino"]["w"].shape[1])
