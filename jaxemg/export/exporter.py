"""Exports a training run's posture policy into a self-contained deployment directory.

``export_run(RUN_DIR, OUT)`` (``python -m jaxemg.export RUN_DIR --out OUT``) reads
``RUN_DIR/config.json`` and an orbax checkpoint (actor parameters and the actor observation
normalizer) and writes:

  OUT/policy.onnx          the deterministic actor with the normalizer folded in (onnx_graph.py)
  OUT/policy_weights.npz   the same network as numpy arrays (runtime.PolicyWeights)
  OUT/model.xml            the MuJoCo model the run trained on (its timestep, solver and leg gains)
  OUT/deploy.json          the manifest (manifest.py): observation layout, joint orders, poses,
                           targets, gains, timing, the evaluation protocol, file hashes, provenance

This module imports JAX (to restore the checkpoint); everything it writes is read without JAX
(:mod:`jaxemg.export.runtime`, :mod:`jaxemg.export.sim2sim`).
"""
from __future__ import annotations

import dataclasses
import datetime
import os
from typing import Any, Callable

import numpy as np

from jaxemg.export import manifest as M
from jaxemg.export import onnx_graph
from jaxemg.export.runtime import PolicyWeights

POLICY_ONNX = "policy.onnx"
POLICY_WEIGHTS = "policy_weights.npz"
MODEL_XML = "model.xml"

# units, frame, description of every actor observation field (names and sizes come from
# jaxemg.posture.observations.ACTOR_LAYOUT; a field missing here fails the export).
OBS_FIELDS: dict[str, tuple[str, str, str]] = {
    "gravity": ("unit vector", "base", "gravity direction in the base frame; upright = (0, 0, -1)"),
    "gyro": ("rad/s", "base", "base angular velocity"),
    "leg_pos": ("rad", "joint (MuJoCo order)",
                "leg joint angles minus the nominal pose of the current stand/crouch blend "
                "(modes.nominal blended with the 'mode' entry)"),
    "leg_vel": ("rad/s", "joint (MuJoCo order)", "leg joint velocities"),
    "arm_pos": ("rad", "joint", "arm joint angles J1..J6 (absolute)"),
    "last_action": ("1", "action",
                    "previous executed action: 12 residuals clipped to [-1, 1] (MuJoCo order), then the "
                    "switch channel (+1 crouch, -1 stand)"),
    "mode": ("1", "-", "stand/crouch blend after the previous step: 0 stand, 1 crouch, fractional while switching"),
    "target": ("m", "base", "target object position relative to the base origin, in the base frame"),
    "target_height": ("m", "world (floor at z = 0)",
                      "target object height above the floor: the quantity of the stand/crouch rule "
                      "(crouch iff z_obj < modes.crouch_below)"),
    "stance_mode": ("1", "-", "h*, the stance's height mode: 1 (crouch) iff target_height < modes.crouch_below, "
                    "else 0 (stand); the runtime computes it from target_height unless given"),
    "stance_err": ("m, m, rad", "base heading (yaw-only) frame",
                   "stance goal minus base: dx, dy, wrapped dyaw; posture task: the goal is the base pose "
                   "at the start of the episode (so this is minus the drift since then)"),
}


class ExportError(RuntimeError):
    """A problem with the run directory, checkpoint or network; the message names it."""


@dataclasses.dataclass(frozen=True)
class LoadedRun:
    """What an export needs from a run."""

    run_dir: str
    config: Any            # the saved TrainConfig
    env: Any               # PostureEnv of the saved env config
    actor_params: Any      # flax params {"params": {...}}
    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    step: int
    meta: dict


def load_checkpoint(run_dir: str, checkpoint: int | None = None) -> LoadedRun:
    """Saved config + checkpoint ``checkpoint`` (default: latest) of ``run_dir``; raises
    :class:`ExportError` naming the path when there is no run or no such checkpoint."""
    import jax

    from jaxemg.posture import policy_loading as PL

    try:
        loaded = PL.load_policy(run_dir, checkpoint)
    except PL.RunError as e:
        raise ExportError(str(e)) from e
    stats = loaded.obs_stats
    return LoadedRun(run_dir=run_dir, config=loaded.config, env=PL.env_for(loaded.config.env),
                     actor_params=jax.device_get(loaded.actor_params),
                     obs_mean=np.asarray(stats.mean, np.float32), obs_var=np.asarray(stats.var, np.float32),
                     obs_count=float(stats.count), step=loaded.step, meta=loaded.meta)


