"""The whole system, one trial: navigate -> look -> ground -> stance -> posture -> manipulate.

:func:`run_system_trial` runs one scene of the mobile family
(:func:`jaxemg.sim.mobile_scene.build_mobile_scene`) through the paper's pipeline:

1. **navigate** (stand-in): the base is placed at the scene's waypoint
   (:attr:`~jaxemg.sim.mobile_scene.MobileScene.waypoint`, in front of the table with a seeded
   navigation error; waypoint navigation is the same for every method, as in the paper) in the
   start mode and settled by the posture controller while the arm moves to its look pose
   :data:`LOOK_Q`;
2. **ground**: the first wrist view + the planned active views (or the first alone) ->
   the semantic Gaussian field -> the target (the instruction's first pick object) and the
   container (:class:`jaxemg.trials.gaussian_cues.GaussianCueSource`, oracle features);
3. **stance**: (x*, y*, psi*, h*) from the grounded positions and the waypoint pose
   (:func:`jaxemg.system.stance_plan.plan_stance`);
4. **base** (:attr:`SystemConfig.base`): "placed" - the simulator puts the base at (x*, y*, psi*)
   with the legs in h*'s mode and the posture controller settles it there (the base-placement
   reference: what the learned posture adds beyond placement is measured against it); "none" -
   the base stays at the waypoint in its start mode (the paper's "w/o Base-RL": the initial stance
   retained; re-placed where it stood, so both modes settle the same way); "policy" - the
   posture policy itself walks from the waypoint to (x*, y*, psi*) and takes h* in
   :attr:`SystemConfig.walk` seconds (the stance task's policy, ``configs/posture_gpu.py``; a
   policy that cannot walk stays near the waypoint, and ``stance_error_m`` says so). The arm
   returns to ``HOME_Q``, the VLA's start pose, meanwhile;
5. **manipulate**: the VLA's closed-loop trial (:func:`jaxemg.trials.rollout.run_in_scene`) with
   the cues of the field fitted in step 2 (moved to the base's new pose), the posture controller
   holding the base (:class:`~jaxemg.system.mobile_expert.BaseHold`); with
   :attr:`SystemConfig.control` "deployed", the deployed step at 50 Hz instead, legs and arm
   from one jitted function (:func:`jaxemg.system.deployed_trial.run_deployed`).

Returns the trial's record with the stages' wall-clock profile (the paper's runtime table:
one-time grounding, per-chunk latency, the whole task) and the base's own outcomes (falls,
stance error, drift).
"""
from __future__ import annotations

import dataclasses
import time

import mujoco
import numpy as np

from jaxemg.sim.mobile_scene import MobileSceneConfig, build_mobile_scene
from jaxemg.system.deployed_trial import run_deployed
from jaxemg.system.mobile_expert import hold_for, settle_base
from jaxemg.system.posture_driver import PostureExport
from jaxemg.system.stance_plan import StanceConfig, plan_stance
from jaxemg.trials.gaussian_cues import GaussianCueConfig, GaussianCueSource
from jaxemg.trials.rollout import RolloutConfig, run_in_scene

BASE_MODES = ("placed", "none", "policy")
LOOK_Q: tuple[float, ...] = (0.0, -1.0, 1.2, 0.0, 0.45, 0.0)
"""Arm joints (rad) of the first view at the waypoint: the wrist camera looks forward and down at
the table (``HOME_Q``'s camera looks almost straight down; from the waypoint it sees the floor).
docs/decisions.md."""
VIEW_MODES = ("active", "single")
CONTROL_MODES = ("host", "deployed")


