"""Manipulation tasks of the VLA policy in MuJoCo: task specs, physical scenes, success detectors.

Tasks (:data:`TASKS`, the paper's four; ``../shared/research/vla.md``):

  ``banana_to_bowl``            "put the banana in the bowl"
  ``bottle_to_basket``          "put the bottle in the basket"
  ``ordered_into_bowl``         "put the toy, then the banana, then the bottle in the bowl"
  ``cluttered_banana_to_bowl``  banana-to-bowl with four distractors on the table

Scene (:func:`build_task_scene`, one integer seed -> one scene, ``numpy.random.default_rng``):

* World frame: z up, the Go2 base at (0, 0, stand height) facing +x.
* **Base fixed.** The Go2 + arm of :mod:`jaxemg.robot.builder` with its free joint removed:
  the trunk is welded to the world at the kinematic ``stand`` pose (0.335 m, feet on the
  floor), the legs are held at the stand pose by their own position servos. This is the
  simplest robust stand-in for "standing Go2" (the posture policy is not simulated here);
  base pose = :attr:`TaskScene.base_pos` / :attr:`TaskScene.base_quat`.
* A table (box top, :attr:`TaskSceneConfig.table_height`, default 0.30 m = the paper's lowest
  height) whose near edge is ``table_gap`` in front of the trunk.
* Objects from :mod:`jaxemg.sim.objects` (same procedural builders as the grounding scenes),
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
  :mod:`jaxemg.policy.task_views`; it does not change the physics).
* Physics: ``timestep = 1 / (fps * substeps)`` (default 1/480 s), implicit-fast integrator,
  elliptic friction cones, 30 solver iterations.

Contact bits (``contype`` / ``conaffinity``): robot 1/2 and world 2/1 as in the builder (the
robot only touches the floor), objects 4/7 (touch robot, world, each other), finger pads 8/6
(touch objects and the table, not the robot).

Joint layout of the compiled model (no free base joint): qpos[0:12] legs, qpos[12:18] arm
J1..J6, qpos[18:20] fingers, then 7 per free object (position + wxyz quaternion);
:attr:`TaskScene.arm_qpos` etc. hold the addresses. ctrl: 12 legs, 6 arm, 2 fingers.

Success (:class:`SuccessTracker`): a pick object is *placed* when its centre (body origin at
the centre of its bounds) is inside the container's inner footprint (a circle of radius
``inner_radius`` for the bowl, the inner rectangle of the basket, in the container frame),
below the container's rim height, and no finger pad touches it (released). A task succeeds
when every pick object is placed at the same time; the ordered task also needs their first
placements in the instruction order.
"""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from jaxemg.robot import builder, poses
from jaxemg.sim import objects as O

OBJ_CONTYPE, OBJ_CONAFFINITY = 4, 7
FINGER_CONTYPE, FINGER_CONAFFINITY = 8, 6
BOWL_WALL_SEGMENTS = 16
FINGERS = ("finger_left", "finger_right")
VIEW_CAMERA = "jaxemg_view"
"""Name of the movable world camera of every task scene (grounding views, :mod:`jaxemg.policy.task_views`)."""
HOME_Q: tuple[float, ...] = (0.0, -1.25, 1.43, 0.0, 1.39, 0.0)
"""(6,) arm joints of the task start / end pose, rad: TCP about (0.28, 0, 0.56) m in the world
(0.26 m above the table), pointing down, wrist camera looking at the table (IK, fixed base)."""


