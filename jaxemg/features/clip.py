"""CLIP ViT image and text encoders (OpenAI / OpenCLIP architecture) as pure JAX functions.

Parameters are a plain pytree of arrays (``init_clip`` makes random ones; real ones come from
:func:`jaxemg.features.weights.load_clip`, which reads HuggingFace ``CLIPModel`` or OpenAI /
open_clip state dicts). Linear weights are stored ``(in, out)`` (``y = x @ w + b``).

Image tower (``pixels`` (B, H, W, 3) float32, already normalised with ``CLIP_MEAN`` / ``CLIP_STD``;
H, W multiples of ``patch``, the remainder is cropped like a strided convolution)::

    x = [cls, patches(pixels) @ W_patch] + pos         (B, 1 + gh gw, D); pos resampled bicubically
                                                         (``resize_matrix``) when (gh, gw) differs
                                                         from the checkpoint's grid
    x = ln_pre(x); x = block_l(x), l = 1..L              pre-LN: x += attn(ln1 x); x += mlp(ln2 x)
    image_embed = ln_post(x[:, 0]) @ proj               (B, E)

``mlp(x) = fc2(act(fc1 x))`` with ``act`` quick_gelu (x sigmoid(1.702 x), OpenAI and most
open_clip ``-quickgelu`` models) or exact (erf) gelu. LayerNorm eps ``cfg.eps`` (1e-5).

Dense MaskCLIP features (``dense_features``, (B, gh, gw, E)): the last block is replaced by its
value path, without q/k attention, residual or MLP (as f3rm / Feature Splatting use it):
``y = out_proj(v_proj(ln1 x_{L-1}))``, then ``ln_post(y) @ proj`` per patch token.

Text tower (``tokens`` (T, S) int ids, S <= ``context_length``, e.g. 77 for OpenAI; produced by
a CLIP BPE tokenizer outside this package, see jaxemg.features.extract)::

    x = tok[tokens] + pos[:S]; x = block_l(x, causal mask); x = ln_final(x)
    text_embed = x[t, eot_t] @ text_proj                (T, E)

``eot_t`` = first position of ``cfg.eot_token_id`` in row t, or, when it is None, the position
of the largest id (OpenAI: the EOT id 49407 is the largest in the vocabulary). Embeddings are
returned unnormalised (divide by the norm for cosine similarities).

Precision: float32 throughout; the network keeps JAX's default matmul precision on purpose
(TF32 on Hopper GPUs; set ``jax.config.update("jax_default_matmul_precision", "highest")`` for
bitwise-closer parity with torch). Geometry downstream asks for full precision itself
(``jaxemg.precision``). tests/test_features_models.py matches HF transformers to <= 1e-4 on CPU.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
"""Per-channel RGB mean of CLIP's preprocessing (pixels in [0, 1])."""
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
"""Per-channel RGB std of CLIP's preprocessing."""
ACTS = ("quick_gelu", "gelu")


@dataclasses.dataclass(frozen=True)
class ClipConfig:
    """Sizes of a CLIP ViT (defaults: OpenAI ViT-B/16)."""

    width: int = 768
    """D, width of the image transformer."""
    layers: int = 12
    """Number of image transformer blocks."""
    heads: int = 12
    """Attention heads of the image transformer."""
    patch: int = 16
    """Patch size in pixels."""
    image_size: int = 224
    """Training image size in pixels; the positional embedding has (image_size // patch)^2 + 1 rows."""
    embed_dim: int = 512
    """E, width of the joint image-text space."""
    vocab_size: int = 49408
    """Text vocabulary size."""
    context_length: int = 77
    """Rows of the text positional embedding (the longest token sequence)."""
    text_width: int = 512
    """Width of the text transformer."""
    text_layers: int = 12
    """Number of text transformer blocks."""
    text_heads: int = 8
    """Attention heads of the text transformer."""
    mlp_dim: int | None = None
    """Hidden width of the image MLPs; None = 4 width."""
    text_mlp_dim: int | None = None
    """Hidden width of the text MLPs; None = 4 text_width."""
    act: str = "quick_gelu"
    """MLP activation: "quick_gelu" (OpenAI) or "gelu" (exact erf; most LAION open_clip models)."""
    eps: float = 1e-5
    """LayerNorm epsilon."""
    eot_token_id: int | None = None
    """Id whose first position pools the text; None = the position of the largest id (OpenAI)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("act", "eps") or (v is None and f.name in ("mlp_dim", "text_mlp_dim", "eot_token_id")):
                continue
            low = 0 if f.name == "eot_token_id" else 1
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"ClipConfig.{f.name}: expected an int >= {low}, got {v!r}")
        if self.act not in ACTS:
            raise ValueError(f"ClipConfig.act: expected one of {ACTS}, got {self.act!r}")
        if self.width % self.heads or self.text_width % self.text_heads:
            raise ValueError(f"ClipConfig: width {self.width} / text_width {self.text_width} must be "
                             f"divisible by heads {self.heads} / text_heads {self.text_heads}")
        if not self.eps > 0:
            raise ValueError(f"ClipConfig.eps: expected > 0, got {self.eps}")

    @property
    def grid(self) -> int:
        """Side of the checkpoint's square patch grid."""
        return self.image_size // self.patch

    @property
    def mlp(self) -> int:
        return self.mlp_dim or 4 * self.width

    @property
    def text_mlp(self) -> int:
        return self.text_mlp_dim or 4 * self.text_width

    @classmethod
    def tiny(cls, **kw) -> "ClipConfig":
        """A test-sized model (D 32, 2 layers, patch 8 on 32 px, E 24, vocab 64, context 12)."""
        base = dict(width=32, layers=2, heads=4, patch=8, image_size=32, embed_dim=24, vocab_size=64,
                    context_length=12, text_width=32, text_layers=2, text_heads=4)
        base.update(kw)
        return cls(**base)


