"""Photos of the target: planar look-alikes (class ``"photo"``).

* :func:`photo_display`: an upright picture frame whose picture is a blob in the target's main
  colour with a stripe of its secondary colour (the grounding's planar-distractor check; placed by
  :mod:`jaxemg.sim.scenes` and the ambiguous VLA task's ``photo="display"``).
* :func:`photo_card`: a face-up picture lying on the table, the target photographed from straight
  above on the table's colour (:func:`top_down_picture`), on a low block the gripper can lift; seen
  by the wrist camera from above it looks like the target (the ambiguous task's ``photo="card"``).
"""
from __future__ import annotations

import numpy as np

from jaxemg.sim.objects import ObjectModel, Part, Texture


def _photo_image(target: ObjectModel, size: int = 64) -> np.ndarray:
    """(size, size, 3) uint8 picture: a blob of the target's main colour with a stripe of its
    secondary colour on an off-white background."""
    v, u = np.mgrid[0:size, 0:size] + 0.5
    x, y = (u / size - 0.5) * 2, (v / size - 0.5) * 2
    img = np.ones((size, size, 3)) * 0.95
    blob = (x / 0.7) ** 2 + (y / 0.5) ** 2 <= 1.0
    img[blob] = target.main_rgba[:3]
    stripe = blob & (np.abs(y - 0.25) < 0.12)
    img[stripe] = target.secondary_rgba[:3]
    return (np.clip(img, 0, 1) * 255).round().astype(np.uint8)


def photo_display(rng: np.random.Generator, target: ObjectModel) -> ObjectModel:
    """Upright picture frame (12-18 cm wide, 10-15 cm tall picture) on a small foot; the picture
    (part 0) faces -x of the object frame."""
    w = rng.uniform(0.06, 0.09)          # half-width of the picture
    h = rng.uniform(0.05, 0.075)         # half-height of the picture
    t, foot, lift = 0.004, 0.02, 0.012
    frame = (0.2, 0.2, 0.22, 1.0)
    tex = Texture("data", image=_photo_image(target))
    zc = lift + h + 0.01
    parts = (
        Part("box", (0.001, w, h), (-t - 0.001, 0, zc), rgba=(1, 1, 1, 1), texture=tex),  # picture
        Part("box", (t, w + 0.01, h + 0.01), (0, 0, zc), rgba=frame),                     # frame board
        Part("box", (foot, 0.6 * w, lift / 2), (0, 0, lift / 2), rgba=frame),             # foot
    )
    return ObjectModel("photo", parts, secondary_rgba=frame)


def _inside(part: Part, p: np.ndarray) -> np.ndarray:
    """(n,) bool: points ``p`` (n, 3), part frame, m, inside the primitive ``part`` (meshes: their
    vertices' bounding box)."""
    sz = np.asarray(part.size, np.float64)
    if part.type == "sphere":
        return np.linalg.norm(p, axis=1) <= sz[0]
    if part.type == "capsule":
        axis = np.zeros_like(p)                      # nearest point of the segment on local z
        axis[:, 2] = np.clip(p[:, 2], -sz[1], sz[1])
        return np.linalg.norm(p - axis, axis=1) <= sz[0]
    if part.type == "cylinder":
        return (np.hypot(p[:, 0], p[:, 1]) <= sz[0]) & (np.abs(p[:, 2]) <= sz[1])
    if part.type == "box":
        return np.all(np.abs(p) <= sz[:3], axis=1)
    if part.type == "ellipsoid":
        return np.sum((p / sz[:3]) ** 2, axis=1) <= 1.0
    if part.type == "mesh":
        v = np.asarray(part.vertices, np.float64)
        return np.all((p >= v.min(0)) & (p <= v.max(0)), axis=1)
    raise ValueError(f"part type {part.type!r}")


