"""The photo display: a planar look-alike of the target for the grounding's planar-distractor check.

An upright picture frame whose picture is a blob in the target's main colour with a stripe of its
secondary colour (:func:`photo_display`, class ``"photo"``; placed by :mod:`jaxemg.sim.scenes`).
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
