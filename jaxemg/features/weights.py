"""Load published CLIP / DINOv2 checkpoints from an explicit local path (never downloads).

Layouts understood (detected from the keys):

* HuggingFace ``CLIPModel`` (``vision_model.encoder.layers.0.self_attn.q_proj.weight``,
  ``visual_projection.weight``, ``text_model.*``, ``text_projection.weight``), a directory
  written by ``save_pretrained`` (``config.json`` + ``model.safetensors`` / sharded
  ``model.safetensors.index.json`` / ``pytorch_model.bin``) or a weights file.
* OpenAI / open_clip state dicts (``visual.conv1.weight``,
  ``visual.transformer.resblocks.0.attn.in_proj_weight``, ``visual.proj``, ``token_embedding``,
  ``text_projection``, ...), e.g. ``open_clip_pytorch_model.bin`` / ``open_clip_model.safetensors``
  or OpenAI's TorchScript ``ViT-B-16.pt``. These carry no config: sizes are read from the
  shapes, heads = width / 64 (true for every published ViT), and the activation must be given
  (``act="quick_gelu"`` for OpenAI weights and open_clip ``*-quickgelu``, ``"gelu"`` otherwise).
* HuggingFace ``Dinov2Model`` / ``Dinov2WithRegistersModel`` (``embeddings.cls_token``,
  ``embeddings.patch_embeddings.projection.weight``,
  ``encoder.layer.0.attention.attention.query.weight``, ``layer_scale1.lambda1``, ...).

``.safetensors`` files are read with the ``safetensors`` numpy API; ``.bin`` / ``.pt`` / ``.pth``
need torch (ValueError saying so otherwise). Every key is checked: missing keys, unexpected keys
and shape mismatches are all reported in one :class:`WeightsError`. Values become float32.
"""
from __future__ import annotations

import json
import os
import re

import jax.numpy as jnp
import numpy as np

from jaxemg.features.clip import ClipConfig
from jaxemg.features.dinov2 import Dinov2Config

WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "open_clip_model.safetensors",
                "pytorch_model.bin", "open_clip_pytorch_model.bin")
_IGNORED = re.compile(r"(^|\.)(position_ids|logit_scale|logit_bias|input_resolution|context_length|"
                      r"vocab_size|attn_mask|mask_token)$")


class WeightsError(ValueError):
    """A state dict does not match the model: names the missing / unexpected keys and bad shapes."""


# ----------------------------------------------------------------------------- reading files

def _torch(path: str):
    try:
        import torch
    except ImportError as e:
        raise ValueError(f"{path}: reading .bin/.pt checkpoints needs torch (pip install torch), or convert "
                         f"the file to .safetensors") from e
    return torch


