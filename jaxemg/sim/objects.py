"""Object descriptions: :class:`ObjectModel`, a class name plus :class:`Part` geoms (with an
optional :class:`Texture`), and their bounds.

The descriptions are pure data (no ``MjSpec``): :mod:`jaxemg.sim.object_builders` draws them at
random, :func:`jaxemg.sim.mjspec_objects.add_object` turns one into geoms of an ``MjSpec`` body.

Object frame: origin at the centre of the footprint on the supporting surface, z up; every
object rests on z = 0 (its lowest point is at z = 0). Sizes in metres, quaternions wxyz,
colours RGBA in [0, 1]. MuJoCo geom ``size`` conventions: box = half-extents, sphere = (r,),
capsule/cylinder = (r, half-length) along the part's local z, ellipsoid = radii.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from jaxemg.sim.geometry_np import quat_to_rot


@dataclasses.dataclass(frozen=True)
class Texture:
    """A 2D texture for a part.

    Attributes:
      builtin: ``"checker"``, ``"gradient"`` or ``"flat"`` (MuJoCo's procedural textures),
        or ``"data"`` for the explicit ``image``.
      rgb1: first colour (RGB in [0, 1]).
      rgb2: second colour (RGB in [0, 1]).
      size: texture width = height in texels (procedural textures).
      repeat: material ``texrepeat`` (how often the texture tiles over a face).
      image: (h, w, 3) uint8 texels for ``builtin="data"``, else None.
    """

    builtin: str
    rgb1: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rgb2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    size: int = 64
    repeat: tuple[float, float] = (1.0, 1.0)
    image: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class Part:
    """One geom of an object, in the object frame.

    Attributes:
      type: ``"box"``, ``"sphere"``, ``"capsule"``, ``"cylinder"``, ``"ellipsoid"`` or ``"mesh"``.
      size: MuJoCo geom size (module docstring); unused for meshes.
      pos: (3,) part origin in the object frame, metres.
      quat: (4,) part orientation wxyz (local-to-object).
      rgba: colour.
      vertices: (n, 3) mesh vertices in the part frame (``type="mesh"`` only), metres.
      faces: (m, 3) int triangle indices, counter-clockwise seen from outside.
      texture: optional :class:`Texture` (the geom then gets a material using it).
    """

    type: str
    size: tuple[float, ...] = (0.0, 0.0, 0.0)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    texture: Texture | None = None

    def rotation(self) -> np.ndarray:
        """(3, 3) part-to-object rotation."""
        return quat_to_rot(self.quat)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo (3,), hi (3,)) of the part in the object frame (conservative
        for rotated ellipsoids)."""
        R, p = self.rotation(), np.asarray(self.pos, np.float64)
        s = np.asarray(self.size, np.float64)
        if self.type == "mesh":
            v = np.asarray(self.vertices, np.float64) @ R.T + p
            return v.min(0), v.max(0)
        if self.type == "box":
            half = np.abs(R) @ s[:3]
        elif self.type == "sphere":
            half = np.full(3, s[0])
        elif self.type == "ellipsoid":
            half = np.abs(R) @ s[:3]
        elif self.type == "capsule":
            half = np.abs(R[:, 2]) * s[1] + s[0]
        elif self.type == "cylinder":
            a = R[:, 2]
            half = np.abs(a) * s[1] + s[0] * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        else:
            raise ValueError(f"unknown part type {self.type!r}")
        return p - half, p + half


@dataclasses.dataclass(frozen=True)
class ObjectModel:
    """A procedurally generated object.

    Attributes:
      class_name: one of :data:`jaxemg.sim.object_classes.CLASS_NAMES`.
      parts: the geoms; ``parts[0]`` is the main body (its colour is :attr:`main_rgba`, and its
        centre lies inside the object, which tests use as an anchor point).
      secondary_rgba: a second characteristic colour (cap, cover pattern, ...), used for the
        photo display's picture.
    """

    class_name: str
    parts: tuple[Part, ...]
    secondary_rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)

    @property
    def main_rgba(self) -> tuple[float, float, float, float]:
        return self.parts[0].rgba

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) axis-aligned bounds of all parts in the object frame, metres."""
        b = [p.bounds() for p in self.parts]
        return np.min([x[0] for x in b], 0), np.max([x[1] for x in b], 0)

    @property
    def half_size(self) -> np.ndarray:
        """(3,) half-extents of the bounds, metres."""
        lo, hi = self.bounds()
        return 0.5 * (hi - lo)

    @property
    def center(self) -> np.ndarray:
        """(3,) centre of the bounds in the object frame, metres."""
        lo, hi = self.bounds()
        return 0.5 * (hi + lo)

    @property
    def height(self) -> float:
        return float(self.bounds()[1][2])

    @property
    def footprint_radius(self) -> float:
        """Radius about the object origin (z axis) that contains every part for any yaw, metres."""
        r = 0.0
        for part in self.parts:
            lo, hi = part.bounds()
            corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
            r = max(r, float(np.max(np.linalg.norm(corners, axis=1))))
        return r
