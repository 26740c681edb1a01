"""Class vocabulary of the simulated objects.

:data:`CLASS_NAMES`: index 0 ``"background"`` (tables, floor, platform), then the target classes,
the distractor classes and ``"photo"`` (the flat photo display of :mod:`jaxemg.sim.scenes`). The
class index of a name (in segmentation class ids) is its position in that tuple.
"""
from __future__ import annotations

TARGET_CLASSES: tuple[str, ...] = ("banana", "bottle", "bowl", "basket", "book", "plush_toy")
DISTRACTOR_CLASSES: tuple[str, ...] = ("cube", "cylinder", "mug")
CLASS_NAMES: tuple[str, ...] = ("background",) + TARGET_CLASSES + DISTRACTOR_CLASSES + ("photo",)


def class_index(name: str) -> int:
    """Index of ``name`` in :data:`CLASS_NAMES` (ValueError naming the known classes otherwise)."""
    try:
        return CLASS_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown class {name!r}; known: {', '.join(CLASS_NAMES)}") from None
