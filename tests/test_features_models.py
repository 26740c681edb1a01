"""CLIP / DINOv2 in JAX against HuggingFace transformers (tiny random models, CPU), the weight
loaders (HF and OpenAI/open_clip layouts, error messages) and the extract() pipeline.

Weights are randomised beyond HF's init (LayerNorm gains/biases, layer scales, biases) and the
embeddings are kept small, so that a wrong LayerNorm eps or activation shows up far above the
1e-4 tolerance (the *_sensitivity tests check exactly that).
"""
import dataclasses
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.features import clip as C
from jaxemg.features import dinov2 as D
from jaxemg.features import extract as X
from jaxemg.features import weights as W

TOL = 1e-4
VOCAB, CTX, EOT = 64, 12, 63


def _torch():
    torch = pytest.importorskip("torch")
    pytest.importorskip("transformers")
    return torch


def _randomize(torch, model, small=()):
    """Every parameter random (norm gains 1 +- 0.2, biases 0.1 N, weights N(0, 1/fan_in));
    parameters whose name contains one of ``small`` get std 1e-2 (small LayerNorm inputs)."""
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for name, p in model.named_parameters():
            n = torch.randn(p.shape, generator=g)
            if any(s in name for s in small):
                p.copy_(1e-2 * n / (p[0].numel() ** 0.5 if p.ndim == 4 else 1.0))
            elif "norm" in name and name.endswith("weight") or "lambda1" in name:
                p.copy_(1.0 + 0.2 * n)
            elif p.ndim >= 2:
                p.copy_(n / p[0].numel() ** 0.5)
            else:
                p.copy_(0.1 * n)
    return model.eval()


def _max(a, b):
    return float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))


def _nchw(torch, x):
    return torch.from_numpy(np.ascontiguousarray(np.asarray(x).transpose(0, 3, 1, 2)))


@pytest.fixture(scope="module")
def hf_clip(tmp_path_factory):
    torch = _torch()
    from transformers import CLIPConfig, CLIPModel
    cfg = CLIPConfig(
        text_config=dict(vocab_size=VOCAB, hidden_size=32, intermediate_size=48, num_hidden_layers=2,
                         num_attention_heads=4, max_position_embeddings=CTX, eos_token_id=EOT, bos_token_id=1,
                         pad_token_id=0),
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=4,
                           image_size=32, patch_size=8),
        projection_dim=24)
    model = _randomize(torch, CLIPModel(cfg), small=("patch_embedding", "class_embedding", "position_embedding",
                                                     "token_embedding"))
    path = tmp_path_factory.mktemp("hf_clip")
    model.save_pretrained(path)
    return model, path


@pytest.fixture(scope="module")
def clip_loaded(hf_clip):
    return W.load_clip(hf_clip[1])


def _tokens(rng, n):
    t = np.zeros((n, CTX), np.int64)
    for i in range(n):
        L = rng.integers(2, CTX)
        t[i, :L] = rng.integers(1, EOT, L)
        t[i, L - 1] = EOT
    return t


@pytest.mark.slow
def test_clip_matches_hf(hf_clip, clip_loaded):
    torch = _torch()
    model, _ = hf_clip
    cfg, params = clip_loaded
    assert cfg.act == "quick_gelu" and cfg.eps == 1e-5 and cfg.eot_token_id == EOT and cfg.mlp == 64
    rng = np.random.default_rng(0)
    px = rng.standard_normal((2, 32, 32, 3)).astype(np.float32)
    with torch.no_grad():
        ref = model.get_image_features(pixel_values=_nchw(torch, px), output_hidden_states=True)
    out = C.image_forward(cfg, params, jnp.asarray(px))
    assert _max(out["embed"], ref.pooler_output) <= TOL
    assert len(out["hidden"]) == len(ref.hidden_states) == cfg.layers + 1
    for ours, theirs in zip(out["hidden"], ref.hidden_states):
        assert _max(ours, theirs) <= TOL
    assert float(np.abs(np.asarray(out["embed"])).max()) > 0.1   # not a degenerate comparison

    tok = _tokens(rng, 3)
    with torch.no_grad():
        tref = model.get_text_features(input_ids=torch.from_numpy(tok), output_hidden_states=True)
    tout = C.text_forward(cfg, params, jnp.asarray(tok))
    assert _max(tout["embed"], tref.pooler_output) <= TOL
    assert _max(tout["last"], tref.last_hidden_state) <= TOL
    assert _max(tout["hidden"][1], tref.hidden_states[1]) <= TOL
    assert _max(X.text_embed(clip_loaded, tok), tref.pooler_output) <= TOL


