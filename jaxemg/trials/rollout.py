"""Closed-loop trials of a manipulation policy in the task scenes (issue 7 item 5).

One trial (:func:`run_trial`): build the scene of ``(task, seed)`` (:func:`jaxemg.sim.tasks.build_task_scene`,
the demos' scene generator; evaluation seeds should not overlap the training demos' seeds), reset,
and at every control step (30 Hz), exactly as the demo recorder does:

  1. observe: wrist RGB at the policy's image size (the ``frames`` most recent, the first one
     repeated at the start; none rendered for an image size (0, 0)), proprio [arm qpos (6, rad),
     gripper opening in [0, 1]], the privileged ``object_poses`` (K, 7) (:func:`jaxemg.sim.expert.object_poses`:
     for state policies, :mod:`jaxemg.policy.state_policy`), ``pad_pos`` (3,) (the finger pads'
     midpoint, m, world: :func:`jaxemg.sim.expert.pad_position`), and, for
     an actor that wants them, the cues of the current pick object from the cue source
     :attr:`RolloutConfig.cues` (the actor's own ``cues`` attribute, when set, overrides it):

     * "oracle": the raw cue arrays (:mod:`jaxemg.sim.oracle_cues`: ground-truth segmentation,
       the same fields the stage-2 demos carry) as ``obs`` keys target_mask, object_mask,
       class_map, target_pose;
     * "gaussians" / "gaussians_single": the fields rendered from the semantic Gaussian field
       fitted at step 0 from the wrist views (:class:`jaxemg.trials.gaussian_cues.GaussianCueSource`:
       the first view + 3 active views, or the first view only), as ``obs["cues"]`` (the keys
       of :func:`jaxemg.sim.oracle_cues.cue_fields`); the grounding's wall time is
       :attr:`TrialResult.ground_s` (included in ``wall_s``);
     * "oracle_static": the ground truth in the field's format (the scene at step 0, O_t by
       distance, P_t from the scene's feature PCA, static r_t:
       :class:`jaxemg.trials.static_cues.StaticOracleCueSource`), as ``obs["cues"]``;
  2. when the action queue is empty, ask the actor for a chunk (T, 7) and queue its first
     :attr:`RolloutConfig.execute` actions (receding horizon);
  3. apply the next action (6 arm joint targets, rad; gripper command clipped to [0, 1]),
     step the physics ``substeps`` times, update the success tracker and the monitors.

The trial ends at success (the task's detector, :class:`~jaxemg.sim.tasks.SuccessTracker`:
every pick object inside the container and released, in order for the ordered task) or at the
time budget (the task's :attr:`~jaxemg.sim.tasks.TaskSpec.time_budget`).

Monitors (:class:`jaxemg.trials.monitor.TrialMonitor`), per control step:

* **collision**: an arm link (the visual capsules of the arm bodies, which have no collision
  geometry: signed distance by ``mujoco.mj_geomDistance``) penetrates the table, the container
  or a free object other than the current pick object (the wrist capsule closes around the
  object it grasps) by more than :attr:`RolloutConfig.penetration`; or a finger pad touches
  (MuJoCo contact) the container or an object other than the current pick object; or a
  distractor is pushed more than :attr:`RolloutConfig.knock_distance` (xy) from its start.
* **false grasp**: an object that is not the current pick object (a distractor, or another pick
  object out of the instruction's order) is *held*: both finger pads touch it and it is lifted
  :attr:`RolloutConfig.lift_height` above its start.
* **failure mode** of an unsuccessful trial (:attr:`TrialResult.failure`): "missed grasp" when
  the pick object the trial ended on was never held and lifted (both pads on it,
  :attr:`RolloutConfig.lift_height` above its start), else "not placed" (lifted, but not
  released inside the container in time). :attr:`TrialResult.close_offset_cm`: distance from
  the midpoint of the finger pads to the first pick object's centre at the first gripper-close
  command (the command crossing 0.5 from open), which tells a grasp aimed beside the object from
  one that slipped.

Actors (anything with ``reset(scene)`` and ``act(obs) -> (T, 7)``, ``needs_cues``):
:class:`CheckpointActor` (a trained policy run directory), :class:`ReplayActor` (a recorded
action sequence, open loop: tests and the expert's own numbers) and :class:`HoldActor`.
"""
from __future__ import annotations

