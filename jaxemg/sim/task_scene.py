"""Physical MuJoCo scenes of the manipulation tasks (:mod:`jaxemg.sim.tasks`).

Scene (:func:`build_task_scene`, one integer seed -> one scene, ``numpy.random.default_rng``):

* World frame: z up, the Go2 base at (0, 0, stand height) facing +x.
* **Base fixed.** The Go2 + arm of :mod:`jaxemg.robot.builder` with its free joint removed:
  the trunk is welded to the world at the kinematic ``stand`` pose (0.335 m, feet on the
  floor), the legs are held at the stand pose by their own position servos. This is the
  simplest robust stand-in for "standing Go2" (the posture policy is not simulated here);
  base pose = :attr:`TaskScene.base_pos` / :attr:`TaskScene.base_quat`.
* A table (box top, :attr:`TaskSceneConfig.table_height`, default 0.30 m = the paper's lowest
  height) whose near edge is ``table_gap`` in front of the trunk.
* Objects from :mod:`jaxemg.sim.object_builders` (same procedural builders as the grounding scenes),
  scaled to gripper-sized versions (:data:`CLASS_SIZES`), as **free bodies** (graspable, with
  friction ``object_friction``, density per class :data:`DENSITY`). The pick objects and the
  container are placed in the arm's top-down workspace (:attr:`TaskSceneConfig.pick_region`,
  within :attr:`TaskSceneConfig.reach` of the arm's yaw axis), distractors anywhere on the
  table; footprint circles keep ``min_gap``, and whole layouts are redrawn until all fit. Containers (bowl, basket) are **static** (fixed to the table top): the bowl's
  visual mesh is concave, so it does not collide; a floor disc and a ring of
  ``BOWL_WALL_SEGMENTS`` thin wall boxes (invisible, group 3) stand in for it. The basket's
  boxes collide as they are.
* Gripper: the finger pads (visual-only in the robot builder) collide with objects and the
  table (contact bits below), condim 4, friction ``finger_friction``; finger servos get
  ``finger_kp``; the arm links get gravity compensation and ``arm_kp_scale`` x the builder's
  joint gains (position-controlled servos hold their target under load like a real arm's).
* Cameras: the arm's ``wrist_cam`` (the policy's images) and a movable world camera
  :data:`VIEW_CAMERA` that only renderers use (the grounding views of
  :mod:`jaxemg.sim.task_views`; it does not change the physics).
* Physics: ``timestep = 1 / (fps * substeps)`` (default 1/480 s), implicit-fast integrator,
  elliptic friction cones, 30 solver iterations.

Contact bits (``contype`` / ``conaffinity``): robot 1/2 and world 2/1 as in the builder (the
robot only touches the floor), objects 4/7 (touch robot, world, each other), finger pads 8/6
(touch objects and the table, not the robot).

Joint layout of the compiled model (no free base joint): qpos[0:12] legs, qpos[12:18] arm
J1..J6, qpos[18:20] fingers, then 7 per free object (position + wxyz quaternion);
:attr:`TaskScene.arm_qpos` etc. hold the addresses. ctrl: 12 legs, 6 arm, 2 fingers.
"""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from jaxemg.robot import builder, poses
from jaxemg.robot.arm_params import ARM
from jaxemg.sim.geometry_np import yaw_quat
from jaxemg.sim.mjspec_objects import add_object
from jaxemg.sim.object_builders import jitter, make_object
from jaxemg.sim.objects import ObjectModel
from jaxemg.sim.photo_display import is_card, photo_card, photo_display

from jaxemg.sim.tasks import (FINGERS, HOME_Q, VIEW_CAMERA, Container, TaskObject, TaskScene, TaskSceneConfig,
                              TaskSpec, get_task)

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

# ----------------------------------------------------------------------------- objects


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


def _distractor(cls: str, i: int, spec_t: TaskSpec, first_pick: ObjectModel, rng, table_rgb) -> ObjectModel:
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


def _grasp(class_name: str, obj: ObjectModel) -> tuple[np.ndarray, float]:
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


def _add_free_object(spec, obj: ObjectModel, name: str, pos, yaw: float, cfg: TaskSceneConfig) -> list[str]:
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


