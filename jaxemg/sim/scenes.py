"""Procedural tabletop scenes (MuJoCo, built with ``mujoco.MjSpec``) for grounding and splatting.

:func:`make_tabletop_scene` draws, from one integer seed (``numpy.random.default_rng``):

* the support: a table (top + four legs), a solid platform (the paper's height-shift tests use
  tops at 0.30 / 0.60 / 0.75 m) or the bare floor, centred at ``support_center``;
* optionally a photo display (a small upright picture frame near the back edge, +x, or next to
  the target (``photo_near_target``), facing the robot side at -x, whose picture is a blob in
  the target's main colour with a stripe of its secondary colour: a planar look-alike for the
  grounding's planar-distractor check);
* the target object (class ``target_class`` or one drawn from ``target_classes``) and up to
  ``num_distractors`` distractors (classes drawn from ``distractor_classes``, by default never
  the target's class), each at a random position and yaw on the support.

Objects are static bodies (no joints), resting on the support top. Placement is rejection
sampling of footprint circles (:attr:`jaxemg.sim.objects.ObjectModel.footprint_radius`, which
contains the object for any yaw) that keep ``min_gap`` between each other and ``edge_margin``
to the support's edges, so objects never overlap. A distractor that cannot be placed in
``max_tries`` draws is dropped and counted in :attr:`Scene.num_dropped` (the target must fit).

Instance ids: 0 = scene structure (floor, table, platform), 1..N = objects in placement order
(the photo display first when present, then the target, then distractors); ``Scene.objects[k-1]``
describes instance k. The model has one free-standing world camera, ``"jaxemg_view"``, which
:mod:`jaxemg.sim.render` moves to each requested view. World frame: z up, the robot notionally
at the origin facing +x.
"""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from jaxemg.sim.geometry_np import yaw_quat, yaw_rot
from jaxemg.sim.mjspec_objects import add_object, add_texture_material
from jaxemg.sim.object_builders import BUILDERS, jitter, make_object
from jaxemg.sim.object_classes import CLASS_NAMES, DISTRACTOR_CLASSES, TARGET_CLASSES, class_index
from jaxemg.sim.objects import ObjectModel, Texture
from jaxemg.sim.photo_display import photo_display

VIEW_CAMERA = "jaxemg_view"
SUPPORTS = ("table", "platform", "floor")
PAPER_HEIGHTS = (0.30, 0.60, 0.75)


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Parameters of :func:`make_tabletop_scene` (lengths in metres)."""

    support: str = "table"
    """What the objects stand on: "table" (top + legs), "platform" (solid box) or "floor"."""
    support_height: float = 0.75
    """Height of the table/platform top above the floor (ignored for "floor"); the paper's
    settings are 0.30, 0.60 and 0.75."""
    support_center: tuple[float, float] = (0.75, 0.0)
    """(x, y) centre of the support top (for "floor": of the area objects are placed in)."""
    support_half: tuple[float, float] = (0.40, 0.30)
    """(x, y) half-extents of the support top / placement area."""
    target_class: str | None = None
    """Class of the target object; None draws one from ``target_classes``."""
    target_classes: tuple[str, ...] = TARGET_CLASSES
    """Classes the target is drawn from when ``target_class`` is None."""
    num_distractors: int = 4
    """Number of distractor objects requested (fewer if they do not fit; see ``Scene.num_dropped``)."""
    distractor_classes: tuple[str, ...] = TARGET_CLASSES + DISTRACTOR_CLASSES
    """Classes distractors are drawn from (uniformly, with replacement)."""
    same_class_distractors: bool = False
    """Allow distractors of the target's class (False removes it from ``distractor_classes``)."""
    photo_display: bool = False
    """Add a photo display picturing the target's colours (a planar distractor)."""
    photo_near_target: float = 0.0
    """Where the photo display stands. 0: anywhere along the support's back edge (+x). > 0: next
    to the target, the gap between their footprint circles at most this (m; at least ``min_gap``),
    its centre no nearer the robot side (-x) than the target's centre minus 5 cm, so that a view
    of the target from the robot side sees the display too (the paper's photo of a banana on a
    tablet stands by the real one). The target is then placed before the display."""
    min_gap: float = 0.02
    """Smallest clearance between the footprint circles of two objects."""
    edge_margin: float = 0.02
    """Smallest clearance between a footprint circle and the support's edge."""
    max_tries: int = 200
    """Placement draws per object before giving up."""
    offscreen_size: tuple[int, int] = (1280, 1024)
    """(width, height) of MuJoCo's offscreen framebuffer: the largest image that can be rendered."""
    znear: float = 0.01
    """Near clipping distance of rendered views (nothing closer is seen)."""
    zfar: float = 10.0
    """Far clipping distance of rendered views."""
    shadows: bool = True
    """Directional light casts shadows."""

    def validate(self) -> "SceneConfig":
        """Raises ValueError naming the first bad field; returns self."""
        if self.support not in SUPPORTS:
            raise ValueError(f"support: expected one of {SUPPORTS}, got {self.support!r}")
        if self.support != "floor" and not 0.05 <= self.support_height <= 2.0:
            raise ValueError(f"support_height: expected 0.05..2.0 m, got {self.support_height}")
        if min(self.support_half) <= 0.05:
            raise ValueError(f"support_half: expected half-extents > 0.05 m, got {self.support_half}")
        classes = [self.target_class] if self.target_class is not None else list(self.target_classes)
        if not classes:
            raise ValueError("target_classes: empty")
        for field, names in (("target_class(es)", classes), ("distractor_classes", self.distractor_classes)):
            for n in names:
                if n not in BUILDERS:
                    raise ValueError(f"{field}: unknown class {n!r}; known: {', '.join(BUILDERS)}")
        if self.num_distractors < 0:
            raise ValueError(f"num_distractors: must be >= 0, got {self.num_distractors}")
        if self.num_distractors and not self.distractor_classes:
            raise ValueError("distractor_classes: empty but num_distractors > 0")
        if self.min_gap < 0 or self.edge_margin < 0:
            raise ValueError("min_gap / edge_margin: must be >= 0")
        if self.max_tries < 1:
            raise ValueError("max_tries: must be >= 1")
        if self.photo_near_target < 0 or (0 < self.photo_near_target < self.min_gap):
            raise ValueError(f"photo_near_target: expected 0 or >= min_gap ({self.min_gap} m), got {self.photo_near_target}")
        if min(self.offscreen_size) < 1:
            raise ValueError(f"offscreen_size: must be positive, got {self.offscreen_size}")
        if not 0 < self.znear < self.zfar:
            raise ValueError(f"znear/zfar: need 0 < znear < zfar, got {self.znear}, {self.zfar}")
        return self