import dataclasses
import math
import time

import mujoco
import numpy as np

from jaxemg.policy.dataset import CUE_FIELDS
from jaxemg.sim import oracle_cues as SC
from jaxemg.sim.expert import gripper_opening, object_poses, pad_position
from jaxemg.sim.render import OffscreenRenderer
from jaxemg.sim import tasks as TK
from jaxemg.sim import success as SU
from jaxemg.sim import task_scene as TS
from jaxemg.trials.gaussian_cues import GaussianCueConfig
from jaxemg.trials.monitor import TrialMonitor
from jaxemg.robot.arm_params import ARM

CUE_SOURCES = ("oracle", "gaussians", "gaussians_single", "oracle_static")
"""Values of :attr:`RolloutConfig.cues` (module docstring)."""


def check_cues(name: str) -> str:
    """``name`` if it is one of :data:`CUE_SOURCES`, else ValueError naming them."""
    if name not in CUE_SOURCES:
        raise ValueError(f"cues: expected one of {CUE_SOURCES}, got {name!r}")
    return name


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Closed-loop trial settings (lengths in metres, times in seconds)."""

    execute: int = 8
    """Actions of each sampled chunk executed before the next chunk is sampled (Diffusion
    Policy executes 8 of 16); at most the chunk length."""
    time_budget: float = 0.0
    """Trial length limit, s; 0 = the task's ``TaskSpec.time_budget``."""
    penetration: float = 0.003
    """An arm link deeper than this inside the table, container or an object is a collision."""
    knock_distance: float = 0.03
    """A distractor moved farther than this (xy) from its start counts as a collision."""
    lift_height: float = 0.02
    """A wrong object held by both pads and this far above its start is a false grasp."""
    stop_on_success: bool = True
    """End the trial at the first successful step."""
    shadows: bool = False
    """Render shadows in the wrist images (must match the demos; default off as there)."""
    gripper_threshold: bool = False
    """Apply the gripper command as binary (1 if >= 0.5, else 0) instead of clipped to [0, 1]."""
    gripper_latch: float = 0.0
    """0 = off. Else a binary gripper with hysteresis: it closes (0) when the command drops below
    0.5 and opens (1) again only once the command exceeds ``gripper_latch`` (in (0.5, 1]), so a
    close is not undone by commands wavering around 0.5 between chunks."""
    cues: str = "oracle"
    """Cue source of actors that need cues, one of :data:`CUE_SOURCES` (module docstring)."""
    gaussian: GaussianCueConfig = GaussianCueConfig()
    """Fit settings of the "gaussians*" sources (:class:`jaxemg.trials.gaussian_cues.GaussianCueConfig`)."""

    def validate(self) -> "RolloutConfig":
        check_cues(self.cues)
        self.gaussian.validate()
        if self.execute < 1:
            raise ValueError(f"execute must be >= 1, got {self.execute}")
        if self.gripper_latch and not 0.5 < self.gripper_latch <= 1.0:
            raise ValueError(f"gripper_latch must be 0 (off) or in (0.5, 1], got {self.gripper_latch}")
        for n in ("time_budget", "penetration", "knock_distance", "lift_height"):
            if not (math.isfinite(getattr(self, n)) and getattr(self, n) >= 0):
                raise ValueError(f"{n} must be a finite number >= 0, got {getattr(self, n)}")
        return self


