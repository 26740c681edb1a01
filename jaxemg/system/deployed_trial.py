"""The manipulation stage of the whole system driven by the deployed control step (issue 32 item 2).

:func:`run_deployed` is the counterpart of :func:`jaxemg.trials.rollout.run_in_scene` with
:class:`jaxemg.system.mobile_expert.BaseHold`, run the way the robot runs: one call of the jitted
:func:`jaxemg.system.deployed_step.make_deployed_step` per posture tick (``ctrl_dt``, 50 Hz)
gives the 12 leg servo targets *and* the arm's joint targets and gripper command (the current
VLA chunk at this tick's time, a new chunk sampled inside the step when the executed part is
used up). The host only

* reads the sensors from ``MjData`` (:func:`host_sensors`: what the export's observation is
  built from, as :func:`jaxemg.export.sim2sim.observe` reads them);
* renders the wrist image at every VLA step (``1 / fps``; the ``frames`` most recent form the
  image history, as in the trials) and, on a tick where the step will sample a chunk, the cues
  of the current pick object from the grounded field (``cue_source.render``);
* writes the servo targets (the arm's with the scene's gravity feed-forward, the gripper through
  :func:`jaxemg.trials.rollout.gripper_command`) and runs ``ctrl_dt / timestep`` physics steps.

The success tracker and the monitors are updated once per tick (so ``TrialResult.steps`` counts
posture ticks and its times are in ticks of ``ctrl_dt``). Differences from the host loop are the
deployment's own: the arm's action changes on the first posture tick at or after its VLA time
(up to one tick, 20 ms, late) and a chunk is sampled every
:func:`~jaxemg.system.deployed_step.chunk_period` ticks (``ceil(execute * vla_dt / ctrl_dt)``).
"""
from __future__ import annotations

import time

import jax
import mujoco
import numpy as np

from jaxemg.export import runtime as R
from jaxemg.grounding.cues import Cues
from jaxemg.robot.arm_params import ARM
from jaxemg.sim import oracle_cues as SC
from jaxemg.sim import success as SU
from jaxemg.sim.expert import gripper_opening
from jaxemg.sim.render import OffscreenRenderer
from jaxemg.system import deployed_step as D
from jaxemg.system.posture_driver import PostureExport
from jaxemg.trials.monitor import TrialMonitor
from jaxemg.trials.rollout import RolloutConfig, cue_source_name, gripper_command, trial_result


def host_sensors(layout, data: mujoco.MjData, target_world, goal, stance_mode: float) -> D.Sensors:
    """The posture step's :class:`~jaxemg.system.deployed_step.Sensors` of the state in ``data``
    (``layout``: :class:`jaxemg.export.sim2sim.Layout` of the export): gravity and gyro in the
    base frame, legs (MuJoCo order FL, FR, RL, RR) and arm joints, ``target_world`` (3,) m world
    in the base frame, the stance error to ``goal`` (x*, y*, psi*), the target height, h*."""
    q, v = data.qpos[None], data.qvel[None]
    pos, quat = q[:, layout.pos], q[:, layout.quat]
    tgt = np.asarray(target_world, np.float64).reshape(1, 3)
    f = lambda x: np.asarray(x, np.float32).reshape(-1)  # noqa: E731
    return D.Sensors(gravity=f(R.gravity_in_base(quat)), gyro=f(v[:, layout.angvel]), leg_pos=f(q[:, layout.legs_q]),
                     leg_vel=f(v[:, layout.legs_v]), arm_pos=f(q[:, layout.arm_q]),
                     target=f(R.world_to_base(quat, pos, tgt)),
                     stance_err=f(R.stance_error(np.asarray(goal, np.float64).reshape(1, 3), pos, quat)),
                     target_height=np.float32(tgt[0, 2]), stance_mode=np.float32(stance_mode))


def _arm_obs(actor, history, proprio, cue_source, q, current: int) -> D.ArmObs:
    cues = None
    if actor.semantic:
        f = cue_source.render(q, current)
        cues = Cues(**{k: np.zeros_like(np.asarray(v, np.float32)) if k in actor.drop_cues
                       else np.asarray(v, np.float32) for k, v in f.items()})
    return D.ArmObs(images=np.stack(history).astype(np.float32) / 255.0, proprio=proprio,
                    instruction=np.asarray(actor.instruction[0], np.float32), cues=cues)