@pytest.mark.slow
def test_clip_interpolated_positions_match_hf(hf_clip, clip_loaded):
    torch = _torch()
    model, _ = hf_clip
    cfg, params = clip_loaded
    px = np.random.default_rng(1).standard_normal((1, 40, 24, 3)).astype(np.float32)   # grid 5 x 3
    with torch.no_grad():
        ref = model.get_image_features(pixel_values=_nchw(torch, px), interpolate_pos_encoding=True)
    assert _max(C.image_embed(cfg, params, jnp.asarray(px)), ref.pooler_output) <= TOL


@pytest.mark.slow
def test_clip_comparison_is_sensitive(hf_clip, clip_loaded):
    """gelu for quick_gelu, or eps 1e-6 for 1e-5, must break the match by far more than TOL."""
    torch = _torch()
    model, _ = hf_clip
    cfg, params = clip_loaded
    rng = np.random.default_rng(2)
    px, tok = rng.standard_normal((1, 32, 32, 3)).astype(np.float32), _tokens(rng, 2)
    with torch.no_grad():
        iref = model.get_image_features(pixel_values=_nchw(torch, px)).pooler_output
        tref = model.get_text_features(input_ids=torch.from_numpy(tok)).pooler_output
    for bad in (dataclasses.replace(cfg, act="gelu"), dataclasses.replace(cfg, eps=1e-6)):
        assert _max(C.image_embed(bad, params, jnp.asarray(px)), iref) > 1e-3, bad
        assert _max(C.text_embed(bad, params, tok), tref) > 1e-3, bad


@pytest.mark.slow
def test_maskclip_dense_matches_slow_reference(hf_clip, clip_loaded):
    """v-path of the last block (no q/k, no residual, no MLP) -> ln_post -> projection, per patch."""
    torch = _torch()
    model, _ = hf_clip
    cfg, params = clip_loaded
    px = np.random.default_rng(3).standard_normal((2, 32, 40, 3)).astype(np.float32)   # grid 4 x 5
    with torch.no_grad():
        hs = model.vision_model(pixel_values=_nchw(torch, px), interpolate_pos_encoding=True,
                                output_hidden_states=True).hidden_states
    x = hs[-2].numpy().astype(np.float64)          # input of the last block
    sd = {k: v.detach().numpy().astype(np.float64) for k, v in model.state_dict().items()}
    pre = f"vision_model.encoder.layers.{cfg.layers - 1}."

    def ln(v, w, b, eps=1e-5):
        return (v - v.mean(-1, keepdims=True)) / np.sqrt(v.var(-1, keepdims=True) + eps) * w + b
    ref = np.zeros((2, 4, 5, cfg.embed_dim))
    for b in range(2):
        for t in range(1, x.shape[1]):            # slow: one patch token at a time
            y = ln(x[b, t], sd[pre + "layer_norm1.weight"], sd[pre + "layer_norm1.bias"])
            v = sd[pre + "self_attn.v_proj.weight"] @ y + sd[pre + "self_attn.v_proj.bias"]
            o = sd[pre + "self_attn.out_proj.weight"] @ v + sd[pre + "self_attn.out_proj.bias"]
            z = ln(o, sd["vision_model.post_layernorm.weight"], sd["vision_model.post_layernorm.bias"])
            ref[b, (t - 1) // 5, (t - 1) % 5] = sd["visual_projection.weight"] @ z
    dense = C.dense_features(cfg, params, jnp.asarray(px))
    assert dense.shape == (2, 4, 5, cfg.embed_dim)
    assert _max(dense, ref) <= TOL


def _openclip_state_dict(hf_sd, cfg):
    """The OpenAI / open_clip layout of a HF CLIP state dict (the inverse of HF's conversion script)."""
    out = {"logit_scale": hf_sd["logit_scale"]}
    for hf, oc, layers in (("vision_model.encoder.layers", "visual.transformer.resblocks", cfg.layers),
                           ("text_model.encoder.layers", "transformer.resblocks", cfg.text_layers)):
        for i in range(layers):
            h, o = f"{hf}.{i}.", f"{oc}.{i}."
            for part in ("weight", "bias"):
                out[o + f"attn.in_proj_{part}"] = np.concatenate(
                    [hf_sd[h + f"self_attn.{n}_proj.{part}"] for n in "qkv"])
                out[o + f"attn.out_proj.{part}"] = hf_sd[h + f"self_attn.out_proj.{part}"]
                for a, b in (("layer_norm1", "ln_1"), ("layer_norm2", "ln_2"), ("mlp.fc1", "mlp.c_fc"),
                             ("mlp.fc2", "mlp.c_proj")):
                    out[o + f"{b}.{part}"] = hf_sd[h + f"{a}.{part}"]
    v, t = "vision_model.", "text_model."
    out.update({
        "visual.class_embedding": hf_sd[v + "embeddings.class_embedding"],
        "visual.conv1.weight": hf_sd[v + "embeddings.patch_embedding.weight"],
        "visual.positional_embedding": hf_sd[v + "embeddings.position_embedding.weight"],
        "visual.proj": hf_sd["visual_projection.weight"].T.copy(),
        "token_embedding.weight": hf_sd[t + "embeddings.token_embedding.weight"],
        "positional_embedding": hf_sd[t + "embeddings.position_embedding.weight"],
        "text_projection": hf_sd["text_projection.weight"].T.copy()})
    for a, b in ((v + "pre_layrnorm", "visual.ln_pre"), (v + "post_layernorm", "visual.ln_post"),
                 (t + "final_layer_norm", "ln_final")):
        for part in ("weight", "bias"):
            out[f"{b}.{part}"] = hf_sd[f"{a}.{part}"]
    return out


def _assert_trees_equal(a, b):
    import jax
    la, lb = jax.tree_util.tree_flatten_with_path(a)[0], jax.tree_util.tree_flatten_with_path(b)[0]
    assert [p for p, _ in la] == [p for p, _ in lb]
    for (p, x), (_, y) in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=str(p))


