"""Static settings of the tiled rasterizer (RasterConfig) and the compositor a config selects.

RasterConfig is hashable (a jit static argument); :func:`resolve_kernel` turns its ``kernel``
field into the compositor actually run ("xla" or a Pallas kernel, composite_pallas.py).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxemg.splat.composite_pallas import KERNELS, is_pow2


@dataclasses.dataclass(frozen=True)
class RasterConfig:
    """Static rasterizer settings (hashable; a jit static argument).

    Fields:
      tile_size: tile edge, px (gsplat: 16; pixels per tile P = tile_size^2).
      max_tiles_per_gaussian: M, tile intersections one Gaussian may emit; Gaussians covering
        more tiles lose the extra tiles (counted in overflow.gaussians_over_tile_capacity).
        Memory/sort size: N * M entries.
      max_per_tile: K, Gaussians composited per tile (the front-most K in depth order). A tile
        listing more loses the rest; that loss is visible only where a pixel's transmittance is
        still > 1e-4 after the K-th slot (gsplat would have gone on compositing there): such
        tiles are counted in overflow.tiles_over_capacity (and check_overflow raises). Tiles
        whose every pixel already stopped within the K slots render exactly as with an unlimited
        K; they are only counted in overflow.tiles_truncated. So K may be below
        overflow.max_per_tile_seen in dense, opaque scenes. Memory: tile_batch * K * P per
        intermediate.
      tile_batch: tiles evaluated together per lax.map step (vmapped); bounds peak memory.
      near, far: depth culling planes, m (gsplat: 0.01, 1e10).
      eps2d: screen-space dilation added to Sigma_2, px^2 (gsplat: 0.3).
      background: RGB added as background * T_final (features and depth get no background).
      remat: recompute each tile batch (with slot_chunk: each chunk) in the backward pass
        instead of storing the (K, P) matrices of every tile (backward memory ~ one batch
        instead of all tiles, at the cost of one extra forward evaluation per tile). With
        slot_chunk, remat=False stores every chunk's matrices, zeros for skipped ones, and the
        backward pass gains little (measured on CPU: forward 3.5x faster, backward not).
      slot_chunk: 0 (default): every tile composites all K slots at once (dense). > 0 (must
        divide K): tiles are grouped into batches of similar list length (sorted by count) and
        each batch composites its slots in chunks of this many, skipping a chunk (lax.cond)
        when no tile of the batch lists that many Gaussians or every pixel of the batch has
        already stopped (T <= 1e-4). The skips are exact (same image and gradients up to float
        rounding); they pay off when most lists are much shorter than K. Under jax.vmap (e.g.
        over cameras) a cond with a batched predicate runs both branches, so render several
        views with lax.map to keep the savings (jaxemg.splat.fit does).
      kernel: "xla" (default): steps 4-5 above in plain XLA. "pallas": the Pallas (Triton) GPU
        kernels of composite_pallas.py instead: each tile walks its own depth-sorted list
        (no K slots, max_per_tile, tile_batch, remat and slot_chunk unused, nothing truncated)
        with a per-pixel early exit, and the backward pass recomputes the list front to back
        instead of storing per-slot residuals. float32 only; GPU only (on other backends
        rasterize raises). "pallas_interpret": the same kernels in Pallas interpret mode, any
        backend (slow: for tests on CPU). "auto": "pallas" for float32 Gaussians when JAX's
        default backend is a GPU (and tile_size^2 is a power of two), "xla" otherwise
        (FitConfig's default; why: docs/decisions.md, "Splat fit defaults").
      pallas_chunk: entries composited between two early-exit checks of the Pallas kernels.
    """
    tile_size: int = 16
    max_tiles_per_gaussian: int = 16
    max_per_tile: int = 256
    tile_batch: int = 16
    near: float = 0.01
    far: float = 1e10
    eps2d: float = 0.3
    background: tuple = (0.0, 0.0, 0.0)
    remat: bool = True
    slot_chunk: int = 0
    kernel: str = "xla"
    pallas_chunk: int = 16

    def __post_init__(self):
        for name in ("tile_size", "max_tiles_per_gaussian", "max_per_tile", "tile_batch"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name}: expected a positive int, got {v!r}")
        c = self.slot_chunk
        if isinstance(c, bool) or not isinstance(c, int) or c < 0 or (c and self.max_per_tile % c):
            raise ValueError(f"slot_chunk: expected 0 (dense) or a positive divisor of max_per_tile="
                             f"{self.max_per_tile}, got {c!r}")
        if self.kernel not in ("xla", "auto") + KERNELS:
            raise ValueError(f"kernel: expected one of {('xla', 'auto') + KERNELS}, got {self.kernel!r}")
        c = self.pallas_chunk
        if isinstance(c, bool) or not isinstance(c, int) or c <= 0:
            raise ValueError(f"pallas_chunk: expected a positive int, got {c!r}")
        if self.kernel in KERNELS and not is_pow2(self.tile_size ** 2):
            raise ValueError(f"tile_size: the Pallas kernels need tile_size^2 a power of two, got "
                             f"{self.tile_size}")
        if not (0 < self.near < self.far):
            raise ValueError(f"near/far: expected 0 < near < far, got near={self.near}, far={self.far}")
        if not self.eps2d > 0:
            raise ValueError(f"eps2d: expected > 0 (keeps Sigma_2 invertible), got {self.eps2d}")
        bg = tuple(float(b) for b in self.background)
        if len(bg) != 3:
            raise ValueError(f"background: expected 3 values (RGB), got {self.background!r}")
        object.__setattr__(self, "background", bg)



def resolve_kernel(config: RasterConfig, dtype) -> str:
    """RasterConfig.kernel -> the compositor used: "auto" is "pallas" for float32 on a GPU
    backend with tile_size^2 a power of two, and "xla" otherwise; other values unchanged."""
    if config.kernel != "auto":
        return config.kernel
    gpu = jax.default_backend() == "gpu"
    return "pallas" if gpu and is_pow2(config.tile_size ** 2) and jnp.dtype(dtype) == jnp.float32 else "xla"
