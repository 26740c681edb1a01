"""The task scenes' objects: procedural objects scaled to gripper size, the photo distractor,
top-down grasp points, and adding free objects and static containers to an ``MjSpec``.

Shared by the welded-base task scenes (:mod:`jaxemg.sim.task_scene`) and any other scene that
places the same objects (same sizes, densities, contact bits, grasps). Lengths in metres,
object frame = the footprint origin on the supporting surface, z up.

Contact bits (``contype`` / ``conaffinity``): free objects 4/7 (touch robot, world, each other);
the containers' collision geoms carry the world's ``contype`` and the objects' affinity.
"""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from jaxemg.robot import builder
from jaxemg.sim.geometry_np import yaw_quat
from jaxemg.sim.mjspec_objects import add_object
from jaxemg.sim.object_builders import make_object
from jaxemg.sim.objects import ObjectModel
from jaxemg.sim.photo_display import is_card, photo_card, photo_display
from jaxemg.sim.tasks import TaskSceneConfig, TaskSpec

OBJ_CONTYPE, OBJ_CONAFFINITY = 4, 7
PHOTO_SCALE = 0.6
"""Scale of a task scene's photo display (jaxemg.sim.photo_display): 8-11 cm tall, graspable."""
FINGER_CONTYPE, FINGER_CONAFFINITY = 8, 6
BOWL_WALL_SEGMENTS = 16

CLASS_SIZES: dict[str, float] = {
    "banana": 0.15,      # arc length of the banana, m
    "bottle": 0.14,      # total height, m
    "plush_toy": 0.10,   # total height, m
    "bowl": 0.115,       # rim radius, m (single-object tasks; the ordered task uses 0.12)
    "basket": 0.13,      # half-length, m
}
"""Target sizes the procedural objects are scaled to (gripper opening 0.09 m, top-down reach)."""
BOWL_HEIGHT = (0.065, 0.08)
"""Range of bowl heights, m: the ordered task's standing 0.11 m bottle has its centre below the
rim; the carried objects clear the rim within reach."""
BASKET_HEIGHT = (0.08, 0.09)
"""Range of basket heights, m: the 0.14 m bottle's centre (0.07 m up) is below the rim, and the
carried bottle clears the rim within the arm's reach."""
ORDERED_BOWL_RADIUS = 0.12
ORDERED_SIZES: dict[str, float] = {"banana": 0.12, "bottle": 0.11, "plush_toy": 0.09}
"""Smaller pick objects of the ordered task (three objects and the bowl share the workspace)."""
DENSITY: dict[str, float] = {"banana": 900.0, "bottle": 300.0, "plush_toy": 150.0, "cube": 500.0,
                             "cylinder": 400.0, "mug": 400.0, "book": 500.0}
"""Geom density per class, kg/m^3 (solid primitives; a 0.15 m bottle at 300 is ~0.1 kg)."""



def scale_object(obj: ObjectModel, s: float | tuple[float, float, float]) -> ObjectModel:
    """``obj`` scaled by ``s`` (part positions, sizes and mesh vertices).

    ``s`` is a scalar, or per-axis (sx, sy, sz) for objects made only of axis-aligned boxes
    and meshes (ValueError otherwise)."""
    s3 = np.broadcast_to(np.asarray(s, np.float64), (3,))
    uniform = bool(np.all(s3 == s3[0]))
    parts = []
    for p in obj.parts:
        if p.type == "box" and np.allclose(p.quat, (1, 0, 0, 0)):
            size = tuple(float(x) * f for x, f in zip(p.size, s3))
        elif uniform or p.type == "mesh":
            size = tuple(float(x) * s3[0] for x in p.size)
        else:
            raise ValueError(f"per-axis scale of a {p.type} part of {obj.class_name} is not supported")
        verts = None if p.vertices is None else np.asarray(p.vertices) * s3
        parts.append(dataclasses.replace(p, size=size, pos=tuple(float(x) * f for x, f in zip(p.pos, s3)),
                                         vertices=verts))
    return dataclasses.replace(obj, parts=tuple(parts))