@pytest.mark.slow
def test_openclip_layout_and_bin_files(hf_clip, clip_loaded, tmp_path):
    torch = _torch()
    from safetensors.numpy import save_file
    cfg, params = clip_loaded
    hf_sd = W.read_state_dict(hf_clip[1])
    oc = _openclip_state_dict(hf_sd, cfg)
    save_file(oc, str(tmp_path / "open_clip_model.safetensors"))
    cfg2, p2 = W.load_clip(tmp_path / "open_clip_model.safetensors", config=cfg)
    _assert_trees_equal(params, p2)
    inferred = W.clip_config_from_state_dict(oc, act="quick_gelu")
    # heads are not in the weights (width / 64 by convention); everything else is read back
    assert dataclasses.replace(inferred, heads=cfg.heads, text_heads=cfg.text_heads, eot_token_id=EOT) == cfg
    with pytest.raises(ValueError, match="act="):
        W.load_clip(tmp_path / "open_clip_model.safetensors")
    # .bin (torch) files of both layouts
    torch.save({k: torch.from_numpy(np.asarray(v)) for k, v in oc.items()}, tmp_path / "oc.bin")
    _assert_trees_equal(params, W.load_clip(tmp_path / "oc.bin", config=cfg)[1])
    (tmp_path / "hf").mkdir()
    (tmp_path / "hf" / "config.json").write_text((hf_clip[1] / "config.json").read_text())
    torch.save(hf_clip[0].state_dict(), tmp_path / "hf" / "pytorch_model.bin")
    _assert_trees_equal(params, W.load_clip(tmp_path / "hf")[1])
    # sharded safetensors (model.safetensors.index.json)
    hf_clip[0].save_pretrained(tmp_path / "sharded", max_shard_size="40KB")
    assert (tmp_path / "sharded" / "model.safetensors.index.json").exists()
    _assert_trees_equal(params, W.load_clip(tmp_path / "sharded")[1])