def _add_bowl(spec, obj: ObjectModel, name: str, pos, yaw: float) -> tuple[np.ndarray, float, float]:
    """Static bowl: visual mesh + collision floor and wall ring; returns (inner_half, floor, rim)."""
    body = spec.worldbody.add_body()
    body.name = name
    body.pos, body.quat = [float(x) for x in pos], list(yaw_quat(yaw))
    for n in add_object(spec, body, obj, name):
        g = spec.geom(n)
        g.contype = g.conaffinity = 0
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


def _add_basket(spec, obj: ObjectModel, name: str, pos, yaw: float) -> tuple[np.ndarray, float, float]:
    body = spec.worldbody.add_body()
    body.name = name
    body.pos, body.quat = [float(x) for x in pos], list(yaw_quat(yaw))
    for n in add_object(spec, body, obj, name):
        g = spec.geom(n)
        g.contype, g.conaffinity = builder.WORLD_CONTYPE, OBJ_CONAFFINITY
    bottom = obj.parts[0]
    t = float(obj.parts[1].size[0]) * 2
    inner = np.array([bottom.size[0] - t, bottom.size[1] - t])
    return inner, float(bottom.size[2] * 2), float(obj.height)


# ----------------------------------------------------------------------------- scene


def _robot_spec(cfg: TaskSceneConfig) -> tuple[mujoco.MjSpec, np.ndarray, np.ndarray]:
    """Go2 + arm spec with the base fixed at the stand pose; returns (spec, base_pos, legs)."""
    scene = builder.SceneParams(timestep=cfg.timestep, solver_iterations=cfg.solver_iterations,
                                ls_iterations=10)
    spec = builder.build_spec(scene, keyframes=False)
    probe = spec.compile()
    legs = poses.NOMINAL_POSES["stand"]
    height = float(poses.standing_qpos(probe, legs)[2])
    base = spec.body("base")
    spec.delete(spec.joint("root"))
    base.pos = [0.0, 0.0, height]
    spec.delete(spec.body("target"))     # the builder's mocap target marker is not needed
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    for side in ("left", "right"):
        for g in spec.body(f"finger_{side}").geoms:
            g.name = f"finger_{side}_pad"
            g.contype, g.conaffinity, g.condim = FINGER_CONTYPE, FINGER_CONAFFINITY, 4
            g.friction = [cfg.finger_friction, 0.02, 0.002]
            g.density = 1000.0
        a = spec.actuator(f"finger_{side}")
        a.gainprm = [cfg.finger_kp] + [0.0] * 9
        a.biasprm = [0.0, -cfg.finger_kp, -10.0] + [0.0] * 7

    for link in ARM.links:
        spec.body(link.name).gravcomp = 1.0
        a = spec.actuator(link.name)
        kp, kd = link.kp * cfg.arm_kp_scale, link.kd * cfg.arm_kp_scale
        a.gainprm = [kp] + [0.0] * 9
        a.biasprm = [0.0, -kp, -kd] + [0.0] * 7
    for f in FINGERS:
        spec.body(f).gravcomp = 1.0
    return spec, np.array([0.0, 0.0, height]), legs


def _sample_xy(rng, r, circles, lo, hi, cfg, reach_centre=None, within=None) -> np.ndarray | None:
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


def _part_circles(obj: ObjectModel, xy, yaw: float) -> list[tuple[np.ndarray, float]]:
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


def _layout(rng, cont, objs, cfg, pick_box, table_box, yaw_axis, near=frozenset()):
    """Container (xy, yaw) and per-object (xy, yaw), or None when something does not fit;
    ``near``: indices into ``objs`` placed next to ``objs[0]`` (the first pick)."""
    circles: list[tuple[np.ndarray, float]] = []
    cr = cont.footprint_radius
    cxy = _sample_xy(rng, cr, circles, *pick_box, cfg, yaw_axis)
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
            parts = _part_circles(objs[0][2], t_xy, t_yaw)
            within = (parts[0][0], parts[0][1] + r + cfg.near_gap)
            clear = [c for j, c in enumerate(circles) if j != 1] + parts   # circles[1]: the pick's footprint
            box = (np.maximum(box[0], [t_xy[0] - 0.05, -np.inf]), box[1])
        xy = _sample_xy(rng, r, clear, *box, cfg, centre, within)
        if xy is None:
            return None
        circles.append((xy, r))
        # the photo display's picture (object -x) faces the robot side (-x); a face-up card lies any way
        facing = cls == "photo" and not is_card(obj)
        out.append((xy, float(rng.uniform(-0.3, 0.3)) if facing else float(rng.uniform(-math.pi, math.pi))))
    return (cxy, cyaw), out