def _banana_length(obj: ObjectModel) -> float:
    lo, hi = obj.bounds()
    return float(hi[0] - lo[0])


def make_task_object(class_name: str, rng: np.random.Generator, size: float | None = None) -> ObjectModel:
    """A procedural object of :mod:`jaxemg.sim.object_builders` scaled to :data:`CLASS_SIZES` (or ``size``)."""
    obj = make_object(class_name, rng)
    target = size if size is not None else CLASS_SIZES.get(class_name)
    if target is None:
        return obj
    if class_name == "banana":
        cur = _banana_length(obj)
    elif class_name == "bowl":
        # rim radius to ``target``; height kept in BOWL_HEIGHT (mesh: per-axis scale is exact)
        sxy = target / float(obj.half_size[0])
        h = float(np.clip(obj.height * sxy, *BOWL_HEIGHT))
        return scale_object(obj, (sxy, sxy, h / obj.height))
    elif class_name == "basket":
        # half-length to ``target``; height kept in BASKET_HEIGHT (deep enough for a standing
        # bottle's centre to be below the rim, low enough to carry the bottle over it)
        sxy = target / float(obj.parts[0].size[0])
        h = float(np.clip(obj.height * sxy, *BASKET_HEIGHT))
        return scale_object(obj, (sxy, sxy, h / obj.height))
    else:
        cur = obj.height
    return scale_object(obj, target / cur)


def make_distractor(cls: str, i: int, spec_t: TaskSpec, first_pick: ObjectModel, rng, table_rgb) -> ObjectModel:
    """Distractor ``i`` of class ``cls``: the photo of ``first_pick`` (``spec_t.photo``: the display
    scaled by :data:`PHOTO_SCALE`, or the card on the table's colour ``table_rgb``), or a
    procedural object, recoloured to ``first_pick``'s main colour when ``i`` is in ``spec_t.tinted``."""
    if cls == "photo" and spec_t.photo == "card":
        obj = photo_card(rng, first_pick, table_rgb)
    elif cls == "photo":   # the display at 0.6 scale (8-11 cm tall): small enough for a top-down grasp to lift it
        obj = scale_object(photo_display(rng, first_pick), PHOTO_SCALE)
    else:
        obj = make_task_object(cls, rng)
    if i in spec_t.tinted:
        rgba = tuple(float(x) for x in first_pick.main_rgba)
        obj = dataclasses.replace(obj, parts=tuple(dataclasses.replace(p, rgba=rgba) for p in obj.parts))
    return obj


def top_down_grasp(class_name: str, obj: ObjectModel) -> tuple[np.ndarray, float]:
    """(object-frame TCP grasp point (3,), finger-axis yaw) of a top-down grasp."""
    lo, hi = obj.bounds()
    if class_name == "banana":
        # middle capsule (part 0), fingers across it (closing along object y)
        p = np.asarray(obj.parts[0].pos, np.float64)
        return np.array([p[0], p[1], 0.6 * hi[2]]), 0.0
    if class_name == "bottle":
        # around the neck, 1 cm below the cap
        return np.array([0.0, 0.0, hi[2] - obj.parts[3].size[1] * 2 - 0.01]), 0.0
    if class_name == "photo" and not is_card(obj):   # a card takes the default: across its width
        # TCP just above the frame board's top edge (the pads reach below it), the fingers
        # straddling the board (yaw as the banana's: lifts it, tests/test_sim_ambiguous.py)
        return np.array([0.0, 0.0, hi[2] + 0.005]), 0.0
    if class_name == "plush_toy":
        head_z = obj.parts[1].pos[2]
        return np.array([0.0, 0.0, head_z]), 0.0   # closing along y: across the head, between ears
    return np.array([0.0, 0.0, 0.6 * hi[2]]), 0.0


