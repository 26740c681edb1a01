"""Unitree Go2 parameter table: kinematics, inertias, joint ranges, motor limits.

Every number here is a published fact about the Go2 (Unitree's ``go2_description``
URDF, as also carried by MuJoCo Menagerie's ``unitree_go2``; torque limits from
Unitree's motor specification: 23.7 Nm hip/thigh, 45.43 Nm knee). The model
builder (:mod:`jaxemg.robot.builder`) turns this table into a MuJoCo model; nothing
else in the project should hard-code Go2 geometry.

Frames: base frame x forward, y left, z up, origin at the base body (trunk).
Units: metres, kilograms, kg m^2, radians, newton-metres.

Leg order in this table (and in MuJoCo qpos/ctrl): FL, FR, RL, RR, each
(hip = abduction about x, thigh = pitch about y, calf = knee pitch about y).
The Unitree SDK order (FR, FL, RR, RL) is mapped in :mod:`jaxemg.robot.joint_order`.
"""
from __future__ import annotations

import dataclasses

LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
"""Leg names in MuJoCo order (the order bodies appear in the kinematic tree)."""

LEG_JOINTS: tuple[str, ...] = ("hip", "thigh", "calf")
"""Joint names within one leg, proximal to distal."""


@dataclasses.dataclass(frozen=True)
class Inertial:
    """Rigid-body inertial parameters in the body frame.

    Attributes:
      mass: kg.
      com: (3,) centre of mass, metres, body frame.
      quat: (4,) wxyz orientation of the principal axes in the body frame.
      diag: (3,) principal moments of inertia, kg m^2.
    """

    mass: float
    com: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    diag: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class LegParams:
    """One leg: body offsets (parent frame) and inertials of hip, thigh, calf."""

    hip_pos: tuple[float, float, float]
    """Hip (abduction) joint origin in the base frame, metres."""
    thigh_pos: tuple[float, float, float]
    """Thigh joint origin in the hip frame, metres."""
    calf_pos: tuple[float, float, float]
    """Knee joint origin in the thigh frame, metres."""
    foot_pos: tuple[float, float, float]
    """Foot sphere centre in the calf frame, metres."""
    hip: Inertial
    thigh: Inertial
    calf: Inertial
    thigh_range: tuple[float, float]
    """Thigh joint range, radians (front and rear legs differ)."""


@dataclasses.dataclass(frozen=True)
class Go2Params:
    """The whole Go2 table. ``GO2`` below is the published robot."""

    base: Inertial
    base_box_half: tuple[float, float, float]
    """Collision box of the trunk, half-extents in metres (base frame, centred)."""
    imu_pos: tuple[float, float, float]
    """IMU site in the base frame, metres."""
    legs: dict[str, LegParams]
    hip_range: tuple[float, float] = (-1.0472, 1.0472)
    """Abduction joint range, radians."""
    calf_range: tuple[float, float] = (-2.7227, -0.83776)
    """Knee joint range, radians."""
    torque_limit: tuple[float, float, float] = (23.7, 23.7, 45.43)
    """Peak motor torque (hip, thigh, calf), Nm."""
    velocity_limit: tuple[float, float, float] = (30.1, 30.1, 15.7)
    """No-load joint speed (hip, thigh, calf), rad/s (used for reward limits, not enforced by physics)."""
    foot_radius: float = 0.022
    """Foot sphere radius, metres."""
    armature: float = 0.01
    """Reflected rotor inertia per leg joint, kg m^2."""
    damping: float = 0.1
    """Passive joint damping, N m s/rad (the PD damping comes from the actuator kd)."""
    frictionloss: float = 0.0
    """Dry joint friction, Nm (off: MJX-friendly and randomized through damping instead)."""


def _leg(sx: float, sy: float, hip_i: Inertial, thigh_i: Inertial, calf_i: Inertial,
         thigh_range: tuple[float, float]) -> LegParams:
    return LegParams(
        hip_pos=(sx * 0.1934, sy * 0.0465, 0.0),
        thigh_pos=(0.0, sy * 0.0955, 0.0),
        calf_pos=(0.0, 0.0, -0.213),
        foot_pos=(-0.002, 0.0, -0.213),
        hip=hip_i, thigh=thigh_i, calf=calf_i, thigh_range=thigh_range,
    )


# Per-leg inertials as published (mirror images differ in com sign and principal-axis quaternion).
_HIP = {
    "FL": Inertial(0.678, (-0.0054, 0.00194, -0.000105), (0.497014, 0.499245, 0.505462, 0.498237),
                   (0.00088403, 0.000596003, 0.000479967)),
    "FR": Inertial(0.678, (-0.0054, -0.00194, -0.000105), (0.498237, 0.505462, 0.499245, 0.497014),
                   (0.00088403, 0.000596003, 0.000479967)),
    "RL": Inertial(0.678, (0.0054, 0.00194, -0.000105), (0.505462, 0.498237, 0.497014, 0.499245),
                   (0.00088403, 0.000596003, 0.000479967)),
    "RR": Inertial(0.678, (0.0054, -0.00194, -0.000105), (0.499245, 0.497014, 0.498237, 0.505462),
                   (0.00088403, 0.000596003, 0.000479967)),
}
_THIGH_L = Inertial(1.152, (-0.00374, -0.0223, -0.0327), (0.829533, 0.0847635, -0.0200632, 0.551623),
                    (0.00594973, 0.00584149, 0.000878787))
_THIGH_R = Inertial(1.152, (-0.00374, 0.0223, -0.0327), (0.551623, -0.0200632, 0.0847635, 0.829533),
                    (0.00594973, 0.00584149, 0.000878787))
_CALF_L = Inertial(0.241352, (0.00629595, -0.000622121, -0.141417),
                   (0.710672, 0.00154099, -0.00450087, 0.703508), (0.0014901, 0.00146356, 5.31397e-05))
_CALF_R = Inertial(0.241352, (0.00629595, 0.000622121, -0.141417),
                   (0.703508, -0.00450087, 0.00154099, 0.710672), (0.0014901, 0.00146356, 5.31397e-05))
_FRONT_THIGH = (-1.5708, 3.4907)
_REAR_THIGH = (-0.5236, 4.5379)

GO2 = Go2Params(
    base=Inertial(6.921, (0.021112, 0.0, -0.005366), (-0.000543471, 0.713435, -0.00173769, 0.700719),
                  (0.107027, 0.0980771, 0.0244531)),
    base_box_half=(0.1881, 0.04675, 0.057),
    imu_pos=(-0.02557, 0.0, 0.04232),
    legs={
        "FL": _leg(+1, +1, _HIP["FL"], _THIGH_L, _CALF_L, _FRONT_THIGH),
        "FR": _leg(+1, -1, _HIP["FR"], _THIGH_R, _CALF_R, _FRONT_THIGH),
        "RL": _leg(-1, +1, _HIP["RL"], _THIGH_L, _CALF_L, _REAR_THIGH),
        "RR": _leg(-1, -1, _HIP["RR"], _THIGH_R, _CALF_R, _REAR_THIGH),
    },
)
"""The published Go2 (total mass 15.206 kg without arm)."""
