"""Joint-order maps between MuJoCo and the Unitree SDK.

MuJoCo order (qpos[7:19], ctrl[0:12], everything inside jaxemg): legs FL, FR, RL, RR,
each (hip, thigh, calf). Unitree SDK order (``LowCmd.motor_cmd``/``LowState.motor_state``
index 0..11): legs FR, FL, RR, RL, each (hip, thigh, calf).

``MUJOCO_TO_SDK[i]`` is the MuJoCo index of SDK joint ``i``: ``sdk = mj[MUJOCO_TO_SDK]``.
``SDK_TO_MUJOCO[j]`` is the SDK index of MuJoCo joint ``j``: ``mj = sdk[SDK_TO_MUJOCO]``.
"""
from __future__ import annotations

import numpy as np

from jaxemg.robot.go2_params import LEG_JOINTS, LEGS

SDK_LEGS: tuple[str, ...] = ("FR", "FL", "RR", "RL")
"""Leg order of the Unitree SDK."""

MUJOCO_JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{j}_joint" for leg in LEGS for j in LEG_JOINTS)
"""The 12 leg joint names in MuJoCo order."""

SDK_JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{j}_joint" for leg in SDK_LEGS for j in LEG_JOINTS)
"""The 12 leg joint names in Unitree SDK order."""

MUJOCO_TO_SDK: np.ndarray = np.array([MUJOCO_JOINT_NAMES.index(n) for n in SDK_JOINT_NAMES], np.int32)
SDK_TO_MUJOCO: np.ndarray = np.array([SDK_JOINT_NAMES.index(n) for n in MUJOCO_JOINT_NAMES], np.int32)


def mujoco_to_sdk(x: np.ndarray) -> np.ndarray:
    """Reorder the last axis (12,) from MuJoCo order to Unitree SDK order."""
    x = np.asarray(x)
    if x.shape[-1] != 12:
        raise ValueError(f"expected 12 leg joints on the last axis, got shape {x.shape}")
    return x[..., MUJOCO_TO_SDK]


def sdk_to_mujoco(x: np.ndarray) -> np.ndarray:
    """Reorder the last axis (12,) from Unitree SDK order to MuJoCo order."""
    x = np.asarray(x)
    if x.shape[-1] != 12:
        raise ValueError(f"expected 12 leg joints on the last axis, got shape {x.shape}")
    return x[..., SDK_TO_MUJOCO]