def add_free_object(spec, obj: ObjectModel, name: str, pos, yaw: float, cfg: TaskSceneConfig) -> list[str]:
    body = spec.worldbody.add_body()
    body.name = name
    body.pos = [float(pos[0]), float(pos[1]), float(pos[2])]
    body.quat = list(yaw_quat(yaw))
    fj = body.add_freejoint()
    fj.name = f"{name}_free"
    names = add_object(spec, body, obj, name)
    for n in names:
        g = spec.geom(n)
        g.contype, g.conaffinity, g.condim = OBJ_CONTYPE, OBJ_CONAFFINITY, 4
        g.friction = [cfg.object_friction, 0.01, 0.001]
        g.density = DENSITY.get(obj.class_name, 500.0)
    if obj.class_name == "plush_toy":
        # the sitting toy rests on three ellipsoid points and tips over at a touch; a thin
        # invisible seat disc (collision only) makes it sit like a stuffed toy's flat bottom
        lo, hi = obj.bounds()
        seat = body.add_geom()
        seat.name, seat.type = f"{name}/seat", mujoco.mjtGeom.mjGEOM_CYLINDER
        seat.size, seat.pos = [0.8 * float(min(hi[0], hi[1])), 0.003, 0], [0.0, 0.0, 0.003]
        seat.contype, seat.conaffinity, seat.condim, seat.group = OBJ_CONTYPE, OBJ_CONAFFINITY, 4, 3
        seat.rgba = [0.5, 0.5, 0.5, 0.0]
        seat.friction = [cfg.object_friction, 0.01, 0.001]
        seat.density = DENSITY["plush_toy"]
        names.append(seat.name)
    return names


def _static_body(spec, obj: ObjectModel, name: str, pos, yaw: float, contype: int, conaffinity: int):
    """A world-fixed body ``name`` at ``pos`` / ``yaw`` holding ``obj``'s geoms with these contact bits."""
    body = spec.worldbody.add_body()
    body.name = name
    body.pos, body.quat = [float(x) for x in pos], list(yaw_quat(yaw))
    for n in add_object(spec, body, obj, name):
        g = spec.geom(n)
        g.contype, g.conaffinity = contype, conaffinity
    return body


def add_bowl(spec, obj: ObjectModel, name: str, pos, yaw: float) -> tuple[np.ndarray, float, float]:
    """Static bowl: visual mesh + collision floor and wall ring; returns (inner_half, floor, rim)."""
    body = _static_body(spec, obj, name, pos, yaw, 0, 0)
    R = float(obj.half_size[0])
    h = float(obj.height)
    t = 0.006
    r_wall = 0.85 * R
    g = body.add_geom()
    g.name, g.type = f"{name}/floor", mujoco.mjtGeom.mjGEOM_CYLINDER
    g.size, g.pos = [r_wall, t / 2, 0], [0, 0, t / 2]
    walls = [g]
    half_w = 1.15 * math.pi * r_wall / BOWL_WALL_SEGMENTS
    for i in range(BOWL_WALL_SEGMENTS):
        a = 2 * math.pi * i / BOWL_WALL_SEGMENTS
        w = body.add_geom()
        w.name, w.type = f"{name}/wall{i}", mujoco.mjtGeom.mjGEOM_BOX
        w.size = [t / 2, half_w, h / 2]
        w.pos = [(r_wall + t / 2) * math.cos(a), (r_wall + t / 2) * math.sin(a), h / 2]
        w.quat = list(yaw_quat(a))
        walls.append(w)
    for w in walls:
        w.contype, w.conaffinity, w.group = builder.WORLD_CONTYPE, OBJ_CONAFFINITY, 3
        w.rgba = [0.5, 0.5, 0.5, 0.0]
    return np.array([r_wall, r_wall]), t, h


def add_basket(spec, obj: ObjectModel, name: str, pos, yaw: float) -> tuple[np.ndarray, float, float]:
    """Static basket: its boxes collide as they are; returns (inner_half, floor, rim)."""
    _static_body(spec, obj, name, pos, yaw, builder.WORLD_CONTYPE, OBJ_CONAFFINITY)
    bottom = obj.parts[0]
    t = float(obj.parts[1].size[0]) * 2
    inner = np.array([bottom.size[0] - t, bottom.size[1] - t])
    return inner, float(bottom.size[2] * 2), float(obj.height)