def _add_table(spec, rng, cfg: TaskSceneConfig, base_pos) -> tuple[float, tuple[float, float], float]:
    """Adds the table (top + four legs, wood colour from ``rng``) in front of the trunk;
    returns (near edge x, (half length, half width), top height), m, world frame."""
    x0 = base_pos[0] + 0.1881 + cfg.table_gap
    hx, hy = cfg.table_half
    top = cfg.table_height
    wood = jitter(rng, (0.55, 0.4, 0.28), 0.08)
    t = spec.worldbody.add_geom()
    t.name, t.type = "table_top", mujoco.mjtGeom.mjGEOM_BOX
    t.size, t.pos, t.rgba = [hx, hy, 0.015], [x0 + hx, 0.0, top - 0.015], list(wood)
    t.contype, t.conaffinity = builder.WORLD_CONTYPE, builder.WORLD_CONAFFINITY | OBJ_CONAFFINITY
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        g = spec.worldbody.add_geom()
        g.name, g.type = f"table_leg{i}", mujoco.mjtGeom.mjGEOM_BOX
        g.size = [0.02, 0.02, (top - 0.03) / 2]
        g.pos = [x0 + hx + sx * (hx - 0.04), sy * (hy - 0.04), (top - 0.03) / 2]
        g.rgba = list(wood)
        g.contype, g.conaffinity = 0, 0
    return x0, (hx, hy), top


def build_task_scene(task: str | TaskSpec, seed: int, config: TaskSceneConfig | None = None) -> TaskScene:
    """Builds the scene of ``task`` from ``seed`` (module docstring); same inputs, same scene.

    Raises:
      ValueError for an unknown task; RuntimeError if an object cannot be placed.
    """
    spec_t = get_task(task)
    cfg = config or TaskSceneConfig()
    rng = np.random.default_rng([int(seed), 7_3])
    spec, base_pos, legs = _robot_spec(cfg)
    spec.modelname = f"{spec_t.name}_{seed}"
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 640, 480
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]

    x0, (hx, hy), top = _add_table(spec, rng, cfg, base_pos)

    (pxl, pxh), (pyl, pyh) = cfg.pick_region
    lo_pick, hi_pick = np.array([pxl, pyl]), np.array([pxh, pyh])
    lo_tab, hi_tab = np.array([x0 + 0.03, -hy + 0.03]), np.array([x0 + 2 * hx - 0.03, hy - 0.03])
    yaw_axis = base_pos[:2] + np.asarray(ARM.mount_pos[:2])
    size = ORDERED_BOWL_RADIUS if spec_t.ordered else None
    cont = make_task_object(spec_t.container, rng, size)
    objs = [("pick", cls, make_task_object(cls, rng, ORDERED_SIZES.get(cls) if spec_t.ordered else None))
            for cls in spec_t.picks]
    table_rgb = np.asarray(spec.geom("table_top").rgba[:3], np.float64)
    objs += [("distractor", cls, _distractor(cls, i, spec_t, objs[0][2], rng, table_rgb))
             for i, cls in enumerate(spec_t.distractors)]
    near = frozenset(len(spec_t.picks) + i for i in spec_t.near)
    layout = None
    for _ in range(cfg.max_layouts):   # whole layouts are redrawn (same rng) until all fit
        layout = _layout(rng, cont, objs, cfg, (lo_pick, hi_pick), (lo_tab, hi_tab), yaw_axis, near)
        if layout is not None:
            break
    if layout is None:
        raise RuntimeError(f"{spec_t.name} seed {seed}: no layout in {cfg.max_layouts} tries fits the "
                           f"{spec_t.container} and {len(objs)} objects in the workspace")
    (cxy, cyaw), poses_xy = layout
    cpos = np.array([cxy[0], cxy[1], top])
    if spec_t.container == "bowl":
        inner, floor, rim = _add_bowl(spec, cont, "container", cpos, cyaw)
    else:
        inner, floor, rim = _add_basket(spec, cont, "container", cpos, cyaw)
    placed = []
    for (role, cls, obj), (xy, yaw) in zip(objs, poses_xy):
        name = f"{role}{len(placed)}_{cls}"
        geoms = _add_free_object(spec, obj, name, (xy[0], xy[1], top), yaw, cfg)
        placed.append((role, cls, obj, name, geoms, yaw))

    # a movable world camera for the grounding renders (jaxemg.sim.task_views); no physics
    cam = spec.worldbody.add_camera()
    cam.name, cam.fovy, cam.pos = VIEW_CAMERA, float(ARM.camera_fovy), [0.0, 0.0, 1.0]
    model = spec.compile()
    return _task_scene(spec_t, int(seed), cfg, model, placed, (cpos, cyaw, inner, floor, rim), base_pos, legs)


