"""``Views``: calibrated RGB-D views in VGGT's output convention (one shared definition).

A :class:`Views` holds V views of H x W pixels:

=============  ==================  =====================================================
field          shape / dtype       meaning
=============  ==================  =====================================================
images         (V,H,W,3) float32   RGB in [0, 1]
K              (V,3,3) float32     pinhole intrinsics (fx, fy, cx, cy; zero skew)
T_cw           (V,4,4) float32     OpenCV world-to-camera (x right, y down, z forward)
depth          (V,H,W) float32     z-depth along the optical axis, metres; 0 = no surface
points         (V,H,W,3) float32   world coordinates of each pixel's surface point
conf           (V,H,W) float32     confidence >= 0; 0 = invalid pixel (see below)
masks          (V,H,W) int32       optional instance ids (see below)
class_ids      (I,) int32          optional: class index (into class_names) of instance i
class_names    tuple[str, ...]     optional class vocabulary (static, not a pytree leaf)
=============  ==================  =====================================================

Conventions (shared with VGGT, ``facebookresearch/vggt``; see shared/research/splatting.md s.4):

* Pixel (row i, column j) has its centre at continuous image coordinates (u, v) = (j + 0.5,
  i + 0.5); the image spans [0, W] x [0, H]. A camera point (x, y, z) projects to
  ``u = fx x / z + cx``, ``v = fy y / z + cy``. VGGT's intrinsics put the principal point at
  (W/2, H/2), i.e. the optical axis passes through the image centre, and its current
  ``vggt/utils/geometry.py::depth_to_cam_coords_points`` unprojects pixel centres with the
  same + 0.5 (older VGGT commits used integer pixel coordinates: half a pixel off).
* ``T_cw`` maps world points to camera points: ``X_c = R X_w + t``; VGGT's ``extrinsic``
  (S,3,4) is its top three rows.
* ``conf``: VGGT confidences are ``1 + exp(x) >= 1``. Here 0 marks pixels to ignore (no
  surface, or below a loader's threshold); such pixels have ``depth == 0`` and their ``points``
  are the camera centre (what :func:`unproject` gives for depth 0). :attr:`Views.valid` is
  ``conf > 0 & depth > 0``. Synthetic renders (:mod:`jaxemg.sim.render`) use
  :data:`SYNTHETIC_CONF` (= 1 + 99) for every pixel that sees a surface.
* ``masks``: ``-1`` = no surface (empty background), ``0`` = scene structure (table, floor,
  platform: class ``class_names[class_ids[0]]``, "background" for simulated scenes), ``k >= 1``
  = object instance k. ``class_ids`` has one entry per instance id 0..I-1, so
  ``class_names[class_ids[masks]]`` names every pixel with ``masks >= 0``.
* Scale: VGGT predicts in a normalized space, with the first camera as the world frame (not
  metres); :meth:`Views.scaled` applies a known metric scale.

:class:`Views` is a ``flax.struct`` dataclass (a pytree; jit-friendly). Construction does not
validate (it also runs under tracing); call :meth:`Views.validate` on concrete arrays; every
constructor in this module does.
"""
from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.precision import highest_precision

SYNTHETIC_CONF = 100.0
"""Confidence of simulated pixels that see a surface (1 + 99; VGGT's are 1 + exp(x) and its
official VGGT -> 3DGS path keeps depth_conf >= 5)."""

VGGT_CONF_THRESHOLD = 5.0
"""VGGT ``demo_colmap.py``'s default ``--conf_thres_value`` for depth_conf."""

_FORMAT = 1
_REQUIRED = ("images", "K", "T_cw", "depth", "points", "conf")
_OPTIONAL = ("masks", "class_ids")


