"""Projection of 3D Gaussians to 2D screen-space Gaussians (gsplat v1.5.3 "classic" semantics).

Per Gaussian (camera frame OpenCV, pixel centres at j + 0.5):
  p_c = R p + t; cull if z < near or z > far (or the row is invalid);
  Sigma_c = R Sigma R^T; J = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]] with tx/z, ty/z
  clamped to the image bounds +- 0.3 tan_fov (gsplat ``persp_proj``; the mean itself is not
  clamped); Sigma_2 = J Sigma_c J^T + eps2d I (low-pass dilation, keeps Sigma_2 invertible even
  for zero scales); conic = Sigma_2^-1 stored as (a, b, c) = ([0,0], [0,1], [1,1]);
  opacity-aware extent ext = min(3.33, sqrt(2 ln(255 o))), cull if o < 1/255;
  radii = ceil(ext sqrt(diag Sigma_2)) px; cull if both radii are 0 or the box misses the image.

Outside its box a Gaussian's alpha is < 1/255 at every pixel centre (min over dy of
d^T Sigma_2^-1 d is dx^2 / Sigma_2xx), so the tile binning built on these radii is exact.
Culled rows get safe stand-in values (finite outputs and zero, finite gradients).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxemg.precision import highest_precision
from jaxemg.splat.camera import Camera
from jaxemg.splat.gaussians import Gaussians, covariance

# Compositing constants shared by every renderer (gsplat v1.5.3 values).
ALPHA_MIN = 1.0 / 255.0  # alphas below this are skipped
ALPHA_MAX = 0.999  # alpha clamp
T_MIN = 1e-4  # compositing stops before transmittance would reach <= T_MIN (exclusive)
EXTENT_MAX = 3.33  # box half-size cap, in standard deviations


@struct.dataclass
class Projected:
    """Screen-space Gaussians of one camera (N rows, same order as the input).

    Fields:
      means2d: (N, 2) projected centres (u, v), px.
      depths: (N,) camera-frame z, m.
      conics: (N, 3) (a, b, c) of Sigma_2^-1 = [[a, b], [b, c]], 1/px^2.
      radii: (N, 2) int32 half-sizes (x, y) of the axis-aligned box, px; 0 where not visible.
      opacities: (N,) sigmoid of the logits.
      visible: (N,) bool: valid, inside [near, far], opacity >= 1/255, box overlaps the image.
    """
    means2d: jax.Array
    depths: jax.Array
    conics: jax.Array
    radii: jax.Array
    opacities: jax.Array
    visible: jax.Array


@highest_precision
def project(g: Gaussians, cam: Camera, near: float = 0.01, far: float = 1e10,
            eps2d: float = 0.3) -> Projected:
    """Projects all N Gaussians (see the module docstring for the exact rules).

    Args:
      g: Gaussians (N rows). cam: Camera.
      near, far: depth culling planes, m. eps2d: screen-space dilation, px^2.
    Returns:
      Projected with N rows.
    """
    dtype = g.means.dtype
    R = cam.T_cw[:3, :3]
    t = cam.T_cw[:3, 3]
    p_c = g.means @ R.T + t
    z = p_c[:, 2]
    in_depth = g.valid & (z >= near) & (z <= far)
    # Stand-ins for culled rows so nothing downstream divides by ~0 (finite values and grads).
    p_c = jnp.where(in_depth[:, None], p_c, jnp.array([0.0, 0.0, 1.0], dtype))
    quats = jnp.where(in_depth[:, None], g.quats, jnp.array([1.0, 0.0, 0.0, 0.0], dtype))
    log_scales = jnp.where(in_depth[:, None], g.log_scales, 0.0)
    x, y, z = p_c[:, 0], p_c[:, 1], p_c[:, 2]

    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    W, H = cam.width, cam.height
    cov_c = R @ covariance(quats, log_scales) @ R.T  # (N, 3, 3)

    # EWA Jacobian with gsplat's clamp of x/z, y/z (only inside J).
    tan_fovx = 0.5 * W / fx
    tan_fovy = 0.5 * H / fy
    lim_x_pos = (W - cx) / fx + 0.3 * tan_fovx
    lim_x_neg = cx / fx + 0.3 * tan_fovx
    lim_y_pos = (H - cy) / fy + 0.3 * tan_fovy
    lim_y_neg = cy / fy + 0.3 * tan_fovy
    rz = 1.0 / z
    tx = z * jnp.clip(x * rz, -lim_x_neg, lim_x_pos)
    ty = z * jnp.clip(y * rz, -lim_y_neg, lim_y_pos)
    zero = jnp.zeros_like(z)
    J = jnp.stack([jnp.stack([fx * rz, zero, -fx * tx * rz * rz], -1),
                   jnp.stack([zero, fy * rz, -fy * ty * rz * rz], -1)], -2)  # (N, 2, 3)
    cov2d = J @ cov_c @ jnp.swapaxes(J, -1, -2)
    s_a = cov2d[:, 0, 0] + eps2d
    s_b = 0.5 * (cov2d[:, 0, 1] + cov2d[:, 1, 0])
    s_c = cov2d[:, 1, 1] + eps2d
    det = s_a * s_c - s_b * s_b
    det_ok = det > 0
    det_safe = jnp.where(det_ok, det, 1.0)
    conics = jnp.stack([s_c / det_safe, -s_b / det_safe, s_a / det_safe], -1)
    means2d = jnp.stack([fx * x * rz + cx, fy * y * rz + cy], -1)

    opac = jax.nn.sigmoid(g.opacity_logits)
    # Box radii: piecewise constant, not differentiated.
    o_sg = jax.lax.stop_gradient(opac)
    o_ok = o_sg >= ALPHA_MIN
    ext = jnp.sqrt(2.0 * jnp.log(jnp.where(o_ok, o_sg, 1.0) / ALPHA_MIN))
    ext = jnp.minimum(EXTENT_MAX, ext)
    var_x = jax.lax.stop_gradient(jnp.where(det_ok, s_a, 0.0))
    var_y = jax.lax.stop_gradient(jnp.where(det_ok, s_c, 0.0))
    rad_x = jnp.ceil(ext * jnp.sqrt(jnp.maximum(var_x, 0.0)))
    rad_y = jnp.ceil(ext * jnp.sqrt(jnp.maximum(var_y, 0.0)))
    m2 = jax.lax.stop_gradient(means2d)
    on_image = ((m2[:, 0] + rad_x > 0) & (m2[:, 0] - rad_x < W)
                & (m2[:, 1] + rad_y > 0) & (m2[:, 1] - rad_y < H))
    visible = in_depth & det_ok & o_ok & ((rad_x > 0) | (rad_y > 0)) & on_image
    radii = jnp.where(visible[:, None], jnp.stack([rad_x, rad_y], -1), 0.0)
    radii = jnp.minimum(radii, 2.0 ** 24).astype(jnp.int32)  # no int32 overflow for huge splats
    return Projected(means2d=means2d, depths=z, conics=conics, radii=radii,
                     opacities=opac, visible=visible)