# ----------------------------------------------------------------------------- task specs


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One manipulation task.

    Attributes:
      name: key in :data:`TASKS`.
      instruction: the language instruction (embedded offline for the policy).
      picks: classes to pick, in the order they must be placed.
      container: class of the container ("bowl" or "basket").
      distractors: classes of the distractor objects (free bodies, never picked).
      ordered: success needs the placements in ``picks`` order.
    """

    name: str
    instruction: str
    picks: tuple[str, ...]
    container: str
    distractors: tuple[str, ...] = ()
    ordered: bool = False


TASKS: dict[str, TaskSpec] = {
    "banana_to_bowl": TaskSpec("banana_to_bowl", "put the banana in the bowl", ("banana",), "bowl"),
    "bottle_to_basket": TaskSpec("bottle_to_basket", "put the bottle in the basket", ("bottle",), "basket"),
    "ordered_into_bowl": TaskSpec("ordered_into_bowl",
                                  "put the toy, then the banana, then the bottle in the bowl",
                                  ("plush_toy", "banana", "bottle"), "bowl", ordered=True),
    "cluttered_banana_to_bowl": TaskSpec("cluttered_banana_to_bowl", "put the banana in the bowl",
                                         ("banana",), "bowl", ("cube", "cylinder", "mug", "cube")),
}
"""The four tasks of the paper (issue 7 item 3)."""


def get_task(name: str) -> TaskSpec:
    """The :data:`TASKS` entry ``name`` (ValueError naming the known tasks otherwise)."""
    if isinstance(name, TaskSpec):
        return name
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {name!r}; known: {', '.join(TASKS)}") from None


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


@dataclasses.dataclass(frozen=True)
class TaskSceneConfig:
    """Scene parameters (lengths in metres)."""

    fps: int = 30
    """Control rate, Hz (joint targets are recorded at this rate)."""
    substeps: int = 16
    """Physics steps per control step (timestep = 1 / (fps * substeps))."""
    table_height: float = 0.30
    """Table top height above the floor."""
    table_gap: float = 0.03
    """Gap between the trunk's front face and the table's near edge."""
    table_half: tuple[float, float] = (0.22, 0.35)
    """(x, y) half-extents of the table top."""
    pick_region: tuple[tuple[float, float], tuple[float, float]] = ((0.25, 0.40), (-0.24, 0.24))
    """((x lo, x hi), (y lo, y hi)) of the pick objects' and container's centres, base frame."""
    reach: float = 0.34
    """Largest horizontal distance of a pick object's or the container's centre from the arm's
    yaw axis (top-down grasps are IK-feasible to about 0.40 m at this table height)."""
    min_gap: float = 0.02
    """Smallest clearance between footprint circles of two objects."""
    object_friction: float = 1.0
    finger_friction: float = 1.5
    finger_kp: float = 400.0
    """Finger servo gain, N/m (the builder's 200 squeezes too softly for a 0.1 kg bottle)."""
    arm_kp_scale: float = 3.0
    """Multiplier of the builder's arm joint gains (kp and kd)."""
    solver_iterations: int = 30
    max_tries: int = 200
    """Position draws per object within one layout."""
    max_layouts: int = 50
    """Layouts drawn before giving up."""

    @property
    def timestep(self) -> float:
        return 1.0 / (self.fps * self.substeps)


# ----------------------------------------------------------------------------- scene data


@dataclasses.dataclass(frozen=True)
class TaskObject:
    """A free object of a task scene (world frame at reset, metres / radians).

    Attributes:
      role: "pick" or "distractor".
      class_name: object class.
      body: MuJoCo body name; body_id its id.
      qpos_adr: address of its free joint in qpos (position 3 + quaternion 4).
      geom_ids: ids of its collision geoms.
      yaw: initial yaw about z, radians.
      center_offset: (3,) object-frame centre of its bounds relative to the footprint origin.
      half_size: (3,) half-extents of its bounds in the object frame.
      radius: footprint radius (any yaw).
      grasp: (3,) object-frame grasp point (TCP target) relative to the body origin.
      grasp_yaw: yaw of the finger closing axis relative to the object's yaw, radians.
    """

    role: str
    class_name: str
    body: str
    body_id: int
    qpos_adr: int
    geom_ids: tuple[int, ...]
    yaw: float
    center_offset: np.ndarray
    half_size: np.ndarray
    radius: float
    grasp: np.ndarray
    grasp_yaw: float


@dataclasses.dataclass(frozen=True)
class Container:
    """The (static) container.

    Attributes:
      class_name: "bowl" or "basket".
      body_id: MuJoCo body id.
      pos: (3,) footprint centre on the table top, world, metres.
      yaw: rotation about z, radians.
      inner_half: (2,) inner footprint: (radius, radius) for the bowl, (hx, hy) for the basket.
      round: True for the bowl (circular footprint).
      floor_z: world z of the inner floor; rim_z: world z of the rim.
    """

    class_name: str
    body_id: int
    pos: np.ndarray
    yaw: float
    inner_half: np.ndarray
    round: bool
    floor_z: float
    rim_z: float

    def contains(self, p: np.ndarray) -> bool:
        """Whether world point ``p`` (3,) lies inside the footprint and below the rim."""
        d = np.asarray(p, np.float64)[:2] - self.pos[:2]
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        if self.round:
            inside = float(np.hypot(*local)) < self.inner_half[0]
        else:
            inside = bool(np.all(np.abs(local) < self.inner_half))
        return inside and self.floor_z - 0.01 < float(p[2]) < self.rim_z

    def place_points(self, n: int) -> np.ndarray:
        """(n, 2) world (x, y) drop points inside the footprint (centre for n = 1, else a ring)."""
        if n == 1:
            return self.pos[None, :2].copy()
        r = 0.45 * float(np.min(self.inner_half))
        ang = self.yaw + math.pi + 2 * math.pi * np.arange(n) / n
        return self.pos[:2] + r * np.stack([np.cos(ang), np.sin(ang)], 1)


@dataclasses.dataclass
class TaskScene:
    """A built task scene.

    Attributes:
      task: the :class:`TaskSpec`; seed: the scene seed; config: the :class:`TaskSceneConfig`.
      model: compiled ``MjModel`` (module docstring for the layout).
      objects: pick objects first (in ``task.picks`` order), then distractors.
      container: the :class:`Container`.
      base_pos: (3,) / base_quat: (4,) fixed Go2 base pose, world (wxyz).
      table_top: z of the table top, metres.
      arm_qpos, finger_qpos: slices of qpos; arm_qvel: slice of qvel; leg_qpos: slice of qpos.
      arm_ctrl, finger_ctrl: slices of ctrl.
      finger_geoms: ids of the two finger pad geoms.
      wrist_camera: id of camera ``wrist_cam``.
      view_camera: id of the movable world camera :data:`VIEW_CAMERA` (no physics; renderers
        move it, :mod:`jaxemg.policy.task_views`).
      init_qpos: (nq,) reset state; init_ctrl: (nu,) reset controls.
    """

    task: TaskSpec
    seed: int
    config: TaskSceneConfig
    model: mujoco.MjModel
    objects: tuple[TaskObject, ...]
    container: Container
    base_pos: np.ndarray
    base_quat: np.ndarray
    table_top: float
    arm_qpos: slice
    arm_qvel: slice
    finger_qpos: slice
    leg_qpos: slice
    arm_ctrl: slice
    finger_ctrl: slice
    finger_geoms: tuple[int, ...]
    wrist_camera: int
    init_qpos: np.ndarray
    init_ctrl: np.ndarray
    view_camera: int = -1

    @property
    def picks(self) -> tuple[TaskObject, ...]:
        return tuple(o for o in self.objects if o.role == "pick")

    def reset(self, data: mujoco.MjData) -> None:
        """Puts ``data`` in the reset state (qpos, ctrl; zero velocities) and runs mj_forward."""
        mujoco.mj_resetData(self.model, data)
        data.qpos[:] = self.init_qpos
        data.ctrl[:] = self.init_ctrl
        mujoco.mj_forward(self.model, data)

    def object_center(self, data: mujoco.MjData, k: int) -> np.ndarray:
        """(3,) world centre of the bounds of object ``k`` (index into :attr:`objects`)."""
        o = self.objects[k]
        return data.xpos[o.body_id] + data.xmat[o.body_id].reshape(3, 3) @ o.center_offset


# ----------------------------------------------------------------------------- objects


def scale_object(obj: O.ObjectModel, s: float | tuple[float, float, float]) -> O.ObjectModel:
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


def _banana_length(obj: O.ObjectModel) -> float:
    lo, hi = obj.bounds()
    return float(hi[0] - lo[0])


def make_task_object(class_name: str, rng: np.random.Generator, size: float | None = None) -> O.ObjectModel:
    """A procedural object of :mod:`jaxemg.sim.objects` scaled to :data:`CLASS_SIZES` (or ``size``)."""
    obj = O.make_object(class_name, rng)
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


def _grasp(class_name: str, obj: O.ObjectModel) -> tuple[np.ndarray, float]:
    """(object-frame TCP grasp point (3,), finger-axis yaw) of a top-down grasp."""
    lo, hi = obj.bounds()
    if class_name == "banana":
        # middle capsule (part 0), fingers across it (closing along object y)
        p = np.asarray(obj.parts[0].pos, np.float64)
        return np.array([p[0], p[1], 0.6 * hi[2]]), 0.0
    if class_name == "bottle":
        # around the neck, 1 cm below the cap
        return np.array([0.0, 0.0, hi[2] - obj.parts[3].size[1] * 2 - 0.01]), 0.0
    if class_name == "plush_toy":
        head_z = obj.parts[1].pos[2]
        return np.array([0.0, 0.0, head_z]), 0.0   # closing along y: across the head, between ears
    return np.array([0.0, 0.0, 0.6 * hi[2]]), 0.0


def _add_free_object(spec, obj: O.ObjectModel, name: str, pos, yaw: float, cfg: TaskSceneConfig) -> list[str]:
    body = spec.worldbody.add_body()
    body.name = name
    body.pos = [float(pos[0]), float(pos[1]), float(pos[2])]
    body.quat = list(O.yaw_quat(yaw))
    fj = body.add_freejoint()
    fj.name = f"{name}_free"
    names = O.add_object(spec, body, obj, name)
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


def _add_bowl(spec, obj: O.ObjectModel, name: str, pos, yaw: float) -> tuple[np.ndarray, float, float]:
    """Static bowl: visual mesh + collision floor and wall ring; returns (inner_half, floor, rim)."""
    body = spec.worldbody.add_body()
    body.name = name
    body.pos, body.quat = [float(x) for x in pos], list(O.yaw_quat(yaw))
    for n in O.add_object(spec, body, obj, name):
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
        w.quat = list(O.yaw_quat(a))
        walls.append(w)
    for w in walls:
        w.contype, w.conaffinity, w.group = builder.WORLD_CONTYPE, OBJ_CONAFFINITY, 3
        w.rgba = [0.5, 0.5, 0.5, 0.0]
    return np.array([r_wall, r_wall]), t, h


def _add_basket(spec, obj: O.ObjectModel, name: str, pos, yaw: float) -> tuple[np.ndarray, float, float]:
    body = spec.worldbody.add_body()
    body.name = name
    body.pos, body.quat = [float(x) for x in pos], list(O.yaw_quat(yaw))
    for n in O.add_object(spec, body, obj, name):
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
    from jaxemg.robot.arm_params import ARM

    for link in ARM.links:
        spec.body(link.name).gravcomp = 1.0
        a = spec.actuator(link.name)
        kp, kd = link.kp * cfg.arm_kp_scale, link.kd * cfg.arm_kp_scale
        a.gainprm = [kp] + [0.0] * 9
        a.biasprm = [0.0, -kp, -kd] + [0.0] * 7
    for f in FINGERS:
        spec.body(f).gravcomp = 1.0
    return spec, np.array([0.0, 0.0, height]), legs


def _sample_xy(rng, r, circles, lo, hi, cfg, reach_centre=None) -> np.ndarray | None:
    a, b = np.asarray(lo) + 0.0, np.asarray(hi) + 0.0
    for _ in range(cfg.max_tries):
        p = rng.uniform(a, b)
        if reach_centre is not None and np.linalg.norm(p - reach_centre) > cfg.reach:
            continue
        if all(np.linalg.norm(p - q) >= r + rq + cfg.min_gap for q, rq in circles):
            return p
    return None


def _layout(rng, cont, objs, cfg, pick_box, table_box, yaw_axis):
    """Container (xy, yaw) and per-object (xy, yaw), or None when something does not fit."""
    circles: list[tuple[np.ndarray, float]] = []
    cr = cont.footprint_radius
    cxy = _sample_xy(rng, cr, circles, *pick_box, cfg, yaw_axis)
    if cxy is None:
        return None
    circles.append((cxy, cr))
    cyaw = float(rng.uniform(-0.3, 0.3)) if cont.class_name == "basket" else float(rng.uniform(0, 2 * math.pi))
    out = []
    for role, _, obj in objs:
        box, centre = (pick_box, yaw_axis) if role == "pick" else (table_box, None)
        r = obj.footprint_radius
        xy = _sample_xy(rng, r, circles, *box, cfg, centre)
        if xy is None:
            return None
        circles.append((xy, r))
        out.append((xy, float(rng.uniform(-math.pi, math.pi))))
    return (cxy, cyaw), out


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

    # table
    x0 = base_pos[0] + 0.1881 + cfg.table_gap
    hx, hy = cfg.table_half
    top = cfg.table_height
    wood = O.jitter(rng, (0.55, 0.4, 0.28), 0.08)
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

    (pxl, pxh), (pyl, pyh) = cfg.pick_region
    lo_pick, hi_pick = np.array([pxl, pyl]), np.array([pxh, pyh])
    lo_tab, hi_tab = np.array([x0 + 0.03, -hy + 0.03]), np.array([x0 + 2 * hx - 0.03, hy - 0.03])

    from jaxemg.robot.arm_params import ARM

    yaw_axis = base_pos[:2] + np.asarray(ARM.mount_pos[:2])
    size = ORDERED_BOWL_RADIUS if spec_t.ordered else None
    cont = make_task_object(spec_t.container, rng, size)
    objs = [("pick", cls, make_task_object(cls, rng, ORDERED_SIZES.get(cls) if spec_t.ordered else None))
            for cls in spec_t.picks]
    objs += [("distractor", cls, make_task_object(cls, rng)) for cls in spec_t.distractors]
    layout = None
    for _ in range(cfg.max_layouts):   # whole layouts are redrawn (same rng) until all fit
        layout = _layout(rng, cont, objs, cfg, (lo_pick, hi_pick), (lo_tab, hi_tab), yaw_axis)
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

    # a movable world camera for the grounding renders (jaxemg.policy.task_views); no physics
    cam = spec.worldbody.add_camera()
    cam.name, cam.fovy, cam.pos = VIEW_CAMERA, float(ARM.camera_fovy), [0.0, 0.0, 1.0]
    model = spec.compile()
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
    from jaxemg.robot.arm_params import ARM

    qpos = model.qpos0.copy()
    qpos[l0:l0 + 12] = legs
    qpos[a0:a0 + 6] = HOME_Q
    qpos[f0:f0 + 2] = ARM.finger_range[1]
    ctrl = np.zeros(model.nu)
    ctrl[0:12] = legs
    ctrl[ac0:ac0 + 6] = HOME_Q
    ctrl[fc0:fc0 + 2] = ARM.finger_range[1]
    return TaskScene(
        task=spec_t, seed=int(seed), config=cfg, model=model, objects=tuple(infos), container=container,
        base_pos=base_pos, base_quat=np.array([1.0, 0.0, 0.0, 0.0]), table_top=top,
        arm_qpos=slice(a0, a0 + 6), arm_qvel=slice(v0, v0 + 6), finger_qpos=slice(f0, f0 + 2),
        leg_qpos=slice(l0, l0 + 12), arm_ctrl=slice(ac0, ac0 + 6), finger_ctrl=slice(fc0, fc0 + 2),
        finger_geoms=(gid("finger_left_pad"), gid("finger_right_pad")),
        wrist_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "wrist_cam"),
        init_qpos=qpos, init_ctrl=ctrl, view_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, VIEW_CAMERA))


