"""Simulation oracle for CLIP / DINO feature maps, derived from ground-truth segmentation.

Stands in for MaskCLIP + DINOv2 + SAM on simulated views (jaxemg.sim.render), so the semantic
fit can be built and tested before real extractors exist. Exactly how a view's maps are made
(``OracleFeatures.extract``; ``cfg`` = :class:`OracleConfig`):

1. Segment labels per image pixel, from ``views.masks`` / ``class_ids`` / ``class_names``:
   object instance k >= 1 -> segment k, class ``class_names[class_ids[k]]``; scene structure
   (mask 0) -> segment 0 "table", except pixels whose world point has
   ``z <= cfg.floor_z + cfg.floor_tol`` -> segment I "floor" (I = number of instance ids;
   ``floor_z=None`` calls all structure "table"); mask -1 (no surface) -> no segment.
2. Vectors per segment s with class name c:
   CLIP: ``text_embedding(c, Dc)``, a fixed unit vector per class name (a seeded Gaussian
   draw: numpy ``default_rng`` seeded by SHA-256 of ``"jaxemg-oracle-clip:" + c``, then
   normalised). The same function is the oracle's "text encoder": a text query for class c
   uses exactly this vector, so relevance scores can be tested end to end.
   DINO: ``normalize(d_c + cfg.instance_weight * e_s)``: d_c a unit class direction (seeded like
   CLIP with prefix ``"jaxemg-oracle-dino:"``), e_s a unit per-segment direction seeded by
   ``(cfg.seed, "instance", s)`` (the same across views of a scene: DINO features of one object
   agree between views, and two objects of one class differ).
   Pixels in no segment get zero vectors (and mask -1).
3. Coarse patch grid like a ViT: the image is split into ``gh = max(1, H // cfg.patch)`` x
   ``gw = max(1, W // cfg.patch)`` cells (pixel row i -> cell ``floor(i gh / H)``, columns
   likewise); each cell's vector is the area average of its pixels' vectors (mixing segments
   at boundaries, as patch tokens do), plus ``cfg.noise * N(0, I_D) / sqrt(D)`` (noise seeded
   by ``(cfg.seed, "noise")``; relative to the unit vectors).
4. Upsampled bilinearly (half-pixel centres, ``jax.image.resize(..., "linear")``) to the
   feature-map size ``w = cfg.map_width``, ``h = round(w H / W)`` (Feature Splatting: 64 px
   wide), like MaskCLIP maps; ``map_width=None`` keeps the patch grid.
5. masks (h, w): the segment id at the image pixel under each feature pixel's centre (nearest),
   as Feature Splatting resizes SAM masks; ids as in step 1 (the "SAM masks" are perfect).

The fit then mask-pools the CLIP map (step 4's blur is mostly undone inside each mask), which
is the refinement the paper applies to real MaskCLIP maps.
"""
from __future__ import annotations

import dataclasses
import hashlib

import jax
import numpy as np

from jaxemg.features.types import FeatureMaps, nearest_pixel_index

CLIP_DIM = 512
"""Default CLIP width (ViT-B/16, as LERF / LangSplat; ViT-L/14 would be 768)."""
DINO_DIM = 384
"""Default DINO width (DINOv2 ViT-S/14, as Feature Splatting)."""
TABLE, FLOOR = "table", "floor"
PHOTO = "photo"
"""Class name of the scene's photo display (jaxemg.sim.scenes.photo_display)."""


def _seed(*parts) -> int:
    digest = hashlib.sha256(":".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "little")


def _unit(rng: np.random.Generator, dim: int) -> np.ndarray:
    v = rng.standard_normal(dim)
    return (v / np.linalg.norm(v)).astype(np.float32)


def text_embedding(class_name: str, dim: int = CLIP_DIM) -> np.ndarray:
    """(dim,) float32 unit CLIP-space vector of a class name (the oracle's text encoder)."""
    if not isinstance(class_name, str) or not class_name:
        raise ValueError(f"class_name: expected a non-empty str, got {class_name!r}")
    return _unit(np.random.default_rng(_seed("jaxemg-oracle-clip", class_name)), int(dim))