@dataclasses.dataclass
class TrialResult:
    """Outcome of one trial (module docstring for the definitions).

    Attributes:
      task, seed: the scene; method: the actor's label.
      success: the task succeeded within the budget; success_time: seconds to it (nan if not).
      collision: any collision event; collision_with: name of the first thing hit ("" if none).
      false_grasp: a wrong object was held; false_grasp_object: its body name ("" if none).
      steps: control steps run; seconds: simulated time.
      chunks: chunks sampled; act_ms: median wall time of one ``act`` call, ms (the median
        keeps a first call's jit compilation out).
      wall_s: wall time of the whole trial (rendering, physics, policy and grounding), s.
      cues: the cue source used ("" for an actor without cues); ground_s: wall time of the
      Gaussian-field grounding at step 0, s (0 for other sources); ground_status: its result
      per pick object in the task's order, comma separated ("found", "not found",
      "rejected: planar"; "" for other sources).
      lifted: pick objects held and lifted at some step; failure: "" (success), "missed grasp"
      or "not placed"; close_offset_cm: pad midpoint to the first pick object's centre at the
      first close command, cm (nan if the gripper never closed). Module docstring.
    """

    task: str
    seed: int
    method: str
    success: bool
    success_time: float
    collision: bool
    collision_with: str
    false_grasp: bool
    false_grasp_object: str
    steps: int
    seconds: float
    chunks: int
    act_ms: float
    wall_s: float
    cues: str = ""
    ground_s: float = 0.0
    ground_status: str = ""
    lifted: int = 0
    failure: str = ""
    close_offset_cm: float = float("nan")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class HoldActor:
    """Holds the arm's reset joint targets with the gripper open (the do-nothing baseline)."""

    needs_cues = False
    label = "hold"

    def reset(self, scene: TK.TaskScene) -> None:
        self.q = np.asarray(scene.init_ctrl[scene.arm_ctrl], np.float32)

    def act(self, obs: dict) -> np.ndarray:
        return np.tile(np.r_[self.q, 1.0].astype(np.float32), (15, 1))


class ReplayActor:
    """Replays a recorded (L, 7) action sequence open loop (past its end: the last action)."""

    needs_cues = False
    label = "replay"

    def __init__(self, actions: np.ndarray, chunk: int = 15):
        self.actions, self.chunk = np.asarray(actions, np.float32), chunk

    def reset(self, scene: TK.TaskScene) -> None:
        self.t = 0

    def act(self, obs: dict) -> np.ndarray:
        idx = np.minimum(obs["step"] + np.arange(self.chunk), len(self.actions) - 1)
        return self.actions[idx]


def check_drop_cues(names) -> tuple[str, ...]:
    """``names`` as a tuple of cue fields (:data:`jaxemg.policy.dataset.CUE_FIELDS`; ValueError
    naming an unknown one)."""
    names = tuple(names)
    bad = [n for n in names if n not in CUE_FIELDS]
    if bad:
        raise ValueError(f"drop_cues: {bad} not among the cue fields {CUE_FIELDS}")
    return names


class CheckpointActor:
    """A trained policy run (``jaxemg.policy.checkpoint``): stage 1 ignores cues, stage 2 reads
    the sim cues. Chunk k of a trial is sampled with ``fold_in(PRNGKey(seed), k)``.

    Args:
      run_dir: the training run directory; step: checkpoint step (None = latest).
      seed: diffusion noise seed of the trial (set per trial by :func:`run_trial`).
      label: method name in the results (default: the run's injection mode).
      cues: cue source of this actor (:data:`CUE_SOURCES`; None = the trial's
        :attr:`RolloutConfig.cues`).
      drop_cues: cue fields (:data:`jaxemg.policy.dataset.CUE_FIELDS`) replaced by zeros before the policy sees
        them: a test-time ablation of one channel (e.g. ``("occupancy",)``: no O_t).
    """

    def __init__(self, run_dir: str, step: int | None = None, label: str | None = None,
                 cues: str | None = None, drop_cues: tuple[str, ...] = ()):
        import jax

        from jaxemg.policy import checkpoint as PC
        from jaxemg.sim import demos as DM

        self.jax = jax
        self.cues = None if cues is None else check_cues(cues)
        self.drop_cues = check_drop_cues(drop_cues)
        self.cfg, stage, self.params, self.stats, _ = PC.restore(run_dir, step)
        self.semantic = stage == 2
        self.needs_cues = self.semantic
        self.image_size = tuple(self.cfg.obs.image_size)
        self.frames = self.cfg.obs.frames
        self.chunk = self.cfg.expert.chunk
        self.label = label or (self.cfg.injector.injected if self.semantic else "stage1")
        if not isinstance(self.label, str):
            self.label = "blocks" + "_".join(map(str, self.label))
        self._embed = DM.instruction_embedding
        self.seed = 0

    def reset(self, scene: TK.TaskScene) -> None:
        self.instruction = self._embed(scene.task.instruction, self.cfg.obs.instruction_dim)[None]
        self.key = self.jax.random.PRNGKey(self.seed)
        self.k = 0

    def act(self, obs: dict) -> np.ndarray:
        import jax.numpy as jnp

        from jaxemg.grounding.cues import Cues
        from jaxemg.policy import model as M

        o = M.Observation(images=jnp.asarray(obs["images"][None], jnp.float32) / 255.0,
                          proprio=jnp.asarray(obs["proprio"][None], jnp.float32),
                          instruction=jnp.asarray(self.instruction))
        cues = None
        if self.semantic:
            f = obs.get("cues")
            if f is None:
                f = SC.cue_fields(obs["target_mask"], obs["object_mask"], obs["class_map"], obs["target_pose"])
            cues = Cues(**{k: jnp.zeros_like(jnp.asarray(v))[None] if k in self.drop_cues else jnp.asarray(v)[None]
                           for k, v in f.items()})
        out = M.sample_actions(self.cfg, self.semantic, self.params, self.stats, o, cues,
                               self.jax.random.fold_in(self.key, self.k))
        self.k += 1
        return np.asarray(out[0])