def _read_file(path: str) -> dict[str, np.ndarray]:
    if path.endswith(".safetensors"):
        from safetensors.numpy import load_file
        try:
            return dict(load_file(path))
        except (TypeError, ValueError) as e:  # e.g. bfloat16, which numpy lacks
            try:
                from safetensors.torch import load_file as load_torch
                _torch(path)
            except (ImportError, ValueError):
                raise ValueError(f"{path}: cannot read with safetensors' numpy API ({e}); install torch "
                                 f"or save the file as float32/float16") from e
            return {k: v.float().numpy() for k, v in load_torch(path).items()}
    if path.endswith(".index.json"):
        with open(path) as f:
            shards = sorted(set(json.load(f)["weight_map"].values()))
        out = {}
        for s in shards:
            out.update(_read_file(os.path.join(os.path.dirname(path), s)))
        return out
    torch = _torch(path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except RuntimeError:  # OpenAI's TorchScript archives
        obj = torch.jit.load(path, map_location="cpu").state_dict()
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    return {k: v.detach().float().numpy() for k, v in obj.items() if hasattr(v, "detach")}


def resolve(path) -> tuple[str, dict | None]:
    """(weights file, parsed config.json beside it or None) of a file or a checkpoint directory."""
    path = os.fspath(path)
    folder = path if os.path.isdir(path) else os.path.dirname(path)
    if os.path.isdir(path):
        found = [os.path.join(path, n) for n in WEIGHT_FILES if os.path.exists(os.path.join(path, n))]
        if not found:
            raise FileNotFoundError(f"{path}: no weights file (looked for {', '.join(WEIGHT_FILES)})")
        path = found[0]
    elif not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file or directory (weights are never downloaded)")
    cfg_path = os.path.join(folder, "config.json")
    config = None
    if os.path.exists(cfg_path):
        with open(cfg_path) as f:
            config = json.load(f)
    return path, config


def read_state_dict(path) -> dict[str, np.ndarray]:
    """name -> numpy array of a checkpoint file or directory (``resolve``)."""
    return _read_file(resolve(path)[0])


def _strip(sd: dict, prefixes) -> dict:
    for p in prefixes:
        if sd and all(k.startswith(p) for k in sd):
            sd = {k[len(p):]: v for k, v in sd.items()}
    return sd


# ----------------------------------------------------------------------------- conversion

def _ident(a):
    return a


def _linear_t(a):
    return a.T


def _conv(a):
    return a.reshape(a.shape[0], -1).T


def _convert(sd: dict, spec: list, what: str) -> dict:
    """Checks ``sd`` against ``spec`` [(key, shape, [(dst path, fn)])] and builds the params pytree."""
    sd = {k: v for k, v in sd.items() if not _IGNORED.search(k)}
    want = {k: s for k, s, _ in spec}
    missing = [k for k in want if k not in sd]
    unexpected = sorted(k for k in sd if k not in want)
    bad = [f"{k}: expected {tuple(s)}, got {tuple(np.shape(sd[k]))}" for k, s in want.items()
           if k in sd and tuple(np.shape(sd[k])) != tuple(s)]
    if missing or unexpected or bad:
        msg = [f"{what}: the state dict does not match the model"]
        for name, items in (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatches", bad)):
            if items:
                msg.append(f"{len(items)} {name}: " + ", ".join(items[:12]) + (" ..." if len(items) > 12 else ""))
        raise WeightsError("; ".join(msg))
    params: dict = {}
    for k, _, outs in spec:
        a = np.asarray(sd[k], np.float32)
        for path, fn in outs:
            node = params
            for p in path[:-1]:
                node = node.setdefault(p, {})
            node[path[-1]] = jnp.asarray(np.ascontiguousarray(fn(a)))

    def listify(node):
        if isinstance(node, dict):
            if node and all(isinstance(k, int) for k in node):
                return [listify(node[i]) for i in range(len(node))]
            return {k: listify(v) for k, v in node.items()}
        return node
    return listify(params)


def _lin(src, dst, n_in, n_out, bias=True):
    out = [(f"{src}.weight", (n_out, n_in), [(dst + ("w",), _linear_t)])]
    if bias:
        out.append((f"{src}.bias", (n_out,), [(dst + ("b",), _ident)]))
    return out


def _ln(src, dst, d, names=("weight", "bias")):
    return [(f"{src}.{names[0]}", (d,), [(dst + ("scale",), _ident)]),
            (f"{src}.{names[1]}", (d,), [(dst + ("bias",), _ident)])]


def _hf_clip_block(src, dst, d, m):
    s = []
    for a, b in (("q_proj", "q"), ("k_proj", "k"), ("v_proj", "v"), ("out_proj", "o")):
        s += _lin(f"{src}.self_attn.{a}", dst + (b,), d, d)
    return (s + _ln(f"{src}.layer_norm1", dst + ("ln1",), d) + _ln(f"{src}.layer_norm2", dst + ("ln2",), d)
            + _lin(f"{src}.mlp.fc1", dst + ("fc1",), d, m) + _lin(f"{src}.mlp.fc2", dst + ("fc2",), m, d))


def _oc_block(src, dst, d, m):
    def part(i, t):
        return lambda a: (a[i * d:(i + 1) * d].T if t else a[i * d:(i + 1) * d])
    qkv = [(dst + (n, "w"), part(i, True)) for i, n in enumerate("qkv")]
    qkv_b = [(dst + (n, "b"), part(i, False)) for i, n in enumerate("qkv")]
    return ([(f"{src}.attn.in_proj_weight", (3 * d, d), qkv), (f"{src}.attn.in_proj_bias", (3 * d,), qkv_b)]
            + _lin(f"{src}.attn.out_proj", dst + ("o",), d, d)
            + _ln(f"{src}.ln_1", dst + ("ln1",), d) + _ln(f"{src}.ln_2", dst + ("ln2",), d)
            + _lin(f"{src}.mlp.c_fc", dst + ("fc1",), d, m) + _lin(f"{src}.mlp.c_proj", dst + ("fc2",), m, d))


def clip_spec(cfg: ClipConfig, layout: str) -> list:
    """[(key, shape, outputs)] of a CLIP state dict in ``layout`` "hf" or "openclip"."""
    D, Dt, E, p = cfg.width, cfg.text_width, cfg.embed_dim, cfg.patch
    V = ("visual",)
    T = ("text",)
    n_pos = cfg.grid ** 2 + 1
    if layout == "hf":
        s = [("vision_model.embeddings.class_embedding", (D,), [(V + ("cls",), _ident)]),
             ("vision_model.embeddings.patch_embedding.weight", (D, 3, p, p), [(V + ("patch", "w"), _conv)]),
             ("vision_model.embeddings.position_embedding.weight", (n_pos, D), [(V + ("pos",), _ident)]),
             ("visual_projection.weight", (E, D), [(V + ("proj",), _linear_t)]),
             ("text_model.embeddings.token_embedding.weight", (cfg.vocab_size, Dt), [(T + ("tok",), _ident)]),
             ("text_model.embeddings.position_embedding.weight", (cfg.context_length, Dt), [(T + ("pos",), _ident)]),
             ("text_projection.weight", (E, Dt), [(T + ("proj",), _linear_t)])]
        s += _ln("vision_model.pre_layrnorm", V + ("ln_pre",), D) + _ln("vision_model.post_layernorm",
                                                                          V + ("ln_post",), D)
        s += _ln("text_model.final_layer_norm", T + ("ln_final",), Dt)
        for i in range(cfg.layers):
            s += _hf_clip_block(f"vision_model.encoder.layers.{i}", V + ("blocks", i), D, cfg.mlp)
        for i in range(cfg.text_layers):
            s += _hf_clip_block(f"text_model.encoder.layers.{i}", T + ("blocks", i), Dt, cfg.text_mlp)
        return s
    if layout == "openclip":
        s = [("visual.class_embedding", (D,), [(V + ("cls",), _ident)]),
             ("visual.conv1.weight", (D, 3, p, p), [(V + ("patch", "w"), _conv)]),
             ("visual.positional_embedding", (n_pos, D), [(V + ("pos",), _ident)]),
             ("visual.proj", (D, E), [(V + ("proj",), _ident)]),
             ("token_embedding.weight", (cfg.vocab_size, Dt), [(T + ("tok",), _ident)]),
             ("positional_embedding", (cfg.context_length, Dt), [(T + ("pos",), _ident)]),
             ("text_projection", (Dt, E), [(T + ("proj",), _ident)])]
        s += _ln("visual.ln_pre", V + ("ln_pre",), D) + _ln("visual.ln_post", V + ("ln_post",), D)
        s += _ln("ln_final", T + ("ln_final",), Dt)
        for i in range(cfg.layers):
            s += _oc_block(f"visual.transformer.resblocks.{i}", V + ("blocks", i), D, cfg.mlp)
        for i in range(cfg.text_layers):
            s += _oc_block(f"transformer.resblocks.{i}", T + ("blocks", i), Dt, cfg.text_mlp)
        return s
    raise ValueError(f"unknown CLIP layout {layout!r} (expected 'hf' or 'openclip')")


def clip_layout(sd: dict) -> str:
    if any(k.startswith("vision_model.") for k in sd):
        return "hf"
    if any(k.startswith("visual.") for k in sd):
        return "openclip"
    raise WeightsError("not a CLIP state dict: no 'vision_model.*' (HuggingFace) or 'visual.*' "
                       f"(OpenAI/open_clip) keys; first keys: {sorted(sd)[:5]}")


def _count(sd, pattern) -> int:
    r = re.compile(pattern)
    return len({m.group(1) for k in sd for m in [r.match(k)] if m})


def clip_config_from_hf(c: dict) -> ClipConfig:
    """ClipConfig of a HuggingFace ``CLIPConfig`` dict (config.json), with HF's defaults."""
    v, t = c.get("vision_config") or {}, c.get("text_config") or {}
    acts = {v.get("hidden_act", "quick_gelu"), t.get("hidden_act", "quick_gelu")}
    epss = {v.get("layer_norm_eps", 1e-5), t.get("layer_norm_eps", 1e-5)}
    if len(acts) > 1 or len(epss) > 1:
        raise ValueError(f"CLIP config: vision and text towers differ in hidden_act {acts} / layer_norm_eps {epss}; "
                         "one value for both is supported")
    eos = t.get("eos_token_id", 49407)
    return ClipConfig(
        width=v.get("hidden_size", 768), layers=v.get("num_hidden_layers", 12),
        heads=v.get("num_attention_heads", 12), patch=v.get("patch_size", 32), image_size=v.get("image_size", 224),
        embed_dim=c.get("projection_dim", 512), vocab_size=t.get("vocab_size", 49408),
        context_length=t.get("max_position_embeddings", 77), text_width=t.get("hidden_size", 512),
        text_layers=t.get("num_hidden_layers", 12), text_heads=t.get("num_attention_heads", 8),
        mlp_dim=v.get("intermediate_size", 3072), text_mlp_dim=t.get("intermediate_size", 2048),
        act=acts.pop(), eps=float(epss.pop()), eot_token_id=None if eos == 2 else eos)


def clip_config_from_state_dict(sd: dict, act: str, eps: float = 1e-5) -> ClipConfig:
    """ClipConfig read from the shapes of a CLIP state dict (heads = width / 64, argmax EOT pooling)."""
    lay = clip_layout(sd)
    if lay == "hf":
        conv, pos, tok = (sd["vision_model.embeddings.patch_embedding.weight"],
                          sd["vision_model.embeddings.position_embedding.weight"],
                          sd["text_model.embeddings.token_embedding.weight"])
        E = sd["visual_projection.weight"].shape[0]
        ctx = sd["text_model.embeddings.position_embedding.weight"].shape[0]
        L = _count(sd, r"vision_model\.encoder\.layers\.(\d+)\.")
        Lt = _count(sd, r"text_model\.encoder\.layers\.(\d+)\.")
        m = sd["vision_model.encoder.layers.0.mlp.fc1.weight"].shape[0]
        mt = sd["text_model.encoder.layers.0.mlp.fc1.weight"].shape[0]
    else:
        conv, pos, tok = sd["visual.conv1.weight"], sd["visual.positional_embedding"], sd["token_embedding.weight"]
        E = sd["visual.proj"].shape[1]
        ctx = sd["positional_embedding"].shape[0]
        L = _count(sd, r"visual\.transformer\.resblocks\.(\d+)\.")
        Lt = _count(sd, r"transformer\.resblocks\.(\d+)\.")
        m = sd["visual.transformer.resblocks.0.mlp.c_fc.weight"].shape[0]
        mt = sd["transformer.resblocks.0.mlp.c_fc.weight"].shape[0]
    D, p, Dt = conv.shape[0], conv.shape[-1], tok.shape[1]
    grid = int(round((pos.shape[0] - 1) ** 0.5))
    return ClipConfig(width=D, layers=L, heads=max(1, D // 64), patch=p, image_size=grid * p, embed_dim=E,
                      vocab_size=tok.shape[0], context_length=ctx, text_width=Dt, text_layers=Lt,
                      text_heads=max(1, Dt // 64), mlp_dim=m, text_mlp_dim=mt, act=act, eps=eps)


def load_clip(path, config: ClipConfig | None = None, act: str | None = None) -> tuple[ClipConfig, dict]:
    """(config, params) of a local CLIP checkpoint (file or directory; module docstring).

    The config is, in order: ``config``; the directory's HF ``config.json``; the state dict's
    shapes (then ``act`` is required: "quick_gelu" for OpenAI weights, "gelu" for most LAION ones).
    """
    wpath, hf = resolve(path)
    sd = _strip(_read_file(wpath), ("module.", "model."))
    layout = clip_layout(sd)
    if config is None:
        if hf is not None and hf.get("model_type", "clip") == "clip" and layout == "hf":
            config = clip_config_from_hf(hf)
        elif act is None:
            raise ValueError(f"{path}: no config.json; pass act='quick_gelu' (OpenAI / *-quickgelu weights) "
                             "or act='gelu' (other open_clip weights), or a ClipConfig")
        else:
            config = clip_config_from_state_dict(sd, act)
    return config, _convert(sd, clip_spec(config, layout), f"CLIP ({layout} layout) {wpath}")


# ----------------------------------------------------------------------------- DINOv2

_DINO_ALIASES = (("attention.q_proj.", "attention.attention.query."),
                 ("attention.k_proj.", "attention.attention.key."),
                 ("attention.v_proj.", "attention.attention.value."),
                 ("attention.o_proj.", "attention.output.dense."))


def dinov2_spec(cfg: Dinov2Config) -> list:
    """[(key, shape, outputs)] of a HuggingFace Dinov2 state dict."""
    D, p, M = cfg.width, cfg.patch, cfg.mlp
    s = [("embeddings.cls_token", (1, 1, D), [(("cls",), lambda a: a.reshape(D))]),
         ("embeddings.position_embeddings", (1, cfg.grid ** 2 + 1, D), [(("pos",), lambda a: a[0])]),
         ("embeddings.patch_embeddings.projection.weight", (D, 3, p, p), [(("patch", "w"), _conv)]),
         ("embeddings.patch_embeddings.projection.bias", (D,), [(("patch", "b"), _ident)])]
    if cfg.num_registers:
        s.append(("embeddings.register_tokens", (1, cfg.num_registers, D), [(("registers",), lambda a: a[0])]))
    s += _ln("layernorm", ("norm",), D)
    for i in range(cfg.layers):
        src, dst = f"encoder.layer.{i}", ("blocks", i)
        for a, b in (("query", "q"), ("key", "k"), ("value", "v")):
            s += _lin(f"{src}.attention.attention.{a}", dst + (b,), D, D)
        s += _lin(f"{src}.attention.output.dense", dst + ("o",), D, D)
        s += _ln(f"{src}.norm1", dst + ("ln1",), D) + _ln(f"{src}.norm2", dst + ("ln2",), D)
        s += [(f"{src}.layer_scale1.lambda1", (D,), [(dst + ("ls1",), _ident)]),
              (f"{src}.layer_scale2.lambda1", (D,), [(dst + ("ls2",), _ident)])]
        if cfg.swiglu:
            s += _lin(f"{src}.mlp.weights_in", dst + ("w12",), D, 2 * M) + _lin(f"{src}.mlp.weights_out",
                                                                                  dst + ("w3",), M, D)
        else:
            s += _lin(f"{src}.mlp.fc1", dst + ("fc1",), D, M) + _lin(f"{src}.mlp.fc2", dst + ("fc2",), M, D)
    return s


def dinov2_config_from_hf(c: dict) -> Dinov2Config:
    """Dinov2Config of a HuggingFace ``Dinov2Config`` / ``Dinov2WithRegistersConfig`` dict."""
    if c.get("hidden_act", "gelu") != "gelu":
        raise ValueError(f"DINOv2 config: hidden_act {c['hidden_act']!r} not supported (only 'gelu')")
    if not c.get("qkv_bias", True):
        raise ValueError("DINOv2 config: qkv_bias=False is not supported")
    D = c.get("hidden_size", 768)
    hidden = int(D * c.get("mlp_ratio", 4))
    swiglu = bool(c.get("use_swiglu_ffn", False))
    reg = c.get("model_type", "dinov2") == "dinov2_with_registers"
    return Dinov2Config(
        width=D, layers=c.get("num_hidden_layers", 12), heads=c.get("num_attention_heads", 12),
        patch=c.get("patch_size", 14), image_size=c.get("image_size", 224),
        mlp_dim=(int(hidden * 2 / 3) + 7) // 8 * 8 if swiglu else hidden, swiglu=swiglu,
        num_registers=c.get("num_register_tokens", 4) if reg else 0, eps=float(c.get("layer_norm_eps", 1e-6)),
        interpolate_antialias=reg)


def dinov2_config_from_state_dict(sd: dict) -> Dinov2Config:
    """Dinov2Config read from shapes (heads = width / 64; antialiased resampling iff registers)."""
    conv, pos = sd["embeddings.patch_embeddings.projection.weight"], sd["embeddings.position_embeddings"]
    D, p = conv.shape[0], conv.shape[-1]
    swiglu = "encoder.layer.0.mlp.weights_in.weight" in sd
    M = sd["encoder.layer.0.mlp.weights_out.weight"].shape[1] if swiglu else \
        sd["encoder.layer.0.mlp.fc1.weight"].shape[0]
    R = sd["embeddings.register_tokens"].shape[1] if "embeddings.register_tokens" in sd else 0
    return Dinov2Config(width=D, layers=_count(sd, r"encoder\.layer\.(\d+)\."), heads=max(1, D // 64), patch=p,
                        image_size=int(round((pos.shape[1] - 1) ** 0.5)) * p, mlp_dim=M, swiglu=swiglu,
                        num_registers=R, interpolate_antialias=R > 0)


def load_dinov2(path, config: Dinov2Config | None = None) -> tuple[Dinov2Config, dict]:
    """(config, params) of a local HuggingFace DINOv2 checkpoint (file or directory).

    The config is ``config``, else the directory's ``config.json``, else read from the shapes.
    """
    wpath, hf = resolve(path)
    sd = _strip(_read_file(wpath), ("module.", "dinov2.", "dinov2_with_registers."))
    for new, old in _DINO_ALIASES:
        sd = {k.replace(new, old): v for k, v in sd.items()}
    if "embeddings.cls_token" not in sd:
        raise WeightsError(f"{wpath}: not a HuggingFace DINOv2 state dict (no 'embeddings.cls_token'); "
                           f"first keys: {sorted(sd)[:5]}")
    if config is None:
        config = dinov2_config_from_hf(hf) if hf is not None and "dinov2" in hf.get("model_type", "") \
            else dinov2_config_from_state_dict(sd)
    return config, _convert(sd, dinov2_spec(config), f"DINOv2 {wpath}")