def dino_class_direction(class_name: str, dim: int = DINO_DIM) -> np.ndarray:
    """(dim,) float32 unit DINO-space class direction of the oracle."""
    return _unit(np.random.default_rng(_seed("jaxemg-oracle-dino", class_name)), int(dim))


@dataclasses.dataclass(frozen=True)
class OracleConfig:
    """Parameters of :class:`OracleFeatures` (module docstring, steps 1-5)."""

    clip_dim: int = CLIP_DIM
    """Dc, width of the CLIP vectors."""
    dino_dim: int = DINO_DIM
    """Dd, width of the DINO vectors."""
    patch: int = 14
    """ViT patch size in image pixels: the coarse grid is (H // patch, W // patch) cells."""
    map_width: int | None = 64
    """Width w of the output maps (h = round(w H / W)); None keeps the patch grid."""
    noise: float = 0.0
    """Std of the Gaussian noise added per cell, relative to the unit vectors (noise * N / sqrt(D))."""
    instance_weight: float = 0.5
    """DINO vector = normalize(class direction + instance_weight * instance direction)."""
    floor_z: float | None = 0.0
    """Structure pixels with world z <= floor_z + floor_tol are "floor", others "table"; None: all "table"."""
    floor_tol: float = 0.01
    """Height tolerance of the floor test, metres."""
    seed: int = 0
    """Seed of the instance directions and of the noise."""
    photo_depicts: str | None = None
    """Class pictured by the scene's photo display (segment class "photo"), e.g. the target's
    (``Scene.objects[k].depicts``). Real CLIP scores a photo of a banana as "banana": with a
    class here, the display's CLIP vector becomes normalize(photo_weight e(depicts) +
    (1 - photo_weight) e("photo")) (DINO keeps "photo": it sees a flat picture). None: plain "photo"."""
    photo_weight: float = 0.8
    """Weight of the depicted class in the display's CLIP vector (cosine ~0.97 to its text)."""

    def validate(self) -> "OracleConfig":
        for name in ("clip_dim", "dino_dim", "patch"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive int, got {v!r}")
        if self.map_width is not None and (not isinstance(self.map_width, int) or self.map_width < 1):
            raise ValueError(f"map_width: expected a positive int or None, got {self.map_width!r}")
        if not self.noise >= 0:
            raise ValueError(f"noise: expected >= 0, got {self.noise}")
        if not 0 <= self.photo_weight <= 1:
            raise ValueError(f"photo_weight: expected in [0, 1], got {self.photo_weight}")
        return self


def map_size(width: int, height: int, map_width: int | None, patch: int = 14) -> tuple[int, int]:
    """(h, w) of the oracle's maps for (width, height) images."""
    if map_width is None:
        return max(1, height // patch), max(1, width // patch)
    return max(1, int(round(map_width * height / width))), int(map_width)


class OracleFeatures:
    """FeatureSource for simulated views (module docstring): ``OracleFeatures(cfg).extract(views)``."""

    def __init__(self, config: OracleConfig = OracleConfig()):
        self.config = config.validate()

    def segment_names(self, views) -> list[str]:
        """Class name of every segment id 0..I (0 = "table", I = "floor")."""
        names = [TABLE]
        for k in range(1, len(views.class_ids)):
            names.append(views.class_names[int(views.class_ids[k])])
        names.append(FLOOR)
        return names

    def segments(self, views) -> np.ndarray:
        """(V, H, W) int32 segment ids of step 1 (-1 = none)."""
        return self.segment_ids(views.masks, np.asarray(views.points)[..., 2], len(views.class_ids))

    def segment_ids(self, masks, z, num_instances: int) -> np.ndarray:
        """:meth:`segments` from bare arrays: ``masks`` (..., H, W) instance ids (0 the
        background, -1 none), ``z`` (..., H, W) world height of each pixel's point, m;
        ``num_instances`` (len of the views' class_ids) is the floor's segment id."""
        cfg = self.config
        masks = np.asarray(masks).astype(np.int32)
        seg = masks.copy()
        if cfg.floor_z is not None:
            seg[(masks == 0) & (np.asarray(z) <= cfg.floor_z + cfg.floor_tol)] = int(num_instances)
        return seg

    def _clip_vector(self, name: str) -> np.ndarray:
        cfg = self.config
        e = text_embedding(name, cfg.clip_dim)
        if name == PHOTO and cfg.photo_depicts is not None:
            e = cfg.photo_weight * text_embedding(cfg.photo_depicts, cfg.clip_dim) + (1 - cfg.photo_weight) * e
            e = (e / np.linalg.norm(e)).astype(np.float32)
        return e

    def segment_vectors(self, views) -> tuple[np.ndarray, np.ndarray]:
        """((I+1, Dc) CLIP, (I+1, Dd) DINO) vectors of every segment id (step 2)."""
        cfg = self.config
        names = self.segment_names(views)
        clip = np.stack([self._clip_vector(n) for n in names])
        dino = []
        for s, n in enumerate(names):
            e = _unit(np.random.default_rng(_seed(cfg.seed, "instance", s)), cfg.dino_dim)
            d = dino_class_direction(n, cfg.dino_dim) + cfg.instance_weight * e
            dino.append(d / np.linalg.norm(d))
        return clip, np.stack(dino).astype(np.float32)

    def extract(self, views_or_images) -> FeatureMaps:
        """FeatureMaps of simulated views (needs masks, class_ids, class_names and points)."""
        views = views_or_images
        if getattr(views, "masks", None) is None or getattr(views, "class_ids", None) is None \
                or getattr(views, "class_names", None) is None:
            raise ValueError("OracleFeatures.extract: needs Views with masks, class_ids and class_names "
                             "(the oracle is derived from segmentation; bare images are not enough)")
        cfg = self.config
        V, H, W = np.asarray(views.masks).shape
        seg = self.segments(views)
        n_seg = len(views.class_ids) + 1
        clip_tab, dino_tab = self.segment_vectors(views)

        # Step 3: per-cell histograms of segment ids -> area-averaged vectors.
        gh, gw = max(1, H // cfg.patch), max(1, W // cfg.patch)
        rows = (np.arange(H) * gh) // H
        cols = (np.arange(W) * gw) // W
        cell = (np.arange(V)[:, None, None] * gh + rows[None, :, None]) * gw + cols[None, None, :]
        inside = seg >= 0
        hist = np.bincount((cell * n_seg + np.maximum(seg, 0))[inside], minlength=V * gh * gw * n_seg)
        hist = hist.reshape(V, gh, gw, n_seg).astype(np.float64)
        area = np.bincount(cell.reshape(-1), minlength=V * gh * gw).reshape(V, gh, gw, 1)
        frac = hist / np.maximum(area, 1)
        rng = np.random.default_rng(_seed(cfg.seed, "noise"))
        out = []
        for tab in (clip_tab, dino_tab):
            grid = frac @ tab.astype(np.float64)
            if cfg.noise > 0:
                D = tab.shape[1]
                grid = grid + cfg.noise * rng.standard_normal(grid.shape) / np.sqrt(D)
            out.append(grid.astype(np.float32))

        # Step 4: bilinear upsampling to the map size.
        h, w = map_size(W, H, cfg.map_width, cfg.patch)
        if (h, w) != (gh, gw):
            out = [np.asarray(jax.image.resize(g, (V, h, w, g.shape[-1]), "linear")) for g in out]

        # Step 5: nearest segment id under each feature pixel's centre.
        ri, ci = nearest_pixel_index(H, W, h, w)
        masks = seg[:, ri][:, :, ci].astype(np.int32)
        return FeatureMaps(clip=out[0], dino=out[1], masks=masks).validate(V)