# ----------------------------------------------------------------------------- shared ViT ops

def layer_norm(p: dict, x: jax.Array, eps: float) -> jax.Array:
    """LayerNorm over the last axis; p = {"scale", "bias"} (D,)."""
    mu = jnp.mean(x, -1, keepdims=True)
    var = jnp.mean(jnp.square(x - mu), -1, keepdims=True)
    return (x - mu) * jax.lax.rsqrt(var + eps) * p["scale"] + p["bias"]


def dense(p: dict, x: jax.Array) -> jax.Array:
    """x @ w (+ b); p = {"w": (in, out), optional "b": (out,)}."""
    y = x @ p["w"]
    return y + p["b"] if "b" in p else y


def activation(name: str, x: jax.Array) -> jax.Array:
    if name == "quick_gelu":
        return x * jax.nn.sigmoid(1.702 * x)
    if name == "gelu":
        return jax.nn.gelu(x, approximate=False)
    raise ValueError(f"unknown activation {name!r}")


def attention(p: dict, x: jax.Array, heads: int, causal: bool = False) -> jax.Array:
    """Multi-head self-attention of x (B, T, D); p has dense "q", "k", "v", "o"."""
    B, T, D = x.shape
    split = lambda y: y.reshape(B, T, heads, -1)  # noqa: E731
    q, k, v = split(dense(p["q"], x)), split(dense(p["k"], x)), split(dense(p["v"], x))
    logits = jnp.einsum("bqhd,bkhd->bhqk", q, k) * (q.shape[-1] ** -0.5)
    if causal:
        logits = jnp.where(jnp.tril(jnp.ones((T, T), bool)), logits, -jnp.inf)
    w = jax.nn.softmax(logits, axis=-1)
    return dense(p["o"], jnp.einsum("bhqk,bkhd->bqhd", w, v).reshape(B, T, D))


def patchify(pixels: jax.Array, patch: int) -> tuple[jax.Array, int, int]:
    """(B, gh gw, 3 p p) patches of (B, H, W, 3) in torch Conv2d weight order (c, i, j)."""
    B, H, W, C = pixels.shape
    gh, gw = H // patch, W // patch
    if gh < 1 or gw < 1:
        raise ValueError(f"image {H}x{W} is smaller than one {patch}-pixel patch")
    x = pixels[:, :gh * patch, :gw * patch].reshape(B, gh, patch, gw, patch, C)
    return x.transpose(0, 1, 3, 5, 2, 4).reshape(B, gh * gw, C * patch * patch), gh, gw


def _cubic(x: np.ndarray, a: float) -> np.ndarray:
    x = np.abs(x)
    return np.where(x <= 1, ((a + 2) * x - (a + 3)) * x * x + 1,
                    np.where(x < 2, (((x - 5) * x + 8) * x - 4) * a, 0.0))