@pytest.mark.slow
def test_loader_errors_name_keys_and_shapes(hf_clip, clip_loaded, tmp_path, monkeypatch):
    torch = _torch()
    from safetensors.numpy import save_file
    cfg, _ = clip_loaded
    sd = W.read_state_dict(hf_clip[1])
    bad = dict(sd)
    del bad["vision_model.encoder.layers.1.mlp.fc2.bias"]
    bad["vision_model.extra.weight"] = np.zeros(3, np.float32)
    bad["text_projection.weight"] = np.zeros((5, 32), np.float32)
    save_file(bad, str(tmp_path / "bad.safetensors"))
    with pytest.raises(W.WeightsError) as e:
        W.load_clip(tmp_path / "bad.safetensors", config=cfg)
    msg = str(e.value)
    for s in ("1 missing keys: vision_model.encoder.layers.1.mlp.fc2.bias", "1 unexpected keys: vision_model.extra",
              "text_projection.weight: expected (24, 32), got (5, 32)"):
        assert s in msg, msg
    with pytest.raises(W.WeightsError, match="missing keys"):      # wrong size config
        W.load_clip(hf_clip[1], config=dataclasses.replace(cfg, layers=3))
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        W.load_clip(tmp_path / "nope")
    with pytest.raises(W.WeightsError, match="not a CLIP state dict"):
        save_file({"foo": np.zeros(2, np.float32)}, str(tmp_path / "foo.safetensors"))
        W.load_clip(tmp_path / "foo.safetensors", act="gelu")
    torch.save({"a": torch.zeros(2)}, tmp_path / "x.bin")
    monkeypatch.setitem(sys.modules, "torch", None)                # as if torch were not installed
    with pytest.raises(ValueError, match="needs torch"):
        W.read_state_dict(tmp_path / "x.bin")


def _hf_dino(torch, tmp_path_factory, name, **kw):
    import transformers
    cls = getattr(transformers, name)
    conf = getattr(transformers, name.replace("Model", "Config"))(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=4, mlp_ratio=2, image_size=28, patch_size=7, **kw)
    model = _randomize(torch, cls(conf), small=("patch_embeddings", "cls_token", "position_embeddings",
                                                "register_tokens"))
    path = tmp_path_factory.mktemp(name)
    model.save_pretrained(path)
    return model, path


@pytest.fixture(scope="module")
def hf_dino(tmp_path_factory):
    return _hf_dino(_torch(), tmp_path_factory, "Dinov2Model")


@pytest.mark.parametrize("hw", [(28, 28), (42, 21)])            # native 4 x 4 grid; 6 x 3 (interpolated)
@pytest.mark.slow
def test_dinov2_matches_hf(hf_dino, hw):
    torch = _torch()
    model, path = hf_dino
    cfg, params = W.load_dinov2(path)
    assert cfg.eps == 1e-6 and cfg.mlp == 64 and cfg.num_registers == 0
    px = np.random.default_rng(4).standard_normal((2, *hw, 3)).astype(np.float32)
    with torch.no_grad():
        ref = model(pixel_values=_nchw(torch, px), output_hidden_states=True)
    out = D.dinov2_forward(cfg, params, jnp.asarray(px))
    gh, gw = hw[0] // 7, hw[1] // 7
    last = ref.last_hidden_state.numpy()
    assert out["patches"].shape == (2, gh, gw, 32)
    assert _max(out["last"], last) <= TOL
    assert _max(out["cls"], ref.pooler_output) <= TOL
    assert _max(out["patches"], last[:, 1:].reshape(2, gh, gw, 32)) <= TOL
    assert _max(out["hidden"][1], ref.hidden_states[1]) <= TOL
    bad = dataclasses.replace(cfg, eps=1e-5)
    assert _max(D.dinov2_forward(bad, params, jnp.asarray(px))["last"], last) > 1e-3


@pytest.mark.parametrize("name,kw", [("Dinov2WithRegistersModel", dict(num_register_tokens=2)),
                                     ("Dinov2Model", dict(use_swiglu_ffn=True))])
def test_dinov2_registers_and_swiglu_match_hf(tmp_path_factory, name, kw):
    torch = _torch()
    model, path = _hf_dino(torch, tmp_path_factory, name, **kw)
    cfg, params = W.load_dinov2(path)
    assert cfg.num_registers == kw.get("num_register_tokens", 0) and cfg.swiglu == kw.get("use_swiglu_ffn", False)
    px = np.random.default_rng(5).standard_normal((1, 21, 49, 3)).astype(np.float32)   # 3 x 7 grid
    with torch.no_grad():
        ref = model(pixel_values=_nchw(torch, px)).last_hidden_state
    out = D.dinov2_forward(cfg, params, jnp.asarray(px))
    assert _max(out["last"], ref) <= TOL
    R = cfg.num_registers
    assert _max(out["patches"], ref[:, 1 + R:].reshape(1, 3, 7, 32)) <= TOL
    # shapes-only config inference gives the same model (heads aside)
    inferred = W.dinov2_config_from_state_dict(W.read_state_dict(path))
    assert dataclasses.replace(inferred, heads=cfg.heads, image_size=cfg.image_size) == cfg