def run_deployed(actor, ms, scene, d: mujoco.MjData, seed: int, hold, cfg: RolloutConfig = RolloutConfig(),
                 cue_source=None, on_tick=None, record: bool = False) -> tuple:
    """One manipulation trial under the deployed step (module docstring).

    Args:
      actor: a :class:`jaxemg.trials.rollout.CheckpointActor` (its config, params, stats,
        injection and ``drop_cues``); ms: the :class:`~jaxemg.sim.mobile_scene.MobileScene`;
      scene: its task scene with ``base_pos`` / ``base_quat`` where the base stands (the cues'
        footprint frame); d: the state, the base settled; seed: the trial's (chunk k's key is
        ``fold_in(PRNGKey(seed), k)``, as the trial actor's).
      hold: the :class:`~jaxemg.system.mobile_expert.BaseHold` that settled the base: its
        export's driver (checked against the scene; its controller's blend and previous action
        start the deployed state), target, goal and h*.
      cue_source: the grounded field (needed by a stage-2 actor); on_tick: optional ``f(d)``
        after every tick (e.g. the base's drift).
    Returns (TrialResult, info): ``info`` fell (a fall at any tick), ticks, step_ms (median wall
    ms of one deployed step that samples no chunk), chunk_ms (median of those that do); with
    ``record``, per tick the step's outputs: legs (T, 12) rad, arm (T, 6) rad, gripper (T,) raw
    command, new_chunk (T,) bool.
    """
    cfg.validate()
    if not hasattr(actor, "params"):
        raise ValueError(f"the deployed step needs a trained VLA run (CheckpointActor), got {type(actor).__name__}")
    drv = hold.driver
    if drv.policy is not None and not hasattr(drv.policy, "hidden"):
        raise ValueError("the deployed step needs the export's numpy weights (PostureExport.load(..., runtime='numpy'))")
    if actor.semantic and cue_source is None:
        raise ValueError("a stage-2 actor needs the grounded cue_source")
    net = D.PostureNet.from_export(PostureExport(drv.manifest, drv.policy,
                                                 "policy" if drv.policy is not None else "rule_switch", ""))
    fps = scene.config.fps
    step = D.make_deployed_step(net, actor.cfg, actor.semantic, actor.params, actor.stats, cfg.execute, 1.0 / fps)
    actor.seed = int(seed)
    actor.reset(scene)
    ctl = drv.controller
    state = D.initial_state(int(np.ravel(ctl.mode)[0]), actor.chunk, jax.random.PRNGKey(int(seed)))
    state = state.replace(blend=np.float32(np.ravel(ctl.blend)[0]),
                          last=np.asarray(ctl.last_action, np.float32).reshape(13))
    H, W = actor.image_size
    renderer = OffscreenRenderer(ms.model, W, H, cfg.shadows)
    tracker, monitor = SU.SuccessTracker(scene), TrialMonitor(scene, d, cfg)
    lay, fmax = drv.layout, ARM.finger_range[1]
    ticks = int(round((cfg.time_budget or scene.task.time_budget) / drv.ctrl_dt))
    per_action = (1.0 / fps) / drv.ctrl_dt
    history, arm, grip, fell, vla_step, ticks_run = [], None, 1.0, False, -1, 0
    times = {True: [], False: []}
    rec = {"legs": [], "arm": [], "gripper": [], "new_chunk": []}
    t_start = time.perf_counter()
    try:
        for t in range(ticks):
            current = SC.current_pick(scene, tracker.first_placed)
            k = int(D.action_index(t, per_action))
            if k > vla_step:                                   # a VLA step begins: a new frame
                vla_step = k
                img = renderer.render(d, scene.wrist_camera)
                history = (history or [img] * actor.frames)[1:] + [img]
            tick = int(state.tick)
            if tick < 0 or int(D.action_index(tick, per_action)) >= cfg.execute:   # the step samples
                proprio = np.r_[d.qpos[scene.arm_qpos], gripper_opening(scene, d)].astype(np.float32)
                arm = _arm_obs(actor, history, proprio, cue_source, d.qpos[scene.arm_qpos].copy(), current)
            t0 = time.perf_counter()
            state, out = step(state, host_sensors(lay, d, hold.target, hold.goal, _h(hold)), arm)
            legs = np.asarray(out.legs, np.float64)
            times[bool(out.new_chunk)].append(time.perf_counter() - t0)
            if record:
                for k in rec:
                    rec[k].append(np.asarray(getattr(out, k)))
            grip = gripper_command(float(out.gripper), grip, cfg)
            d.ctrl[lay.legs_u] = legs
            d.ctrl[lay.arm_u] = ms.arm_ctrl(d, np.asarray(out.arm, np.float64))
            d.ctrl[lay.fingers_u] = grip * fmax
            mujoco.mj_step(ms.model, d, nstep=drv.n_substeps)
            fell = fell or drv.fallen(d)
            ok = tracker.update(d)
            monitor.update(d, current, grip)
            ticks_run = t + 1
            if on_tick is not None:
                on_tick(d)
            if ok and cfg.stop_on_success:
                break
    finally:
        renderer.close()
    source = cue_source_name(cue_source) if actor.semantic else ""
    res = trial_result(scene, seed, actor.label, tracker, monitor, ticks_run, 1.0 / drv.ctrl_dt,
                       int(state.chunks), times[True], time.perf_counter() - t_start, source,
                       cue_source if actor.semantic else None)
    med = lambda x: 1e3 * float(np.median(x)) if x else float("nan")  # noqa: E731
    info = {"fell": bool(fell), "ticks": ticks_run, "step_ms": med(times[False]), "chunk_ms": med(times[True])}
    if record:
        info.update({k: np.stack(v) for k, v in rec.items()})
    return res, info


def _h(hold) -> float:
    """h* of ``hold`` (its stance_mode, or the paper's rule on the target height)."""
    if hold.stance_mode is not None:
        return float(hold.stance_mode)
    return float(float(hold.target[2]) < float(hold.driver.controller.crouch_below))
