"""Image and feature losses of the splatting fit (pure JAX, batched over leading axes).

* ``l1``: mean absolute error.
* ``ssim``: structural similarity with 3DGS's window: an 11 x 11 Gaussian of sigma 1.5
  (separable), constants C1 = 0.01^2, C2 = 0.03^2 (data range 1), computed per channel and
  averaged over channels and positions. Padding ``"valid"`` (default): only windows fully inside
  the image (as skimage / the SSIM paper; no border bias); ``"same"``: zero padding by 5 pixels,
  exactly Inria's ``utils/loss_utils.py`` (``F.conv2d(..., padding=window_size // 2)``).
  ``ssim_reference`` is a plain-loop numpy version of the same formula.
* D-SSIM term = ``1 - SSIM`` (3DGS's convention; some papers write (1 - SSIM) / 2).
* ``photometric_loss`` = (1 - lambda) L1 + lambda (1 - SSIM), lambda = 0.2 (3DGS).
* ``cosine_loss``: masked mean of 1 - cos(pred, target) over pixels (the paper writes a sum;
  the mean only rescales it).
* ``psnr`` = 10 log10(1 / MSE) for images in [0, 1].
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.precision import highest_precision

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2


def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> np.ndarray:
    """(size,) normalised 1D Gaussian (Inria's ``gaussian(window_size, 1.5)``)."""
    x = np.arange(size, dtype=np.float64) - size // 2
    g = np.exp(-x ** 2 / (2 * sigma ** 2))
    return (g / g.sum()).astype(np.float32)


def l1(pred: jax.Array, target: jax.Array) -> jax.Array:
    """Mean |pred - target| over the last three axes (H, W, C): (...)."""
    return jnp.mean(jnp.abs(pred - target), axis=(-3, -2, -1))


@highest_precision
def _blur(x: jax.Array, g: jax.Array, padding: str) -> jax.Array:
    """Separable Gaussian filter of (B, H, W) maps ('valid' or zero-'same')."""
    k = g.shape[0]
    if padding == "same":
        r = k // 2
        x = jnp.pad(x, ((0, 0), (r, r), (r, r)))
    elif padding != "valid":
        raise ValueError(f"padding: expected 'valid' or 'same', got {padding!r}")
    H, W = x.shape[1] - k + 1, x.shape[2] - k + 1
    if H < 1 or W < 1:
        raise ValueError(f"ssim: image {x.shape[1:]} is smaller than the {k}x{k} window (use padding='same')")
    lhs = x[:, None]  # (B, 1, H, W)
    y = jax.lax.conv_general_dilated(lhs, g.reshape(1, 1, k, 1), (1, 1), "VALID")
    y = jax.lax.conv_general_dilated(y, g.reshape(1, 1, 1, k), (1, 1), "VALID")
    return y[:, 0]


def ssim_map(pred: jax.Array, target: jax.Array, padding: str = "valid", window: int = SSIM_WINDOW,
             sigma: float = SSIM_SIGMA) -> jax.Array:
    """Per-pixel SSIM (..., H', W', C) of images (..., H, W, C) (module docstring)."""
    pred = jnp.asarray(pred)
    target = jnp.asarray(target, pred.dtype)
    if pred.shape != target.shape or pred.ndim < 3:
        raise ValueError(f"ssim: expected two images (..., H, W, C) of one shape, got {pred.shape} "
                         f"and {target.shape}")
    lead, (H, W, C) = pred.shape[:-3], pred.shape[-3:]
    g = jnp.asarray(gaussian_window(window, sigma), pred.dtype)

    def planes(x):  # (..., H, W, C) -> (B, H, W)
        return jnp.moveaxis(x.reshape((-1, H, W, C)), -1, 1).reshape(-1, H, W)

    x, y = planes(pred), planes(target)
    mu_x, mu_y = _blur(x, g, padding), _blur(y, g, padding)
    sxx = _blur(x * x, g, padding) - mu_x ** 2
    syy = _blur(y * y, g, padding) - mu_y ** 2
    sxy = _blur(x * y, g, padding) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sxy + SSIM_C2)
    den = (mu_x ** 2 + mu_y ** 2 + SSIM_C1) * (sxx + syy + SSIM_C2)
    s = num / den  # (B, H', W')
    Hp, Wp = s.shape[-2:]
    s = jnp.moveaxis(s.reshape(-1, C, Hp, Wp), 1, -1)
    return s.reshape(lead + (Hp, Wp, C))