@dataclasses.dataclass(frozen=True)
class ObjectInfo:
    """Ground truth of one object instance (world frame, metres).

    Attributes:
      instance_id: id in segmentation masks (>= 1).
      class_name: entry of :data:`jaxemg.sim.object_classes.CLASS_NAMES`.
      class_id: its index in ``CLASS_NAMES``.
      body: MuJoCo body name (``f"obj{instance_id}"``).
      geom_ids: MuJoCo geom ids of the object's parts (part order).
      base: (3,) object origin: footprint centre on the support top.
      yaw: rotation about world z, radians.
      center: (3,) centre of the object's bounding box (object-frame bounds, rotated).
      half_size: (3,) half-extents of the bounds in the object frame (before the yaw).
      radius: footprint radius used for placement.
      anchor: (3,) the centre of the bounds of the object's main part (``parts[0]``): inside
        that part, except for the bowl (one concave mesh), where it lies in the cavity right
        above the bowl's inner bottom. Any ray to it first meets the object itself unless
        another object is in the way.
      is_target: the target object.
      depicts: for the photo display, the class pictured (the target's); else None.
    """

    instance_id: int
    class_name: str
    class_id: int
    body: str
    geom_ids: tuple[int, ...]
    base: np.ndarray
    yaw: float
    center: np.ndarray
    half_size: np.ndarray
    radius: float
    anchor: np.ndarray
    is_target: bool = False
    depicts: str | None = None

    @property
    def position(self) -> np.ndarray:
        """Alias of :attr:`center`."""
        return self.center


