"""Semantic injector (paper, "Semantic-3DGS-Conditioned VLA Manipulation Policy"):

    z_img  = E_img(concat(I_t, H_t, O_t, P_t))   in R^128     (B, H, W, 3 + 1 + 1 + 3 = 8) -> (B, 128)
    z_pose = E_pose(r_t)                          in R^128     (B, 4) -> (B, 128)
    z_sem  = z_img + z_pose
    h_l   <- h_l + A_l(Proj(z_sem)),  l in the injected blocks

I_t is the current wrist RGB frame (the last of the observation's frames); H_t, O_t, P_t and
r_t are :class:`jaxemg.grounding.cues.Cues` fields (heatmap (H, W), occupancy (H, W), pca
(H, W, 3), pose (4,) = [p^B_obj (m), h_t]) rendered from the wrist camera at the image's
resolution, here with a leading batch axis. E_img is a conv stack like the observation
encoder's (:class:`jaxemg.policy.obs_encoder.ConvStack`, readout ``InjectorConfig.pool``); E_pose a
two-layer GELU MLP.

``Proj`` (Linear(128 -> d), kernel and bias zero-initialised) lives in the expert
(``expert/sem_proj``) and is shared by the injected blocks; each adapter A_l is
Linear(d -> k)-GELU-Linear(k -> d) with ordinary init and zero biases. Because Proj outputs
exactly 0 at initialisation and A_l(0) = 0 exactly (GELU(0) = 0, zero biases), the stage-2
policy starts bitwise identical to the stage-1 policy; the first gradient steps move Proj
(its gradient through A_l is nonzero: GELU'(0) = 1/2), after which E_img / E_pose and the
adapters' kernels receive gradients too.
"""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxemg.policy.config import InjectorConfig
from jaxemg.policy.layers import LECUN_UNIFORM
from jaxemg.policy.layers import compute_dtype as _dtype
from jaxemg.policy.obs_encoder import ConvStack


class Adapter(nn.Module):
    """A_l: (B, d) -> (B, d), Linear(d -> hidden), GELU (tanh), Linear(hidden -> d)."""

    width: int
    hidden: int
    dtype: str = "float32"

    @nn.compact
    def __call__(self, p: jax.Array) -> jax.Array:
        dt = _dtype(self.dtype)
        h = nn.gelu(nn.Dense(self.hidden, dtype=dt, kernel_init=LECUN_UNIFORM, name="fc1")(p), approximate=True)
        return nn.Dense(self.width, dtype=dt, kernel_init=LECUN_UNIFORM, name="fc2")(h)


def cue_image(rgb: jax.Array, cues) -> jax.Array:
    """concat(I_t, H_t, O_t, P_t): (B, H, W, 8) float32 from rgb (B, H, W, 3) and batched cues."""
    b, h, w = rgb.shape[:3]
    want = {"heatmap": (b, h, w), "occupancy": (b, h, w), "pca": (b, h, w, 3)}
    for name, shape in want.items():
        got = tuple(jnp.shape(getattr(cues, name)))
        if got != shape:
            raise ValueError(f"cues.{name}: expected {shape} (batched, rendered at the wrist image's "
                             f"resolution {h}x{w}), got {got}")
    return jnp.concatenate([jnp.asarray(rgb, jnp.float32),
                            jnp.asarray(cues.heatmap, jnp.float32)[..., None],
                            jnp.asarray(cues.occupancy, jnp.float32)[..., None],
                            jnp.asarray(cues.pca, jnp.float32)], axis=-1)


class SemanticEncoder(nn.Module):
    """(rgb (B, H, W, 3), cues) -> z_sem (B, sem_dim) float32 = E_img(...) + E_pose(r_t)."""

    cfg: InjectorConfig
    dtype: str = "float32"

    @nn.compact
    def __call__(self, rgb: jax.Array, cues) -> jax.Array:
        cfg = self.cfg
        dt = _dtype(self.dtype)
        x = cue_image(rgb, cues)
        if x.shape[-1] != cfg.cue_channels:
            raise ValueError(f"cue image has {x.shape[-1]} channels, config says cue_channels={cfg.cue_channels}")
        pose = jnp.asarray(cues.pose, jnp.float32)
        if pose.shape != (x.shape[0], cfg.pose_dim):
            raise ValueError(f"cues.pose: expected ({x.shape[0]}, {cfg.pose_dim}) r_t, got {pose.shape}")
        z_img = ConvStack(cfg.channels, cfg.sem_dim, self.dtype, cfg.pool, name="e_img")(x.astype(dt) * 2 - 1)
        hp = nn.gelu(nn.Dense(cfg.pose_hidden, dtype=dt, kernel_init=LECUN_UNIFORM, name="e_pose_fc1")(pose.astype(dt)))
        z_pose = nn.Dense(cfg.sem_dim, dtype=dt, kernel_init=LECUN_UNIFORM, name="e_pose_fc2")(hp)
        return (z_img + z_pose).astype(jnp.float32)