def _task_scene(spec_t: TaskSpec, seed: int, cfg: TaskSceneConfig, model: mujoco.MjModel, placed, container_geom,
                base_pos: np.ndarray, legs: np.ndarray) -> TaskScene:
    """The :class:`TaskScene` of a compiled ``model``: object and container records (ids, addresses,
    grasps), qpos / ctrl slices and the initial state (legs at ``legs``, arm at HOME_Q, open gripper).
    ``placed``: (role, class, ObjectModel, body name, geom names, yaw) per free object;
    ``container_geom``: (position (3,) m, yaw rad, inner half-size, floor and rim heights above the top, m)."""
    cpos, cyaw, inner, floor, rim = container_geom
    top = cfg.table_height
    jid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
    gid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    bid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
    infos = []
    for role, cls, obj, name, geoms, yaw in placed:
        g, gyaw = _grasp(cls, obj)
        infos.append(TaskObject(
            role=role, class_name=cls, body=name, body_id=bid(name),
            qpos_adr=int(model.jnt_qposadr[jid(f"{name}_free")]), geom_ids=tuple(gid(n) for n in geoms),
            yaw=yaw, center_offset=np.asarray(obj.center, np.float64), half_size=np.asarray(obj.half_size),
            radius=obj.footprint_radius, grasp=g, grasp_yaw=gyaw))
    container = Container(class_name=spec_t.container, body_id=bid("container"), pos=cpos, yaw=cyaw,
                          inner_half=np.asarray(inner, np.float64), round=spec_t.container == "bowl",
                          floor_z=top + floor, rim_z=top + rim)

    a0 = int(model.jnt_qposadr[jid("arm_yaw_joint")])
    f0 = int(model.jnt_qposadr[jid("finger_left_joint")])
    l0 = int(model.jnt_qposadr[jid("FL_hip_joint")])
    v0 = int(model.jnt_dofadr[jid("arm_yaw_joint")])
    aid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n)  # noqa: E731
    ac0, fc0 = aid("arm_yaw"), aid("finger_left")

    qpos = model.qpos0.copy()
    qpos[l0:l0 + 12] = legs
    qpos[a0:a0 + 6] = HOME_Q
    qpos[f0:f0 + 2] = ARM.finger_range[1]
    ctrl = np.zeros(model.nu)
    ctrl[0:12] = legs
    ctrl[ac0:ac0 + 6] = HOME_Q
    ctrl[fc0:fc0 + 2] = ARM.finger_range[1]
    return TaskScene(
        task=spec_t, seed=seed, config=cfg, model=model, objects=tuple(infos), container=container,
        base_pos=base_pos, base_quat=np.array([1.0, 0.0, 0.0, 0.0]), table_top=top,
        arm_qpos=slice(a0, a0 + 6), arm_qvel=slice(v0, v0 + 6), finger_qpos=slice(f0, f0 + 2),
        leg_qpos=slice(l0, l0 + 12), arm_ctrl=slice(ac0, ac0 + 6), finger_ctrl=slice(fc0, fc0 + 2),
        finger_geoms=(gid("finger_left_pad"), gid("finger_right_pad")),
        wrist_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "wrist_cam"),
        init_qpos=qpos, init_ctrl=ctrl, view_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, VIEW_CAMERA))
