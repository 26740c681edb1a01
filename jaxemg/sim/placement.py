"""Placement of a task's container and objects on a table top: footprint circles that keep
a clearance, pick objects within the arm's reach, ``near`` objects beside the first pick.

Every draw comes from the caller's ``numpy.random.Generator``; a layout that does not fit
returns None so the caller can redraw the whole layout from the same generator. Lengths in
metres, world frame (x, y).
"""
from __future__ import annotations

import math

import numpy as np

from jaxemg.sim.objects import ObjectModel
from jaxemg.sim.photo_display import is_card

def sample_xy(rng, r, circles, lo, hi, cfg, reach_centre=None, within=None) -> np.ndarray | None:
    """A centre in [lo, hi] clear of ``circles`` ((centre, radius) pairs) by ``cfg.min_gap``, within
    ``cfg.reach`` of ``reach_centre`` and within ``within`` = (centre, distance) when given; None
    after ``cfg.max_tries`` draws."""
    a, b = np.asarray(lo) + 0.0, np.asarray(hi) + 0.0
    if within is not None:
        a, b = np.maximum(a, within[0] - within[1]), np.minimum(b, within[0] + within[1])
        if np.any(a > b):
            return None
    for _ in range(cfg.max_tries):
        p = rng.uniform(a, b)
        if reach_centre is not None and np.linalg.norm(p - reach_centre) > cfg.reach:
            continue
        if within is not None and np.linalg.norm(p - within[0]) > within[1]:
            continue
        if all(np.linalg.norm(p - q) >= r + rq + cfg.min_gap for q, rq in circles):
            return p
    return None


def part_circles(obj: ObjectModel, xy, yaw: float) -> list[tuple[np.ndarray, float]]:
    """World (centre (2,), radius) of each part of ``obj`` at (xy, yaw) seen from above: the part's
    origin and a radius bounding its extent in the plane (capsules / cylinders: radius +
    half-length; else the largest size); part 0 first."""
    c, s_ = math.cos(yaw), math.sin(yaw)
    out = []
    for p in obj.parts:
        ext = p.size[0] + p.size[1] if p.type in ("capsule", "cylinder") else max(p.size)
        px, py = p.pos[0], p.pos[1]
        out.append((np.asarray(xy, np.float64) + [c * px - s_ * py, s_ * px + c * py], float(ext)))
    return out


def place_layout(rng, cont, objs, cfg, pick_box, table_box, yaw_axis, near=frozenset()):
    """Container (xy, yaw) and per-object (xy, yaw), or None when something does not fit;
    ``near``: indices into ``objs`` placed next to ``objs[0]`` (the first pick)."""
    circles: list[tuple[np.ndarray, float]] = []
    cr = cont.footprint_radius
    cxy = sample_xy(rng, cr, circles, *pick_box, cfg, yaw_axis)
    if cxy is None:
        return None
    circles.append((cxy, cr))
    cyaw = float(rng.uniform(-0.3, 0.3)) if cont.class_name == "basket" else float(rng.uniform(0, 2 * math.pi))
    out = []
    for k, (role, cls, obj) in enumerate(objs):
        # picks and the photo (a look-alike the policy may reach for) within the arm's reach
        box = pick_box if role == "pick" else table_box
        centre = yaw_axis if role == "pick" or cls == "photo" else None
        r = obj.footprint_radius
        within, clear = None, circles
        if k in near:   # beside the first pick's own parts (its grasp part within reach), behind it (+x)
            t_xy, t_yaw = out[0]
            parts = part_circles(objs[0][2], t_xy, t_yaw)
            within = (parts[0][0], parts[0][1] + r + cfg.near_gap)
            clear = [c for j, c in enumerate(circles) if j != 1] + parts   # circles[1]: the pick's footprint
            box = (np.maximum(box[0], [t_xy[0] - 0.05, -np.inf]), box[1])
        xy = sample_xy(rng, r, clear, *box, cfg, centre, within)
        if xy is None:
            return None
        circles.append((xy, r))
        # the photo display's picture (object -x) faces the robot side (-x); a face-up card lies any way
        facing = cls == "photo" and not is_card(obj)
        out.append((xy, float(rng.uniform(-0.3, 0.3)) if facing else float(rng.uniform(-math.pi, math.pi))))
    return (cxy, cyaw), out