@struct.dataclass
class Views:
    """Calibrated views (module docstring for fields and conventions)."""

    images: Any
    K: Any
    T_cw: Any
    depth: Any
    points: Any
    conf: Any
    masks: Any = None
    class_ids: Any = None
    class_names: tuple[str, ...] | None = struct.field(pytree_node=False, default=None)

    # ------------------------------------------------------------------ shape helpers
    @property
    def num_views(self) -> int:
        return int(self.images.shape[0])

    @property
    def height(self) -> int:
        return int(self.images.shape[1])

    @property
    def width(self) -> int:
        return int(self.images.shape[2])

    @property
    def valid(self):
        """(V,H,W) bool: pixels with a surface and a usable confidence (``conf > 0 & depth > 0``)."""
        return (self.conf > 0) & (self.depth > 0)

    @property
    def T_wc(self):
        """(V,4,4) camera-to-world transforms (inverse of ``T_cw``)."""
        return invert_rigid(self.T_cw)

    @property
    def camera_centers(self):
        """(V,3) camera centres in the world frame."""
        return self.T_wc[..., :3, 3]

    # ------------------------------------------------------------------ validation
    def validate(self) -> "Views":
        """Checks shapes, dtypes, finiteness and value ranges; returns ``self``.

        Raises:
          ValueError naming the offending field: wrong rank/shape/dtype, non-finite values,
          images outside [0, 1], negative depth or conf, intrinsics that are not
          ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with fx, fy > 0, ``T_cw`` whose last row is
          not (0, 0, 0, 1) or whose rotation is not orthonormal with det +1 (tolerance 1e-4),
          masks < -1, class ids out of range, or ``class_ids`` without ``class_names``.
        """
        images = _concrete("images", self.images)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images: expected shape (V,H,W,3), got {images.shape}")
        V, H, W = images.shape[:3]
        if V < 1 or H < 1 or W < 1:
            raise ValueError(f"images: empty shape {images.shape}")
        _check(images, "images", (V, H, W, 3), np.float32)
        if images.size and (images.min() < 0.0 or images.max() > 1.0):
            raise ValueError(f"images: values must lie in [0, 1], got [{images.min()}, {images.max()}]")
        K = _check(self.K, "K", (V, 3, 3), np.float32)
        if not (np.all(K[:, 2] == np.array([0, 0, 1], np.float32)) and np.all(K[:, 1, 0] == 0)):
            raise ValueError("K: each intrinsic matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        if np.any(K[:, 0, 0] <= 0) or np.any(K[:, 1, 1] <= 0):
            raise ValueError("K: focal lengths fx, fy must be > 0")
        T = _check(self.T_cw, "T_cw", (V, 4, 4), np.float32)
        check_rigid(T, "T_cw")
        depth = _check(self.depth, "depth", (V, H, W), np.float32)
        if np.any(depth < 0):
            raise ValueError("depth: must be >= 0 (0 = no surface)")
        _check(self.points, "points", (V, H, W, 3), np.float32)
        conf = _check(self.conf, "conf", (V, H, W), np.float32)
        if np.any(conf < 0):
            raise ValueError("conf: must be >= 0 (0 = invalid pixel)")
        if self.masks is not None:
            masks = _check(self.masks, "masks", (V, H, W), np.int32)
            if masks.size and masks.min() < -1:
                raise ValueError(f"masks: ids must be >= -1 (-1 = no surface), got {masks.min()}")
        if self.class_ids is not None:
            cid = _concrete("class_ids", self.class_ids)
            if cid.ndim != 1:
                raise ValueError(f"class_ids: expected shape (I,), got {cid.shape}")
            _check(cid, "class_ids", cid.shape, np.int32)
            if self.class_names is None:
                raise ValueError("class_ids: given without class_names")
            if cid.size and (cid.min() < 0 or cid.max() >= len(self.class_names)):
                raise ValueError(f"class_ids: values must index class_names (0..{len(self.class_names) - 1}), "
                                 f"got [{cid.min()}, {cid.max()}]")
            if self.masks is not None:
                m = np.asarray(self.masks)
                if m.size and m.max() >= cid.shape[0]:
                    raise ValueError(f"class_ids: masks use instance id {m.max()} but class_ids has only "
                                     f"{cid.shape[0]} entries")
        if self.class_names is not None:
            if not isinstance(self.class_names, tuple) or not all(isinstance(n, str) for n in self.class_names):
                raise ValueError("class_names: must be a tuple of str")
        return self

    # ------------------------------------------------------------------ conversions
    def numpy(self) -> "Views":
        """Copy with numpy leaves."""
        return jax.tree_util.tree_map(np.asarray, self)

    def jax(self) -> "Views":
        """Copy with jax.Array leaves."""
        return jax.tree_util.tree_map(jnp.asarray, self)

    def select(self, idx) -> "Views":
        """Views ``idx`` (int, slice or index array) as a new :class:`Views` (keeps the view axis)."""
        idx = np.atleast_1d(np.arange(self.num_views)[idx])
        f = {k: np.asarray(getattr(self, k))[idx] for k in _REQUIRED}
        if self.masks is not None:
            f["masks"] = np.asarray(self.masks)[idx]
        return Views(**f, class_ids=self.class_ids, class_names=self.class_names)

    def downsampled(self, factor: int) -> "Views":
        """The views at 1/``factor`` resolution (H // factor, W // factor; a remainder of rows or
        columns at the bottom / right is cropped).

        images: box average of each factor x factor block; depth, points, conf and masks: the
        block's centre sample (pixel factor // 2 in each direction: no averaging across depth
        edges or segment borders, so every point stays on a surface); K: fx, fy, cx, cy / factor
        (pixel centres at j + 0.5 in both grids, so a block's continuous image coordinates map
        exactly; the centre sample sits half an original pixel from the block centre when the
        factor is even). factor 1 returns the views unchanged.
        """
        if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
            raise ValueError(f"factor: expected a positive int, got {factor!r}")
        if factor == 1:
            return self
        f = factor
        h, w = self.height // f, self.width // f
        if h < 1 or w < 1:
            raise ValueError(f"factor {f}: the {self.height} x {self.width} views would have no pixels")
        img = np.asarray(self.images, np.float32)[:, :h * f, :w * f]
        img = img.reshape(img.shape[0], h, f, w, f, img.shape[-1]).mean(axis=(2, 4))
        c = f // 2
        pick = lambda x: None if x is None else np.asarray(x)[:, c:h * f:f, c:w * f:f]  # noqa: E731
        K = np.array(self.K, np.float32, copy=True)
        K[:, :2, :] /= f
        K[:, 2, :] = (0.0, 0.0, 1.0)
        return self.replace(images=img, K=K, depth=pick(self.depth), points=pick(self.points),
                            conf=pick(self.conf), masks=pick(self.masks))

    def scaled(self, s: float) -> "Views":
        """The same views with the world scaled by ``s`` (depth, points and camera translations
        times ``s``), e.g. to bring VGGT's normalized scale to metres."""
        T = np.array(self.T_cw, np.float32, copy=True)
        T[:, :3, 3] *= s
        return self.replace(T_cw=T, depth=np.asarray(self.depth) * np.float32(s),
                            points=np.asarray(self.points) * np.float32(s))

    # ------------------------------------------------------------------ files
    def save_npz(self, path: str | os.PathLike) -> None:
        """Writes the views to ``path`` (``np.savez_compressed``; read back with :func:`load_npz`)."""
        self.validate()
        arrays = {k: np.asarray(getattr(self, k)) for k in _REQUIRED}
        for k in _OPTIONAL:
            if getattr(self, k) is not None:
                arrays[k] = np.asarray(getattr(self, k))
        if self.class_names is not None:
            arrays["class_names"] = np.asarray(self.class_names, dtype=np.str_)
        arrays["views_format"] = np.asarray(_FORMAT, np.int32)
        np.savez_compressed(path, **arrays)


def load_npz(path: str | os.PathLike) -> Views:
    """Reads views written by :meth:`Views.save_npz` (numpy leaves, validated)."""
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        missing = [k for k in _REQUIRED if k not in keys]
        if missing or "views_format" not in keys:
            hint = " (a VGGT result? use load_vggt_npz)" if "extrinsic" in keys else ""
            raise ValueError(f"{os.fspath(path)}: not a Views file{hint}; missing keys "
                             f"{missing or ['views_format']}, present: {sorted(keys)}")
        f = {k: z[k] for k in _REQUIRED}
        for k in _OPTIONAL:
            f[k] = z[k] if k in keys else None
        names = tuple(str(n) for n in z["class_names"]) if "class_names" in keys else None
    return Views(**f, class_names=names).validate()


# ----------------------------------------------------------------------------- geometry


def _xp(*arrays):
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


@highest_precision
def invert_rigid(T):
    """Inverse of rigid transforms (..., 4, 4) (numpy or jax, matching the input)."""
    xp = _xp(T)
    R, t = T[..., :3, :3], T[..., :3, 3]
    Rt = xp.swapaxes(R, -1, -2)
    top = xp.concatenate([Rt, -(Rt @ t[..., None])], axis=-1)
    bottom = xp.broadcast_to(xp.asarray([0, 0, 0, 1], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], axis=-2)


def check_rigid(T, name: str = "T_cw", tol: float = 1e-4) -> None:
    """Raises ValueError naming ``name`` unless every (4, 4) in ``T`` is a proper rigid transform."""
    T = np.asarray(T, np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected (..., 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: non-finite values")
    if np.max(np.abs(T[..., 3, :] - np.array([0, 0, 0, 1.0]))) > tol:
        raise ValueError(f"{name}: last row must be (0, 0, 0, 1)")
    R = T[..., :3, :3]
    err = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)))
    if err > tol or np.any(np.linalg.det(R) < 0):
        raise ValueError(f"{name}: rotation is not orthonormal with det +1 (max |R^T R - I| = {err:.2g}); "
                         "expected a rigid OpenCV world-to-camera transform")


