"""DINOv2 ViT (optionally with register tokens) as pure JAX functions.

Parameters are a plain pytree (``init_dinov2`` for random ones; real ones from
:func:`jaxemg.features.weights.load_dinov2`, HuggingFace ``Dinov2Model`` /
``Dinov2WithRegistersModel`` layout). Linear weights are ``(in, out)``.

Forward on ``pixels`` (B, H, W, 3) float32 normalised with ``DINO_MEAN`` / ``DINO_STD`` (ImageNet);
H, W are cropped down to multiples of ``patch`` (14), giving a (gh, gw) = (H // 14, W // 14) grid::

    x = [cls, patches @ W_patch + b] + [pos_cls, resize(pos_grid, (gh, gw))]
    x = [x_cls, registers, x_patches]                          (B, 1 + R + gh gw, D)
    x = x + ls1 * attn(ln1 x);  x = x + ls2 * mlp(ln2 x)        per block (layer scale ls1, ls2)
    x = norm(x)                                                 final LayerNorm, eps 1e-6

``mlp`` is fc2(gelu(fc1 x)) (exact erf gelu; ViT-S/B/L) or SwiGLU w3(silu(a) * b), [a, b] =
w12 x (ViT-g). The positional grid (checkpoint: (image_size // 14)^2 rows, 37 x 37 for 518 px)
is resampled bicubically to (gh, gw) whenever they differ, in torch's
``F.interpolate(..., mode="bicubic", align_corners=False)`` semantics (``resize_matrix``):
HF's Dinov2Model uses no antialiasing and no offset; the register models (and HF's
Dinov2WithRegisters) use ``antialias=True``; the original facebookresearch code of the models
without registers uses ``interpolate_offset=0.1``.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp

from jaxemg.features.clip import attention, dense, layer_norm, patchify, resize_pos

DINO_MEAN = (0.485, 0.456, 0.406)
"""ImageNet RGB mean (pixels in [0, 1])."""
DINO_STD = (0.229, 0.224, 0.225)
"""ImageNet RGB std."""


@dataclasses.dataclass(frozen=True)
class Dinov2Config:
    """Sizes of a DINOv2 ViT (defaults: ViT-S/14)."""

    width: int = 384
    """D, token width (S 384, B 768, L 1024, g 1536)."""
    layers: int = 12
    """Number of blocks."""
    heads: int = 6
    """Attention heads."""
    patch: int = 14
    """Patch size in pixels."""
    image_size: int = 518
    """Training size: the positional embedding has (image_size // patch)^2 + 1 rows."""
    mlp_dim: int | None = None
    """MLP hidden width (SwiGLU: width of each branch); None = 4 width (SwiGLU: HF's rounding)."""
    num_registers: int = 0
    """R register tokens (0 for the original models, 4 for the *-reg models)."""
    swiglu: bool = False
    """SwiGLU MLP (ViT-g) instead of fc1 / gelu / fc2."""
    eps: float = 1e-6
    """LayerNorm epsilon."""
    interpolate_antialias: bool = False
    """Antialiased bicubic resampling of the positional grid (True for register models)."""
    interpolate_offset: float = 0.0
    """Scale-factor offset of the positional resampling (0.1 in the original non-register code)."""

    def __post_init__(self):
        for name in ("width", "layers", "heads", "patch", "image_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"Dinov2Config.{name}: expected a positive int, got {v!r}")
        if self.width % self.heads:
            raise ValueError(f"Dinov2Config: width {self.width} not divisible by heads {self.heads}")
        if not isinstance(self.num_registers, int) or self.num_registers < 0:
            raise ValueError(f"Dinov2Config.num_registers: expected an int >= 0, got {self.num_registers!r}")
        if not self.eps > 0:
            raise ValueError(f"Dinov2Config.eps: expected > 0, got {self.eps}")

    @property
    def grid(self) -> int:
        return self.image_size // self.patch

    @property
    def mlp(self) -> int:
        if self.mlp_dim is not None:
            return self.mlp_dim
        return (int(4 * self.width * 2 / 3) + 7) // 8 * 8 if self.swiglu else 4 * self.width

    @classmethod
    def tiny(cls, **kw) -> "Dinov2Config":
        """A test-sized model (D 32, 2 layers, 4 heads, patch 7 on 28 px)."""
        base = dict(width=32, layers=2, heads=4, patch=7, image_size=28)
        base.update(kw)
        return cls(**base)


def init_dinov2(key: jax.Array, cfg: Dinov2Config, std: float = 0.02) -> dict:
    """Random params of ``cfg`` (N(0, std^2) weights, LayerNorms at identity, layer scale 1)."""
    keys = (jax.random.fold_in(key, i) for i in itertools.count())
    rnd = lambda *s: std * jax.random.normal(next(keys), s, jnp.float32)  # noqa: E731
    ln = lambda d: {"scale": jnp.ones((d,)), "bias": jnp.zeros((d,))}  # noqa: E731
    lin = lambda i, o: {"w": rnd(i, o), "b": rnd(o)}  # noqa: E731
    D, M = cfg.width, cfg.mlp

    def blk():
        mlp = {"w12": lin(D, 2 * M), "w3": lin(M, D)} if cfg.swiglu else {"fc1": lin(D, M), "fc2": lin(M, D)}
        return {"ln1": ln(D), "q": lin(D, D), "k": lin(D, D), "v": lin(D, D), "o": lin(D, D),
                "ls1": jnp.ones((D,)), "ln2": ln(D), "ls2": jnp.ones((D,)), **mlp}

    p = {"patch": lin(3 * cfg.patch ** 2, D), "cls": rnd(D), "pos": rnd(cfg.grid ** 2 + 1, D),
         "blocks": [blk() for _ in range(cfg.layers)], "norm": ln(D)}
    if cfg.num_registers:
        p["registers"] = rnd(cfg.num_registers, D)
    return p


def _mlp(cfg: Dinov2Config, bp: dict, x: jax.Array) -> jax.Array:
    if cfg.swiglu:
        a, b = jnp.split(dense(bp["w12"], x), 2, axis=-1)
        return dense(bp["w3"], jax.nn.silu(a) * b)
    return dense(bp["fc2"], jax.nn.gelu(dense(bp["fc1"], x), approximate=False))


@functools.partial(jax.jit, static_argnums=0)
def dinov2_forward(cfg: Dinov2Config, params: dict, pixels: jax.Array) -> dict:
    """DINOv2 on normalised pixels (B, H, W, 3).

    Returns {"cls": (B, D), "registers": (B, R, D), "patches": (B, gh, gw, D) (all after the final
    norm), "last": (B, 1 + R + gh gw, D) (HF's ``last_hidden_state``), "hidden": L + 1 arrays
    (B, 1 + R + gh gw, D): the embeddings, then each block's output, before the final norm}.
    """
    x, gh, gw = patchify(pixels, cfg.patch)
    B = x.shape[0]
    x = dense(params["patch"], x)
    pos = params["pos"]
    pos = jnp.concatenate([pos[:1], resize_pos(pos[1:], (cfg.grid,) * 2, (gh, gw), cfg.interpolate_antialias,
                                               cfg.interpolate_offset)], 0)
    x = jnp.concatenate([jnp.broadcast_to(params["cls"], (B, 1, x.shape[-1])), x], 1) + pos
    if cfg.num_registers:
        reg = jnp.broadcast_to(params["registers"], (B,) + params["registers"].shape)
        x = jnp.concatenate([x[:, :1], reg, x[:, 1:]], 1)
    hidden = [x]
    for bp in params["blocks"]:
        x = x + bp["ls1"] * attention(bp, layer_norm(bp["ln1"], x, cfg.eps), cfg.heads)
        x = x + bp["ls2"] * _mlp(cfg, bp, layer_norm(bp["ln2"], x, cfg.eps))
        hidden.append(x)
    y = layer_norm(params["norm"], x, cfg.eps)
    R = cfg.num_registers
    return {"cls": y[:, 0], "registers": y[:, 1:1 + R], "patches": y[:, 1 + R:].reshape(B, gh, gw, -1),
            "last": y, "hidden": hidden}
