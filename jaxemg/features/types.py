"""Feature maps of V views, and the interface of anything that produces them.

``FeatureMaps`` holds, for V views, at a feature-map resolution (h, w) that may be lower than
the images' (H, W) (Feature Splatting distils into 64-pixel-wide maps):

=====  ======================  ==========================================================
field  shape / dtype           meaning
=====  ======================  ==========================================================
clip   (V, h, w, Dc) float32   CLIP-space vectors per feature pixel (e.g. MaskCLIP patch
                               tokens upsampled to (h, w)); *raw*, before mask pooling
dino   (V, h, w, Dd) float32   DINO(v2)-space vectors per feature pixel; an all-zero vector
                               marks a pixel without a feature (ignored by the loss)
masks  (V, h, w) int32         segment id per feature pixel (SAM-like masks, resolved to one
                               id per pixel); -1 = in no mask. Ids are only compared within
                               a view (they need not match across views).
=====  ======================  ==========================================================

Feature pixel (r, c) covers the image region [c W/w, (c+1) W/w) x [r H/h, (r+1) H/h), i.e.
the feature map is the image downsampled with aligned corners of the pixel grid (the same
convention as resizing with half-pixel centres, ``jax.image.resize`` / torch
``align_corners=False``).

The fit (jaxemg.splat.fit) mask-pools ``clip`` with ``masks`` (jaxemg.features.pooling) to get
its CLIP targets, as the paper's "mask-aware average pooling refines the CLIP features".
"""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from flax import struct


def nearest_pixel_index(height: int, width: int, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows (h,), cols (w,)) int64: the (height, width) image pixel under the centre of each
    feature pixel of an (h, w) map (the convention above; nearest, as masks are resized)."""
    ri = np.minimum(((np.arange(h) + 0.5) * height / h).astype(np.int64), height - 1)
    ci = np.minimum(((np.arange(w) + 0.5) * width / w).astype(np.int64), width - 1)
    return ri, ci


@struct.dataclass
class FeatureMaps:
    """Per-view CLIP and DINO feature maps with segment masks (module docstring)."""

    clip: Any
    dino: Any
    masks: Any

    @property
    def num_views(self) -> int:
        return int(self.clip.shape[0])

    @property
    def height(self) -> int:
        return int(self.clip.shape[1])

    @property
    def width(self) -> int:
        return int(self.clip.shape[2])

    @property
    def clip_dim(self) -> int:
        return int(self.clip.shape[-1])

    @property
    def dino_dim(self) -> int:
        return int(self.dino.shape[-1])

    def validate(self, num_views: int | None = None) -> "FeatureMaps":
        """Checks ranks, shapes, dtypes and finiteness on concrete arrays; returns ``self``.

        Raises:
          ValueError naming the field: clip not (V,h,w,Dc) float, dino not (V,h,w,Dd) float with
          the same (V,h,w), masks not (V,h,w) int32, ids < -1, non-finite values, or V !=
          ``num_views`` when given.
        """
        clip = np.asarray(self.clip)
        if clip.ndim != 4 or min(clip.shape) < 1:
            raise ValueError(f"features.clip: expected shape (V,h,w,Dc), got {clip.shape}")
        V, h, w = clip.shape[:3]
        if num_views is not None and V != num_views:
            raise ValueError(f"features.clip: {V} views, but the views have {num_views}")
        dino = np.asarray(self.dino)
        if dino.ndim != 4 or dino.shape[:3] != (V, h, w) or dino.shape[-1] < 1:
            raise ValueError(f"features.dino: expected shape (V={V},h={h},w={w},Dd), got {dino.shape}")
        for name, a in (("clip", clip), ("dino", dino)):
            if not np.issubdtype(a.dtype, np.floating):
                raise ValueError(f"features.{name}: expected a float array, got dtype {a.dtype}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"features.{name}: contains non-finite values (NaN or inf)")
        masks = np.asarray(self.masks)
        if masks.shape != (V, h, w):
            raise ValueError(f"features.masks: expected shape (V={V},h={h},w={w}), got {masks.shape}")
        if masks.dtype != np.int32:
            raise ValueError(f"features.masks: expected dtype int32, got {masks.dtype}")
        if masks.size and masks.min() < -1:
            raise ValueError(f"features.masks: ids must be >= -1 (-1 = in no mask), got {masks.min()}")
        return self

    def numpy(self) -> "FeatureMaps":
        return FeatureMaps(clip=np.asarray(self.clip), dino=np.asarray(self.dino),
                           masks=np.asarray(self.masks))


@runtime_checkable
class FeatureSource(Protocol):
    """Anything that turns views (or bare images) into FeatureMaps.

    ``extract(views_or_images)`` takes a :class:`jaxemg.views.Views` or images (V, H, W, 3) in
    [0, 1] and returns :class:`FeatureMaps` with V views. Sources that need more than pixels
    (the simulation oracle needs segmentation) raise ValueError on bare images.
    """

    def extract(self, views_or_images) -> FeatureMaps:
        ...