def weights_from_flax(actor_params, obs_mean, obs_var, obs_clip: float, activation: str,
                      eps: float = 1e-8) -> PolicyWeights:
    """:class:`PolicyWeights` of :class:`jaxemg.rl.networks.Actor` parameters and the actor
    normalizer statistics (``obs_std = sqrt(var + eps)`` in float32, as ``normalizer.normalize``)."""
    p = actor_params.get("params", actor_params)
    if "log_std" not in p or isinstance(p["log_std"], dict) or np.ndim(p["log_std"]) != 1:
        raise ExportError("the actor has a state-dependent log-std head or an unknown layout; "
                          "only jaxemg.rl.networks.Actor(state_dependent_std=False) is exported")
    torso = p.get("torso", {})
    f32 = np.float32
    hidden, i = [], 0
    while f"hidden_{i}" in torso:
        layer = torso[f"hidden_{i}"]
        hidden.append((np.asarray(layer["kernel"], f32), np.asarray(layer["bias"], f32)))
        i += 1
    if len(hidden) != len(torso):
        raise ExportError(f"unexpected torso layers {sorted(torso)}")
    std = np.sqrt(np.asarray(obs_var, f32) + f32(eps)).astype(f32)
    return PolicyWeights(
        hidden=tuple(hidden), loc=(np.asarray(p["loc"]["kernel"], f32), np.asarray(p["loc"]["bias"], f32)),
        switch=(np.asarray(p["switch"]["kernel"], f32), np.asarray(p["switch"]["bias"], f32)),
        activation=activation, obs_mean=np.asarray(obs_mean, f32), obs_std=std, obs_clip=float(obs_clip),
        log_std=np.asarray(p["log_std"], f32))


def model_spec(env_cfg):
    """The ``MjSpec`` that ``PostureEnv(env_cfg)`` compiles (same builder arguments as env.py)."""
    from jaxemg.robot import builder

    p = env_cfg.physics
    return builder.build_spec(
        scene=builder.SceneParams(timestep=p.timestep, solver_iterations=p.solver_iterations,
                                  ls_iterations=p.ls_iterations),
        gains=builder.LegGains(kp=p.leg_kp, kd=p.leg_kd))


def _eval_protocol(env_cfg) -> dict:
    """The evaluation protocol: ``jaxemg.posture.evaluation.EvalConfig`` defaults now (fields that
    an older EvalConfig lacks take the defaults of the crouch-start, stance-offset protocol)."""
    from jaxemg.posture import evaluation as E

    ec = E.EvalConfig()
    init = getattr(ec, "initial_mode", 1)
    init = init if isinstance(init, str) else M.MODES[int(init)]
    return {
        "source": "jaxemg.posture.evaluation.EvalConfig defaults at export time",
        "episodes": int(ec.episodes), "seed": int(ec.seed), "shift_time": float(ec.shift_time),
        "window": float(ec.window), "object_height": float(ec.object_height), "initial_mode": init,
        "height_tol": float(ec.height_tol), "speed_tol": float(ec.speed_tol),
        "target_ahead": float(getattr(ec, "target_ahead", 0.35)),
        "target_lateral": float(getattr(ec, "target_lateral", 0.20)),
        "target_jitter": float(getattr(ec, "target_jitter", 0.02)),
        "settle_window": float(getattr(ec, "settle_window", 0.0)),
        "target_placement": ("target xy = start base xy + R(start yaw) (target_ahead + u1, side (target_lateral + "
                             "u2)), side = +-1 at random, u1, u2 ~ U(-target_jitter, target_jitter), the same for "
                             "every setting of an episode; z = platform + object_height, platform0 before "
                             "shift_time, platform1 from then on"),
        "settings": [{"name": s.name, "platform0": float(s.platform0), "platform1": float(s.platform1)}
                     for s in ec.settings],
        "judged": ("base height error and speed are averaged over the trailing settle_window s (0: the last "
                   "step alone)"),
        "success": ("no fall at any step (tilt > termination.max_tilt or base z < termination.min_base_height); "
                    "at the last step of the window: target reachable (arm.min_reach < |target - shoulder| < "
                    "arm.reach, shoulder = base pos + R arm.shoulder_offset), commanded mode = rule mode (crouch iff "
                    "target z < modes.crouch_below) with the blend finished (|blend - mode| < 1e-3), |base z - "
                    "that mode's height| < height_tol, |base linear velocity| < speed_tol"),
        "robot": "nominal (no domain randomization, pushes, observation noise or latency)",
        "crouch_below": float(env_cfg.crouch_below),
    }