# ----------------------------------------------------------------------------- trial


def _open_cue_source(source: str, scene, d: mujoco.MjData, image_size: tuple[int, int], cfg: RolloutConfig):
    """(SegmentationCues or None, GaussianCueSource or None) of cue ``source`` ("" = none); the
    Gaussian source grounds the scene from the arm's current pose here (its ``ground_s``)."""
    H, W = image_size
    if source == "oracle":
        return SC.SegmentationCues(scene, H, W), None
    if source == "oracle_static":
        from jaxemg.trials.static_cues import StaticOracleCueSource

        return None, StaticOracleCueSource(scene, d, d.qpos[scene.arm_qpos].copy(), (H, W))
    if source:
        from jaxemg.trials.gaussian_cues import GaussianCueSource

        return None, GaussianCueSource(scene, d, d.qpos[scene.arm_qpos].copy(), (H, W),
                                       "single" if source == "gaussians_single" else "active", cfg.gaussian)
    return None, None


def _cue_observation(seg, gauss, scene, d: mujoco.MjData, current: int) -> dict:
    """The cue entries of an observation: raw ground-truth arrays (target_mask, object_mask,
    class_map, target_pose) from ``seg``, or ``cues`` (the cue fields) from ``gauss``, or none."""
    if seg is not None:
        tm, om, cm = seg.render(d, current)
        return dict(target_mask=tm, object_mask=om, class_map=cm,
                    target_pose=SC.target_pose(scene, scene.object_center(d, current))[0])
    if gauss is not None:
        return {"cues": gauss.render(d.qpos[scene.arm_qpos], current)}
    return {}


def _record_step(rec: dict, img, a, proprio, scene, d, current: int) -> None:
    for k, v in (("images", img), ("actions", a.astype(np.float32)), ("proprio", proprio),
                 ("pad_mid", pad_position(scene, d)), ("target", scene.object_center(d, current))):
        rec[k].append(v)


def gripper_command(cmd: float, previous: float, cfg: RolloutConfig) -> float:
    """The executed gripper command in [0, 1] (1 = open) of the policy's ``cmd`` given the
    ``previous`` executed one (:attr:`RolloutConfig.gripper_latch`, ``gripper_threshold``)."""
    if cfg.gripper_latch:
        return 0.0 if cmd < 0.5 else 1.0 if cmd > cfg.gripper_latch else float(previous >= 0.5)
    if cfg.gripper_threshold:
        return float(cmd >= 0.5)
    return float(np.clip(cmd, 0.0, 1.0))