@pytest.mark.parametrize("antialias", [False, True])
def test_resize_matrix_matches_torch_interpolate(antialias):
    torch = _torch()
    F = torch.nn.functional
    g = torch.randn(1, 3, 5, 7, dtype=torch.float64)
    for out in [(5, 7), (8, 3), (2, 11), (3, 4)]:
        ref = F.interpolate(g, size=out, mode="bicubic", align_corners=False, antialias=antialias)
        my, mx = C.resize_matrix(5, out[0], antialias), C.resize_matrix(7, out[1], antialias)
        ours = np.einsum("ai,bj,cij->cab", my, mx, g[0].numpy())
        assert _max(ours, ref[0]) <= 1e-10, out
    # DINOv2's original scale_factor call with interpolate_offset 0.1
    ref = F.interpolate(g, scale_factor=((6 + 0.1) / 5, (4 + 0.1) / 7), mode="bicubic", align_corners=False)
    ours = np.einsum("ai,bj,cij->cab", C.resize_matrix(5, 6, False, 0.1), C.resize_matrix(7, 4, False, 0.1),
                     g[0].numpy())
    assert ref.shape[-2:] == (6, 4) and _max(ours, ref[0]) <= 1e-6


@pytest.mark.slow
def test_extract_pipeline_random_models():
    """Runs without torch: shapes, masks, and extract == the towers on hand-prepared inputs."""
    import jax
    ccfg, dcfg = C.ClipConfig.tiny(), D.Dinov2Config.tiny()
    clip = (ccfg, C.init_clip(jax.random.PRNGKey(0), ccfg, std=0.2))
    dino = (dcfg, D.init_dinov2(jax.random.PRNGKey(1), dcfg, std=0.2))
    imgs = np.random.default_rng(6).random((3, 24, 36, 3)).astype(np.float32)
    fm = X.extract(imgs, clip, dino, size=(4, 6), batch=2)
    assert fm.clip.shape == (3, 4, 6, ccfg.embed_dim) and fm.dino.shape == (3, 4, 6, dcfg.width)
    assert fm.masks.dtype == np.int32 and np.all(fm.masks == -1)
    # at the model grids and sizes, extract is exactly the towers on resized, normalised images
    assert X.model_input_size(24, 36, 32, 8) == (32, 48) and X.model_input_size(24, 36, 28, 7) == (28, 42)
    fm = X.extract(imgs, clip, dino, size=(4, 6), masks=np.zeros((3, 4, 6), np.int64))
    assert fm.masks.dtype == np.int32 and np.all(fm.masks == 0)
    def prep(hw, mean, std):
        return (jax.image.resize(jnp.asarray(imgs), (3, *hw, 3), "linear") - jnp.asarray(mean)) / jnp.asarray(std)
    assert _max(fm.clip, C.dense_features(ccfg, clip[1], prep((32, 48), C.CLIP_MEAN, C.CLIP_STD))) <= 1e-5
    x = prep((28, 42), D.DINO_MEAN, D.DINO_STD)
    dref = jax.image.resize(D.dinov2_forward(dcfg, dino[1], x)["patches"], (3, 4, 6, dcfg.width), "linear")
    assert _max(fm.dino, dref) <= 1e-5
    src = X.ModelFeatures(clip, dino, map_width=9)
    assert src.extract(imgs).clip.shape == (3, 6, 9, ccfg.embed_dim)
    assert X.ModelFeatures(clip, dino, map_width=None).extract(imgs).clip.shape[1:3] == (4, 6)
    e = src.text_embed(np.array([[1, 5, 63, 0], [2, 63, 0, 0]]), normalize=True)
    assert e.shape == (2, ccfg.embed_dim) and np.allclose(np.linalg.norm(e, axis=-1), 1, atol=1e-5)
    with pytest.raises(ValueError, match="masks"):
        X.extract(imgs, clip, dino, size=(4, 6), masks=np.zeros((3, 4, 5), np.int32))
    with pytest.raises(ValueError, match="at most 12"):
        C.text_embed(ccfg, clip[1], np.ones((1, 13), np.int32))
    with pytest.raises(ValueError, match="ids must lie"):
        C.text_embed(ccfg, clip[1], np.full((1, 3), 64))