def _pair(x: np.ndarray) -> dict:
    """{"mujoco": x, "sdk": x in SDK order} of a (12,) or (12, k) float32 leg array (joints first)."""
    from jaxemg.robot import joint_order

    x = np.asarray(x, np.float32)
    sdk = joint_order.mujoco_to_sdk(x) if x.ndim == 1 else joint_order.mujoco_to_sdk(x.T).T
    return {"mujoco": _floats(x), "sdk": _floats(sdk)}


def _span(sl: slice) -> tuple[int, int]:
    return int(sl.start), int(sl.stop)


def _floats(x) -> list:
    """Nested lists of a float32 array, each value the shortest decimal that reads back as the same
    float32 (1.2, not 1.2000000476837158): the runtime's float32 constants equal the env's bit for bit."""
    a = np.asarray(x, np.float32)
    return [_floats(r) for r in a] if a.ndim > 1 else [float(str(v)) for v in a.ravel()]


def build_manifest(run: LoadedRun, weights: PolicyWeights, files: dict[str, str]) -> M.Manifest:
    """The manifest of ``run`` (``files``: name -> path of the written policy/model files)."""
    from jaxemg.posture import observations as obs_layout

    ecfg, info, mj = run.config.env, run.env.info, run.env.mj_model
    missing = [n for n, _ in obs_layout.ACTOR_LAYOUT if n not in OBS_FIELDS]
    if missing:
        raise ExportError(f"observation fields {missing} have no units/frame entry in exporter.OBS_FIELDS")
    d = {
        "format": M.FORMAT, "format_version": M.FORMAT_VERSION,
        "source": _source_section(run),
        "files": {k: os.path.basename(v) for k, v in files.items()}
        | {f"{k}_sha256": M.sha256(v) for k, v in files.items()},
        "policy": _policy_section(run, weights),
        "model": _model_section(),
        "control": {"ctrl_dt": float(ecfg.physics.ctrl_dt), "timestep": float(ecfg.physics.timestep),
                    "n_substeps": int(ecfg.physics.n_substeps), "rate_hz": 1.0 / float(ecfg.physics.ctrl_dt)},
        "observation": _observation_section(ecfg),
        "action": _action_section(ecfg),
        "joints": _joints_section(info, mj),
        "modes": _modes_section(info, ecfg),
        "servos": _servos_section(info, mj),
        "arm": _arm_section(info, ecfg),
        "termination": {"max_tilt": float(ecfg.termination.max_tilt),
                        "min_base_height": float(ecfg.termination.min_base_height)},
        "eval_protocol": _eval_protocol(ecfg),
    }
    return M.Manifest.from_dict(d, "deploy.json (being exported)")


def _source_section(run: LoadedRun) -> dict:
    import jaxemg
    from jaxemg import config as C

    return {
        "run_dir": os.path.abspath(run.run_dir), "checkpoint": run.step,
        "iteration": run.meta.get("iteration"), "env_steps": run.meta.get("env_steps"),
        "exported_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "jaxemg_version": getattr(jaxemg, "__version__", None) or _package_version(),
        "jax_version_at_training": run.meta.get("jax"),
        "config": C.to_dict(run.config),
    }