def resize_matrix(n_in: int, n_out: int, antialias: bool = False, offset: float = 0.0) -> np.ndarray:
    """(n_out, n_in) float64 matrix of torch's 1-D bicubic interpolation (align_corners=False).

    ``antialias=False``: ``F.interpolate(mode="bicubic")`` (Keys a = -0.75, 4 taps, clamped
    borders); ``antialias=True``: ``antialias=True`` (a = -0.5, support widened by the scale when
    downsampling, weights renormalised at the borders). ``offset`` reproduces DINOv2's
    ``scale_factor=(n_out + offset) / n_in`` call (the sampling scale is n_in / (n_out + offset)).
    """
    scale = n_in / (n_out + offset)
    m = np.zeros((n_out, n_in))
    for i in range(n_out):
        if not antialias:
            real = scale * (i + 0.5) - 0.5
            f = int(np.floor(real))
            t = real - f
            for k, w in zip(range(-1, 3), _cubic(np.array([t + 1, t, 1 - t, 2 - t]), -0.75)):
                m[i, min(max(f + k, 0), n_in - 1)] += w
        else:
            support = 2.0 * max(scale, 1.0)
            inv = 1.0 / scale if scale >= 1 else 1.0
            center = scale * (i + 0.5)
            lo = max(int(center - support + 0.5), 0)
            hi = min(int(center + support + 0.5), n_in)
            w = _cubic((np.arange(lo, hi) - center + 0.5) * inv, -0.5)
            m[i, lo:hi] = w / w.sum() if w.sum() != 0 else w
    return m


def resize_pos(pos: jax.Array, grid_in: tuple[int, int], grid_out: tuple[int, int], antialias: bool = False,
               offset: float = 0.0) -> jax.Array:
    """Bicubic resampling of a positional grid (gh_in gw_in, D) -> (gh gw, D) (torch semantics)."""
    if tuple(grid_in) == tuple(grid_out):
        return pos
    my = jnp.asarray(resize_matrix(grid_in[0], grid_out[0], antialias, offset), pos.dtype)
    mx = jnp.asarray(resize_matrix(grid_in[1], grid_out[1], antialias, offset), pos.dtype)
    g = pos.reshape(grid_in[0], grid_in[1], -1)
    return jnp.einsum("ai,bj,ijd->abd", my, mx, g).reshape(grid_out[0] * grid_out[1], -1)


def block(p: dict, x: jax.Array, heads: int, act: str, eps: float, causal: bool = False) -> jax.Array:
    """Pre-LN transformer block: x + attn(ln1 x), then + fc2(act(fc1(ln2 x)))."""
    x = x + attention(p, layer_norm(p["ln1"], x, eps), heads, causal)
    return x + dense(p["fc2"], activation(act, dense(p["fc1"], layer_norm(p["ln2"], x, eps))))


# ----------------------------------------------------------------------------- CLIP

def init_clip(key: jax.Array, cfg: ClipConfig, std: float = 0.02) -> dict:
    """Random params {"visual", "text"} of ``cfg`` (N(0, std^2) weights, LayerNorms at identity)."""
    keys = (jax.random.fold_in(key, i) for i in itertools.count())
    rnd = lambda *s: std * jax.random.normal(next(keys), s, jnp.float32)  # noqa: E731
    ln = lambda d: {"scale": jnp.ones((d,)), "bias": jnp.zeros((d,))}  # noqa: E731

    def blk(d, m):
        lin = lambda i, o: {"w": rnd(i, o), "b": rnd(o)}  # noqa: E731
        return {"ln1": ln(d), "q": lin(d, d), "k": lin(d, d), "v": lin(d, d), "o": lin(d, d),
                "ln2": ln(d), "fc1": lin(d, m), "fc2": lin(m, d)}

    D, Dt = cfg.width, cfg.text_width
    visual = {"patch": {"w": rnd(3 * cfg.patch ** 2, D)}, "cls": rnd(D), "pos": rnd(cfg.grid ** 2 + 1, D),
              "ln_pre": ln(D), "blocks": [blk(D, cfg.mlp) for _ in range(cfg.layers)],
              "ln_post": ln(D), "proj": rnd(D, cfg.embed_dim)}
    text = {"tok": rnd(cfg.vocab_size, Dt), "pos": rnd(cfg.context_length, Dt),
            "blocks": [blk(Dt, cfg.text_mlp) for _ in range(cfg.text_layers)],
            "ln_final": ln(Dt), "proj": rnd(Dt, cfg.embed_dim)}
    return {"visual": visual, "text": text}


