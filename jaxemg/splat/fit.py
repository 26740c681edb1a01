"""Fitting semantic Gaussians to a few calibrated views: RGB + CLIP + DINO distillation.

``fit(views, config, features) -> FitResult``:

1. Init (jaxemg.splat.init): confident points -> ``config.capacity`` Gaussians with a
   ``config.latent_dim`` latent (zeros); a decoder (jaxemg.splat.decoder) latent -> CLIP / DINO.
2. Targets: CLIP = mask-average-pooled ``features.clip`` (jaxemg.features.pooling, the paper's
   refinement), DINO = ``features.dino``; both L2-normalised, at the feature-map resolution
   (h, w) of ``features`` (or ``config.feature_map_size``). Loss pixels: CLIP where
   ``masks >= 0`` (pooled vector non-zero), DINO where the DINO vector is non-zero.
3. One jitted ``lax.scan`` over ``config.iterations``. Each iteration renders all V views (or a
   seeded random subset of ``views_per_iteration``) with ``vmap`` over cameras of the tiled
   rasterizer, in ONE pass for RGB and the latent (channels are concatenated inside the
   rasterizer) at the image resolution. The rendered latent and alpha are area-averaged to
   (h, w), the latent is divided by the pooled alpha (``normalize_latent``: a pixel decodes
   like its Gaussians do one by one), decoded by the MLP, and compared by cosine:

       L = mean_v [(1 - l) L1 + l (1 - SSIM)]                       (l = lambda_ssim = 0.2)
         + feature_weight * (clip_weight * mean(1 - cos(C_hat, C_pooled))
                             + dino_weight * mean(1 - cos(D_hat, D)))

   (the paper's L_feat with lambda_D = dino_weight / clip_weight = 0.1; means over loss pixels
   instead of sums), plus optionally depth_weight * mean(|z_hat - z| / z) against the views'
   depth. Adam per parameter group (optax.multi_transform); the means' step is
   additionally multiplied by the scene extent (Inria's spatial_lr_scale), and decays
   exponentially from lr_means to lr_means_final. Colours are clipped to [0, 1] after each
   step.
4. Mode "densify" (optional, fixed capacity, static shapes): init fills
   ``densify_init_fraction`` of the rows; every ``densify_every`` iterations in
   [densify_from, densify_until) Gaussians whose mean screen-space gradient (NDC units, as
   Inria/gsplat: per view |dL/d mean2d| * (W/2, H/2) * views, averaged over the iterations a
   Gaussian was seen) exceeds ``densify_grad_threshold`` are cloned (max scale <=
   ``densify_percent_dense`` * extent) or split (two samples from the Gaussian, scales / 1.6)
   into invalid rows, highest gradient first, as many as there are free rows; the Adam moments
   of touched rows are reset; then rows with opacity < ``prune_opacity`` become invalid.
   Screen gradients come from a zero per-view offset of the means (dL/d offset_v is view v's
   gradient); dL/du = (R_v g)_x z / fx exactly up to the EWA Jacobian's dependence on the mean.
5. Final check: all views rendered with the result; their overflow is stored in
   ``FitResult.overflow`` and, with ``overflow="raise"`` (default), any dropped Gaussian raises
   RasterOverflowError naming the RasterConfig field to raise.

Rendering features in the same pass at full resolution (chosen) vs a second low-resolution
camera (K scaled): a low-resolution pass needs the same number of Gaussians per tile in a
fraction of the tiles (the 0.3 px^2 dilation keeps every splat >= ~5 x 5 feature pixels), so at
a 64 x 48 map every tile held 3000-4000 of 20k Gaussians and overflowed at max_per_tile=256,
plus a second projection + sort of all Gaussians. Measured on the shared 2-core CPU (160 x 120,
4 views, 20k Gaussians, fwd + bwd, rasterizer of commit 71778b0): RGB only 3.6 s, RGB + 16 latent
channels in one pass 6.5 s, a separate 64 x 48 feature pass 0.7 s but with every tile
overflowing (dropping Gaussians). The latent costs channels in the compositing matmul only;
on a GPU that part is cheap (gsplat: 3 -> 19 channels +0.3 ms forward at 100k Gaussians).
"""
from __future__ import annotations

import dataclasses
import functools
import time
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxemg.features.pooling import mask_average_pool, num_segments_of
from jaxemg.features.types import FeatureMaps, nearest_pixel_index
from jaxemg.precision import highest_precision
from jaxemg.splat import decoder as dec_mod
from jaxemg.splat import losses
from jaxemg.splat.camera import Camera
from jaxemg.splat.gaussians import PARAM_FIELDS, Gaussians, quat_to_rotmat
from jaxemg.splat.init import InitConfig, init_from_views
from jaxemg.splat.rasterize import (Overflow, RasterConfig, RasterOverflowError, RenderOutput,
                                    check_overflow, rasterize)