def _policy_section(run: LoadedRun, weights: PolicyWeights) -> dict:
    return {
        "hidden": weights.hidden_sizes, "activation": weights.activation, "onnx_opset": onnx_graph.OPSET,
        "input": onnx_graph.INPUT, "outputs": ["residuals", "switch_prob", "switch_logit"],
        "deterministic": "residuals = clip(mean, -1, 1); crouch iff switch_logit > 0 (switch_prob > 0.5)",
        "normalizer": {"mean": _floats(weights.obs_mean), "std": _floats(weights.obs_std),
                       "clip": float(weights.obs_clip), "eps": 1e-8, "count": run.obs_count,
                       "formula": "z = clip((obs - mean) / std, -clip, clip), std = sqrt(var + eps); "
                                  "inside policy.onnx and policy_weights.npz (feed the raw observation)"},
        "residual_log_std": _floats(weights.log_std),
    }


def _model_section() -> dict:
    from jaxemg.robot import builder

    return {
        "base_body": "base", "target_body": "target",
        "qpos": {"base_pos": [0, 3], "base_quat_wxyz": [3, 7], "legs": list(_span(builder.LEG_QPOS)),
                 "arm": list(_span(builder.ARM_QPOS)), "fingers": list(_span(builder.FINGER_QPOS))},
        "qvel": {"base_linvel_world": [0, 3], "base_angvel_body": [3, 6], "legs": list(_span(builder.LEG_QVEL)),
                 "arm": list(_span(builder.ARM_QVEL))},
        "ctrl": {"legs": list(_span(builder.LEG_CTRL)), "arm": list(_span(builder.ARM_CTRL)),
                 "fingers": list(_span(builder.FINGER_CTRL))},
        "about": "index ranges [start, stop) into model.xml's qpos / qvel / ctrl",
    }


def _observation_section(ecfg) -> dict:
    from jaxemg import config as C
    from jaxemg.posture import observations as obs_layout

    fields, offset = [], 0
    for name, size in obs_layout.ACTOR_LAYOUT:
        units, frame, desc = OBS_FIELDS[name]
        fields.append({"name": name, "size": size, "offset": offset, "units": units, "frame": frame,
                       "description": desc})
        offset += size
    return {
        "size": obs_layout.ACTOR_SIZE, "dtype": "float32", "fields": fields,
        "scales": "none: every field is in the SI units listed, unscaled (state so); the normalizer inside "
                  "the policy standardizes them",
        "noise_at_training": C.to_dict(ecfg.randomization.obs_noise) if ecfg.randomization.enabled else None,
    }


def _action_section(ecfg) -> dict:
    return {
        "size": 13, "residual_scale": float(ecfg.action.residual_scale), "residual_clip": 1.0,
        "switch_threshold": float(ecfg.action.switch_threshold),
        "switch_meaning": ("channel 12 > switch_threshold commands crouch (mode 1), otherwise stand (mode 0); "
                           "the deterministic policy sends +1 iff switch_logit > 0, else -1"),
        "mode_transition_time": float(ecfg.action.mode_transition_time),
        "blend_rule": "blend += clip(mode - blend, -ctrl_dt / mode_transition_time, ctrl_dt / mode_transition_time)",
        "target_rule": ("leg target = clip((1 - blend) modes.targets.stand + blend modes.targets.crouch + "
                        "residual_scale clip(residual, -1, 1), joints.leg_range)"),
        "training_latency_steps": [0, int(ecfg.randomization.max_latency) if ecfg.randomization.enabled else 0],
    }


def _joints_section(info, mj) -> dict:
    from jaxemg.robot import joint_order

    return {
        "mujoco_order": list(joint_order.MUJOCO_JOINT_NAMES), "sdk_order": list(joint_order.SDK_JOINT_NAMES),
        "mujoco_to_sdk": [int(i) for i in joint_order.MUJOCO_TO_SDK],
        "sdk_to_mujoco": [int(i) for i in joint_order.SDK_TO_MUJOCO],
        "convention": "sdk = mujoco[mujoco_to_sdk]; mujoco = sdk[sdk_to_mujoco]",
        "leg_range": _pair(info.leg_range),
        "arm_names": [mj.joint(i).name for i in range(13, 19)], "arm_range": _floats(info.arm_range),
    }


