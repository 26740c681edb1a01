"""Scene cues for the manipulation policy, rendered from the wrist camera (paper, "Semantic-3DGS-
Conditioned VLA Manipulation Policy": H_t, O_t, P_t and r_t).

Each cue is a per-Gaussian value alpha-composited by the splatting rasterizer
(:func:`jaxemg.splat.rasterize.rasterize` with the cue values as the feature channels), so it
lines up pixel for pixel with the RGB render of the same Gaussians:

* ``heatmap`` H_t (H, W): composited relevance s_k of the target phrase (in [0, 1]);
* ``occupancy`` O_t (H, W): composited indicator of the *obstacle* Gaussians: valid, opaque
  (alpha >= ``occupancy_min_opacity``), within ``occupancy_radius`` of the target position and
  not in the target support, i.e. what the gripper may hit near the target;
* ``pca`` P_t (H, W, 3): the first three principal components of the per-Gaussian CLIP
  features (opacity-weighted PCA over the valid Gaussians), each mapped to [0, 1] by its
  1st..99th weighted percentile range: a compact picture of the semantic field;
* ``pose`` r_t (4,): [p^B_obj (target position in the base frame, m), h_t (the stance mode
  h*: 1 crouch, 0 stand)].

Pixels no Gaussian covers composite to 0 (black background) in every cue; ``alpha`` is returned
so a consumer can tell "empty" from "0".
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.grounding.localize import weighted_quantile
from jaxemg.robot.stance import world_to_footprint
from jaxemg.precision import highest_precision
from jaxemg.splat.camera import Camera
from jaxemg.splat.gaussians import Gaussians
from jaxemg.splat.rasterize import RasterConfig, rasterize


@dataclasses.dataclass(frozen=True)
class CueConfig:
    """Settings of :func:`render_cues` (hashable: a static jit argument)."""

    occupancy_radius: float = 0.20
    """Obstacle Gaussians lie within this distance of the target position, m (about the reach of
    a grasp approach around a tabletop object)."""
    occupancy_min_opacity: float = 0.1
    """Gaussians fainter than this are not obstacles."""
    pca_percentile: float = 1.0
    """P_t maps each component's [p, 100 - p] weighted percentile range to [0, 1]."""

    def validate(self) -> "CueConfig":
        if not self.occupancy_radius > 0:
            raise ValueError(f"occupancy_radius: expected > 0, got {self.occupancy_radius}")
        if not 0 <= self.occupancy_min_opacity < 1:
            raise ValueError(f"occupancy_min_opacity: expected in [0, 1), got {self.occupancy_min_opacity}")
        if not 0 <= self.pca_percentile < 50:
            raise ValueError(f"pca_percentile: expected in [0, 50), got {self.pca_percentile}")
        return self


@struct.dataclass
class Cues:
    """Rendered cues of one camera: heatmap (H, W), occupancy (H, W), pca (H, W, 3), alpha
    (H, W), pose (4,) = [p^B_obj (m), h_t]."""
    heatmap: jax.Array
    occupancy: jax.Array
    pca: jax.Array
    alpha: jax.Array
    pose: jax.Array


@highest_precision
def semantic_pca(f_clip: jax.Array, weights: jax.Array, percentile: float = 1.0) -> jax.Array:
    """(N, 3) in [0, 1]: the per-Gaussian features' first three weighted principal components.

    Args:
      f_clip: (N, D) per-Gaussian CLIP features (decoded).
      weights: (N,) >= 0 (opacity, 0 for invalid rows).
      percentile: each component's [p, 100 - p] weighted percentile range maps to [0, 1].
    Signs are fixed so that the weighted third moment of each component is >= 0 (deterministic
    colours for the same field).
    """
    f = f_clip / jnp.maximum(jnp.linalg.norm(f_clip, axis=-1, keepdims=True), 1e-8)
    w = weights / jnp.maximum(jnp.sum(weights), 1e-12)
    mean = jnp.sum(w[:, None] * f, axis=0)
    x = f - mean
    cov = (w[:, None] * x).T @ x
    _, vecs = jnp.linalg.eigh(cov)            # ascending eigenvalues
    comps = vecs[:, ::-1][:, :3]              # (D, 3)
    y = x @ comps                             # (N, 3)
    skew = jnp.sum(w[:, None] * y ** 3, axis=0)
    y = y * jnp.where(skew < 0, -1.0, 1.0)
    p = percentile / 100.0
    cols = []
    for i in range(3):
        lo = weighted_quantile(y[:, i], w, p)
        hi = weighted_quantile(y[:, i], w, 1.0 - p)
        cols.append(jnp.clip((y[:, i] - lo) / jnp.maximum(hi - lo, 1e-8), 0.0, 1.0))
    return jnp.stack(cols, axis=-1) * (weights > 0)[:, None]