# ----------------------------------------------------------------------------- success


def finger_contact(scene: TaskScene, data: mujoco.MjData, k: int) -> bool:
    """Whether a finger pad touches object ``k`` (index into ``scene.objects``)."""
    geoms = set(scene.objects[k].geom_ids)
    fingers = set(scene.finger_geoms)
    for i in range(data.ncon):
        c = data.contact[i]
        a, b = int(c.geom1), int(c.geom2)
        if (a in fingers and b in geoms) or (b in fingers and a in geoms):
            return True
    return False


def in_container(scene: TaskScene, data: mujoco.MjData, k: int) -> bool:
    """Whether the centre of object ``k`` is inside the container footprint, below the rim."""
    return scene.container.contains(scene.object_center(data, k))


def placed(scene: TaskScene, data: mujoco.MjData, k: int) -> bool:
    """Object ``k`` is in the container and released (no finger contact)."""
    return in_container(scene, data, k) and not finger_contact(scene, data, k)


class SuccessTracker:
    """Success detector of a task, updated once per control step.

    Attributes:
      first_placed: per pick object, the first step at which it was placed (-1 = not yet).
      success_step: first step at which the task succeeded (-1 = not yet).
    """

    def __init__(self, scene: TaskScene):
        self.scene = scene
        self.picks = [k for k, o in enumerate(scene.objects) if o.role == "pick"]
        self.first_placed = [-1] * len(self.picks)
        self.success_step = -1
        self._step = 0

    def status(self, data: mujoco.MjData) -> list[bool]:
        """Placed flags of the pick objects now."""
        return [placed(self.scene, data, k) for k in self.picks]

    def order_ok(self) -> bool:
        """Every pick placed at least once, first placements in the instruction order."""
        fp = self.first_placed
        if min(fp) < 0:
            return False
        return (not self.scene.task.ordered) or all(a < b for a, b in zip(fp[:-1], fp[1:]))

    def update(self, data: mujoco.MjData) -> bool:
        """Records step ``t`` (call once per control step); returns success now."""
        now = self.status(data)
        for i, p in enumerate(now):
            if p and self.first_placed[i] < 0:
                self.first_placed[i] = self._step
        ok = all(now) and self.order_ok()
        if ok and self.success_step < 0:
            self.success_step = self._step
        self._step += 1
        return ok

    @property
    def success(self) -> bool:
        return self.success_step >= 0


def task_success(scene: TaskScene, data: mujoco.MjData) -> bool:
    """Instantaneous success (ignores the order; use :class:`SuccessTracker` for ordered tasks)."""
    return all(placed(scene, data, k) for k, o in enumerate(scene.objects) if o.role == "pick")