def _modes_section(info, ecfg) -> dict:
    return {
        "names": list(M.MODES), "heights": _floats(info.heights), "crouch_below": float(ecfg.crouch_below),
        "nominal": {mode: _pair(info.nominal[i]) for i, mode in enumerate(M.MODES)},
        "targets": {mode: _pair(info.targets[i]) for i, mode in enumerate(M.MODES)},
        "about": ("nominal: kinematic leg pose of each mode (the leg_pos observation's reference); targets: "
                  "trimmed PD targets that hold that pose under gravity on the nominal robot (the servo "
                  "targets at zero residual); heights: base height of each mode with the feet on the floor, m"),
    }


def _servos_section(info, mj) -> dict:
    return {
        "leg_kp": float(info.leg_kp), "leg_kd": float(info.leg_kd),
        "torque_limit": _pair(info.torque_limit),
        "arm_kp": [float(mj.actuator_gainprm[i, 0]) for i in range(12, 18)],
        "arm_kd": [float(-mj.actuator_biasprm[i, 2]) for i in range(12, 18)],
        "arm_torque_limit": [float(mj.actuator_forcerange[i, 1]) for i in range(12, 18)],
        "law": "tau = clip(kp (target - q) - kd dq, -torque_limit, torque_limit)",
    }


def _arm_section(info, ecfg) -> dict:
    return {
        "stow": _floats(info.arm_stow), "ready": _floats(info.arm_ready),
        "shoulder_offset": _floats(info.shoulder_offset), "reach": float(info.arm_reach), "min_reach": 0.10,
        "motion": {"enabled": bool(ecfg.arm_motion.enabled), "move_time": list(ecfg.arm_motion.move_time),
                   "amplitude": list(ecfg.arm_motion.amplitude),
                   "about": "scripted payload motion of training/evaluation: smoothstep moves from the stow "
                            "pose to random goals ready + U(-amplitude, amplitude) (clipped to the joint "
                            "range), each lasting U(move_time) s"},
    }


def _package_version() -> str | None:
    try:
        from importlib.metadata import version
        return version("jaxemg")
    except Exception:  # not installed as a distribution (PYTHONPATH checkout)
        return None


def export_run(run_dir: str, out_dir: str | None = None, checkpoint: int | None = None,
               log: Callable[[str], None] = print) -> tuple[M.Manifest, str]:
    """Writes the export directory (module docstring); returns (manifest, out_dir)."""
    run = load_checkpoint(run_dir, checkpoint)
    cfg = run.config
    weights = weights_from_flax(run.actor_params, run.obs_mean, run.obs_var, cfg.ppo.obs_clip, cfg.ppo.activation)
    if weights.obs_size != run.env.observation_size:
        raise ExportError(f"actor input size {weights.obs_size} != env observation size {run.env.observation_size}")
    out_dir = out_dir or os.path.join(run_dir, "export")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ExportError(f"--out {out_dir!r} exists and is not a directory")
    os.makedirs(out_dir, exist_ok=True)
    paths = {"policy_onnx": os.path.join(out_dir, POLICY_ONNX), "policy_weights": os.path.join(out_dir, POLICY_WEIGHTS),
             "model_xml": os.path.join(out_dir, MODEL_XML)}
    weights.save(paths["policy_weights"])
    doc = (f"jaxemg posture policy: run {os.path.abspath(run_dir)}, checkpoint {run.step}; input obs [batch, "
           f"{weights.obs_size}] raw actor observation (deploy.json observation.fields)")
    model = onnx_graph.build(weights, doc=doc, metadata={"run_dir": os.path.abspath(run_dir),
                                                         "checkpoint": str(run.step), "manifest": M.FILENAME})
    onnx_graph.save(model, paths["policy_onnx"])
    with open(paths["model_xml"], "w") as f:
        f.write(model_spec(cfg.env).to_xml())
    manifest = build_manifest(run, weights, paths)
    manifest.save(os.path.join(out_dir, M.FILENAME))
    log(f"exported checkpoint {run.step} of {run_dir} to {out_dir}: {M.FILENAME}, {POLICY_ONNX}, "
        f"{POLICY_WEIGHTS}, {MODEL_XML}")
    return manifest, out_dir