def pixel_grid(height: int, width: int, xp=np):
    """(H, W, 2) pixel-centre coordinates (u, v) = (j + 0.5, i + 0.5), float32."""
    v, u = xp.meshgrid(xp.arange(height, dtype=xp.float32) + 0.5,
                       xp.arange(width, dtype=xp.float32) + 0.5, indexing="ij")
    return xp.stack([u, v], axis=-1)


@highest_precision
def unproject(depth, K, T_cw):
    """World points of z-depth maps (pixel centres at + 0.5; module docstring).

    Args:
      depth: (..., H, W) z-depth along the optical axis (0 gives the camera centre).
      K: (..., 3, 3) intrinsics (zero skew assumed).
      T_cw: (..., 4, 4) world-to-camera transforms (or (..., 3, 4)).
    Returns:
      (..., H, W, 3) world points, float32; numpy for numpy inputs, jax for any jax input
      (jit/vmap-able).
    """
    xp = _xp(depth, K, T_cw)
    depth = xp.asarray(depth, xp.float32)
    K = xp.asarray(K, xp.float32)
    T = xp.asarray(T_cw, xp.float32)
    H, W = depth.shape[-2:]
    uv = pixel_grid(H, W, xp)
    fx, fy = K[..., 0, 0, None, None], K[..., 1, 1, None, None]
    cx, cy = K[..., 0, 2, None, None], K[..., 1, 2, None, None]
    x = (uv[..., 0] - cx) / fx * depth
    y = (uv[..., 1] - cy) / fy * depth
    X_c = xp.stack([x, y, depth], axis=-1)
    R, t = T[..., :3, :3], T[..., :3, 3]
    # X_w = R^T (X_c - t)
    diff = X_c - t[..., None, None, :]
    return xp.einsum("...ji,...hwj->...hwi", R, diff).astype(xp.float32)