MODES = ("fixed", "densify")
OVERFLOW_POLICIES = ("raise", "warn", "ignore")


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit` (hashable: the compiled loop is cached per config and shapes)."""

    iterations: int = 150
    """Optimisation steps (one lax.scan). bench/splat_fit.py at 96 x 72 (CPU, 5 scenes, 3000
    Gaussians, background "mean"): held-out PSNR 25.8 dB on scenes 0-4 and 24.4 dB on scenes
    5-9 (views between the fitting views), CLIP cosine 0.96-0.97; few-view recipes use 1k-10k
    (InstantSplat 1000). 640 x 480 on an H100 with the Pallas compositor: 2.39 s per 4-view fit
    (27.26 dB held-out); 100 iterations (bench/splat_fit.py's default at that size) 1.70 s, 26.99 dB."""
    capacity: int = 50_000
    """Rows N of the Gaussian buffer (static). 4 views of 640 x 480: 50k Gaussians (0.04 per
    pixel) give at most ~450 per 16 px tile at init; 100k give ~700."""
    mode: str = "fixed"
    """"fixed": no densification (few-view default, as InstantSplat); "densify": clone/split/prune
    inside the fixed capacity."""
    views_per_iteration: int | None = None
    """Views rendered per step: None = all V (vmapped); b < V = a seeded random subset of b."""
    lr_means: float = 1.6e-4
    """Adam lr of the means at step 0, times the scene extent (1.1 x the largest camera distance
    from the mean camera centre; ~0.3 m for 4 wrist views at 0.45 m). Inria: 1.6e-4."""
    lr_means_final: float = 1.6e-6
    """lr of the means at the last step (exponential decay; Inria 1.6e-6), times the extent."""
    lr_log_scales: float = 5e-3
    """Adam lr of log_scales (Inria 5e-3)."""
    lr_quats: float = 1e-3
    """Adam lr of the quaternions (Inria 1e-3)."""
    lr_opacity: float = 5e-2
    """Adam lr of the opacity logits (Inria 5e-2)."""
    lr_colors: float = 1e-2
    """Adam lr of the RGB colours. Inria's SH-DC lr is 2.5e-3 (RGB = 0.282 SH + 0.5, so 7e-4 in
    RGB); 1e-2 for a schedule of ~150 steps instead of 30k (InstantSplat also raises it 10x)."""
    lr_features: float = 1e-2
    """Adam lr of the per-Gaussian latent (Feature Splatting: 2.5e-3 over 2500 steps; 4x here)."""
    lr_decoder: float = 3e-3
    """Adam lr of the decoder MLP (Feature Splatting: 1e-3; 3x here)."""
    adam_eps: float = 1e-15
    """Adam epsilon of the Gaussian parameters (Inria 1e-15); the decoder uses 1e-8."""
    lambda_ssim: float = 0.2
    """Weight of the D-SSIM term (1 - SSIM) in the photometric loss (3DGS: 0.2)."""
    ssim_padding: str = "valid"
    """SSIM windows: "valid" (inside the image) or "same" (zero padding, Inria's)."""
    clip_weight: float = 1.0
    """Weight of the CLIP cosine term (paper: 1)."""
    dino_weight: float = 0.1
    """Weight of the DINO cosine term (paper: lambda_D = 0.1)."""
    feature_weight: float = 0.1
    """Weight of the whole feature loss against the photometric loss (Feature Splatting Inria: 0.1)."""
    depth_weight: float = 0.1
    """Weight of a depth term mean(|z_hat - z| / z) over pixels with a confident depth (z_hat: the
    rendered expected depth). The views' depth (VGGT / simulation) keeps few-view Gaussians on
    the surfaces (measured +1.0 dB held-out PSNR at 96 x 72, 2 scenes); 0 disables it."""
    latent_dim: int = 16
    """Width F of the rendered per-Gaussian latent (overrides init.num_features)."""
    decoder_hidden: int = 64
    """Hidden width of the decoder MLP (Feature Splatting's gsplat version: 64)."""
    normalize_latent: bool = True
    """Divide the pooled rendered latent by the pooled alpha (max(alpha, 1e-2)) before decoding."""
    feature_map_size: tuple[int, int] | None = None
    """(h, w) the feature targets are resampled to; None keeps the FeatureMaps' resolution."""
    raster: RasterConfig = RasterConfig(max_per_tile=768, max_tiles_per_gaussian=64, tile_batch=32, kernel="auto")
    """Rasterizer capacities (max_per_tile, max_tiles_per_gaussian), tile batch and remat
    (sized for 50k Gaussians in 640 x 480 views: ~450 per tile seen at init); kernel "auto":
    the Pallas compositor on a GPU (fit of 4 views at 640 x 480 on an H100: 2.4 s with 150
    iterations, 1.7 s with 100, vs 14.5 s on the XLA path), XLA elsewhere."""
    init: InitConfig = InitConfig(opacity=0.5, scale_multiplier=0.7)
    """Point filter, subsample seed, kNN scale rule, initial opacity. Opacity 0.5 (3DGS: 0.1;
    gsplat's MCMC preset: 0.5) and 0.7 x the kNN scale: a better start for short schedules
    (96 x 72, scene 0: train / held-out PSNR of the init 25.2 / 22.8 dB vs 23.1 / 21.5 with 0.1
    and 1.0) and ~13 % shorter per-tile lists (286 vs 329 per 8 px tile); after 150 steps the two
    ended within 0.2 dB (held-out mean of 2 scenes 25.07 vs 24.90 dB)."""
    densify_from: int = 100
    """First iteration of densification (mode "densify")."""
    densify_until: int | None = None
    """Last iteration (exclusive) of densification; None: 3/4 of the iterations."""
    densify_every: int = 100
    """Densify/prune period, iterations."""
    densify_grad_threshold: float = 2e-4
    """Mean NDC screen-space gradient norm that triggers clone/split (Inria 2e-4)."""
    densify_percent_dense: float = 0.01
    """Clone if max scale <= this * extent, else split (Inria 0.01)."""
    prune_opacity: float = 0.005
    """Rows with opacity below this become invalid at each densify step (Inria 0.005)."""
    densify_init_fraction: float = 0.5
    """Mode "densify": fraction of the capacity filled at init (the rest is room to grow)."""
    background: Any = "mean"
    """Colour behind the Gaussians (where alpha < 1): "mean" (fixed at the training images' mean
    colour), "learn" (an RGB parameter, lr_colors, initialised at that mean) or an (r, g, b)
    tuple. Composited as rgb + (1 - alpha) bg; raster.background is not used. Few views leave
    the periphery of a novel view unobserved (4-30 % of the pixels of views between 4 wrist
    views: floor, table edge and legs), and what is rendered there dominates the held-out
    PSNR: black costs several dB. A learned colour drifts to the colour of the holes of the
    training views (the table's orange-brown; the grey floor of the novel views' periphery is
    then wrong): the fixed mean measured +1.14 dB held-out PSNR on scenes 0-4 and +0.87 dB on
    scenes 5-9 (bench/splat_fit.py at 96 x 72; every scene improved; docs/results.md). The mean
    colour of the outer frame of the training images (mostly table) measured 2.7 dB worse than
    the mean of all pixels on scenes 0 and 1."""
    overflow: str = "raise"
    """Final render overflow: "raise" (RasterOverflowError), "warn" or "ignore" (always recorded)."""
    seed: int = 0
    """Seed of the decoder init, view subsets and split samples (the init has init.seed)."""

    def __post_init__(self):
        if not isinstance(self.background, str):  # keep the config hashable (a jit cache key)
            try:
                object.__setattr__(self, "background", tuple(float(x) for x in self.background))
            except (TypeError, ValueError):
                raise ValueError(f"background: expected 'learn', 'mean' or (r, g, b), got {self.background!r}") from None
        if self.feature_map_size is not None:
            object.__setattr__(self, "feature_map_size", tuple(self.feature_map_size))

    def validate(self, num_views: int | None = None) -> "FitConfig":
        """Raises ValueError naming the first bad field; returns self."""
        for name in ("iterations", "capacity", "latent_dim", "decoder_hidden", "densify_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive int, got {v!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.overflow not in OVERFLOW_POLICIES:
            raise ValueError(f"overflow: expected one of {OVERFLOW_POLICIES}, got {self.overflow!r}")
        if self.ssim_padding not in ("valid", "same"):
            raise ValueError(f"ssim_padding: expected 'valid' or 'same', got {self.ssim_padding!r}")
        for f in dataclasses.fields(self):
            if f.name.startswith("lr_") or f.name.endswith("_weight"):
                v = getattr(self, f.name)
                if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                    raise ValueError(f"{f.name}: expected a finite value >= 0, got {v!r}")
        if not self.lr_means_final > 0 or not self.lr_means > 0:
            raise ValueError("lr_means / lr_means_final: expected > 0 (exponential decay)")
        if not 0 <= self.lambda_ssim <= 1:
            raise ValueError(f"lambda_ssim: expected in [0, 1], got {self.lambda_ssim}")
        if not 0 < self.densify_init_fraction <= 1:
            raise ValueError(f"densify_init_fraction: expected in (0, 1], got {self.densify_init_fraction}")
        if self.views_per_iteration is not None:
            b = self.views_per_iteration
            if isinstance(b, bool) or not isinstance(b, int) or b < 1 or (num_views is not None and b > num_views):
                raise ValueError(f"views_per_iteration: expected None or 1..{num_views}, got {b!r}")
        if self.feature_map_size is not None:
            fs = tuple(self.feature_map_size)
            if len(fs) != 2 or not all(isinstance(x, int) and x > 0 for x in fs):
                raise ValueError(f"feature_map_size: expected (h, w) positive ints or None, got {self.feature_map_size!r}")
        if isinstance(self.background, str):
            if self.background not in ("learn", "mean"):
                raise ValueError(f"background: expected 'learn', 'mean' or (r, g, b), got {self.background!r}")
        elif len(tuple(self.background)) != 3 or not all(np.isfinite(float(x)) for x in self.background):
            raise ValueError(f"background: expected 'learn', 'mean' or (r, g, b), got {self.background!r}")
        if not isinstance(self.raster, RasterConfig):
            raise ValueError(f"raster: expected a RasterConfig, got {type(self.raster).__name__}")
        self.init.validate()
        return self

    @property
    def densify_end(self) -> int:
        return self.densify_until if self.densify_until is not None else (3 * self.iterations) // 4


@dataclasses.dataclass
class FitResult:
    """Output of :func:`fit`.

    Fields:
      gaussians: fitted Gaussians (capacity rows, ``valid`` mask).
      decoder: decoder params (None when fitted without features).
      background: (3,) RGB composited behind the Gaussians (pass it to evaluate_views).
      history: per-iteration arrays (iterations,): total, rgb, l1, ssim, psnr (training views
        rendered that step), depth (with depth_weight > 0), clip, dino (feature cosine losses),
        feature (their weighted sum),
        overflow_tiles (tiles over max_per_tile, summed over the views of the step),
        max_per_tile_seen, num_valid, and for "densify": num_cloned, num_split, num_pruned
        (non-zero on densify steps).
      overflow: final render of every training view: per-view lists tiles_over_capacity,
        max_per_tile_seen, gaussians_over_tile_capacity, tiles_truncated; "ok" (nothing dropped) and
        "training_max_tiles_over" (largest per-step count during the fit).
      timings: seconds: init (points, kNN, targets), compile (0 if the loop was cached),
        optimize (the scan, after compile, block_until_ready), final_render, total.
      extent: scene extent used for the means' lr (m).
      config: the FitConfig.
    """

    gaussians: Gaussians
    decoder: dict | None
    background: np.ndarray
    history: dict[str, np.ndarray]
    overflow: dict[str, Any]
    timings: dict[str, float]
    extent: float
    config: FitConfig


# ----------------------------------------------------------------------------- helpers


def raster_for_size(width: int, height: int) -> RasterConfig:
    """Rasterizer settings for fitting or rendering (width, height) images.

    Above 320 x 240: FitConfig's default (16 px tiles, dense compositing). Small images (CPU
    checks, grounding fits at 128 x 96, the policy's cue renders): 8 px tiles with K = 1024
    slots and M = min(tiles, 256), chunked compositing (slot_chunk 64, batches of 32 tiles sorted
    by list length, each chunk recomputed in the backward), kernel="auto" (the Pallas compositor
    on a GPU, XLA on CPU). Why these values: docs/decisions.md ("Small-image rasterizer")."""
    if width * height > 320 * 240:
        return FitConfig().raster
    tiles = -(-width // 8) * -(-height // 8)
    return RasterConfig(tile_size=8, max_per_tile=1024, max_tiles_per_gaussian=min(tiles, 256),
                        tile_batch=min(32, tiles), slot_chunk=64, remat=True, kernel="auto")


def scene_extent(T_cw) -> float:
    """Inria's cameras_extent: 1.1 x the largest distance of a camera centre from their mean
    (m); a single camera (or coincident ones) gives 1.0."""
    T = np.asarray(T_cw, np.float64)
    R, t = T[:, :3, :3], T[:, :3, 3]
    centres = -np.einsum("vji,vj->vi", R, t)
    r = float(np.max(np.linalg.norm(centres - centres.mean(0), axis=1)))
    return 1.1 * r if r > 1e-6 else 1.0


def mean_colour(images) -> np.ndarray:
    """(3,) mean RGB of images (V,H,W,3): the fit's initial background colour."""
    return np.asarray(images, np.float64).reshape(-1, 3).mean(0)


def area_resize(x: jax.Array, h: int, w: int) -> jax.Array:
    """(..., H, W, C) -> (..., h, w, C): box average for integer factors, else antialiased linear."""
    H, W = x.shape[-3], x.shape[-2]
    if (H, W) == (h, w):
        return x
    if H % h == 0 and W % w == 0:
        fh, fw = H // h, W // w
        y = x.reshape(x.shape[:-3] + (h, fh, w, fw, x.shape[-1]))
        return jnp.mean(y, axis=(-4, -2))
    return jax.image.resize(x, x.shape[:-3] + (h, w, x.shape[-1]), "linear", antialias=True)


def _nearest_masks(masks: np.ndarray, h: int, w: int) -> np.ndarray:
    ri, ci = nearest_pixel_index(masks.shape[1], masks.shape[2], h, w)
    return masks[:, ri][:, :, ci]


def _unit(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(n > 1e-12, x / np.maximum(n, 1e-12), 0.0).astype(np.float32)


def prepare_targets(features: FeatureMaps, num_views: int, size: tuple[int, int] | None = None) -> dict:
    """Feature targets of the fit: {"clip", "clip_mask", "dino", "dino_mask"} numpy arrays.

    clip = mask-average-pooled CLIP, L2-normalised, mask = masks >= 0 with a non-zero pooled
    vector; dino = L2-normalised DINO, mask = non-zero vector. ``size`` (h, w) resamples first
    (vectors: antialiased linear; masks: nearest).
    """
    features.validate(num_views)
    clip = np.asarray(features.clip, np.float32)
    dino = np.asarray(features.dino, np.float32)
    masks = np.asarray(features.masks)
    if size is not None and tuple(size) != clip.shape[1:3]:
        h, w = size
        clip = np.asarray(area_resize(jnp.asarray(clip), h, w))
        dino = np.asarray(area_resize(jnp.asarray(dino), h, w))
        masks = _nearest_masks(masks, h, w)
    pooled = np.asarray(mask_average_pool(jnp.asarray(clip), jnp.asarray(masks), num_segments_of(masks)))
    clip_t, dino_t = _unit(pooled), _unit(dino)
    return {"clip": clip_t, "clip_mask": (masks >= 0) & (np.linalg.norm(pooled, axis=-1) > 1e-12),
            "dino": dino_t, "dino_mask": np.linalg.norm(dino, axis=-1) > 1e-12}


def batched_cameras(K, T_cw, width: int, height: int) -> Camera:
    """Batched Camera pytree (leaves with a leading view axis), no validation (traced)."""
    return Camera(K=K, T_cw=T_cw, width=width, height=height)


@highest_precision
def render_views(g: Gaussians, K, T_cw, width: int, height: int, raster: RasterConfig,
                  deltas=None) -> RenderOutput:
    """rasterize over cameras (and optional per-view mean offsets (V, N, 3)): vmap, or lax.map
    with RasterConfig.slot_chunk (its chunk skips would become selects under vmap)."""
    def one(K1, T1, d1):
        gi = g if d1 is None else g.replace(means=g.means + d1)
        return rasterize(gi, batched_cameras(K1, T1, width, height), raster)
    if raster.slot_chunk:
        def over_views(f, *xs):
            return jax.lax.map(lambda a: f(*a), xs)
    else:
        def over_views(f, *xs):
            return jax.vmap(f)(*xs)
    if deltas is None:
        return over_views(lambda a, b: one(a, b, None), K, T_cw)
    return over_views(one, K, T_cw, deltas)


def _decode_maps(decoder, out: RenderOutput, h: int, w: int, normalize: bool):
    """Rendered latent (V, H, W, F) + alpha -> decoded (clip, dino) at (V, h, w, .)."""
    lat = area_resize(out.features, h, w)
    if normalize:
        a = area_resize(out.alpha[..., None], h, w)
        lat = lat / jnp.maximum(a, 1e-2)
    return dec_mod.decode(decoder, lat)


def _labels() -> dict:
    return {name: name for name in PARAM_FIELDS}


def _make_optimizers(cfg: FitConfig):
    decay = cfg.lr_means_final / cfg.lr_means
    sched = optax.exponential_decay(cfg.lr_means, transition_steps=max(cfg.iterations, 1), decay_rate=decay)
    lrs = {"means": sched, "log_scales": cfg.lr_log_scales, "quats": cfg.lr_quats,
           "opacity_logits": cfg.lr_opacity, "colors": cfg.lr_colors, "features": cfg.lr_features}
    g_opt = optax.multi_transform({k: optax.adam(v, eps=cfg.adam_eps) for k, v in lrs.items()}, _labels())
    bg = optax.adam(cfg.lr_colors) if cfg.background == "learn" else optax.set_to_zero()
    a_opt = optax.multi_transform({"decoder": optax.adam(cfg.lr_decoder), "background": bg},
                                  {"decoder": "decoder", "background": "background"})
    return g_opt, a_opt


def _reset_rows(state, mask: jax.Array, n: int):
    """Zeroes the per-Gaussian rows ``mask`` of every (N, ...) leaf of an optimizer state."""
    def f(x):
        if hasattr(x, "ndim") and x.ndim >= 1 and x.shape[0] == n:
            return jnp.where(mask.reshape((n,) + (1,) * (x.ndim - 1)), 0, x)
        return x
    return jax.tree_util.tree_map(f, state)


@highest_precision
def _densify(params: dict, valid, acc, cnt, extent, key, cfg: FitConfig):
    """One clone/split/prune step at fixed capacity (module docstring, 4)."""
    n = valid.shape[0]
    avg = acc / jnp.maximum(cnt, 1.0)
    cand = valid & (avg >= cfg.densify_grad_threshold)
    n_free = n - jnp.sum(valid)
    n_new = jnp.minimum(jnp.sum(cand), n_free)
    src = jnp.argsort(-jnp.where(cand, avg, -1.0), stable=True)
    dst = jnp.argsort(valid.astype(jnp.int32), stable=True)
    active = jnp.arange(n) < n_new
    scales = jnp.exp(params["log_scales"][src])
    split = active & (jnp.max(scales, axis=-1) > cfg.densify_percent_dense * extent)
    R = quat_to_rotmat(params["quats"][src])
    eps = jax.random.normal(key, (2, n, 3), scales.dtype)
    off = jnp.einsum("nij,knj->kni", R, scales[None] * eps)
    means_src = params["means"][src]
    logs_src = params["log_scales"][src]
    shrink = jnp.log(1.6).astype(logs_src.dtype)
    sp = split[:, None]
    parent = {"means": jnp.where(sp, means_src + off[0], means_src),
              "log_scales": jnp.where(sp, logs_src - shrink, logs_src)}
    child_means = jnp.where(sp, means_src + off[1], means_src)
    new = {}
    for name in PARAM_FIELDS:
        x = params[name]
        child = x[src]
        if name in parent:
            x = x.at[src].set(parent[name])
            child = child_means if name == "means" else parent["log_scales"]
        act = active.reshape((n,) + (1,) * (x.ndim - 1))
        new[name] = x.at[dst].set(jnp.where(act, child, x[dst]))
    valid = valid.at[dst].set(valid[dst] | active)
    touched = jnp.zeros((n,), bool).at[dst].set(active) | jnp.zeros((n,), bool).at[src].set(split)
    prune = valid & (jax.nn.sigmoid(new["opacity_logits"]) < cfg.prune_opacity)
    valid = valid & ~prune
    stats = {"num_cloned": jnp.sum(active & ~split), "num_split": jnp.sum(split), "num_pruned": jnp.sum(prune)}
    return new, valid, touched, {k: v.astype(jnp.int32) for k, v in stats.items()}


# ----------------------------------------------------------------------------- the loop


def _build_loop(cfg: FitConfig, width: int, height: int, fmap: tuple[int, int] | None, num_views: int):
    """The jitted scan over iterations for static settings (cached by fit)."""
    g_opt, a_opt = _make_optimizers(cfg)
    b = cfg.views_per_iteration or num_views
    subset = b < num_views
    densify = cfg.mode == "densify"
    has_feat = fmap is not None

    raster = dataclasses.replace(cfg.raster, background=(0.0, 0.0, 0.0))

    def loss_fn(params, aux, deltas, valid, data, sel):
        g = Gaussians(valid=valid, **params)
        K, T = data["K"][sel], data["T_cw"][sel]
        out = render_views(g, K, T, width, height, raster, deltas)
        target = data["images"][sel]
        image = composite(out, aux["background"])
        rgb_v, parts = losses.photometric_loss(image, target, cfg.lambda_ssim, cfg.ssim_padding)
        rgb = jnp.mean(rgb_v)
        terms = {"rgb": rgb, "l1": jnp.mean(parts["l1"]), "ssim": jnp.mean(parts["ssim"]),
                 "psnr": jnp.mean(losses.psnr(jnp.clip(image, 0, 1), target))}
        total = rgb
        if cfg.depth_weight > 0:
            z, m = data["depth"][sel], data["depth_mask"][sel]
            dz = jnp.abs(out.depth - z) / jnp.where(m, z, 1.0)
            depth_l = jnp.sum(jnp.where(m, dz, 0.0)) / jnp.maximum(jnp.sum(m), 1)
            total = total + cfg.depth_weight * depth_l
            terms["depth"] = depth_l
        if has_feat:
            h, w = fmap
            c_hat, d_hat = _decode_maps(aux["decoder"], out, h, w, cfg.normalize_latent)
            clip_l = losses.cosine_loss(c_hat, data["clip"][sel], data["clip_mask"][sel])
            dino_l = losses.cosine_loss(d_hat, data["dino"][sel], data["dino_mask"][sel])
            feat = cfg.clip_weight * clip_l + cfg.dino_weight * dino_l
            total = total + cfg.feature_weight * feat
            terms.update(clip=clip_l, dino=dino_l, feature=feat)
        terms["total"] = total
        o = out.overflow
        terms["overflow_tiles"] = jnp.sum(o.tiles_over_capacity)
        terms["max_per_tile_seen"] = jnp.max(o.max_per_tile_seen)
        return total, terms

    grad_fn = jax.value_and_grad(loss_fn, argnums=(0, 1, 2), has_aux=True)

    def step(carry, it, data):
        params, valid, aux, g_state, a_state, acc, cnt = carry
        key = jax.random.fold_in(data["key"], it)
        k_sel, k_split = jax.random.split(key)
        sel = (jax.random.permutation(k_sel, num_views)[:b] if subset
               else jnp.arange(num_views, dtype=jnp.int32))
        n = valid.shape[0]
        deltas = jnp.zeros((b, n, 3), params["means"].dtype) if densify else None
        (_, terms), (g_params, g_aux, g_delta) = grad_fn(params, aux, deltas, valid, data, sel)
        upd, g_state = g_opt.update(g_params, g_state, params)
        upd = dict(upd)
        upd["means"] = upd["means"] * data["extent"]
        upd = {k: jnp.where(valid.reshape((n,) + (1,) * (v.ndim - 1)), v, 0) for k, v in upd.items()}
        params = optax.apply_updates(params, upd)
        params["colors"] = jnp.clip(params["colors"], 0.0, 1.0)
        a_upd, a_state = a_opt.update(g_aux, a_state, aux)
        aux = optax.apply_updates(aux, a_upd)
        aux["background"] = jnp.clip(aux["background"], 0.0, 1.0)
        terms["num_valid"] = jnp.sum(valid).astype(jnp.int32)
        if densify:
            K, T = data["K"][sel], data["T_cw"][sel]
            R, t = T[:, :3, :3], T[:, :3, 3]
            g_c = jnp.einsum("vij,vnj->vni", R, g_delta)
            z = jnp.einsum("vij,nj->vni", R, params["means"])[..., 2] + t[:, None, 2]
            gu = g_c[..., 0] * z / K[:, None, 0, 0] * (0.5 * width) * b
            gv = g_c[..., 1] * z / K[:, None, 1, 1] * (0.5 * height) * b
            norm = jnp.sqrt(gu * gu + gv * gv)
            acc = acc + jnp.sum(norm, axis=0)
            cnt = cnt + jnp.sum((norm > 0).astype(acc.dtype), axis=0)
            it1 = it + 1
            go = (it1 > cfg.densify_from) & (it1 <= cfg.densify_end) & (it1 % cfg.densify_every == 0)

            def do(args):
                params, valid, g_state, acc, cnt = args
                params, valid, touched, st = _densify(params, valid, acc, cnt, data["extent"], k_split, cfg)
                return params, valid, _reset_rows(g_state, touched, n), jnp.zeros_like(acc), jnp.zeros_like(cnt), st

            def skip(args):
                params, valid, g_state, acc, cnt = args
                z0 = jnp.zeros((), jnp.int32)
                return params, valid, g_state, acc, cnt, {"num_cloned": z0, "num_split": z0, "num_pruned": z0}

            params, valid, g_state, acc, cnt, st = jax.lax.cond(go, do, skip, (params, valid, g_state, acc, cnt))
            terms.update(st)
        return (params, valid, aux, g_state, a_state, acc, cnt), terms

    def run(params, valid, aux, data):
        g_state = g_opt.init(params)
        a_state = a_opt.init(aux)
        n = valid.shape[0]
        acc = jnp.zeros((n,), params["means"].dtype)
        carry = (params, valid, aux, g_state, a_state, acc, jnp.zeros_like(acc))
        carry, hist = jax.lax.scan(lambda c, i: step(c, i, data), carry,
                                   jnp.arange(cfg.iterations, dtype=jnp.int32))
        params, valid, aux = carry[:3]
        return params, valid, aux, hist

    return jax.jit(highest_precision(run))  # the whole fit, the feature decoder included


_LOOP_CACHE: dict = {}


def _compiled_loop(cfg: FitConfig, width, height, fmap, num_views, args):
    """(compiled executable, compile seconds); cached per config, sizes and argument shapes."""
    avals = jax.tree_util.tree_map(lambda x: (tuple(np.shape(x)), str(jnp.asarray(x).dtype)), args)
    key = (cfg, width, height, fmap, num_views, jax.tree_util.tree_structure(args), str(avals))
    if key in _LOOP_CACHE:
        return _LOOP_CACHE[key], 0.0
    t0 = time.perf_counter()
    exe = _build_loop(cfg, width, height, fmap, num_views).lower(*args).compile()
    dt = time.perf_counter() - t0
    _LOOP_CACHE[key] = exe
    return exe, dt


_RENDER_CACHE: dict = {}


def render_all(g: Gaussians, K, T_cw, width: int, height: int, raster: RasterConfig) -> RenderOutput:
    """Renders V cameras (K (V,3,3), T_cw (V,4,4)) with one jitted vmapped rasterize."""
    key = (width, height, raster)
    if key not in _RENDER_CACHE:
        _RENDER_CACHE[key] = jax.jit(lambda g, K, T: render_views(g, K, T, width, height, raster))
    return _RENDER_CACHE[key](g, jnp.asarray(K, jnp.float32), jnp.asarray(T_cw, jnp.float32))


def overflow_report(o: Overflow) -> dict:
    """Per-view overflow lists of a batched Overflow, plus "ok"."""
    rep = {k: np.asarray(getattr(o, k)).reshape(-1).tolist()
           for k in ("tiles_over_capacity", "max_per_tile_seen", "gaussians_over_tile_capacity", "tiles_truncated")}
    rep["ok"] = not (any(rep["tiles_over_capacity"]) or any(rep["gaussians_over_tile_capacity"]))
    return rep


def _check_report(rep: dict, raster: RasterConfig, policy: str, what: str) -> None:
    if rep["ok"] or policy == "ignore":
        return
    agg = Overflow(tiles_over_capacity=jnp.int32(sum(rep["tiles_over_capacity"])),
                   max_per_tile_seen=jnp.int32(max(rep["max_per_tile_seen"])),
                   gaussians_over_tile_capacity=jnp.int32(sum(rep["gaussians_over_tile_capacity"])))
    try:
        check_overflow(RenderOutput(rgb=None, depth=None, alpha=None, features=None, overflow=agg), raster)
    except RasterOverflowError as e:
        msg = (f"{what}: {e} (FitConfig.raster; per view tiles_over_capacity="
               f"{rep['tiles_over_capacity']}, gaussians_over_tile_capacity="
               f"{rep['gaussians_over_tile_capacity']}; FitConfig.overflow='warn' records it instead)")
        if policy == "raise":
            raise RasterOverflowError(msg) from None
        warnings.warn(msg, RuntimeWarning, stacklevel=3)


def _validate_inputs(views, features, cfg: FitConfig):
    for name in ("points", "conf", "depth", "images", "K", "T_cw"):
        if getattr(views, name, None) is None:
            raise ValueError(f"views.{name}: missing (fit needs images, K, T_cw, depth, points and conf; "
                             "e.g. from VGGT via jaxemg.views.load_vggt_npz or jaxemg.sim.render)")
    views.validate()
    V = views.num_views
    cfg.validate(V)
    if features is not None:
        if not isinstance(features, FeatureMaps):
            raise ValueError(f"features: expected FeatureMaps or None, got {type(features).__name__}")
        features.validate(V)
    return V


# ----------------------------------------------------------------------------- API


def fit(views, config: FitConfig = FitConfig(), features: FeatureMaps | None = None) -> FitResult:
    """Fits Gaussians (and the feature decoder) to ``views`` (module docstring).

    Args:
      views: :class:`jaxemg.views.Views` (images, K, T_cw, depth, points, conf).
      config: FitConfig.
      features: FeatureMaps of the same V views (CLIP, DINO, masks), or None for an RGB-only fit
        (no decoder; the latent stays at its init).
    Returns:
      FitResult.
    Raises:
      ValueError naming the problem (missing points/conf, wrong shapes, NaN, bad config);
      RasterOverflowError if the final render dropped Gaussians and config.overflow == "raise".
    """
    t_start = time.perf_counter()
    V = _validate_inputs(views, features, config)
    cfg = config
    H, W = views.height, views.width
    init_cfg = dataclasses.replace(cfg.init, num_features=cfg.latent_dim)
    if cfg.mode == "densify":
        cap = max(1, int(cfg.capacity * cfg.densify_init_fraction))
        init_cfg = dataclasses.replace(init_cfg, max_points=min(cap, init_cfg.max_points or cap))
    g0 = init_from_views(views, cfg.capacity, init_cfg)
    extent = scene_extent(views.T_cw)
    data = {"images": jnp.asarray(views.images, jnp.float32), "K": jnp.asarray(views.K, jnp.float32),
            "T_cw": jnp.asarray(views.T_cw, jnp.float32), "extent": jnp.float32(extent),
            "key": jax.random.PRNGKey(cfg.seed)}
    if cfg.depth_weight > 0:
        conf = np.asarray(views.conf)
        z = np.asarray(views.depth, np.float32)
        data["depth"] = jnp.asarray(z)
        data["depth_mask"] = jnp.asarray((conf > 0) & (z > 0) & (conf >= cfg.init.conf_threshold))
    fmap = None
    decoder = None
    if features is not None:
        tg = prepare_targets(features, V, cfg.feature_map_size)
        fmap = tuple(int(x) for x in tg["clip"].shape[1:3])
        data.update({k: jnp.asarray(v) for k, v in tg.items()})
        decoder = dec_mod.init_decoder(jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1), cfg.latent_dim,
                                       int(tg["clip"].shape[-1]), int(tg["dino"].shape[-1]), cfg.decoder_hidden)
    if isinstance(cfg.background, str):
        bg0 = mean_colour(views.images)
    else:
        bg0 = np.asarray(cfg.background, np.float64)
    aux = {"decoder": decoder, "background": jnp.asarray(bg0, jnp.float32)}
    jax.block_until_ready(data)
    t_init = time.perf_counter() - t_start

    args = (g0.params(), g0.valid, aux, data)
    exe, t_compile = _compiled_loop(cfg, W, H, fmap, V, args)
    t0 = time.perf_counter()
    params, valid, aux, hist = jax.block_until_ready(exe(*args))
    t_opt = time.perf_counter() - t0
    decoder, background = aux["decoder"], np.asarray(aux["background"])

    g = Gaussians(valid=valid, **params)
    t0 = time.perf_counter()
    out = jax.block_until_ready(render_all(g, views.K, views.T_cw, W, H, cfg.raster))
    t_final = time.perf_counter() - t0
    history = {k: np.asarray(v) for k, v in hist.items()}
    rep = overflow_report(out.overflow)
    rep["training_max_tiles_over"] = int(np.max(history["overflow_tiles"])) if history["overflow_tiles"].size else 0
    timings = {"init": t_init, "compile": t_compile, "optimize": t_opt, "final_render": t_final,
               "total": time.perf_counter() - t_start}
    result = FitResult(gaussians=g, decoder=decoder, background=background, history=history, overflow=rep, timings=timings,
                       extent=extent, config=cfg)
    _check_report(rep, cfg.raster, cfg.overflow, "fit: final render of the training views")
    return result


def composite(out: RenderOutput, background) -> jax.Array:
    """rgb + (1 - alpha) background of a render made with a zero raster background."""
    return out.rgb + (1.0 - out.alpha)[..., None] * jnp.asarray(background, out.rgb.dtype)


@functools.partial(jax.jit, static_argnames=("padding",))
@highest_precision
def _image_metrics(out: RenderOutput, bg, images, padding: str, seen=None):
    """(psnr, ssim, l1, psnr over ``seen`` or None), each (V,)."""
    rgb = jnp.clip(composite(out, bg), 0.0, 1.0)
    psnr_seen = None if seen is None else losses.masked_psnr(rgb, images, seen)
    return losses.psnr(rgb, images), losses.ssim(rgb, images, padding), losses.l1(rgb, images), psnr_seen


@functools.partial(jax.jit, static_argnames=("normalize",))
@highest_precision
def _feature_cosines(decoder, out: RenderOutput, tg: dict, normalize: bool):
    h, w = tg["clip"].shape[1:3]
    c_hat, d_hat = _decode_maps(decoder, out, h, w, normalize)
    return (losses.cosine_similarity(c_hat, tg["clip"]), losses.cosine_similarity(d_hat, tg["dino"]))


def evaluate_views(gaussians: Gaussians, decoder: dict | None, views, features: FeatureMaps | None = None,
                   config: FitConfig = FitConfig(), background=None, seen=None) -> dict:
    """Image and feature quality of fitted Gaussians on (held-out) views.

    Renders every view with ``config.raster`` (its background replaced by ``background``, the
    fit's ``FitResult.background``; None: config.raster.background); returns python floats /
    lists:
      psnr, ssim, l1: per view (image in [0, 1], rendered rgb clipped to [0, 1]); psnr_mean, ...
      clip_cos, dino_cos: per view mean cosine between the decoded rendered features and the
        targets of :func:`prepare_targets` over their loss pixels (CLIP: pixels inside masks),
        and their means (only with features and a decoder);
      overflow: per-view overflow report of these renders;
      psnr_seen, seen_fraction: with ``seen`` ((V, H, W) bool, e.g. ``views.coverage(views,
        fitting_views)``), the PSNR over the seen pixels and their fraction, per view.
    """
    for name in ("images", "K", "T_cw"):
        if getattr(views, name, None) is None:
            raise ValueError(f"views.{name}: missing")
    images = np.asarray(views.images, np.float32)
    if images.ndim != 4 or images.shape[-1] != 3 or not np.all(np.isfinite(images)):
        raise ValueError(f"views.images: expected finite (V,H,W,3), got shape {images.shape}")
    V, H, W = images.shape[:3]
    bg = config.raster.background if background is None else background
    out = render_all(gaussians, views.K, views.T_cw, W, H, dataclasses.replace(config.raster, background=(0.0, 0.0, 0.0)))
    if seen is not None:
        seen = np.asarray(seen, bool)
        if seen.shape != (V, H, W):
            raise ValueError(f"seen: expected a (V, H, W) = {(V, H, W)} bool mask, got shape {seen.shape}")
    psnr, ssim, l1, psnr_seen = _image_metrics(out, jnp.asarray(bg, jnp.float32), jnp.asarray(images),
                                               config.ssim_padding, None if seen is None else jnp.asarray(seen))
    res = {"psnr": np.asarray(psnr).tolist(), "ssim": np.asarray(ssim).tolist(), "l1": np.asarray(l1).tolist()}
    if seen is not None:
        res["psnr_seen"] = np.asarray(psnr_seen).tolist()
        res["seen_fraction"] = seen.reshape(V, -1).mean(axis=1).tolist()
    if features is not None and decoder is not None:
        tg = prepare_targets(features, V, config.feature_map_size)
        for name, cos in zip(("clip", "dino"), _feature_cosines(decoder, out, tg, config.normalize_latent)):
            cos = np.asarray(cos)
            m = tg[f"{name}_mask"]
            res[f"{name}_cos"] = [float(cos[v][m[v]].mean()) if m[v].any() else float("nan") for v in range(V)]
    for k in list(res):
        res[f"{k}_mean"] = float(np.nanmean(res[k]))
    res["overflow"] = overflow_report(out.overflow)
    return res