def run_trial(actor, task: str, seed: int, cfg: RolloutConfig = RolloutConfig(),
              scene_cfg: TK.TaskSceneConfig | None = None, image_size: tuple[int, int] | None = None,
              frames: int | None = None, record: bool = False) -> tuple[TrialResult, dict | None]:
    """Runs one closed-loop trial (module docstring) in a fresh welded-base scene of ``task`` /
    ``seed`` (:func:`run_in_scene` on it, after its reset).

    Args:
      actor: the policy (``reset``, ``act``, ``needs_cues``, ``label``; ``image_size`` / ``frames``
        / ``seed`` attributes are used when present: a CheckpointActor's seed is set to ``seed``).
      task, seed: the scene. image_size, frames: observation images (default: the actor's, else
        (24, 32) and 2).
      record: also return the per-step arrays (images, actions, proprio; pad_mid (T, 3) and target
        (T, 3): the finger pads' midpoint and the current pick object's centre before the step,
        m, world frame; pad_touch (T, 2): :meth:`TrialMonitor.pad_touch`) for videos / debugging,
        plus, with a Gaussian cue source, ``cues`` (per chunk: the cue fields the actor got,
        stacked) and ``cue_source`` (the GaussianCueSource itself).
    Returns:
      (TrialResult, record dict or None).
    """
    cfg.validate()
    scene = TS.build_task_scene(TK.get_task(task).name, seed, scene_cfg)
    d = mujoco.MjData(scene.model)
    scene.reset(d)
    return run_in_scene(actor, scene, d, seed, cfg, image_size, frames, record)


def servo_step(scene: TK.TaskScene):
    """The default ``step_fn`` of :func:`run_in_scene` (a welded base): writes the arm and finger
    servo targets to ``d.ctrl`` and runs ``n`` physics steps."""
    def step(d: mujoco.MjData, arm_q, fingers, n: int) -> None:
        d.ctrl[scene.arm_ctrl] = arm_q
        d.ctrl[scene.finger_ctrl] = fingers
        mujoco.mj_step(scene.model, d, nstep=int(n))
    return step


def cue_source_name(cue_source) -> str:
    """The :data:`CUE_SOURCES` name of a grounded cue source (Gaussian field or static oracle),
    from its ``view_mode``."""
    return {"single": "gaussians_single", "static": "oracle_static"}.get(cue_source.view_mode, "gaussians")


def trial_result(scene: TK.TaskScene, seed: int, method: str, tracker: SU.SuccessTracker, monitor: TrialMonitor,
                 steps: int, rate: float, chunks: int, act_times, wall_s: float, cues: str = "",
                 cue_source=None) -> TrialResult:
    """The :class:`TrialResult` of a finished trial from its success tracker and monitor, updated
    once per control step at ``rate`` Hz (``steps`` of them); ``act_times``: wall seconds of each
    chunk; ``cue_source``: the Gaussian / static source (its ground_s, status), or None."""
    failure = "" if tracker.success else (
        "missed grasp" if SC.current_pick(scene, tracker.first_placed) not in monitor.lifted else "not placed")
    g = cue_source
    return TrialResult(task=scene.task.name, seed=int(seed), method=method, success=tracker.success,
                       success_time=(tracker.success_step + 1) / rate if tracker.success else float("nan"),
                       collision=bool(monitor.collision_with), collision_with=monitor.collision_with,
                       false_grasp=bool(monitor.false_grasp_object), false_grasp_object=monitor.false_grasp_object,
                       steps=steps, seconds=steps / rate, chunks=chunks,
                       act_ms=1e3 * float(np.median(act_times)) if len(act_times) else 0.0, wall_s=float(wall_s),
                       cues=cues, ground_s=float(g.ground_s) if g is not None else 0.0,
                       ground_status=",".join(g.status[k] for k in g.picks) if g is not None else "",
                       lifted=len(monitor.lifted), failure=failure, close_offset_cm=100.0 * monitor.close_offset)