def top_down_picture(target: ObjectModel, size: tuple[int, int], extent: tuple[float, float],
                     background, scale: float = 1.0, layers: int = 48) -> np.ndarray:
    """(h, w, 3) uint8 orthographic photo of ``target`` from straight above, centred on its bounds.

    Pixel (i, j) looks down at object-frame (x, y) = ((j + 0.5) / w - 0.5) * extent[0] / scale,
    (0.5 - (i + 0.5) / h) * extent[1] / scale (+ the bounds' centre): columns along object x,
    rows along -y, so the picture keeps the target's footprint when laid with its x along the card's
    x. Each pixel takes the colour of the highest part at ``layers`` heights, shaded by that height
    (a lit top, darker flanks, as a photo shows); elsewhere ``background`` (rgb, 0-1).

    Args:
      size: (h, w) pixels; extent: (x, y) metres the picture covers; scale: the picture's size / the
        target's (0.8: the target at 80 %).
    """
    h, w = size
    lo, hi = target.bounds()
    c = 0.5 * (lo + hi)
    xs = c[0] + ((np.arange(w) + 0.5) / w - 0.5) * extent[0] / scale
    ys = c[1] + (0.5 - (np.arange(h) + 0.5) / h) * extent[1] / scale
    zs = np.linspace(hi[2], lo[2], layers)
    gx, gy = np.meshgrid(xs, ys)
    img = np.tile(np.asarray(background, np.float64)[:3], (h, w, 1))
    done = np.zeros((h, w), bool)
    for z in zs:     # top layer first: the first part hit is the visible one
        pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], 1)
        shade = 0.65 + 0.35 * (z - lo[2]) / max(hi[2] - lo[2], 1e-9)
        for part in target.parts:
            local = (pts - np.asarray(part.pos)) @ part.rotation()     # object -> part frame
            hit = _inside(part, local).reshape(h, w) & ~done
            img[hit] = np.asarray(part.rgba[:3]) * shade
            done |= hit
    return (np.clip(img, 0, 1) * 255).round().astype(np.uint8)


def photo_card(rng: np.random.Generator, target: ObjectModel, background, scale: float = 0.8) -> ObjectModel:
    """Face-up photo of ``target`` on a low block lying on the table: ``target`` at ``scale`` seen
    from above on ``background`` (rgb, 0-1; the table's colour), the block 5-6 cm wide (object y,
    across which a top-down grasp closes; ``scale`` shrinks until the target's width fits with 5 mm
    to spare on each side), as long as the picture needs along object x, 2.2-2.8 cm
    tall; object frame origin at the block's bottom centre. Part 0 is the picture (a 1 mm sheet on
    the top face), part 1 the block."""
    lo, hi = target.bounds()
    hy = rng.uniform(0.025, 0.03)
    scale = min(scale, (2 * hy - 0.01) / (hi[1] - lo[1]))      # the target's width fits the block
    hx = 0.5 * scale * (hi[0] - lo[0]) + 0.01
    hz = 0.5 * rng.uniform(0.022, 0.028)
    px = 8 * int(np.ceil(64 * hx / hy / 8))
    tex = Texture("data", image=top_down_picture(target, (64, px), (2 * hx, 2 * hy), background, scale))
    side = tuple(float(v) for v in np.clip(np.asarray(background[:3]) * 0.55, 0, 1)) + (1.0,)
    parts = (
        Part("box", (hx, hy, 0.0005), (0, 0, 2 * hz + 0.0005), rgba=(1, 1, 1, 1), texture=tex),  # picture
        Part("box", (hx, hy, hz), (0, 0, hz), rgba=side),                                        # block
    )
    return ObjectModel("photo", parts, secondary_rgba=side)


def is_card(photo: ObjectModel) -> bool:
    """Whether a ``"photo"`` object is a :func:`photo_card` (its picture faces up) rather than an
    upright :func:`photo_display` (picture facing -x)."""
    sz = photo.parts[0].size
    return sz[2] < sz[0]