def _image_tokens(cfg: ClipConfig, vp: dict, pixels: jax.Array):
    """Tokens after ln_pre (B, 1 + gh gw, D) and the grid (gh, gw)."""
    x, gh, gw = patchify(pixels, cfg.patch)
    x = dense(vp["patch"], x)
    cls = jnp.broadcast_to(vp["cls"], (x.shape[0], 1, x.shape[-1]))
    pos = jnp.concatenate([vp["pos"][:1], resize_pos(vp["pos"][1:], (cfg.grid,) * 2, (gh, gw))], 0)
    return layer_norm(vp["ln_pre"], jnp.concatenate([cls, x], 1) + pos, cfg.eps), gh, gw


@functools.partial(jax.jit, static_argnums=(0, 3))
def image_forward(cfg: ClipConfig, params: dict, pixels: jax.Array, dense_maps: bool = True) -> dict:
    """Image tower on normalised pixels (B, H, W, 3).

    Returns {"embed": (B, E) image embedding, "hidden": list of L + 1 arrays (B, 1 + gh gw, D)
    (after ln_pre, then after each block; HF's ``hidden_states``), and with ``dense_maps``
    "dense": (B, gh, gw, E) MaskCLIP features (module docstring)}.
    """
    vp = params["visual"]
    x, gh, gw = _image_tokens(cfg, vp, pixels)
    hidden = [x]
    for i, bp in enumerate(vp["blocks"]):
        if dense_maps and i == cfg.layers - 1:
            y = dense(bp["o"], dense(bp["v"], layer_norm(bp["ln1"], x[:, 1:], cfg.eps)))
            dmap = layer_norm(vp["ln_post"], y, cfg.eps) @ vp["proj"]
        x = block(bp, x, cfg.heads, cfg.act, cfg.eps)
        hidden.append(x)
    out = {"embed": layer_norm(vp["ln_post"], x[:, 0], cfg.eps) @ vp["proj"], "hidden": hidden}
    if dense_maps:
        out["dense"] = dmap.reshape(x.shape[0], gh, gw, -1)
    return out


def image_embed(cfg: ClipConfig, params: dict, pixels: jax.Array) -> jax.Array:
    """(B, E) CLIP image embeddings of normalised pixels (B, H, W, 3)."""
    return image_forward(cfg, params, pixels, False)["embed"]


def dense_features(cfg: ClipConfig, params: dict, pixels: jax.Array) -> jax.Array:
    """(B, gh, gw, E) MaskCLIP patch features of normalised pixels (B, H, W, 3)."""
    return image_forward(cfg, params, pixels, True)["dense"]


@functools.partial(jax.jit, static_argnums=0)
def text_forward(cfg: ClipConfig, params: dict, tokens: jax.Array) -> dict:
    """Text tower on int ids (T, S): {"embed": (T, E), "hidden": L + 1 arrays (T, S, Dt) (before
    ln_final), "last": (T, S, Dt) after ln_final}."""
    tp = params["text"]
    tokens = jnp.asarray(tokens, jnp.int32)
    x = tp["tok"][tokens] + tp["pos"][:tokens.shape[1]]
    hidden = [x]
    for bp in tp["blocks"]:
        x = block(bp, x, cfg.text_heads, cfg.act, cfg.eps, causal=True)
        hidden.append(x)
    x = layer_norm(tp["ln_final"], x, cfg.eps)
    if cfg.eot_token_id is None:
        eot = jnp.argmax(tokens, axis=-1)
    else:
        eot = jnp.argmax(tokens == cfg.eot_token_id, axis=-1)
    pooled = jnp.take_along_axis(x, eot[:, None, None], axis=1)[:, 0]
    return {"embed": pooled @ tp["proj"], "hidden": hidden, "last": x}


def text_embed(cfg: ClipConfig, params: dict, tokens) -> jax.Array:
    """(T, E) CLIP text embeddings of token ids (T, S) (S <= context_length)."""
    tokens = np.asarray(tokens)
    if tokens.ndim != 2 or not np.issubdtype(tokens.dtype, np.integer):
        raise ValueError(f"tokens: expected an int array (T, S), got {tokens.dtype} {tokens.shape}")
    if tokens.shape[1] > cfg.context_length:
        raise ValueError(f"tokens: {tokens.shape[1]} ids per row, the model takes at most {cfg.context_length}")
    if tokens.size and (tokens.min() < 0 or tokens.max() >= cfg.vocab_size):
        raise ValueError(f"tokens: ids must lie in [0, {cfg.vocab_size}), got [{tokens.min()}, {tokens.max()}]")
    return text_forward(cfg, params, tokens)["embed"]