def run_in_scene(actor, scene: TK.TaskScene, d: mujoco.MjData, seed: int, cfg: RolloutConfig = RolloutConfig(),
                 image_size: tuple[int, int] | None = None, frames: int | None = None, record: bool = False,
                 step_fn=None, cue_source=None) -> tuple[TrialResult, dict | None]:
    """One closed-loop trial (module docstring) from the state in ``d`` of ``scene`` (arguments and
    return as :func:`run_trial`; ``seed`` is the trial's: the actor's noise seed and the result's).

    ``step_fn(d, arm_targets (6,) rad, finger_targets (2,) m, n_physics_steps)`` advances the
    physics by one control step (default :func:`servo_step`; a free base passes one that also runs
    its posture controller, :class:`jaxemg.system.mobile_expert.BaseHold`). Observations, cues
    and monitors use ``scene`` as given: for a free base, a scene whose ``base_pos`` /
    ``base_quat`` are where the base stands. ``cue_source``: a Gaussian cue source grounded
    before the trial (the whole system grounds once, elsewhere), used instead of the one
    :attr:`RolloutConfig.cues` would build here; its ``ground_s`` is not in the trial's
    ``wall_s``."""
    cfg.validate()
    spec = scene.task
    m = scene.model
    step_fn = step_fn or servo_step(scene)
    H, W = image_size or getattr(actor, "image_size", (24, 32))
    F = frames or getattr(actor, "frames", 2)
    if hasattr(actor, "seed"):
        actor.seed = int(seed)
    actor.reset(scene)
    renderer = OffscreenRenderer(m, W, H, cfg.shadows) if H > 0 and W > 0 else None  # (0, 0): state actors
    source = check_cues(getattr(actor, "cues", None) or cfg.cues) if actor.needs_cues else ""
    t_start = time.perf_counter()
    if cue_source is not None and actor.needs_cues:
        seg, gauss = None, cue_source
        source = cue_source_name(cue_source)
    else:
        seg, gauss = _open_cue_source(source, scene, d, (H, W), cfg)
    tracker = SU.SuccessTracker(scene)
    monitor = TrialMonitor(scene, d, cfg)
    fmax = ARM.finger_range[1]
    nsub = scene.config.substeps
    budget = cfg.time_budget or spec.time_budget
    max_steps = int(round(budget * scene.config.fps))
    history, queue = [], []
    act_times, chunks, steps, grip = [], 0, 0, 1.0
    rec = {"images": [], "actions": [], "proprio": [], "pad_mid": [], "target": [], "pad_touch": []} if record else None
    cue_rec = []
    try:
        for step in range(max_steps):
            img = renderer.render(d, scene.wrist_camera) if renderer is not None else np.zeros((H, W, 3), np.uint8)
            history = (history or [img] * F)[1:] + [img]
            proprio = np.r_[d.qpos[scene.arm_qpos], gripper_opening(scene, d)].astype(np.float32)
            current = SC.current_pick(scene, tracker.first_placed)
            if not queue:
                obs = {"images": np.stack(history), "proprio": proprio, "step": step,
                       "object_poses": object_poses(scene, d), "pad_pos": pad_position(scene, d),
                       **_cue_observation(seg, gauss, scene, d, current)}
                if gauss is not None and rec is not None:
                    cue_rec.append(obs["cues"])
                t0 = time.perf_counter()
                chunk = np.asarray(actor.act(obs), np.float64)
                act_times.append(time.perf_counter() - t0)
                chunks += 1
                if chunk.ndim != 2 or chunk.shape[1] != 7 or not np.all(np.isfinite(chunk)):
                    raise ValueError(f"{getattr(actor, 'label', actor)}: act() returned {chunk.shape} "
                                     f"(finite: {bool(np.all(np.isfinite(chunk)))}), expected finite (T, 7)")
                queue = list(chunk[:cfg.execute])
            a = queue.pop(0)
            if rec is not None:
                _record_step(rec, img, a, proprio, scene, d, current)
                rec["pad_touch"].append(monitor.pad_touch(d))
            grip = gripper_command(a[6], grip, cfg)
            step_fn(d, a[:6], np.full(2, grip * fmax), nsub)
            ok = tracker.update(d)
            monitor.update(d, current, grip)
            steps = step + 1
            if ok and cfg.stop_on_success:
                break
    finally:
        if renderer is not None:
            renderer.close()
        if seg is not None:
            seg.close()
        if gauss is not None and gauss is not cue_source:
            gauss.close()                                      # a source this trial opened
    res = trial_result(scene, seed, getattr(actor, "label", type(actor).__name__), tracker, monitor, steps,
                       scene.config.fps, chunks, act_times, time.perf_counter() - t_start, source, gauss)
    if rec is not None:
        rec = {k: np.stack(v) for k, v in rec.items()}
        if gauss is not None:
            rec["cues"] = {k: np.stack([c[k] for c in cue_rec]) for k in cue_rec[0]} if cue_rec else {}
            rec["cue_source"] = gauss
    return res, rec
