"""What one render returns: RenderOutput, its Overflow capacity report, and the eager check.

Shared by the tiled rasterizer (rasterize.py), the dense reference (reference.py) and the fit.
"""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.splat.projection import T_MIN
from jaxemg.splat.raster_config import RasterConfig


@struct.dataclass
class Overflow:
    """Capacity report of one render (int32 scalars).

    The image is exact (nothing visible was dropped) iff tiles_over_capacity == 0 and
    gaussians_over_tile_capacity == 0; check_overflow raises otherwise.

    Fields:
      tiles_over_capacity: tiles that listed more than max_per_tile (K) Gaussians AND have at
        least one pixel whose transmittance is still > 1e-4 after the K-th slot, i.e. a pixel
        that had not stopped (gsplat's T(1 - alpha) <= 1e-4 rule) within the K front-most
        Gaussians, so the dropped farther ones could have contributed to it. (Conservative: a
        dropped Gaussian may still miss that pixel or be fainter than 1/255 there.)
      max_per_tile_seen: largest number of Gaussians any tile listed (informational; K >= this
        never truncates a tile).
      gaussians_over_tile_capacity: Gaussians whose box covered more than max_tiles_per_gaussian
        tiles (tiles past the first M were dropped).
      tiles_truncated: tiles that listed more than K Gaussians, visible loss or not
        (informational; >= tiles_over_capacity; those not in tiles_over_capacity render exactly).
        Defaults to 0 for reports built by hand.
    """
    tiles_over_capacity: jax.Array
    max_per_tile_seen: jax.Array
    gaussians_over_tile_capacity: jax.Array
    tiles_truncated: jax.Array = 0

    @staticmethod
    def zero() -> "Overflow":
        z = jnp.zeros((), jnp.int32)
        return Overflow(z, z, z, z)


@struct.dataclass
class RenderOutput:
    """One rendered view.

    Fields:
      rgb: (H, W, 3) sum_i w_i c_i + T background.
      depth: (H, W) expected depth sum w z / max(sum w, 1e-10), m (0 where nothing renders).
      alpha: (H, W) 1 - T (accumulated opacity).
      features: (H, W, F) sum_i w_i f_i (no background).
      overflow: Overflow capacity report (zeros for the dense reference).
    """
    rgb: jax.Array
    depth: jax.Array
    alpha: jax.Array
    features: jax.Array
    overflow: Overflow


class RasterOverflowError(RuntimeError):
    """A render exceeded a static capacity of RasterConfig (the image is missing Gaussians)."""


def check_overflow(out: RenderOutput, config: Optional[RasterConfig] = None) -> RenderOutput:
    """Eager check: raises RasterOverflowError naming the RasterConfig field to raise if any
    capacity overflowed visibly (Overflow: tiles_over_capacity, gaussians_over_tile_capacity);
    returns ``out`` unchanged otherwise (also when tiles were only truncated behind saturated
    pixels). (Not for use under jit.)"""
    o = out.overflow
    n_tiles, seen, n_g = (int(o.tiles_over_capacity), int(o.max_per_tile_seen),
                          int(o.gaussians_over_tile_capacity))
    msgs = []
    if n_tiles > 0:
        cur = f" (now {config.max_per_tile})" if config is not None else ""
        msgs.append(f"{n_tiles} tile(s) had more Gaussians than max_per_tile{cur} with pixels still "
                    f"transparent (T > {T_MIN:g}) after the last slot; the fullest tile had {seen}: "
                    f"raise RasterConfig.max_per_tile (>= {seen} never truncates)")
    if n_g > 0:
        cur = f" (now {config.max_tiles_per_gaussian})" if config is not None else ""
        msgs.append(f"{n_g} Gaussian(s) covered more tiles than max_tiles_per_gaussian{cur}: "
                    f"raise RasterConfig.max_tiles_per_gaussian")
    if msgs:
        raise RasterOverflowError("; ".join(msgs))
    return out