@dataclasses.dataclass
class Scene:
    """A generated scene.

    Attributes:
      model: compiled ``MjModel`` (offscreen framebuffer ``config.offscreen_size``; clipping
        planes at ``config.znear`` / ``config.zfar`` metres).
      objects: ``objects[k - 1]`` describes instance k.
      target_id: instance id of the target.
      geom_instance: (ngeom,) int32, instance id of every geom (0 = structure).
      support_top: z of the surface the objects stand on, metres.
      num_dropped: distractors requested but not placed.
      config: the config used; seed: the seed used.
      class_names: class vocabulary (``object_classes.CLASS_NAMES``).
      view_camera: id of the movable camera ``"jaxemg_view"``.
    """

    model: mujoco.MjModel
    objects: tuple[ObjectInfo, ...]
    target_id: int
    geom_instance: np.ndarray
    support_top: float
    num_dropped: int
    config: SceneConfig
    seed: int
    class_names: tuple[str, ...]
    view_camera: int

    @property
    def target(self) -> ObjectInfo:
        return self.objects[self.target_id - 1]

    @property
    def target_pos(self) -> np.ndarray:
        """(3,) ground-truth target position: centre of the target's bounding box, metres."""
        return self.target.center

    @property
    def num_instances(self) -> int:
        """Number of instance ids including 0 (structure)."""
        return len(self.objects) + 1

    @property
    def class_ids(self) -> np.ndarray:
        """(num_instances,) int32 class index of every instance id (0 -> "background")."""
        return np.asarray([0] + [o.class_id for o in self.objects], np.int32)

    def instance(self, instance_id: int) -> ObjectInfo:
        if not 1 <= instance_id <= len(self.objects):
            raise ValueError(f"instance id {instance_id} out of range 1..{len(self.objects)}")
        return self.objects[instance_id - 1]


# ----------------------------------------------------------------------------- support


def _add_box(body, name, half, pos, rgba) -> None:
    g = body.add_geom()
    g.name, g.type = name, mujoco.mjtGeom.mjGEOM_BOX
    g.size, g.pos, g.rgba = list(half), list(pos), list(rgba)


def _add_support(spec: mujoco.MjSpec, cfg: SceneConfig, rng: np.random.Generator) -> tuple[float, list[str]]:
    """Floor plus table/platform; returns (support top z, structure geom names)."""
    wb = spec.worldbody
    floor = wb.add_geom()
    floor.name, floor.type = "floor", mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [5.0, 5.0, 0.1]
    floor.material = add_texture_material(
        spec, "floor", Texture("checker", (0.42, 0.42, 0.44), (0.36, 0.36, 0.38), size=128, repeat=(10, 10)))
    names = ["floor"]
    (cx, cy), (hx, hy), h = cfg.support_center, cfg.support_half, cfg.support_height
    if cfg.support == "floor":
        return 0.0, names
    wood = jitter(rng, (0.55, 0.4, 0.28), 0.08)
    if cfg.support == "platform":
        _add_box(wb, "platform", (hx, hy, h / 2), (cx, cy, h / 2), wood)
        return float(h), names + ["platform"]
    top_t = 0.015
    _add_box(wb, "table_top", (hx, hy, top_t), (cx, cy, h - top_t), wood)
    names.append("table_top")
    leg = 0.02
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        lh = (h - 2 * top_t) / 2
        _add_box(wb, f"table_leg{i}", (leg, leg, lh), (cx + sx * (hx - 0.05), cy + sy * (hy - 0.05), lh), wood)
        names.append(f"table_leg{i}")
    return float(h), names


# ----------------------------------------------------------------------------- placement


def _place(rng, r, others, lo, hi, cfg, within=None) -> np.ndarray | None:
    """A uniform (x, y) in [lo + r, hi - r] whose circle keeps ``min_gap`` to ``others`` (and,
    with ``within=(centre, d)``, whose centre lies within d of centre)."""
    a, b = lo + r, hi - r
    if np.any(a > b):
        return None
    for _ in range(cfg.max_tries):
        p = rng.uniform(a, b)
        if within is not None and np.linalg.norm(p - within[0]) > within[1]:
            continue
        if all(np.linalg.norm(p - q) >= r + rq + cfg.min_gap for q, rq in others):
            return p
    return None


@dataclasses.dataclass(frozen=True)
class _Placed:
    """An object drawn and placed on the support: footprint centre ``xy`` (2,), yaw radians."""

    obj: ObjectModel
    yaw: float
    xy: np.ndarray
    is_target: bool = False
    depicts: str | None = None

    @property
    def circle(self) -> tuple[np.ndarray, float]:
        """(centre (2,), radius) of the footprint circle."""
        return self.xy, self.obj.footprint_radius


def _place_target(rng, seed: int, cfg: SceneConfig, target: ObjectModel, circles, lo, hi) -> _Placed:
    """The target at a free spot (clear of ``circles``) and a uniform yaw; RuntimeError if it does not fit."""
    r = target.footprint_radius
    xy = _place(rng, r, circles, lo, hi, cfg)
    if xy is None:
        raise RuntimeError(f"scene {seed}: the target {target.class_name} (radius {r:.3f} m) does not fit "
                           f"the support (half-extents {cfg.support_half}, margin {cfg.edge_margin})")
    return _Placed(target, float(rng.uniform(0, 2 * math.pi)), xy, is_target=True)


