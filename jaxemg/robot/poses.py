"""Nominal leg poses (stand, crouch, home) and base heights computed from kinematics.

Poses are (12,) joint angles in MuJoCo order (FL, FR, RL, RR x hip, thigh, calf),
radians. Both modes keep calf = -2 * thigh so that each foot sits directly below
its thigh joint (foot x offset cancels), which keeps the support polygon centred.

``standing_qpos`` places the base so that the lowest foot sphere touches z = 0
exactly (Menagerie's ``home`` keyframe uses z = 0.27, about 1.8 cm too low).
"""
from __future__ import annotations

import mujoco
import numpy as np

STAND_LEG = np.array([0.0, 0.75, -1.5])
"""Stand pose of one leg (hip, thigh, calf), radians: base about 0.334 m high."""
CROUCH_LEG = np.array([0.0, 1.2, -2.4])
"""Crouch pose of one leg, radians: base about 0.176 m high, knee 0.32 rad inside its limit."""
HOME_LEG = np.array([0.0, 0.9, -1.8])
"""Menagerie's ``home`` pose, kept for comparison with the reference model."""

NOMINAL_POSES: dict[str, np.ndarray] = {
    "stand": np.tile(STAND_LEG, 4),
    "crouch": np.tile(CROUCH_LEG, 4),
    "home": np.tile(HOME_LEG, 4),
}
"""Keyframe name -> (12,) leg joint angles, MuJoCo order."""

MODES: tuple[str, ...] = ("stand", "crouch")
"""Height modes; index 0 = stand, 1 = crouch (the switch channel selects one)."""


def foot_clearance(model: mujoco.MjModel, qpos: np.ndarray) -> float:
    """Lowest point of any foot sphere above z = 0 for ``qpos``, metres."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    lows = []
    for i in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or ""
        if name.endswith("_foot"):
            lows.append(data.geom_xpos[i, 2] - model.geom_size[i, 0])
    if len(lows) != 4:
        raise ValueError(f"expected 4 foot geoms named *_foot, found {len(lows)}")
    return float(min(lows))


def standing_qpos(model: mujoco.MjModel, legs: np.ndarray, arm: np.ndarray | None = None) -> np.ndarray:
    """Full qpos with ``legs`` (12,) and ``arm`` (6,), base upright at the origin and the
    base height chosen so the lowest foot touches the floor."""
    legs = np.asarray(legs, np.float64)
    if legs.shape != (12,):
        raise ValueError(f"legs must be (12,), got {legs.shape}")
    qpos = model.qpos0.copy()
    qpos[0:3] = 0.0
    qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    qpos[7:19] = legs
    if arm is not None:
        qpos[19:25] = arm
    qpos[2] = -foot_clearance(model, qpos)
    return qpos


def mode_heights(model: mujoco.MjModel) -> dict[str, float]:
    """Kinematic base height (m) of each nominal pose with feet on the floor."""
    return {name: float(standing_qpos(model, legs)[2]) for name, legs in NOMINAL_POSES.items()}


def trim_pd_targets(model: mujoco.MjModel, key: str, iterations: int = 8, gain: float = 0.6,
                    settle_time: float = 3.0) -> np.ndarray:
    """PD targets (12,) that hold the ``key`` keyframe's leg pose under gravity.

    A position servo with finite kp sags under load (at kp = 40 the stand pose sinks
    about 5 cm). This trims the targets by damped fixed-point iteration in C MuJoCo:
    start from the keyframe, hold the targets for ``settle_time`` seconds, and move the
    targets against the remaining joint error by ``gain`` times that error. After the
    default 8 iterations the settled base height is within about 2 mm of the kinematic
    height (residual = foot-floor contact penetration). The trim is for the nominal
    model; the posture policy's residuals absorb what domain randomization changes.
    """
    kid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, key)
    if kid < 0:
        raise KeyError(f"no keyframe named {key!r} in the model")
    data = mujoco.MjData(model)
    nominal = model.key_qpos[kid, 7:19].copy()
    ctrl = model.key_ctrl[kid].copy()
    steps = int(round(settle_time / model.opt.timestep))
    for _ in range(iterations):
        mujoco.mj_resetDataKeyframe(model, data, kid)
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data, nstep=steps)
        ctrl[:12] -= gain * (data.qpos[7:19] - nominal)
    return ctrl[:12].copy()