def ssim(pred: jax.Array, target: jax.Array, padding: str = "valid", window: int = SSIM_WINDOW,
         sigma: float = SSIM_SIGMA) -> jax.Array:
    """Mean SSIM over (H, W, C): (...) for images (..., H, W, C) in [0, 1]."""
    return jnp.mean(ssim_map(pred, target, padding, window, sigma), axis=(-3, -2, -1))


def d_ssim(pred: jax.Array, target: jax.Array, padding: str = "valid") -> jax.Array:
    """3DGS's D-SSIM term: 1 - SSIM."""
    return 1.0 - ssim(pred, target, padding)


def photometric_loss(pred: jax.Array, target: jax.Array, lambda_ssim: float = 0.2,
                     padding: str = "valid") -> tuple[jax.Array, dict]:
    """(1 - lambda) L1 + lambda (1 - SSIM) per image (...), with the terms {"l1", "ssim"}."""
    a = l1(pred, target)
    s = ssim(pred, target, padding)
    return (1.0 - lambda_ssim) * a + lambda_ssim * (1.0 - s), {"l1": a, "ssim": s}


def cosine_similarity(a: jax.Array, b: jax.Array, eps: float = 1e-8) -> jax.Array:
    """cos of the angle between the last axes of a and b (0 where either is ~zero)."""
    na = jnp.sqrt(jnp.sum(a * a, axis=-1) + eps * eps)
    nb = jnp.sqrt(jnp.sum(b * b, axis=-1) + eps * eps)
    return jnp.sum(a * b, axis=-1) / (na * nb)


def cosine_loss(pred: jax.Array, target: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Mean of 1 - cos(pred, target) over pixels where ``mask`` (all when None); 0 if none."""
    c = 1.0 - cosine_similarity(pred, target)
    if mask is None:
        return jnp.mean(c)
    m = mask.astype(c.dtype)
    return jnp.sum(c * m) / jnp.maximum(jnp.sum(m), 1.0)


def psnr(pred: jax.Array, target: jax.Array) -> jax.Array:
    """PSNR in dB over (H, W, C) of images in [0, 1]: (...)."""
    mse = jnp.mean((pred - target) ** 2, axis=(-3, -2, -1))
    return -10.0 * jnp.log10(jnp.maximum(mse, 1e-12))


def masked_psnr(pred: jax.Array, target: jax.Array, mask: jax.Array) -> jax.Array:
    """PSNR in dB over the pixels where ``mask`` (..., H, W) is true (mean over their C
    channels); NaN where the mask is empty."""
    m = mask.astype(pred.dtype)[..., None]
    se = jnp.sum(m * (pred - target) ** 2, axis=(-3, -2, -1))
    n = jnp.sum(m, axis=(-3, -2, -1)) * pred.shape[-1]
    mse = se / jnp.maximum(n, 1.0)
    return jnp.where(n > 0, -10.0 * jnp.log10(jnp.maximum(mse, 1e-12)), jnp.nan)


def ssim_reference(pred, target, padding: str = "valid", window: int = SSIM_WINDOW,
                   sigma: float = SSIM_SIGMA) -> float:
    """Plain-loop numpy SSIM of two (H, W, C) images (slow; the specification of ``ssim``)."""
    x = np.asarray(pred, np.float64)
    y = np.asarray(target, np.float64)
    g1 = gaussian_window(window, sigma).astype(np.float64)
    w2 = np.outer(g1, g1)
    r = window // 2
    if padding == "same":
        x = np.pad(x, ((r, r), (r, r), (0, 0)))
        y = np.pad(y, ((r, r), (r, r), (0, 0)))
    H, W, C = x.shape
    vals = []
    for c in range(C):
        for i in range(H - window + 1):
            for j in range(W - window + 1):
                px = x[i:i + window, j:j + window, c]
                py = y[i:i + window, j:j + window, c]
                mx, my = np.sum(w2 * px), np.sum(w2 * py)
                vx = np.sum(w2 * px * px) - mx * mx
                vy = np.sum(w2 * py * py) - my * my
                cxy = np.sum(w2 * px * py) - mx * my
                vals.append((2 * mx * my + SSIM_C1) * (2 * cxy + SSIM_C2)
                            / ((mx * mx + my * my + SSIM_C1) * (vx + vy + SSIM_C2)))
    return float(np.mean(vals))
