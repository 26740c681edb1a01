"""Household-like objects made of MuJoCo primitives and procedural meshes.

Each builder (``banana``, ``bottle``, ``bowl``, ``basket``, ``book``, ``plush_toy``, ``cube``,
``cylinder``, ``mug``) takes a ``numpy.random.Generator`` and returns an :class:`ObjectModel`:
a class name plus a tuple of :class:`Part` (geom descriptions: type, size, pose, colour,
optional procedural mesh or texture), with sizes and colours drawn from realistic ranges.
Builders are pure data (no ``MjSpec``); :func:`add_object` turns a model into geoms of an
``MjSpec`` body (meshes, textures and materials named with a unique prefix).

Object frame: origin at the centre of the footprint on the supporting surface, z up; every
object rests on z = 0 (its lowest point is at z = 0). Sizes in metres, quaternions wxyz,
colours RGBA in [0, 1]. MuJoCo geom ``size`` conventions: box = half-extents, sphere = (r,),
capsule/cylinder = (r, half-length) along the part's local z, ellipsoid = radii.

Class vocabulary: :data:`CLASS_NAMES` (index 0 ``"background"`` = tables, floor, platform;
``"photo"`` = the flat photo display of :mod:`jaxemg.sim.scenes`). The class index of a name
is its position in that tuple.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import mujoco
import numpy as np

TARGET_CLASSES: tuple[str, ...] = ("banana", "bottle", "bowl", "basket", "book", "plush_toy")
DISTRACTOR_CLASSES: tuple[str, ...] = ("cube", "cylinder", "mug")
CLASS_NAMES: tuple[str, ...] = ("background",) + TARGET_CLASSES + DISTRACTOR_CLASSES + ("photo",)


def class_index(name: str) -> int:
    """Index of ``name`` in :data:`CLASS_NAMES` (ValueError naming the known classes otherwise)."""
    try:
        return CLASS_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown class {name!r}; known: {', '.join(CLASS_NAMES)}") from None


# ----------------------------------------------------------------------------- data types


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
        return quat_to_mat(self.quat)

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
      class_name: one of :data:`CLASS_NAMES`.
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


# ----------------------------------------------------------------------------- geometry helpers


def quat_to_mat(quat) -> np.ndarray:
    """wxyz quaternion -> (3, 3) rotation matrix (float64)."""
    R = np.zeros(9)
    q = np.asarray(quat, np.float64)
    mujoco.mju_quat2Mat(R, q / np.linalg.norm(q))
    return R.reshape(3, 3)


def mat_to_quat(R) -> tuple[float, float, float, float]:
    """(3, 3) rotation matrix -> wxyz quaternion."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, np.float64).reshape(9))
    return tuple(float(x) for x in q)


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """Rotation about z by ``yaw`` radians, wxyz."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _z_to(direction) -> tuple[float, float, float, float]:
    """Quaternion rotating the local z axis onto ``direction``."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    q = np.zeros(4)
    mujoco.mju_quatZ2Vec(q, d)
    return tuple(float(x) for x in q)


def _segment(kind: str, p0, p1, radius: float, rgba) -> Part:
    """Capsule or cylinder from ``p0`` to ``p1`` (object frame)."""
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    return Part(kind, (radius, 0.5 * float(np.linalg.norm(p1 - p0)), 0.0),
                tuple(0.5 * (p0 + p1)), _z_to(p1 - p0), rgba)