def _place_near_target(rng, seed: int, cfg: SceneConfig, target: ObjectModel, r: float,
                       lo, hi) -> tuple[_Placed, np.ndarray | None]:
    """The target, then a centre for the display (radius ``r``) within ``photo_near_target`` of it
    and no nearer the robot side (-x) than the target's centre minus 5 cm; where the target's
    neighbourhood holds no display, the target is drawn again (20 tries). Returns (target,
    display centre (2,) or None)."""
    for _ in range(20):
        t = _place_target(rng, seed, cfg, target, [], lo, hi)
        t_xy, t_r = t.circle
        reach = t_r + r + cfg.photo_near_target  # largest centre distance
        # centres in [t - reach, t + reach] with x >= t_x - 0.05; _place keeps r inside its bounds
        box_lo = t_xy - r + np.array([-0.05, -reach])
        xy = _place(rng, r, [t.circle], np.maximum(lo, box_lo), np.minimum(hi, t_xy + reach + r), cfg,
                    within=(t_xy, reach))
        if xy is not None:
            return t, xy
    return t, None


def _place_photo_and_target(rng, seed: int, cfg: SceneConfig, target: ObjectModel, lo, hi) -> list[_Placed]:
    """[photo display, target]: the display along the back edge (+x) and then the target, or with
    ``photo_near_target`` the target first and the display next to it; RuntimeError if either
    does not fit."""
    photo = photo_display(rng, target)
    r = photo.footprint_radius
    near = cfg.photo_near_target > 0
    if near:
        t, xy = _place_near_target(rng, seed, cfg, target, r, lo, hi)
    else:
        back_lo = np.array([hi[0] - 2 * r - 0.05, lo[1]])  # a strip along the back edge (+x)
        xy = _place(rng, r, [], np.maximum(back_lo, lo), hi, cfg)
    if xy is None:
        where = f"within {cfg.photo_near_target} m of the target" if near else "along the back edge"
        raise RuntimeError(f"scene {seed}: the photo display (radius {r:.3f} m) does not fit the support {where}")
    yaw = float(rng.uniform(-0.3, 0.3))  # the picture (object -x) faces the robot side (-x)
    shown = _Placed(photo, yaw, xy, depicts=target.class_name)
    if not near:
        t = _place_target(rng, seed, cfg, target, [shown.circle], lo, hi)
    return [shown, t]


def _place_objects(rng, seed: int, cfg: SceneConfig) -> tuple[list[_Placed], int]:
    """Draws and places the scene's objects in instance order (photo display, target,
    distractors); returns (placed, number of distractors dropped)."""
    center, half = np.asarray(cfg.support_center, np.float64), np.asarray(cfg.support_half, np.float64)
    lo, hi = center - half + cfg.edge_margin, center + half - cfg.edge_margin
    target_class = cfg.target_class or cfg.target_classes[int(rng.integers(len(cfg.target_classes)))]
    target = make_object(target_class, rng)
    pool = [c for c in cfg.distractor_classes if cfg.same_class_distractors or c != target_class]
    if cfg.num_distractors and not pool:
        raise ValueError(f"distractor_classes: none left after removing the target class {target_class!r}")
    if cfg.photo_display:
        placed = _place_photo_and_target(rng, seed, cfg, target, lo, hi)
    else:
        placed = [_place_target(rng, seed, cfg, target, [], lo, hi)]
    circles = [p.circle for p in placed]
    dropped = 0
    for _ in range(cfg.num_distractors):
        obj = make_object(pool[int(rng.integers(len(pool)))], rng)
        yaw = float(rng.uniform(0, 2 * math.pi))
        xy = _place(rng, obj.footprint_radius, circles, lo, hi, cfg)
        if xy is None:
            dropped += 1
            continue
        placed.append(_Placed(obj, yaw, xy))
        circles.append((xy, obj.footprint_radius))
    return placed, dropped


# ----------------------------------------------------------------------------- scene