@highest_precision
def project(points, K, T_cw):
    """Pixel coordinates of world points (inverse of :func:`unproject`).

    Args:
      points: (..., N, 3) world points (leading axes broadcast against the cameras').
      K: (..., 3, 3) intrinsics.
      T_cw: (..., 4, 4) world-to-camera transforms.
    Returns:
      (uv (..., N, 2), z (..., N)): continuous pixel coordinates (pixel (i, j) covers
      [j, j+1) x [i, i+1)) and camera-frame z-depth (<= 0: behind the camera).
    """
    xp = _xp(points, K, T_cw)
    P = xp.asarray(points, xp.float32)
    K = xp.asarray(K, xp.float32)
    T = xp.asarray(T_cw, xp.float32)
    X_c = xp.einsum("...ij,...nj->...ni", T[..., :3, :3], P) + T[..., None, :3, 3]
    z = X_c[..., 2]
    zs = xp.where(xp.abs(z) > 1e-12, z, 1e-12)
    u = K[..., None, 0, 0] * X_c[..., 0] / zs + K[..., None, 0, 1] * X_c[..., 1] / zs + K[..., None, 0, 2]
    v = K[..., None, 1, 1] * X_c[..., 1] / zs + K[..., None, 1, 2]
    return xp.stack([u, v], axis=-1), z


PER_VIEW_FIELDS = ("images", "K", "T_cw", "depth", "points", "conf", "masks")
"""Fields of :class:`Views` with a leading view axis."""


