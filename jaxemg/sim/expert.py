"""Scripted pick-and-place expert for the tasks of :mod:`jaxemg.sim.tasks`, recording demos.

For each pick object (in the task's order) the expert reads the object's current pose from the
simulator and plans top-down TCP waypoints (world frame, metres):

  pre-grasp (``hover`` above the grasp point) -> grasp -> close -> lift (object bottom
  ``clearance`` above the container rim and above the top of every other object, or above
  the rim only where that is out of reach) -> above the drop point -> descend (object bottom
  ``drop_height`` above the container floor) -> open -> retreat (back to the lift height)

and after the last object returns to :data:`~jaxemg.sim.tasks.HOME_Q`. The pre-grasp and
the carry height keep the finger pads ``clearance`` above the container rim. Orientation: the TCP's x axis
(approach) points straight down and the finger closing axis (TCP y) is across the object
(the banana's arc axis, else perpendicular to the arm's radial direction); of the two
equivalent roll angles the one closer to the current wrist roll is used. Every waypoint is
solved with :func:`jaxemg.robot.arm_kinematics.solve_ik_multi_seed` (seeded with the previous
waypoint's solution first, so consecutive solutions stay on one branch), with the fixed base pose.
Between waypoints joint targets follow a smoothstep in joint space, duration
``max(min_segment, max |dq| / joint_speed)``; the gripper command ramps over ``grip_time``.

Recording (control rate ``fps``, default 30 Hz), per step t, *before* the step's action acts:
  ``images``      (T, H, W, 3) uint8 wrist RGB (camera ``wrist_cam``, mujoco.Renderer)
  ``qpos``        (T, 6) float32 arm joint positions, rad
  ``qvel``        (T, 6) float32 arm joint velocities, rad/s
  ``gripper``     (T, 1) float32 measured opening, mean finger travel / max travel, in [0, 1]
  ``proprio``     (T, 7) float32 = [qpos, gripper] (the policy's ObsEncoderConfig.proprio_dim)
  ``actions``     (T, 7) float32 = [6 arm joint targets (rad), gripper command in [0, 1],
                  1 = open (finger servo target = command * finger_range[1])]
Optional ground-truth cue recording (``ScriptedExpertConfig.record_cues``, default off; needs images),
the training-data stand-in for the grounding cues (jaxemg.policy.dataset):
  ``target_mask`` (T, H, W) uint8  wrist-camera segmentation mask of the current pick object
                  (:func:`jaxemg.sim.oracle_cues.current_pick`: the first not yet placed and
                  released, the last after all; the rule the closed-loop trials use)
  ``object_mask`` (T, H, W) uint8  mask of every other task object and the container
  ``class_map``   (T, H, W) uint8  per pixel 1 + index into :data:`CUE_CLASSES` (0 = none)
  ``target_pose`` (T, 4) float32   r_t = [current pick object's centre in the base footprint
                  frame (m, jaxemg.robot.stance.world_to_footprint), h = 0 (standing)]
Waypoint noise: each waypoint's xy is jittered by ``noise`` metres (uniform, from the episode
seed), so episodes of one scene seed differ only through that seed; the same seed gives
bitwise the same episode (deterministic C MuJoCo on one machine, IK in float32 on CPU).
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import mujoco
import numpy as np

from jaxemg.sim import oracle_cues as SC
from jaxemg.sim.geometry_np import yaw_rot
from jaxemg.sim.render import OffscreenRenderer
from jaxemg.sim import tasks as TK
from jaxemg.sim import success as SU
from jaxemg.sim import task_scene as TS
from jaxemg.robot import arm_kinematics as ak
from jaxemg.robot.arm_params import ARM


@dataclasses.dataclass(frozen=True)
class ScriptedExpertConfig:
    """Scripted expert and recording parameters (metres, seconds, rad/s)."""

    image_size: tuple[int, int] = (96, 128)
    """(H, W) of the recorded wrist RGB; (0, 0) records no images (physics-only runs)."""
    shadows: bool = False
    """Render shadows in the wrist images (software EGL: ~10 ms per 96x128 frame without,
    ~40 ms with)."""
    hover: float = 0.08
    """Pre-grasp height above the grasp point."""
    clearance: float = 0.04
    """Object bottom above the container rim while carrying."""
    drop_height: float = 0.02
    """Object bottom above the container floor when the gripper opens."""
    joint_speed: float = 1.5
    """Largest joint speed of the joint-space interpolation, rad/s."""
    min_segment: float = 0.4
    """Shortest segment duration, s."""
    grip_time: float = 0.5
    """Duration of a gripper close/open ramp; the arm then holds another ``grip_time / 2``."""
    gripper_ramp: bool = True
    """Ramp the gripper command linearly over ``grip_time`` (True) or switch it at once and
    hold it for the same time (False: a binary 0 / 1 command)."""
    settle_time: float = 0.5
    """Hold at the end (success is judged on the last step)."""
    gripper_settle: float = 0.0
    """Hold at the grasp and the place pose, gripper unchanged, before the gripper closes /
    opens, s (0 = none: the close starts as the arm's targets reach the grasp pose, while the
    lagging arm is still ~1.5 cm above it)."""
    noise: float = 0.004
    """Uniform xy jitter of the grasp and drop points, metres (0 = none)."""
    action_noise: float = 0.0
    """DART-style exploration (Laskey et al. 2017), rad: the executed arm targets get a smooth
    random offset (Ornstein-Uhlenbeck, stationary std ``action_noise`` per joint, time constant
    ``action_noise_tau``) while the recorded actions stay the plan's, so the demos show how to
    return to the plan from states a policy drifts into. 0 = none (episodes as before)."""
    action_noise_tau: float = 0.3
    """Time constant of the exploration noise, s."""
    action_noise_quiet: tuple[str, ...] = ()
    """Plan segments (waypoint labels of :meth:`ScriptedExpert.plan_pick_place`, e.g.
    ``("grasp", "close")``) in which the exploration noise fades out (gain -> 0 with time
    constant ``action_noise_tau / 2``), so the demos still close the gripper where the plan
    does; elsewhere the gain returns to 1. () = noise everywhere."""
    ik_iterations: int = 80
    """IK iterations per waypoint (jaxemg.robot.arm_kinematics.solve_ik_multi_seed)."""
    grasp_pitches: tuple[float, ...] = (0.0,)
    """TCP pitches from straight down tried in order, rad (:func:`grasp_rotation`): a pick-and-place
    is planned with the first pitch at which every waypoint is IK-feasible. (0,) = top down only,
    the demos' grasp; e.g. (0, 0.5, 0.9, 1.2) tilts the approach where top down is out of reach
    (it does not make the 0.60 / 0.75 m tables workable with the stand-in arm: docs/decisions.md)."""
    record_cues: bool = False
    """Also record the ground-truth cue arrays (module docstring; one segmentation render per
    step). Off by default: episodes are then exactly as before."""

    def __post_init__(self):
        p = tuple(self.grasp_pitches)
        if not p or not all(0.0 <= float(x) <= 0.5 * math.pi for x in p):
            raise ValueError(f"grasp_pitches: expected one or more pitches in [0, pi/2] rad, got {p}")


PHASES = ("pre_grasp", "grasp", "close", "lift", "move", "place", "open", "retreat", "home")
"""Segment labels of an episode: the waypoints of :meth:`ScriptedExpert.plan_pick_place`, then the
return home (``ScriptedExpertConfig.action_noise_quiet`` names some of them)."""

CUE_CLASSES = SC.CUE_CLASSES
"""Object classes of the recorded ``class_map`` (jaxemg.sim.oracle_cues)."""


@dataclasses.dataclass
class Episode:
    """One recorded episode (arrays as in the module docstring, T steps at ``fps``)."""

    task: str
    instruction: str
    seed: int
    fps: int
    success: bool
    images: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    gripper: np.ndarray
    proprio: np.ndarray
    actions: np.ndarray
    object_poses: np.ndarray | None = None
    """(T, K, 7) float32 privileged state (:func:`object_poses` at every step)."""
    pad_pos: np.ndarray | None = None
    """(T, 3) float32 midpoint of the finger pads (:func:`pad_position` at every step), m, world."""
    first_placed: tuple[int, ...] = ()
    grasp_pitch: tuple[float, ...] = ()
    """The TCP pitch of each planned pick-and-place, rad (``ScriptedExpertConfig.grasp_pitches``)."""
    cues: dict | None = None
    """With ``ScriptedExpertConfig.record_cues``: target_mask, object_mask, class_map, target_pose."""

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def object_poses(scene: TK.TaskScene, data: mujoco.MjData) -> np.ndarray:
    """(K, 7) float32 world poses of the task objects (``scene.objects`` in order, then the
    container): body position, m, and quaternion wxyz; the privileged state of a demo step."""
    ids = [o.body_id for o in scene.objects] + [scene.container.body_id]
    return np.concatenate([data.xpos[ids], data.xquat[ids]], 1).astype(np.float32)


def pad_position(scene: TK.TaskScene, data: mujoco.MjData) -> np.ndarray:
    """(3,) float32 midpoint of the two finger pads, m, world frame (where a grasp closes)."""
    return np.mean(data.geom_xpos[list(scene.finger_geoms)], axis=0).astype(np.float32)


def gripper_opening(scene: TK.TaskScene, data: mujoco.MjData) -> float:
    """Measured gripper opening in [0, 1]: the mean finger travel over the maximum travel."""
    return float(np.mean(data.qpos[scene.finger_qpos]) / ARM.finger_range[1])


FINGER_REACH = 0.025
"""How far the finger pads reach below the TCP, m (pad half-length 0.02 + margin)."""


class ExpertError(RuntimeError):
    """A waypoint has no IK-feasible solution."""


def grasp_rotation(yaw: float, pitch: float = 0.0) -> np.ndarray:
    """(3, 3) TCP-to-world rotation: TCP y (the finger axis) horizontal at ``yaw``; TCP x (the
    approach) ``pitch`` rad from straight down, leaning toward ``yaw_rot(yaw)[:, 0]`` (horizontal,
    perpendicular to the finger axis; yaw + pi leans the other way). pitch 0 = top down."""
    R = yaw_rot(yaw)
    x = math.cos(pitch) * np.array([0.0, 0.0, -1.0]) + math.sin(pitch) * R[:, 0]
    y = R[:, 1]
    return np.stack([x, y, np.cross(x, y)], 1)


def top_down_rotation(yaw: float) -> np.ndarray:
    """(3, 3) TCP-to-world rotation: TCP x down, TCP y (finger axis) at ``yaw`` in the xy plane."""
    return grasp_rotation(yaw, 0.0)


def _body_yaw(data: mujoco.MjData, body_id: int) -> float:
    R = data.xmat[body_id].reshape(3, 3)
    return math.atan2(R[1, 0], R[0, 0])


class ScriptedExpert:
    """Plans joint-space waypoints with IK for one :class:`~jaxemg.sim.tasks.TaskScene`."""

    def __init__(self, scene: TK.TaskScene, cfg: ScriptedExpertConfig = ScriptedExpertConfig(), seed: int = 0):
        """IK is solved for a base at the scene's ``base_pos`` / ``base_quat`` (a free base: pass the
        scene with the pose where it stands, ``dataclasses.replace``)."""
        self.scene, self.cfg = scene, cfg
        self.rng = np.random.default_rng([int(seed), 7_31])
        self.base_pos = jnp.asarray(scene.base_pos, jnp.float32)
        self.base_quat = jnp.asarray(scene.base_quat, jnp.float32)
        self.seeds = np.asarray(ak.ik_seeds())
        self.lo = np.asarray([l.range[0] for l in ARM.links])
        self.hi = np.asarray([l.range[1] for l in ARM.links])
        self.pitches: list[float] = []
        """The pitch of each plan :meth:`plan_pick_place` returned, rad."""

    def ik(self, pos, yaw: float, q_prev: np.ndarray, pitch: float = 0.0) -> np.ndarray:
        """(6,) joints putting the TCP at ``pos`` (3,) world m with finger-axis ``yaw`` and the
        approach ``pitch`` rad from straight down (:func:`grasp_rotation`); tries yaw and yaw + pi
        (for a pitch: leaning either way), returns the feasible one closest to ``q_prev``."""
        best, cost = None, np.inf
        for y in (yaw, yaw + math.pi):
            seeds = jnp.asarray(np.concatenate([q_prev[None], self.seeds]), jnp.float32)
            r = ak.solve_ik_multi_seed(jnp.asarray(pos, jnp.float32), seeds, self.base_pos, self.base_quat,
                                       jnp.asarray(grasp_rotation(y, pitch), jnp.float32), iterations=self.cfg.ik_iterations,
                                       pos_tol=2e-3, rot_tol=2e-2)
            if bool(r.feasible):
                q = np.asarray(r.q, np.float64)
                c = float(np.max(np.abs(q - q_prev)))
                if c < cost:
                    best, cost = q, c
        if best is None:
            raise ExpertError(f"no IK solution for a TCP at {np.round(pos, 3).tolist()} m, pitch {pitch:.2f} rad")
        return best

    def _jitter(self) -> np.ndarray:
        n = self.cfg.noise
        return np.r_[self.rng.uniform(-n, n, 2), 0.0] if n > 0 else np.zeros(3)

    def plan_pick_place(self, data: mujoco.MjData, k: int, drop_xy: np.ndarray,
                        q_now: np.ndarray) -> list[tuple[np.ndarray, float, str]]:
        """Waypoints (q (6,), gripper command, label) to move object ``k`` to ``drop_xy`` (2,)."""
        s, c = self.scene, self.cfg
        b = np.asarray(self.base_pos, np.float64)
        o = s.objects[k]
        R = data.xmat[o.body_id].reshape(3, 3)
        if R[2, 2] > 0.9 or o.class_name == "banana":     # upright (the banana lies by design)
            grasp = data.xpos[o.body_id] + R @ o.grasp + self._jitter()
            bottom = float(data.xpos[o.body_id][2])       # object frame origin = lowest point
            if o.class_name in ("banana", "photo"):       # fingers along the object's own axis
                yaw = _body_yaw(data, o.body_id) + o.grasp_yaw   # fingers along the object's y axis
            else:
                yaw = math.atan2(grasp[1] - b[1], grasp[0] - b[0])
        else:   # toppled (e.g. a bottle knocked over): grasp the centre, fingers across its z axis
            grasp = s.object_center(data, k) + self._jitter()
            bottom = float(s.table_top)
            yaw = math.atan2(R[1, 2], R[0, 2]) + 0.5 * math.pi
        # the pads reach FINGER_REACH below the TCP: keep their tips just above the table
        grasp[2] = max(grasp[2], s.table_top + FINGER_REACH - 0.004)
        g_rel = float(grasp[2] - bottom)                  # grasp point above the object's bottom
        # carry above the rim and above every other object still on the table
        obstacle = max([s.container.rim_z] + [float(s.object_center(data, j)[2] + s.objects[j].half_size[2])
                                              for j in range(len(s.objects)) if j != k])
        rim_lift = max(grasp[2] + c.hover, s.container.rim_z + c.clearance + max(g_rel, FINGER_REACH))
        lift_z = max(rim_lift, obstacle + c.clearance + max(g_rel, FINGER_REACH))
        drop = np.r_[drop_xy, 0.0] + self._jitter()
        # keep the object's offset from the TCP: the drop point is for the grasp point
        drop_z = s.container.floor_z + c.drop_height + g_rel
        pre_z = max(grasp[2] + c.hover, s.container.rim_z + c.clearance + FINGER_REACH)
        dyaw = math.atan2(drop[1] - b[1], drop[0] - b[0]) - math.atan2(grasp[1] - b[1], grasp[0] - b[0])

        def plan(z, pitch):
            wps = []
            q = self.ik(np.r_[grasp[:2], pre_z], yaw, q_now, pitch)
            wps.append((q, 1.0, "pre_grasp"))
            q = self.ik(grasp, yaw, q, pitch)
            wps.append((q, 1.0, "grasp"))
            wps.append((q, 0.0, "close"))
            q = self.ik(np.r_[grasp[:2], z], yaw, q, pitch)
            wps.append((q, 0.0, "lift"))
            q = self.ik(np.r_[drop[:2], z], yaw + dyaw, q, pitch)
            wps.append((q, 0.0, "move"))
            q = self.ik(np.r_[drop[:2], drop_z], yaw + dyaw, q, pitch)
            wps.append((q, 0.0, "place"))
            wps.append((q, 1.0, "open"))
            q = self.ik(np.r_[drop[:2], z], yaw + dyaw, q, pitch)
            wps.append((q, 1.0, "retreat"))
            return wps

        # the first pitch whose plan is feasible; per pitch the high carry, else the rim's clearance
        err = ExpertError("no grasp pitch configured")
        for pitch in c.grasp_pitches:
            for z in dict.fromkeys((lift_z, rim_lift)):
                try:
                    wps = plan(z, pitch)
                except ExpertError as e:
                    err = e
                    continue
                self.pitches.append(float(pitch))
                return wps
        raise err

    def segment(self, q0: np.ndarray, g0: float, q1: np.ndarray, g1: float) -> list[tuple[np.ndarray, float]]:
        """Per-control-step (joint targets (6,), gripper command) from (q0, g0) to (q1, g1)."""
        c, fps = self.cfg, self.scene.config.fps
        if g0 != g1:          # gripper ramp (arm holds), then a hold
            n = max(1, int(round(c.grip_time * fps)))
            ramp = [(q1.copy(), g0 + (g1 - g0) * (i + 1) / n if c.gripper_ramp else g1) for i in range(n)]
            return ramp + [(q1.copy(), g1)] * max(1, n // 2)
        T = max(c.min_segment, float(np.max(np.abs(q1 - q0))) / c.joint_speed)
        n = max(1, int(math.ceil(T * fps)))
        out = []
        for i in range(n):
            u = (i + 1) / n
            sm = u * u * (3 - 2 * u)
            out.append((q0 + (q1 - q0) * sm, g1))
        return out


def run_episode(task: str, seed: int, cfg: ScriptedExpertConfig = ScriptedExpertConfig(),
                scene_cfg: TK.TaskSceneConfig | None = None, max_steps: int | None = None) -> Episode:
    """Builds the scene of ``task`` / ``seed``, runs the scripted expert and records it.

    Args:
      task: a :data:`~jaxemg.sim.tasks.TASKS` name.
      seed: scene and waypoint-noise seed.
      cfg: expert config (image size, speeds, noise).
      scene_cfg: scene config (fps, substeps, physics).
      max_steps: stop recording after this many control steps (tests; success then only if reached).
    Returns:
      :class:`Episode`; ``success`` from the task's :class:`~jaxemg.sim.tasks.SuccessTracker`
      at the last step. Raises :class:`ExpertError` if a waypoint is out of reach.
    """
    scene = TS.build_task_scene(task, seed, scene_cfg)
    d = mujoco.MjData(scene.model)
    scene.reset(d)
    return record_episode(scene, d, cfg, seed, max_steps)


def record_episode(scene: TK.TaskScene, d: mujoco.MjData, cfg: ScriptedExpertConfig = ScriptedExpertConfig(),
                   seed: int = 0, max_steps: int | None = None, step_fn=None) -> Episode:
    """Runs the scripted expert on ``scene`` from the state in ``d`` and records it (as
    :func:`run_episode`, which calls it on a fresh welded-base scene).

    ``step_fn(d, arm_targets (6,), finger_targets (2,), n_physics_steps)`` advances the physics by
    one control step with those servo targets (default: write them to ``d.ctrl`` and ``mj_step``;
    a free base passes one that also runs its posture controller). The expert's IK and the cues'
    footprint frame use ``scene.base_pos`` / ``base_quat``: for a free base, the pose where it stands."""
    noise = _OUNoise(cfg.action_noise, cfg.action_noise_tau, 1.0 / scene.config.fps, seed, cfg.action_noise_quiet)
    m = scene.model
    expert = ScriptedExpert(scene, cfg, seed)
    tracker = SU.SuccessTracker(scene)
    H, W = cfg.image_size
    renderer = OffscreenRenderer(m, W, H, cfg.shadows) if H > 0 and W > 0 else None
    fmax = ARM.finger_range[1]
    nsub = scene.config.substeps
    rec = {k: [] for k in ("images", "qpos", "qvel", "gripper", "actions", "object_poses", "pad_pos", "target_mask", "object_mask",
                           "class_map", "target_xyz")}
    seg = None
    if cfg.record_cues and renderer is not None:
        seg = SC.SegmentationCues(scene, H, W)

    def record_cues():
        # the trials' rule (jaxemg.trials.rollout): the first pick not yet placed and released
        current = SC.current_pick(scene, tracker.first_placed)
        tm, om, cm = seg.render(d, current)
        rec["target_mask"].append(tm)
        rec["object_mask"].append(om)
        rec["class_map"].append(cm)
        rec["target_xyz"].append(scene.object_center(d, current).astype(np.float32))
    q_cmd, g_cmd, steps = d.qpos[scene.arm_qpos].copy(), 1.0, 0

    def act(q_t, g_t) -> bool:
        nonlocal steps
        if max_steps is not None and steps >= max_steps:
            return False
        if renderer is not None:
            rec["images"].append(renderer.render(d, scene.wrist_camera))
        if seg is not None:
            record_cues()
        _record_state(rec, scene, d)
        rec["actions"].append(np.r_[q_t, g_t].astype(np.float32))
        if step_fn is None:
            d.ctrl[scene.arm_ctrl] = q_t + noise.step()
            d.ctrl[scene.finger_ctrl] = g_t * fmax
            mujoco.mj_step(m, d, nstep=nsub)
        else:
            step_fn(d, q_t + noise.step(), np.full(2, g_t * fmax), nsub)
        tracker.update(d)
        steps += 1
        return True

    try:
        # settle the objects on the table for a few steps with the arm holding its pose
        running = all(act(q_cmd, g_cmd) for _ in range(5))
        picks = [k for k, o in enumerate(scene.objects) if o.role == "pick"]
        drops = scene.container.place_points(len(picks))
        for k, drop in zip(picks, drops):
            if not running:
                break
            for q, g, label in expert.plan_pick_place(d, k, drop, q_cmd):
                noise.phase = label
                hold = int(round(cfg.gripper_settle * scene.config.fps)) if label in ("grasp", "place") else 0
                for q_t, g_t in expert.segment(q_cmd, g_cmd, q, g) + [(q, g)] * hold:
                    if not act(q_t, g_t):
                        running = False
                        break
                q_cmd, g_cmd = q, g
                if not running:
                    break
        if running:
            noise.phase = "home"
            q_home = np.asarray(TK.HOME_Q, np.float64)
            for q_t, g_t in expert.segment(q_cmd, g_cmd, q_home, 1.0) + \
                    [(q_home, 1.0)] * int(round(cfg.settle_time * scene.config.fps)):
                if not act(q_t, g_t):
                    break
    finally:
        if renderer is not None:
            renderer.close()
        if seg is not None:
            seg.close()
    success = SU.task_success(scene, d) and tracker.order_ok()
    T = len(rec["actions"])
    images = np.stack(rec["images"]) if rec["images"] else np.zeros((T, 0, 0, 3), np.uint8)
    qpos, gripper = np.stack(rec["qpos"]), np.stack(rec["gripper"])
    return Episode(task=scene.task.name, instruction=scene.task.instruction, seed=int(seed),
                   fps=scene.config.fps, success=bool(success), images=images, qpos=qpos,
                   qvel=np.stack(rec["qvel"]), gripper=gripper, object_poses=np.stack(rec["object_poses"]),
                   pad_pos=np.stack(rec["pad_pos"]),
                   proprio=np.concatenate([qpos, gripper], 1).astype(np.float32),
                   actions=np.stack(rec["actions"]), first_placed=tuple(tracker.first_placed),
                   grasp_pitch=tuple(expert.pitches), cues=_cue_arrays(rec, scene) if seg is not None else None)


class _OUNoise:
    """(6,) Ornstein-Uhlenbeck offsets, stationary std ``std``, time constant ``tau`` s, step ``dt``
    s; all zeros (and no random draws) for ``std`` 0. ``phase``: the current plan segment's label;
    in the ``quiet`` ones the offsets fade out (gain -> 0, time constant ``tau / 2``), elsewhere
    the gain returns to 1 (ScriptedExpertConfig.action_noise_quiet)."""

    def __init__(self, std: float, tau: float, dt: float, seed: int, quiet: tuple[str, ...] = ()):
        unknown = sorted(set(quiet) - set(PHASES))
        if unknown:
            raise ValueError(f"action_noise_quiet: unknown phases {unknown}; choose from {list(PHASES)}")
        self.std, self.rho = float(std), math.exp(-dt / max(tau, 1e-6))
        self.rng = np.random.default_rng([int(seed), 9_41]) if std > 0 else None
        self.x = self.rng.normal(0.0, std, 6) if self.rng is not None else np.zeros(6)
        self.quiet, self.phase, self.gain = tuple(quiet), "", 1.0
        self.fade = math.exp(-2.0 * dt / max(tau, 1e-6))

    def step(self) -> np.ndarray:
        if self.rng is not None:
            self.x = self.rho * self.x + self.std * math.sqrt(1 - self.rho ** 2) * self.rng.normal(size=6)
        goal = 0.0 if self.phase in self.quiet else 1.0
        self.gain = goal + (self.gain - goal) * self.fade
        return self.gain * self.x


def _record_state(rec: dict, scene: TK.TaskScene, d: mujoco.MjData) -> None:
    """Appends the step's qpos, qvel, object_poses, pad_pos and gripper opening to ``rec``."""
    rec["qpos"].append(d.qpos[scene.arm_qpos].astype(np.float32))
    rec["qvel"].append(d.qvel[scene.arm_qvel].astype(np.float32))
    rec["object_poses"].append(object_poses(scene, d))
    rec["pad_pos"].append(pad_position(scene, d))
    rec["gripper"].append(np.float32([gripper_opening(scene, d)]))


def _cue_arrays(rec: dict, scene: TK.TaskScene) -> dict[str, np.ndarray]:
    return {"target_mask": np.stack(rec["target_mask"]), "object_mask": np.stack(rec["object_mask"]),
            "class_map": np.stack(rec["class_map"]), "target_pose": SC.target_pose(scene, np.stack(rec["target_xyz"]))}