@dataclasses.dataclass(frozen=True)
class SystemConfig:
    """Settings of :func:`run_system_trial` (module docstring)."""

    scene: MobileSceneConfig = MobileSceneConfig()
    stance: StanceConfig = StanceConfig()
    base: str = "placed"
    """How the base gets to the stance: "placed" or "none" (module docstring, step 4)."""
    views: str = "active"
    """Grounding views: "active" (the first + the planned ones, the paper's 4) or "single"."""
    gaussian: GaussianCueConfig = GaussianCueConfig(fit_size=(48, 64), iterations=60)
    """The field's fit (its views' size, iterations); the VLA's cue images are its own size."""
    rollout: RolloutConfig = RolloutConfig()
    control: str = "host"
    """Manipulation control: "host" - the trial loop at the VLA rate, the numpy posture driver
    inside each step (:class:`~jaxemg.system.mobile_expert.BaseHold`); "deployed" - one jitted
    deployed step per posture tick gives legs and arm (:mod:`jaxemg.system.deployed_trial`; the
    export's numpy weights or the rule switch)."""
    settle: float = 1.0
    """Posture control after each placement (the waypoint, the stance), s."""
    walk: float = 4.0
    """Posture control towards the stance with ``base`` "policy" (the policy walks there), s."""
    ground_tol: float = 0.05
    """A failed trial whose target estimate is farther than this from the truth (m), or not
    found, failed at grounding (:func:`failure_stage`)."""
    stance_tol: float = 0.05
    """A failed trial whose settled base is farther than this from (x*, y*) (m) failed at the
    stance (:func:`failure_stage`; not with ``base`` "none", which keeps the waypoint by design)."""

    def with_table_height(self, height: float) -> "SystemConfig":
        """This config with the scene's table top at ``height`` m above the floor."""
        return dataclasses.replace(self, scene=self.scene.with_table_height(height))

    def validate(self) -> "SystemConfig":
        if self.base not in BASE_MODES:
            raise ValueError(f"base must be one of {BASE_MODES}, got {self.base!r}")
        if self.control not in CONTROL_MODES:
            raise ValueError(f"control must be one of {CONTROL_MODES}, got {self.control!r}")
        if self.views not in VIEW_MODES:
            raise ValueError(f"views must be one of {VIEW_MODES}, got {self.views!r}")
        if self.settle <= 0 or self.walk <= 0:
            raise ValueError(f"settle and walk must be > 0 s, got {self.settle}, {self.walk}")
        if self.ground_tol <= 0 or self.stance_tol <= 0:
            raise ValueError(f"ground_tol and stance_tol must be > 0 m, got {self.ground_tol}, {self.stance_tol}")
        self.scene.validate()
        self.stance.validate()
        self.rollout.validate()
        return self


FAILURE_STAGES = ("grounding miss", "stance not reached", "fall", "false grasp", "missed grasp", "not placed")
"""Where a failed trial ended, in pipeline order (:func:`failure_stage`)."""


def failure_stage(trial: dict, cfg: SystemConfig) -> str:
    """The stage that ended a trial: "" on success, else the first of :data:`FAILURE_STAGES` that
    applies: the target not found or ``target_error_m`` > ``cfg.ground_tol``; ``stance_error_m`` >
    ``cfg.stance_tol`` (bases that move); a fall; a false grasp; the manipulation trial's own
    failure ("missed grasp" / "not placed", :class:`jaxemg.trials.rollout.TrialResult`)."""
    if trial["success"]:
        return ""
    if not trial["target_found"] or not trial["target_error_m"] <= cfg.ground_tol:
        return "grounding miss"
    if trial["base"] != "none" and not trial["stance_error_m"] <= cfg.stance_tol:
        return "stance not reached"
    if trial["fell"]:
        return "fall"
    if trial["false_grasp"]:
        return "false grasp"
    return trial["failure"] or "not placed"


def _ground(ms, here, d, actor, cfg: SystemConfig) -> tuple[GaussianCueSource, dict]:
    """Step 2: the cue source fitted at the waypoint, the target's and the container's estimates."""
    size = tuple(getattr(actor, "image_size", (24, 32)))
    src = GaussianCueSource(here, d, d.qpos[ms.scene.arm_qpos].copy(), size, cfg.views, cfg.gaussian)
    first = src.picks[0]
    _, target, _, found = src.target(first)
    place, place_status = src.locate(ms.scene.container.class_name)
    truth = ms.scene.object_center(d, first)
    rec = {"target": np.asarray(target, np.float64).tolist(), "target_found": bool(found),
           "target_error_m": float(np.linalg.norm(np.asarray(target, np.float64) - truth)),
           "container": place.tolist(), "container_status": place_status,
           "container_error_m": float(np.linalg.norm(place[:2] - ms.scene.container.pos[:2]))
           if np.all(np.isfinite(place)) else float("nan")}
    return src, rec


