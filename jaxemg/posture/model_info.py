"""Static facts about the compiled robot model that the posture env needs.

Built once on the host from an ``MjModel`` (numpy, never traced): ids, joint limits,
nominal poses per height mode and their trimmed PD targets. Passed to the pure
env functions as a static (hashable-by-identity) object.
"""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from jaxemg.robot import builder, poses
from jaxemg.robot.arm_params import ARM, ArmParams
from jaxemg.robot.go2_params import GO2


@dataclasses.dataclass(frozen=True, eq=False)
class ModelInfo:
    """Host-side constants of one robot model (arrays are numpy, float32 unless noted).

    Attributes:
      base_body, gripper_body, floor_geom: MuJoCo ids (int).
      foot_sites: (4,) int site ids, FL, FR, RL, RR.
      robot_bodies: (nbody,) bool, True for the robot's bodies (mass randomization).
      foot_radius: m.
      leg_range: (12, 2) leg joint limits, rad.
      arm_range: (6, 2) arm joint limits, rad.
      nominal: (2, 12) leg pose of each mode (stand, crouch), rad.
      targets: (2, 12) trimmed PD targets that hold ``nominal`` under gravity, rad.
      heights: (2,) kinematic base height of each mode with feet on the floor, m.
      keyframe_qpos: (2, nq) float64 qpos of the stand and crouch keyframes.
      arm_stow, arm_ready: (6,) rad.
      shoulder_offset: (3,) shoulder point in the base frame, m.
      arm_reach: m.
      leg_kp, leg_kd: nominal leg servo gains.
      torque_limit: (12,) Nm.
    """

    base_body: int
    gripper_body: int
    floor_geom: int
    foot_sites: np.ndarray
    robot_bodies: np.ndarray
    foot_radius: float
    leg_range: np.ndarray
    arm_range: np.ndarray
    nominal: np.ndarray
    targets: np.ndarray
    heights: np.ndarray
    keyframe_qpos: np.ndarray
    arm_stow: np.ndarray
    arm_ready: np.ndarray
    shoulder_offset: np.ndarray
    arm_reach: float
    leg_kp: float
    leg_kd: float
    torque_limit: np.ndarray


def model_info(model: mujoco.MjModel, arm: ArmParams = ARM) -> ModelInfo:
    """Collects :class:`ModelInfo` from a model built by :mod:`jaxemg.robot.builder`."""
    def oid(kind, name):
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise KeyError(f"model has no {kind.name[6:].lower()} named {name!r}; build it with jaxemg.robot.builder")
        return i

    base = oid(mujoco.mjtObj.mjOBJ_BODY, "base")
    gripper = oid(mujoco.mjtObj.mjOBJ_BODY, arm.links[-1].name)
    floor = oid(mujoco.mjtObj.mjOBJ_GEOM, "floor")
    feet = np.array([oid(mujoco.mjtObj.mjOBJ_SITE, s) for s in builder.FOOT_SITES], np.int32)
    robot = np.zeros(model.nbody, bool)
    for b in range(model.nbody):
        root = model.body_rootid[b]
        robot[b] = root == base
    keys = [oid(mujoco.mjtObj.mjOBJ_KEY, k) for k in poses.MODES]
    key_qpos = np.stack([model.key_qpos[k] for k in keys])
    targets = np.stack([poses.trim_pd_targets(model, k) for k in poses.MODES])
    jr = model.jnt_range  # joint 0 is the free joint, 1..12 the legs, 13..18 the arm
    kp = float(model.actuator_gainprm[0, 0])
    kd = float(-model.actuator_biasprm[0, 2])
    return ModelInfo(
        base_body=base, gripper_body=gripper, floor_geom=floor, foot_sites=feet, robot_bodies=robot,
        foot_radius=float(GO2.foot_radius),
        leg_range=jr[1:13].astype(np.float32), arm_range=jr[13:19].astype(np.float32),
        nominal=key_qpos[:, 7:19].astype(np.float32), targets=targets.astype(np.float32),
        heights=key_qpos[:, 2].astype(np.float32), keyframe_qpos=key_qpos,
        arm_stow=np.asarray(arm.stow, np.float32), arm_ready=np.asarray(arm.ready, np.float32),
        shoulder_offset=np.asarray(arm.shoulder_pos, np.float32), arm_reach=float(arm.reach),
        leg_kp=kp, leg_kd=kd,
        torque_limit=model.actuator_forcerange[:12, 1].astype(np.float32),
    )