def concat_views(*parts: "Views") -> "Views":
    """One Views of the views of ``parts`` in order (same image size and world frame; masks on
    all or none, one instance table: ``class_ids`` / ``class_names`` of the first part, which
    the others must share)."""
    if not parts:
        raise ValueError("concat_views: nothing to concatenate")
    a = parts[0]
    for i, b in enumerate(parts[1:], 1):
        if (b.height, b.width) != (a.height, a.width):
            raise ValueError(f"concat_views: part {i} is {b.width}x{b.height}, part 0 {a.width}x{a.height}")
        if (b.masks is None) != (a.masks is None):
            raise ValueError(f"concat_views: part {i} {'has no' if b.masks is None else 'has'} masks, part 0 "
                             f"{'has no' if a.masks is None else 'has'}")
        if a.class_ids is not None and (b.class_ids is None or not np.array_equal(np.asarray(a.class_ids),
                                                                                    np.asarray(b.class_ids))):
            raise ValueError(f"concat_views: part {i} has another instance table (class_ids)")
    out = {}
    for name in PER_VIEW_FIELDS:
        vals = [getattr(p, name) for p in parts]
        out[name] = None if vals[0] is None else np.concatenate([np.asarray(v) for v in vals], axis=0)
    return Views(class_ids=a.class_ids, class_names=a.class_names, **out)


def select_views(views: "Views", index) -> "Views":
    """The views ``index`` (an int, a slice or an index array) of ``views`` as a Views."""
    idx = np.atleast_1d(np.arange(views.num_views)[index])
    return views.replace(**{name: (None if getattr(views, name) is None else np.asarray(getattr(views, name))[idx])
                            for name in PER_VIEW_FIELDS})


def coverage(target: "Views", sources: "Views", rel_tol: float = 0.02, abs_tol: float = 0.01) -> np.ndarray:
    """Which pixels of the ``target`` views show a surface point that some ``sources`` view saw.

    A target pixel with depth d > 0 unprojects to a world point X (its ``points``, or from
    ``depth``); X is *seen* by source view i if it projects inside that image in front of the
    camera and the source depth at that pixel (nearest pixel) agrees with X's z within
    ``rel_tol * z + abs_tol`` metres (so a point hidden behind a nearer surface is not seen).
    Pixels without depth are not covered. This is the mask of the masked held-out metrics
    (few-view benchmarks evaluate novel views on the region the input views observed: what no
    input view saw cannot be reconstructed, only hallucinated).

    Args:
      target: Views with depth (Vt, H, W) and K, T_cw.
      sources: Views with depth (Vs, Hs, Ws) and K, T_cw.
    Returns:
      (Vt, H, W) bool numpy array.
    """
    for name, v in (("target", target), ("sources", sources)):
        if getattr(v, "depth", None) is None:
            raise ValueError(f"coverage: {name}.depth is missing (needed to test visibility)")
    depth_t = np.asarray(target.depth, np.float32)
    pts = np.asarray(target.points if target.points is not None else unproject(depth_t, target.K, target.T_cw),
                     np.float32)
    Vt, H, W = depth_t.shape
    flat = pts.reshape(Vt * H * W, 3)
    ds = np.asarray(sources.depth, np.float32)
    Hs, Ws = ds.shape[1:]
    seen = np.zeros(Vt * H * W, bool)
    for i in range(ds.shape[0]):   # a handful of source views
        uv, z = project(flat, np.asarray(sources.K[i]), np.asarray(sources.T_cw[i]))
        u = np.floor(uv[:, 0]).astype(np.int64)
        v = np.floor(uv[:, 1]).astype(np.int64)
        inside = (z > 0) & (u >= 0) & (u < Ws) & (v >= 0) & (v < Hs)
        d = np.zeros_like(z)
        d[inside] = ds[i][v[inside], u[inside]]
        seen |= inside & (d > 0) & (np.abs(d - z) <= rel_tol * z + abs_tol)
    return (seen.reshape(Vt, H, W) & (depth_t > 0))


