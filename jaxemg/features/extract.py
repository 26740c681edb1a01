"""Real per-view features: MaskCLIP (CLIP ViT) + DINOv2 maps -> :class:`FeatureMaps`.

``extract(images, clip, dino, size)`` (or :class:`ModelFeatures`, the FeatureSource) does, for
images (V, H, W, 3) float32 RGB in [0, 1]:

1. per model, resize (bilinear, antialiased when shrinking: ``jax.image.resize(..., "linear")``)
   to (Hm, Wm): the shorter side becomes ``short_side`` pixels (default: the checkpoint's
   ``image_size``, 224 for CLIP ViT-B/16, 518 for DINOv2), each side rounded to a multiple of
   the patch; then normalise with the model's mean / std (``CLIP_MEAN``/``CLIP_STD``, ImageNet's
   ``DINO_MEAN``/``DINO_STD``). The positional embeddings are resampled to the (Hm/p, Wm/p)
   grid, so any aspect ratio works.
2. run the towers (jitted, ``batch`` views at a time): CLIP's dense MaskCLIP features
   (jaxemg.features.clip.dense_features, (V, Hm/p, Wm/p, E), raw, not normalised) and DINOv2's
   final-norm patch tokens ((V, Hm/p, Wm/p, Dd)).
3. resample both grids to the requested (h, w) feature-map size bilinearly with half-pixel
   centres (``jax.image.resize``, types.py's pixel convention).
4. masks: the given (V, h, w) int32 segment ids, else -1 everywhere. Real SAM masks come from
   the user (run SAM / SAM 2 offline, resolve overlaps to one id per pixel, resize to (h, w)
   with nearest neighbour); this package ships no SAM.

Text queries: :func:`text_embed` takes token ids, not strings (no tokenizer dependency). Make
them offline with the model's own tokenizer, e.g. open_clip's
``open_clip.tokenize(["a red mug"]).numpy()`` ((T, 77) int64: start 49406, BPE ids, end 49407,
zero padding) or HF's ``CLIPTokenizer.from_pretrained(DIR)(texts, padding="max_length",
max_length=77, return_tensors="np")["input_ids"]``, and save them (``np.save``).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.features import clip as C
from jaxemg.features import dinov2 as D
from jaxemg.features.oracle import map_size
from jaxemg.features.types import FeatureMaps


def model_input_size(H: int, W: int, short_side: int, patch: int) -> tuple[int, int]:
    """(Hm, Wm): shorter side ``short_side``, aspect kept, both multiples of ``patch`` (>= patch)."""
    s = short_side / min(H, W)
    return (max(patch, int(round(H * s / patch)) * patch), max(patch, int(round(W * s / patch)) * patch))


def _prepare(images: jax.Array, hw: tuple[int, int], mean, std) -> jax.Array:
    x = jax.image.resize(images, (images.shape[0], hw[0], hw[1], 3), "linear")
    return (x - jnp.asarray(mean, x.dtype)) / jnp.asarray(std, x.dtype)


def _resample(grid: jax.Array, size: tuple[int, int]) -> jax.Array:
    if grid.shape[1:3] == tuple(size):
        return grid
    return jax.image.resize(grid, (grid.shape[0], size[0], size[1], grid.shape[-1]), "linear")


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3, 4))
def _maps(ccfg, dcfg, clip_hw, dino_hw, size, cparams, dparams, images):
    cmap = C.dense_features(ccfg, cparams, _prepare(images, clip_hw, C.CLIP_MEAN, C.CLIP_STD))
    dmap = D.dinov2_forward(dcfg, dparams, _prepare(images, dino_hw, D.DINO_MEAN, D.DINO_STD))["patches"]
    return _resample(cmap, size), _resample(dmap, size)


def extract(images, clip: tuple, dino: tuple, size: tuple[int, int], masks=None, clip_short_side: int | None = None,
            dino_short_side: int | None = None, batch: int = 8) -> FeatureMaps:
    """FeatureMaps (V, h, w) of images (V, H, W, 3) in [0, 1] (module docstring, steps 1-4).

    Args:
      clip: (ClipConfig, params), e.g. ``weights.load_clip(DIR)``.
      dino: (Dinov2Config, params), e.g. ``weights.load_dinov2(DIR)``.
      size: (h, w) of the output maps.
      masks: optional (V, h, w) int32 segment ids (-1 = in no mask); default all -1.
      clip_short_side / dino_short_side: model input short side in pixels (default image_size).
      batch: views per jitted call (bounds memory: attention is O(tokens^2) per view).
    """
    images = np.asarray(images, np.float32)
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"images: expected (V, H, W, 3), got {images.shape}")
    V, H, W, _ = images.shape
    h, w = (int(s) for s in size)
    if h < 1 or w < 1:
        raise ValueError(f"size: expected positive (h, w), got {size}")
    (ccfg, cparams), (dcfg, dparams) = clip, dino
    clip_hw = model_input_size(H, W, clip_short_side or ccfg.image_size, ccfg.patch)
    dino_hw = model_input_size(H, W, dino_short_side or dcfg.image_size, dcfg.patch)
    outs = [_maps(ccfg, dcfg, clip_hw, dino_hw, (h, w), cparams, dparams, jnp.asarray(images[i:i + batch]))
            for i in range(0, V, max(1, int(batch)))]
    cmaps = np.concatenate([np.asarray(o[0]) for o in outs])
    dmaps = np.concatenate([np.asarray(o[1]) for o in outs])
    if masks is None:
        masks = np.full((V, h, w), -1, np.int32)
    else:
        masks = np.asarray(masks)
        if masks.shape != (V, h, w) or not np.issubdtype(masks.dtype, np.integer):
            raise ValueError(f"masks: expected int (V={V}, h={h}, w={w}), got {masks.dtype} {masks.shape}")
        masks = masks.astype(np.int32)
    return FeatureMaps(clip=cmaps, dino=dmaps, masks=masks).validate(V)


def text_embed(clip: tuple, tokens, normalize: bool = False) -> np.ndarray:
    """(T, E) CLIP text embeddings of token ids (T, S) (module docstring); unit length if ``normalize``."""
    cfg, params = clip
    e = np.asarray(C.text_embed(cfg, params, tokens))
    return e / np.linalg.norm(e, axis=-1, keepdims=True) if normalize else e


class ModelFeatures:
    """FeatureSource over real models: ``ModelFeatures(clip, dino).extract(views_or_images, masks)``.

    ``map_width`` gives (h, w) = (round(map_width H / W), map_width) as the oracle does (64 px
    wide, Feature Splatting); ``map_width=None`` keeps the CLIP patch grid of the input.
    """

    def __init__(self, clip: tuple, dino: tuple, map_width: int | None = 64, clip_short_side: int | None = None,
                 dino_short_side: int | None = None, batch: int = 8):
        self.clip, self.dino, self.map_width, self.batch = clip, dino, map_width, batch
        self.clip_short_side, self.dino_short_side = clip_short_side, dino_short_side

    def extract(self, views_or_images, masks=None) -> FeatureMaps:
        images = getattr(views_or_images, "images", views_or_images)
        V, H, W = np.shape(images)[:3]
        if self.map_width is None:
            ccfg = self.clip[0]
            hm, wm = model_input_size(H, W, self.clip_short_side or ccfg.image_size, ccfg.patch)
            size = (hm // ccfg.patch, wm // ccfg.patch)
        else:
            size = map_size(W, H, self.map_width)
        return extract(images, self.clip, self.dino, size, masks, self.clip_short_side, self.dino_short_side,
                       self.batch)

    def text_embed(self, tokens, normalize: bool = False) -> np.ndarray:
        return text_embed(self.clip, tokens, normalize)