def run_system_trial(actor, task: str, seed: int, posture: PostureExport,
                     cfg: SystemConfig = SystemConfig()) -> dict:
    """One trial of the whole system (module docstring) with the manipulation policy ``actor`` (a
    trial actor: :class:`jaxemg.trials.rollout.CheckpointActor` for a VLA run) and the posture
    controller ``posture`` (an export, policy or rule switch). Returns a JSON-ready dict: the
    manipulation trial's fields (:class:`~jaxemg.trials.rollout.TrialResult`), the grounding's
    estimates and errors, the stance, the base's outcomes (``fell``, ``stance_error_m``: the settled
    base's distance from (x*, y*); ``drift_m``: its largest move during manipulation) and
    ``timing`` (wall seconds per stage)."""
    cfg = cfg.validate()
    if cfg.control == "deployed" and not hasattr(actor, "params"):
        raise ValueError(f"control 'deployed' needs a trained VLA run (CheckpointActor), got {type(actor).__name__}")
    t = {"start": time.perf_counter()}
    ms = build_mobile_scene(task, seed, cfg.scene)
    d = mujoco.MjData(ms.model)
    ms.reset(d)
    here, hold = settle_base(ms, d, posture, pose=ms.waypoint, settle=cfg.settle, arm_q=LOOK_Q)
    t["navigate"] = time.perf_counter()
    src, rec = _ground(ms, here, d, actor, cfg)
    t["ground"] = time.perf_counter()
    at_waypoint = ms.base_pose(d)
    place = np.asarray(rec["container"]) if np.all(np.isfinite(rec["container"])) else None
    stance = plan_stance(rec["target"], place, at_waypoint, cfg.stance)
    if cfg.base == "placed":
        here, hold = settle_base(ms, d, posture, pose=stance[:3], settle=cfg.settle,
                                 mode="crouch" if stance[3] > 0.5 else "stand", target=rec["target"],
                                 stance_mode=float(stance[3]))
    elif cfg.base == "policy":      # the posture policy walks to the stance and takes h*
        hold.target, hold.goal, hold.stance_mode = np.asarray(rec["target"], np.float64), stance[:3].copy(), float(stance[3])
        here = hold_for(ms, d, hold, cfg.walk)
    else:       # the initial stance retained: the waypoint, the start mode
        here, hold = settle_base(ms, d, posture, pose=at_waypoint, settle=cfg.settle, target=rec["target"],
                                 stance_mode=float(ms.config.start_mode == "crouch"))
    settled = ms.base_pose(d)
    src.move_base(here.base_pos, here.base_quat)
    t["stance"] = time.perf_counter()
    drift = [0.0]

    def track(d_):
        drift[0] = max(drift[0], float(np.hypot(*(ms.base_pose(d_)[:2] - settled[:2]))))

    def step(d_, arm_q, fingers, n):
        hold(d_, arm_q, fingers, n)
        track(d_)

    if cfg.control == "deployed":
        res, info = run_deployed(actor, ms, here, d, seed, hold, cfg.rollout, src, on_tick=lambda d_: track(d_))
        fell, posture_ms = hold.fell or info["fell"], info["step_ms"]
    else:
        res, _ = run_in_scene(actor, here, d, seed, cfg.rollout, step_fn=step, cue_source=src)
        fell, posture_ms = hold.fell, 1e3 * hold.command_s / max(hold.commands, 1)
    t["manipulate"] = time.perf_counter()
    out = res.to_dict()
    out.update(rec, base=cfg.base, views=cfg.views, waypoint=ms.waypoint.tolist(), at_waypoint=at_waypoint.tolist(),
               stance=stance.tolist(), settled=settled.tolist(),
               stance_error_m=float(np.hypot(*(settled[:2] - stance[:2]))), fell=bool(fell), drift_m=drift[0],
               ground_s=float(src.ground_s), posture_ms=posture_ms, control=cfg.control,
               timing={k: t[k] - t[p] for p, k in zip(("start", "navigate", "ground", "stance"),
                                                      ("navigate", "ground", "stance", "manipulate"))}
               | {"total": t["manipulate"] - t["start"]})
    out["stage"] = failure_stage(out, cfg)
    return out
