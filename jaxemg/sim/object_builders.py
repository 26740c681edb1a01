"""Random household-like objects made of MuJoCo primitives and procedural meshes.

Each builder (``banana``, ``bottle``, ``bowl``, ``basket``, ``book``, ``plush_toy``, ``cube``,
``cylinder``, ``mug``) takes a ``numpy.random.Generator`` and returns an
:class:`~jaxemg.sim.objects.ObjectModel` (object frame and size conventions there), with sizes
and colours drawn from realistic ranges; :func:`make_object` picks the builder by class name.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from jaxemg.sim.geometry_np import z_to_quat
from jaxemg.sim.meshes import revolved_shell
from jaxemg.sim.objects import ObjectModel, Part, Texture


def jitter(rng: np.random.Generator, rgb, amount: float = 0.06) -> tuple[float, float, float, float]:
    """Opaque RGBA: ``rgb`` plus uniform noise in [-amount, amount] per channel, clipped to [0, 1]."""
    c = np.clip(np.asarray(rgb, np.float64) + rng.uniform(-amount, amount, 3), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def _pick(rng: np.random.Generator, palette) -> tuple[float, float, float]:
    return palette[int(rng.integers(len(palette)))]


def _segment(kind: str, p0, p1, radius: float, rgba) -> Part:
    """Capsule or cylinder from ``p0`` to ``p1`` (object frame)."""
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    return Part(kind, (radius, 0.5 * float(np.linalg.norm(p1 - p0)), 0.0),
                tuple(0.5 * (p0 + p1)), z_to_quat(p1 - p0), rgba)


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