def _new_spec(seed: int, cfg: SceneConfig) -> mujoco.MjSpec:
    """An empty spec with the scene's visual settings (framebuffer, headlight, shadows) and sun."""
    spec = mujoco.MjSpec()
    spec.modelname = f"tabletop_{seed}"
    vis = spec.visual
    vis.global_.offwidth, vis.global_.offheight = int(cfg.offscreen_size[0]), int(cfg.offscreen_size[1])
    vis.headlight.ambient = [0.35, 0.35, 0.35]
    vis.headlight.diffuse = [0.35, 0.35, 0.35]
    vis.headlight.specular = [0.05, 0.05, 0.05]
    vis.quality.shadowsize = 2048
    light = spec.worldbody.add_light()
    light.name = "sun"
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.pos, light.dir = [cfg.support_center[0] - 0.5, 0.3, 3.0], [0.25, -0.1, -1.0]
    light.diffuse, light.specular = [0.6, 0.6, 0.6], [0.1, 0.1, 0.1]
    light.castshadow = bool(cfg.shadows)
    return spec


def _add_placed(spec: mujoco.MjSpec, placed: list[_Placed], top: float) -> list[list[str]]:
    """Static bodies ``obj1``, ``obj2``, ... (instance order) on the support top; their geom names."""
    geom_names = []
    for k, p in enumerate(placed, start=1):
        body = spec.worldbody.add_body()
        body.name = f"obj{k}"
        body.pos = [float(p.xy[0]), float(p.xy[1]), top]
        body.quat = list(yaw_quat(p.yaw))
        geom_names.append(add_object(spec, body, p.obj, f"obj{k}"))
    return geom_names


def _compile(spec: mujoco.MjSpec, cfg: SceneConfig) -> mujoco.MjModel:
    """Adds the movable view camera and compiles, with clipping planes at ``znear`` / ``zfar``."""
    cam = spec.worldbody.add_camera()
    cam.name, cam.fovy = VIEW_CAMERA, 45.0
    cam.pos = [0.0, 0.0, 1.0]
    model = spec.compile()
    model.vis.map.znear = cfg.znear / model.stat.extent
    model.vis.map.zfar = cfg.zfar / model.stat.extent
    return model


def _object_info(k: int, p: _Placed, geom_ids: tuple[int, ...], top: float) -> ObjectInfo:
    """Ground truth of instance ``k`` (world frame) from its placement."""
    base = np.array([p.xy[0], p.xy[1], top])
    R = yaw_rot(p.yaw)
    a_lo, a_hi = p.obj.parts[0].bounds()
    return ObjectInfo(
        instance_id=k, class_name=p.obj.class_name, class_id=class_index(p.obj.class_name),
        body=f"obj{k}", geom_ids=geom_ids, base=base, yaw=float(p.yaw), center=base + R @ p.obj.center,
        half_size=p.obj.half_size, radius=p.obj.footprint_radius, anchor=base + R @ (0.5 * (a_lo + a_hi)),
        is_target=p.is_target, depicts=p.depicts)


def _ground_truth(model: mujoco.MjModel, placed: list[_Placed], geom_names: list[list[str]],
                  structure: list[str], top: float) -> tuple[np.ndarray, tuple[ObjectInfo, ...]]:
    """(geom_instance (ngeom,) int32, ObjectInfo per instance); AssertionError if a geom has no instance."""
    gid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    geom_instance = np.full(model.ngeom, -1, np.int32)
    for n in structure:
        geom_instance[gid(n)] = 0
    infos = []
    for k, (p, names) in enumerate(zip(placed, geom_names), start=1):
        ids = tuple(gid(n) for n in names)
        geom_instance[list(ids)] = k
        infos.append(_object_info(k, p, ids, top))
    if np.any(geom_instance < 0):
        raise AssertionError(f"geoms without an instance: {np.flatnonzero(geom_instance < 0)}")
    return geom_instance, tuple(infos)


def make_tabletop_scene(seed: int, config: SceneConfig | None = None) -> Scene:
    """Builds a random tabletop scene (module docstring); same seed and config, same scene.

    Raises:
      ValueError for a bad config (naming the field); RuntimeError if the target (or the photo
      display) cannot be placed.
    """
    cfg = (config or SceneConfig()).validate()
    rng = np.random.default_rng(seed)
    spec = _new_spec(seed, cfg)
    top, structure = _add_support(spec, cfg, rng)
    placed, dropped = _place_objects(rng, seed, cfg)
    geom_names = _add_placed(spec, placed, top)
    model = _compile(spec, cfg)
    geom_instance, infos = _ground_truth(model, placed, geom_names, structure, top)
    target_id = next(o.instance_id for o in infos if o.is_target)
    return Scene(model=model, objects=infos, target_id=target_id, geom_instance=geom_instance,
                 support_top=top, num_dropped=dropped, config=cfg, seed=int(seed), class_names=CLASS_NAMES,
                 view_camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, VIEW_CAMERA))