def intrinsics_from_fov(fovy_deg: float, width: int, height: int, fovx_deg: float | None = None) -> np.ndarray:
    """(3, 3) float32 intrinsics with the principal point at the image centre.

    ``fy = (H/2) / tan(fovy/2)``; ``fx = fy`` (square pixels, MuJoCo's cameras) unless
    ``fovx_deg`` is given (``fx = (W/2) / tan(fovx/2)``, as VGGT's pose encoding).
    """
    fy = 0.5 * height / np.tan(np.radians(fovy_deg) / 2)
    fx = fy if fovx_deg is None else 0.5 * width / np.tan(np.radians(fovx_deg) / 2)
    return np.array([[fx, 0, width / 2], [0, fy, height / 2], [0, 0, 1]], np.float32)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) float64 OpenCV world-to-camera transform of a camera at ``eye`` looking at
    ``target``, image "up" (-y) as close to ``up`` as possible (for a view straight along
    ``up`` the image x axis is world +x)."""
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z = z / n
    up = np.asarray(up, np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking along +-up: pick image x = world x (or y)
        ref = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
        x = ref - z * np.dot(ref, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R_wc = np.stack([x, y, z], axis=1)  # columns: camera axes in the world
    T = np.eye(4)
    T[:3, :3] = R_wc.T
    T[:3, 3] = -R_wc.T @ eye
    return T


# ----------------------------------------------------------------------------- VGGT


VGGT_REQUIRED = ("images", "extrinsic", "intrinsic", "depth", "depth_conf")
VGGT_OPTIONAL = ("world_points", "world_points_conf")


def load_vggt_npz(path: str | os.PathLike, conf_threshold: float = VGGT_CONF_THRESHOLD,
                  points_from: str = "depth") -> Views:
    """Reads an .npz of a VGGT run (the prediction dict saved with VGGT's key names) into Views.

    Expected keys (a leading batch axis of size 1 is dropped):
      ``images`` (S,3,H,W) (VGGT's layout) or (S,H,W,3), float in [0, 1] or uint8;
      ``extrinsic`` (S,3,4) (or (S,4,4)) OpenCV camera-from-world; ``intrinsic`` (S,3,3);
      ``depth`` (S,H,W,1) or (S,H,W); ``depth_conf`` (S,H,W); optional ``world_points``
      (S,H,W,3) and ``world_points_conf`` (S,H,W).

    Args:
      path: the .npz file.
      conf_threshold: pixels whose confidence (of the branch chosen by ``points_from``) is
        below it, or whose depth is not positive and finite, become invalid (depth 0, conf 0,
        points = camera centre). Default 5.0 = VGGT's ``demo_colmap.py``; 0 keeps all pixels.
      points_from: ``"depth"`` (default): points are ``unproject(depth, K, T_cw)`` and conf is
        ``depth_conf``; VGGT's README notes points from depth + cameras are usually more
        accurate than its point-map branch. ``"world_points"``: points from VGGT's point-map
        head and conf = ``world_points_conf`` (both keys required); depth stays VGGT's depth.
    Rotations of ``extrinsic`` off orthonormal by 1e-5..1e-2 (e.g. saved in half precision) are
    projected onto the nearest rotation (translations kept); worse ones raise ValueError.
    Returns:
      validated numpy :class:`Views` (no masks). Scale is VGGT's normalized scale, world =
      first camera (see :meth:`Views.scaled`).
    Raises:
      ValueError listing missing and present keys, or naming a key with a wrong shape.
    """
    if points_from not in ("depth", "world_points"):
        raise ValueError(f"points_from must be 'depth' or 'world_points', got {points_from!r}")
    with np.load(path, allow_pickle=False) as z:
        present = sorted(z.files)
        need = VGGT_REQUIRED + (VGGT_OPTIONAL if points_from == "world_points" else ())
        missing = [k for k in need if k not in present]
        if missing:
            raise ValueError(f"{os.fspath(path)}: missing VGGT keys {missing} (points_from={points_from!r}); "
                             f"present: {present}; required: {list(need)}")
        arr = {k: np.asarray(z[k]) for k in need}

    ext = arr["extrinsic"]
    if ext.ndim == 4 and ext.shape[0] == 1:  # saved with the batch axis
        arr = {k: (v[0] if v.ndim >= 1 and v.shape[0] == 1 else v) for k, v in arr.items()}
        ext = arr["extrinsic"]
    if ext.ndim != 3 or ext.shape[1:] not in ((3, 4), (4, 4)):
        raise ValueError(f"extrinsic: expected (S,3,4) or (S,4,4), got {ext.shape}")
    S = ext.shape[0]
    T = np.tile(np.eye(4, dtype=np.float64), (S, 1, 1))
    T[:, :3, :] = ext[:, :3, :].astype(np.float64)

    images = arr["images"]
    if images.ndim != 4 or images.shape[0] != S:
        raise ValueError(f"images: expected (S,3,H,W) or (S,H,W,3) with S={S}, got {images.shape}")
    if images.shape[1] == 3 and images.shape[-1] != 3:
        images = np.transpose(images, (0, 2, 3, 1))
    elif images.shape[-1] != 3:
        raise ValueError(f"images: expected (S,3,H,W) or (S,H,W,3), got {images.shape}")
    if images.dtype == np.uint8:
        images = images.astype(np.float32) / 255.0
    images = np.clip(np.nan_to_num(images.astype(np.float32)), 0.0, 1.0)
    H, W = images.shape[1:3]

    depth = arr["depth"]
    if depth.ndim == 4 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.shape != (S, H, W):
        raise ValueError(f"depth: expected (S,H,W,1) or (S,H,W) = {(S, H, W)}, got {arr['depth'].shape}")
    K = arr["intrinsic"]
    if K.shape != (S, 3, 3):
        raise ValueError(f"intrinsic: expected {(S, 3, 3)}, got {K.shape}")
    K = K.astype(np.float32)

    if points_from == "depth":
        conf = arr["depth_conf"]
    else:
        conf = arr["world_points_conf"]
    name = "depth_conf" if points_from == "depth" else "world_points_conf"
    if conf.ndim == 4 and conf.shape[-1] == 1:
        conf = conf[..., 0]
    if conf.shape != (S, H, W):
        raise ValueError(f"{name}: expected {(S, H, W)}, got {conf.shape}")
    depth = depth.astype(np.float32)
    conf = conf.astype(np.float32)
    valid = np.isfinite(depth) & (depth > 0) & np.isfinite(conf) & (conf >= conf_threshold)
    if points_from == "world_points":
        wp = arr["world_points"]
        if wp.shape != (S, H, W, 3):
            raise ValueError(f"world_points: expected {(S, H, W, 3)}, got {wp.shape}")
        valid &= np.all(np.isfinite(wp), axis=-1)
    depth = np.where(valid, depth, 0.0).astype(np.float32)
    conf = np.where(valid, np.maximum(conf, 0.0), 0.0).astype(np.float32)
    T = _nearest_rigid(T, "extrinsic")
    T32 = T.astype(np.float32)
    points = unproject(depth, K, T32)
    if points_from == "world_points":
        points = np.where(valid[..., None], arr["world_points"].astype(np.float32), points)
    return Views(images=images, K=K, T_cw=T32, depth=depth, points=points.astype(np.float32),
                 conf=conf).validate()


# ----------------------------------------------------------------------------- internals


def _nearest_rigid(T: np.ndarray, name: str, tol: float = 1e-2) -> np.ndarray:
    """Projects the rotations of (S,4,4) ``T`` onto the nearest rotations (SVD) when they are
    within ``tol`` of orthonormal (half-precision saves); ValueError naming ``name`` otherwise."""
    R = T[:, :3, :3]
    err = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)))
    if not np.isfinite(err) or err > tol or np.any(np.linalg.det(R) <= 0):
        raise ValueError(f"{name}: rotations are not rigid (max |R^T R - I| = {err:.2g}, "
                         f"min det = {np.min(np.linalg.det(R)):.3g}); expected OpenCV camera-from-world")
    if err <= 1e-5:
        return T
    U, _, Vt = np.linalg.svd(R)
    out = T.copy()
    out[:, :3, :3] = U @ Vt
    return out


def _concrete(name: str, x) -> np.ndarray:
    if x is None:
        raise ValueError(f"{name}: missing")
    try:
        return np.asarray(x)
    except jax.errors.TracerArrayConversionError:
        raise ValueError(f"{name}: validate() needs concrete arrays, not traced values") from None


def _check(x, name: str, shape: tuple, dtype) -> np.ndarray:
    a = _concrete(name, x)
    if a.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {a.shape}")
    if a.dtype != dtype:
        raise ValueError(f"{name}: expected dtype {np.dtype(dtype).name}, got {a.dtype}")
    if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite values ({int(np.sum(~np.isfinite(a)))} entries)")
    return a
