"""The :class:`Views` container (fields and conventions: the package docstring), its .npz file
format, and selecting / concatenating views."""
from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.views.rigid import check_rigid, invert_rigid


SYNTHETIC_CONF = 100.0
"""Confidence of simulated pixels that see a surface (1 + 99; VGGT's are 1 + exp(x) and its
official VGGT -> 3DGS path keeps depth_conf >= 5)."""

_FORMAT = 1
_REQUIRED = ("images", "K", "T_cw", "depth", "points", "conf")
_OPTIONAL = ("masks", "class_ids")


@struct.dataclass
class Views:
    """Calibrated views (the package docstring of jaxemg.views for fields and conventions)."""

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