def obstacle_mask(g: Gaussians, support: jax.Array, target_pos: jax.Array, cfg: CueConfig) -> jax.Array:
    """(N,) bool: valid, opaque Gaussians near ``target_pos`` (3,) world m, not in ``support``."""
    near = jnp.linalg.norm(g.means - target_pos, axis=-1) <= cfg.occupancy_radius
    return g.valid & ~support & near & (g.opacity() >= cfg.occupancy_min_opacity)


def target_pose_cue(target_pos: jax.Array, stance_mode: jax.Array, base_pos: jax.Array,
                    base_quat: jax.Array) -> jax.Array:
    """r_t = [p^B_obj, h_t] (4,): the target in the base's footprint frame (x forward, y left
    from the base, yaw only, z = height above the floor: jaxemg.robot.stance.world_to_footprint,
    the stance rule's frame), and h*."""
    p_b = world_to_footprint(target_pos, base_pos, base_quat)
    return jnp.concatenate([p_b, jnp.reshape(jnp.asarray(stance_mode, p_b.dtype), (1,))])


def cue_values(g: Gaussians, f_clip: jax.Array, relevance: jax.Array, support: jax.Array,
               target_pos: jax.Array, cfg: CueConfig = CueConfig(), pca: jax.Array | None = None) -> jax.Array:
    """(N, 5) per-Gaussian cue values [s_k, obstacle indicator, P_t (3)] (module docstring); they
    do not depend on the camera, so a caller rendering many frames of one field and target
    computes them once (:func:`render_cue_values`). Arguments as :func:`render_cues`; ``pca``:
    optional precomputed (N, 3) :func:`semantic_pca` of the field (it depends on neither the
    target nor the camera; default: computed here)."""
    if pca is None:
        pca = semantic_pca(f_clip, g.opacity() * g.valid, cfg.pca_percentile)
    occ = obstacle_mask(g, support, target_pos, cfg).astype(g.means.dtype)
    return jnp.concatenate([(relevance * g.valid)[:, None], occ[:, None], pca], axis=-1).astype(g.means.dtype)


def render_cue_values(g: Gaussians, values: jax.Array, target_pos: jax.Array, stance_mode, base_pos: jax.Array,
                      base_quat: jax.Array, camera: Camera, raster: RasterConfig) -> Cues:
    """Cues of precomputed :func:`cue_values` (N, 5) from ``camera``; jit-able (other arguments as
    :func:`render_cues`)."""
    out = rasterize(g.replace(features=values), camera, dataclasses.replace(raster, background=(0.0, 0.0, 0.0)))
    return Cues(heatmap=out.features[..., 0], occupancy=out.features[..., 1], pca=out.features[..., 2:5],
                alpha=out.alpha, pose=target_pose_cue(target_pos, stance_mode, base_pos, base_quat))


def render_cues(g: Gaussians, f_clip: jax.Array, relevance: jax.Array, support: jax.Array,
                target_pos: jax.Array, stance_mode, base_pos: jax.Array, base_quat: jax.Array,
                camera: Camera, raster: RasterConfig, cfg: CueConfig = CueConfig()) -> Cues:
    """The cues H_t, O_t, P_t from ``camera`` and r_t (module docstring); jit-able.

    Args:
      g: Gaussians (N); f_clip: (N, D) their decoded CLIP features; relevance: (N,) s_k;
      support: (N,) bool target support (GroundingResult.support); target_pos: (3,) world m;
      stance_mode: () h* (1 crouch / 0 stand); base_pos (3,), base_quat (4,) wxyz: the Go2 base
      in the world; camera: the wrist camera; raster: rasterizer capacities (its background is
      replaced by black).
    """
    vals = cue_values(g, f_clip, relevance, support, target_pos, cfg)
    return render_cue_values(g, vals, target_pos, stance_mode, base_pos, base_quat, camera, raster)


render_cues_jit = jax.jit(render_cues, static_argnames=("raster", "cfg"))
"""Jitted :func:`render_cues` (raster and cfg static)."""
cue_values_jit = jax.jit(cue_values, static_argnames=("cfg",))
"""Jitted :func:`cue_values` (cfg static)."""
render_cue_values_jit = jax.jit(render_cue_values, static_argnames=("raster",))
"""Jitted :func:`render_cue_values` (raster static)."""