def jitter(rng: np.random.Generator, rgb, amount: float = 0.06) -> tuple[float, float, float, float]:
    """Opaque RGBA: ``rgb`` plus uniform noise in [-amount, amount] per channel, clipped to [0, 1]."""
    c = np.clip(np.asarray(rgb, np.float64) + rng.uniform(-amount, amount, 3), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def _pick(rng: np.random.Generator, palette) -> tuple[float, float, float]:
    return palette[int(rng.integers(len(palette)))]


def revolved_shell(outer: np.ndarray, inner: np.ndarray, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of a thin solid of revolution about z (e.g. a bowl wall).

    Args:
      outer: (n, 2) profile (r, z) of the outer surface from the axis (r = 0) out to the rim.
      inner: (k, 2) profile of the inner surface from the rim back to the axis (r = 0).
      segments: number of angular segments.
    Returns:
      (vertices (N, 3), faces (M, 3) int32). Profile points with r = 0 become single pole
      vertices; the profile is traversed outer then inner, so faces wind outward.
    """
    profile = np.concatenate([np.asarray(outer, np.float64), np.asarray(inner, np.float64)])
    if profile[0, 0] != 0.0 or profile[-1, 0] != 0.0:
        raise ValueError("the profile must start and end on the axis (r = 0)")
    ang = 2 * np.pi * np.arange(segments) / segments
    verts, rings = [], []
    for r, z in profile:
        if r == 0.0:
            rings.append([len(verts)])
            verts.append((0.0, 0.0, z))
        else:
            rings.append(list(range(len(verts), len(verts) + segments)))
            verts.extend((r * math.cos(a), r * math.sin(a), z) for a in ang)
    faces = []
    for a, b in zip(rings[:-1], rings[1:]):
        for j in range(segments):
            jn = (j + 1) % segments
            if len(a) == 1 and len(b) == 1:
                continue
            if len(a) == 1:
                faces.append((a[0], b[jn], b[j]))
            elif len(b) == 1:
                faces.append((a[j], a[jn], b[0]))
            else:
                faces.append((a[j], a[jn], b[jn]))
                faces.append((a[j], b[jn], b[j]))
    return np.asarray(verts, np.float64), np.asarray(faces, np.int32)


# ----------------------------------------------------------------------------- builders

_PLASTIC = ((0.1, 0.45, 0.2), (0.15, 0.3, 0.75), (0.85, 0.85, 0.88), (0.55, 0.3, 0.12),
            (0.8, 0.15, 0.15), (0.2, 0.6, 0.7))
_CERAMIC = ((0.92, 0.92, 0.9), (0.85, 0.3, 0.25), (0.25, 0.45, 0.7), (0.35, 0.6, 0.4),
            (0.95, 0.8, 0.35), (0.3, 0.3, 0.33))
_WICKER = ((0.62, 0.45, 0.25), (0.5, 0.35, 0.18), (0.75, 0.6, 0.4))
_COVERS = ((0.7, 0.1, 0.12), (0.1, 0.2, 0.55), (0.1, 0.45, 0.25), (0.9, 0.65, 0.1),
           (0.25, 0.25, 0.28), (0.55, 0.2, 0.55), (0.9, 0.9, 0.85))
_FUR = ((0.55, 0.38, 0.22), (0.92, 0.7, 0.75), (0.9, 0.9, 0.88), (0.55, 0.55, 0.58),
        (0.95, 0.8, 0.45), (0.3, 0.5, 0.8))
_TOY = ((0.85, 0.15, 0.15), (0.15, 0.35, 0.8), (0.15, 0.65, 0.25), (0.95, 0.75, 0.1),
        (0.6, 0.3, 0.7), (0.95, 0.5, 0.15))


def banana(rng: np.random.Generator) -> ObjectModel:
    """Curved chain of capsules lying on its side (arc in the horizontal plane), yellow with
    brown tips; length 0.16-0.22 m along the arc, radius 15-20 mm, tapered ends."""
    length = rng.uniform(0.16, 0.22)
    radius = rng.uniform(0.015, 0.02)
    bend = rng.uniform(0.12, 0.18)  # radius of curvature
    n = 7
    theta = length / bend
    angles = np.linspace(-theta / 2, theta / 2, n + 1)
    pts = np.stack([bend * np.sin(angles), bend * (1 - np.cos(angles)), np.zeros_like(angles)], 1)
    pts[:, 1] -= 0.5 * (pts[:, 1].max() + pts[:, 1].min())
    rgba = jitter(rng, (0.95, 0.8, 0.2), 0.05)
    taper = np.array([0.55, 0.8, 0.95, 1.0, 1.0, 0.95, 0.8, 0.55])
    parts, mid = [], n // 2
    order = [mid] + [i for i in range(n) if i != mid]
    for i in order:
        r = radius * 0.5 * (taper[i] + taper[i + 1])
        p0, p1 = pts[i].copy(), pts[i + 1].copy()
        p0[2] = p1[2] = radius  # resting on z = 0
        parts.append(_segment("capsule", p0, p1, r, rgba))
    tip = jitter(rng, (0.35, 0.25, 0.1), 0.04)
    for end, prev in ((pts[0], pts[1]), (pts[-1], pts[-2])):
        d = (end - prev) / np.linalg.norm(end - prev)
        c = end + d * 0.004
        parts.append(Part("sphere", (0.35 * radius,), (c[0], c[1], radius), rgba=tip))
    return ObjectModel("banana", tuple(parts), secondary_rgba=tip)


def bottle(rng: np.random.Generator) -> ObjectModel:
    """Cylinder body, rounded shoulder, narrower neck and a cap; 0.18-0.30 m tall, body radius
    30-42 mm."""
    r = rng.uniform(0.03, 0.042)
    h_body = rng.uniform(0.11, 0.19)
    r_neck = rng.uniform(0.011, 0.015)
    h_neck = rng.uniform(0.03, 0.06)
    h_sh = rng.uniform(0.025, 0.04)
    h_cap = rng.uniform(0.014, 0.022)
    body = jitter(rng, _pick(rng, _PLASTIC))
    cap = jitter(rng, _pick(rng, _TOY))
    z_neck = h_body + 0.6 * h_sh
    parts = (
        Part("cylinder", (r, h_body / 2, 0), (0, 0, h_body / 2), rgba=body),
        Part("ellipsoid", (r, r, h_sh), (0, 0, h_body), rgba=body),
        Part("cylinder", (r_neck, h_neck / 2, 0), (0, 0, z_neck + h_neck / 2), rgba=body),
        Part("cylinder", (r_neck + 0.002, h_cap / 2, 0), (0, 0, z_neck + h_neck + h_cap / 2), rgba=cap),
    )
    return ObjectModel("bottle", parts, secondary_rgba=cap)


def bowl(rng: np.random.Generator) -> ObjectModel:
    """Concave bowl: a procedural mesh of revolution (wall 4-6 mm) with a foot ring; radius
    60-95 mm, 45-75 mm tall."""
    R = rng.uniform(0.06, 0.095)
    h = rng.uniform(0.045, 0.075)
    t = rng.uniform(0.004, 0.006)
    foot = 0.45 * R
    k = 10
    s = np.linspace(0.0, 1.0, k)
    # outer wall: flat foot of radius `foot` at z = 0, then a quarter-ellipse up to the rim
    outer = [(0.0, 0.0), (foot, 0.0)] + [
        (foot + (R - foot) * math.sin(0.5 * math.pi * u), h * (1 - math.cos(0.5 * math.pi * u)))
        for u in s[1:]]
    Ri, fi = R - t, 0.9 * foot
    # inner wall: from the inner rim edge down to a flat inner bottom at z = t
    inner = [(fi + (Ri - fi) * math.sin(0.5 * math.pi * u), t + (h - t) * (1 - math.cos(0.5 * math.pi * u)))
             for u in s[::-1]] + [(0.0, t)]
    v, f = revolved_shell(np.asarray(outer), np.asarray(inner), segments=32)
    rgba = jitter(rng, _pick(rng, _CERAMIC), 0.04)
    rim = jitter(rng, _pick(rng, _CERAMIC), 0.04)
    return ObjectModel("bowl", (Part("mesh", rgba=rgba, vertices=v, faces=f),), secondary_rgba=rim)


def basket(rng: np.random.Generator) -> ObjectModel:
    """Open box of thin walls (6-8 mm) with a woven (checker) texture; 0.22-0.34 x 0.16-0.24 m,
    0.09-0.15 m tall."""
    hx, hy = rng.uniform(0.11, 0.17), rng.uniform(0.08, 0.12)
    h = rng.uniform(0.09, 0.15)
    t = rng.uniform(0.006, 0.008)
    c1 = jitter(rng, _pick(rng, _WICKER), 0.04)
    c2 = tuple(float(x) for x in np.clip(np.asarray(c1[:3]) * 0.7, 0, 1))
    tex = Texture("checker", c1[:3], c2, size=32, repeat=(6.0, 6.0))
    parts = (
        Part("box", (hx, hy, t / 2), (0, 0, t / 2), rgba=c1, texture=tex),
        Part("box", (t / 2, hy, h / 2), (hx - t / 2, 0, h / 2), rgba=c1, texture=tex),
        Part("box", (t / 2, hy, h / 2), (-hx + t / 2, 0, h / 2), rgba=c1, texture=tex),
        Part("box", (hx - t, t / 2, h / 2), (0, hy - t / 2, h / 2), rgba=c1, texture=tex),
        Part("box", (hx - t, t / 2, h / 2), (0, -hy + t / 2, h / 2), rgba=c1, texture=tex),
    )
    return ObjectModel("basket", parts, secondary_rgba=c2 + (1.0,))


def book(rng: np.random.Generator) -> ObjectModel:
    """Flat box: cream page block between two textured covers (two colours, checker or
    gradient pattern); 0.15-0.25 x 0.11-0.18 m, 15-45 mm thick."""
    hx, hy = rng.uniform(0.075, 0.125), rng.uniform(0.055, 0.09)
    th = rng.uniform(0.015, 0.045)
    ct = 0.0025
    c1 = jitter(rng, _pick(rng, _COVERS), 0.05)
    c2 = jitter(rng, _pick(rng, _COVERS), 0.05)
    pattern = "checker" if rng.uniform() < 0.5 else "gradient"
    tex = Texture(pattern, c1[:3], c2[:3], size=64, repeat=(2.0, 2.0) if pattern == "checker" else (1.0, 1.0))
    pages = jitter(rng, (0.93, 0.9, 0.8), 0.03)
    parts = (
        Part("box", (hx, hy, ct / 2), (0, 0, th - ct / 2), rgba=c1, texture=tex),  # top cover
        Part("box", (hx - 0.003, hy - 0.003, th / 2 - ct), (0.003, 0, th / 2), rgba=pages),
        Part("box", (hx, hy, ct / 2), (0, 0, ct / 2), rgba=c1, texture=tex),
        Part("box", (ct / 2, hy, th / 2), (-hx + ct / 2, 0, th / 2), rgba=c1),  # spine
    )
    return ObjectModel("book", parts, secondary_rgba=c2)


def plush_toy(rng: np.random.Generator) -> ObjectModel:
    """Sitting plush toy of spheres: body, head, two ears, muzzle, eyes and feet; 0.14-0.22 m
    tall."""
    rb = rng.uniform(0.045, 0.065)
    rh = rng.uniform(0.75, 0.9) * rb
    re = rng.uniform(0.25, 0.35) * rh
    fur = jitter(rng, _pick(rng, _FUR), 0.05)
    light = tuple(float(x) for x in np.clip(np.asarray(fur[:3]) * 0.5 + 0.5, 0, 1)) + (1.0,)
    body_z = rb * 0.95
    head_z = body_z + rb * 0.8 + rh * 0.75
    parts = [
        Part("ellipsoid", (rb, rb * 0.9, rb * 0.95), (0, 0, body_z), rgba=fur),
        Part("sphere", (rh,), (0, 0, head_z), rgba=fur),
    ]
    for s in (-1, 1):
        ang = math.radians(40)
        parts.append(Part("sphere", (re,), (0, s * rh * math.sin(ang), head_z + rh * math.cos(ang)), rgba=fur))
        parts.append(Part("sphere", (0.09 * rh,), (rh * 0.88, s * 0.35 * rh, head_z + 0.25 * rh),
                          rgba=(0.05, 0.05, 0.05, 1.0)))
        parts.append(Part("ellipsoid", (rb * 0.35, rb * 0.28, rb * 0.22), (rb * 0.55, s * rb * 0.55, rb * 0.22),
                          rgba=fur))
    parts.append(Part("sphere", (0.4 * rh,), (rh * 0.75, 0, head_z - 0.2 * rh), rgba=light))
    return ObjectModel("plush_toy", tuple(parts), secondary_rgba=light)


def cube(rng: np.random.Generator) -> ObjectModel:
    """Toy block, side 35-70 mm, bright plastic colour."""
    s = rng.uniform(0.0175, 0.035)
    c = jitter(rng, _pick(rng, _TOY), 0.05)
    return ObjectModel("cube", (Part("box", (s, s, s), (0, 0, s), rgba=c),), secondary_rgba=c)


def cylinder(rng: np.random.Generator) -> ObjectModel:
    """Can-like cylinder, radius 25-40 mm, 60-130 mm tall, with a lid of another colour."""
    r, h = rng.uniform(0.025, 0.04), rng.uniform(0.06, 0.13)
    c = jitter(rng, _pick(rng, _TOY + _PLASTIC), 0.05)
    lid = jitter(rng, (0.75, 0.75, 0.78), 0.05)
    parts = (Part("cylinder", (r, h / 2 - 0.002, 0), (0, 0, h / 2 - 0.002), rgba=c),
             Part("cylinder", (r * 0.97, 0.002, 0), (0, 0, h - 0.002), rgba=lid))
    return ObjectModel("cylinder", parts, secondary_rgba=lid)


def mug(rng: np.random.Generator) -> ObjectModel:
    """Mug: cylinder body (radius 38-48 mm, 80-105 mm tall) with a dark drink surface just below
    the rim and a C-shaped handle of capsules."""
    r, h = rng.uniform(0.038, 0.048), rng.uniform(0.08, 0.105)
    c = jitter(rng, _pick(rng, _CERAMIC), 0.04)
    drink = jitter(rng, (0.25, 0.15, 0.08), 0.04)
    parts = [Part("cylinder", (r, h / 2 - 0.004, 0), (0, 0, h / 2 - 0.004), rgba=c),
             Part("cylinder", (r - 0.004, 0.002, 0), (0, 0, h - 0.006), rgba=drink)]
    rh, tr = 0.32 * h, 0.006
    arc = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 5)
    pts = [(r - 0.002 + rh * 0.8 * math.cos(a), 0.0, h / 2 + rh * math.sin(a)) for a in arc]
    for p0, p1 in zip(pts[:-1], pts[1:]):
        parts.append(_segment("capsule", p0, p1, tr, c))
    return ObjectModel("mug", tuple(parts), secondary_rgba=drink)


BUILDERS: dict[str, Callable[[np.random.Generator], ObjectModel]] = {
    "banana": banana, "bottle": bottle, "bowl": bowl, "basket": basket, "book": book,
    "plush_toy": plush_toy, "cube": cube, "cylinder": cylinder, "mug": mug,
}


def make_object(class_name: str, rng: np.random.Generator) -> ObjectModel:
    """Builds a random object of ``class_name`` (one of :data:`BUILDERS`)."""
    if class_name not in BUILDERS:
        raise ValueError(f"no builder for class {class_name!r}; known: {', '.join(BUILDERS)}")
    return BUILDERS[class_name](rng)


# ----------------------------------------------------------------------------- MjSpec


_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID, "mesh": mujoco.mjtGeom.mjGEOM_MESH,
}
_BUILTINS = {"checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER, "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
             "flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT}


def add_texture_material(spec: mujoco.MjSpec, name: str, tex: Texture) -> str:
    """Adds texture ``name`` and material ``name`` using it; returns the material name."""
    t = spec.add_texture()
    t.name, t.type = name, mujoco.mjtTexture.mjTEXTURE_2D
    if tex.builtin == "data":
        img = np.ascontiguousarray(np.asarray(tex.image, np.uint8))
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"texture {name}: image must be (h, w, 3) uint8, got {img.shape}")
        t.width, t.height, t.nchannel = img.shape[1], img.shape[0], 3
        t.data = img.tobytes()
    else:
        t.builtin = _BUILTINS[tex.builtin]
        t.width = t.height = int(tex.size)
        t.rgb1, t.rgb2 = list(tex.rgb1), list(tex.rgb2)
    m = spec.add_material()
    m.name = name
    m.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
    m.texrepeat = list(tex.repeat)
    m.texuniform = False
    return name


def add_object(spec: mujoco.MjSpec, body: mujoco.MjsBody, obj: ObjectModel, prefix: str) -> list[str]:
    """Adds the parts of ``obj`` as geoms of ``body`` (object frame = body frame).

    Geoms are named ``f"{prefix}/{i}"`` (i = part index), meshes, textures and materials
    ``f"{prefix}/mesh{i}"`` / ``f"{prefix}/tex{i}"``. Geoms are in group 0 and collide by
    default (static bodies: no joints are added). Returns the geom names in part order.
    """
    names = []
    for i, part in enumerate(obj.parts):
        g = body.add_geom()
        g.name = f"{prefix}/{i}"
        g.type = _GEOM_TYPES[part.type]
        g.pos, g.quat = list(part.pos), list(part.quat)
        g.rgba = list(part.rgba)
        if part.type == "mesh":
            mesh = spec.add_mesh()
            mesh.name = f"{prefix}/mesh{i}"
            mesh.uservert = np.asarray(part.vertices, np.float64).reshape(-1).tolist()
            mesh.userface = np.asarray(part.faces, np.int32).reshape(-1).tolist()
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            g.meshname = mesh.name
        else:
            size = list(part.size) + [0.0] * (3 - len(part.size))
            g.size = size[:3]
        if part.texture is not None:
            g.material = add_texture_material(spec, f"{prefix}/tex{i}", part.texture)
            g.rgba = [1.0, 1.0, 1.0, 1.0]  # the texture carries the colour
        names.append(g.name)
    return names
