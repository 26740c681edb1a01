"""Settings of the splat fit (:class:`FitConfig`) and the rasterizer settings for an image size.

Field docstrings give meaning, unit and default; the fit itself is :func:`jaxemg.splat.fit.fit`.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from jaxemg.splat.init import InitConfig
from jaxemg.splat.raster_config import RasterConfig


MODES = ("fixed", "densify")
OVERFLOW_POLICIES = ("raise", "warn", "ignore")


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit` (hashable: the compiled loop is cached per config and shapes)."""

    iterations: int = 150
    """Optimisation steps (one lax.scan). Default 150 (docs/decisions.md, "Splat fit defaults")."""
    capacity: int = 50_000
    """Rows N of the Gaussian buffer (static). Default 50000 (sized for 4 views of 640 x 480)."""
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
    rendered expected depth; the views' depth from VGGT / simulation). Default 0.1; 0 disables it."""
    latent_dim: int = 16
    """Width F of the rendered per-Gaussian latent (overrides init.num_features)."""
    decoder_hidden: int = 64
    """Hidden width of the decoder MLP (Feature Splatting's gsplat version: 64)."""
    normalize_latent: bool = True
    """Divide the pooled rendered latent by the pooled alpha (max(alpha, 1e-2)) before decoding."""
    feature_map_size: tuple[int, int] | None = None
    """(h, w) the feature targets are resampled to; None keeps the FeatureMaps' resolution."""
    raster: RasterConfig = RasterConfig(max_per_tile=768, max_tiles_per_gaussian=64, tile_batch=32, kernel="auto")
    """Rasterizer capacities (max_per_tile, max_tiles_per_gaussian), tile batch and remat.
    Default max_per_tile 768, max_tiles_per_gaussian 64, tile_batch 32 (sized for 50k Gaussians
    in 640 x 480 views), kernel "auto": the Pallas compositor on a GPU, XLA elsewhere."""
    init: InitConfig = InitConfig(opacity=0.5, scale_multiplier=0.7)
    """Point filter, subsample seed, kNN scale rule, initial opacity. Default opacity 0.5 and
    0.7 x the kNN scale."""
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
    """Colour behind the Gaussians (where alpha < 1): "mean" (default; fixed at the training
    images' mean colour), "learn" (an RGB parameter, lr_colors, initialised at that mean) or an
    (r, g, b) tuple. Composited as rgb + (1 - alpha) bg; raster.background is not used."""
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
