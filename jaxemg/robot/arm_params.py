"""Parameter table of the 6-DoF arm with parallel gripper mounted on the Go2's back.

The paper's arm is an Alicia-D, for which no public model exists. This table is a
documented, plausible stand-in sized like small 6-DoF hobby/research arms: about
0.51 m reach from the shoulder axis to the tool centre point (TCP) and about
1.5 kg in total. Swap in your own arm by writing another :class:`ArmParams` and
passing it to :func:`jaxemg.robot.builder.build_spec`; the JAX kinematics
(:mod:`jaxemg.robot.arm_kinematics`) read the same table, so FK/IK follow.

Chain (zero configuration = arm stretched forward, horizontal, along base +x):

  mount (fixed on the trunk top) -> J1 yaw (z) -> J2 shoulder pitch (y)
  -> J3 elbow pitch (y) -> J4 forearm roll (x) -> J5 wrist pitch (y)
  -> J6 wrist roll (x) -> gripper body (two slide fingers, TCP site, wrist camera)

Positive pitch about +y turns the arm *down* (right-hand rule: +x towards -z).
Units: metres, kilograms, kg m^2, radians, newton-metres.
"""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ArmLink:
    """One revolute joint and the link it moves.

    Attributes:
      name: body and joint stem (joint is ``<name>_joint``, actuator ``<name>``).
      pos: (3,) joint origin in the parent link frame, metres.
      axis: (3,) joint axis in the link frame (unit vector).
      range: joint limits, radians.
      mass: link mass, kg.
      com: (3,) link centre of mass in the link frame, metres.
      inertia: (3,) diagonal inertia about the com, kg m^2 (axes = link frame).
      torque_limit: actuator torque limit, Nm.
      kp: position gain of the joint servo, Nm/rad.
      kd: velocity gain of the joint servo, Nm s/rad.
    """

    name: str
    pos: tuple[float, float, float]
    axis: tuple[float, float, float]
    range: tuple[float, float]
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]
    torque_limit: float
    kp: float
    kd: float


@dataclasses.dataclass(frozen=True)
class ArmParams:
    """Arm description.

    Attributes:
      mount_pos: (3,) mount plate origin in the Go2 base frame, metres (on the trunk top).
      mount_mass: kg, mount plate (rigidly attached to the base).
      links: the six revolute links, base to wrist.
      tcp_pos: (3,) tool centre point in the last link frame, metres (between the finger pads).
      camera_pos: (3,) wrist camera optical centre in the last link frame, metres.
      camera_pitch: radians; the camera looks along the last link's +x, tilted down by this angle.
      camera_fovy: vertical field of view, degrees.
      finger_mass: kg per finger.
      finger_range: (0, max opening per finger), metres.
      finger_force: finger actuator force limit, N.
      finger_kp: finger servo gain, N/m.
      stow: (6,) joint configuration when the arm is folded for locomotion, radians.
      ready: (6,) joint configuration of the pre-grasp "ready" pose, radians.
    """

    mount_pos: tuple[float, float, float]
    mount_mass: float
    links: tuple[ArmLink, ...]
    tcp_pos: tuple[float, float, float]
    camera_pos: tuple[float, float, float]
    camera_pitch: float
    camera_fovy: float
    finger_mass: float
    finger_range: tuple[float, float]
    finger_force: float
    finger_kp: float
    stow: tuple[float, ...]
    ready: tuple[float, ...]

    @property
    def total_mass(self) -> float:
        """Arm mass including mount and fingers, kg."""
        return self.mount_mass + sum(l.mass for l in self.links) + 2 * self.finger_mass

    @property
    def shoulder_pos(self) -> tuple[float, float, float]:
        """Shoulder (J2) axis point in the base frame at J1 = 0, metres."""
        j1, j2 = self.links[0].pos, self.links[1].pos
        return tuple(self.mount_pos[i] + j1[i] + j2[i] for i in range(3))  # type: ignore[return-value]

    @property
    def reach(self) -> float:
        """Distance from the shoulder axis to the TCP with the arm stretched, metres."""
        total = [0.0, 0.0, 0.0]
        for link in self.links[2:]:
            total = [total[i] + link.pos[i] for i in range(3)]
        total = [total[i] + self.tcp_pos[i] for i in range(3)]
        return sum(t * t for t in total) ** 0.5


ARM = ArmParams(
    mount_pos=(0.02, 0.0, 0.062),
    mount_mass=0.08,
    links=(
        ArmLink("arm_yaw", (0.0, 0.0, 0.03), (0, 0, 1), (-2.6, 2.6), 0.30, (0.0, 0.0, 0.04),
                (4e-4, 4e-4, 3e-4), 8.0, 40.0, 2.0),
        ArmLink("arm_shoulder", (0.0, 0.0, 0.09), (0, 1, 0), (-2.0, 1.7), 0.35, (0.10, 0.0, 0.0),
                (2e-4, 1.4e-3, 1.4e-3), 12.0, 60.0, 3.0),
        ArmLink("arm_elbow", (0.20, 0.0, 0.0), (0, 1, 0), (-2.6, 2.6), 0.25, (0.08, 0.0, 0.0),
                (1e-4, 7e-4, 7e-4), 8.0, 40.0, 2.0),
        ArmLink("arm_forearm_roll", (0.17, 0.0, 0.0), (1, 0, 0), (-2.8, 2.8), 0.12, (0.015, 0.0, 0.0),
                (5e-5, 5e-5, 5e-5), 3.0, 10.0, 0.5),
        ArmLink("arm_wrist_pitch", (0.03, 0.0, 0.0), (0, 1, 0), (-1.8, 1.8), 0.12, (0.015, 0.0, 0.0),
                (5e-5, 5e-5, 5e-5), 3.0, 10.0, 0.5),
        ArmLink("arm_wrist_roll", (0.03, 0.0, 0.0), (1, 0, 0), (-2.8, 2.8), 0.22, (0.04, 0.0, 0.0),
                (2e-4, 3e-4, 3e-4), 3.0, 5.0, 0.3),
    ),
    tcp_pos=(0.08, 0.0, 0.0),
    camera_pos=(0.03, 0.0, 0.045),
    camera_pitch=0.35,
    camera_fovy=58.0,
    finger_mass=0.04,
    finger_range=(0.0, 0.04),
    finger_force=20.0,
    finger_kp=200.0,
    stow=(0.0, -1.2, 2.5, 0.0, -1.0, 0.0),
    ready=(0.0, -0.4, 1.2, 0.0, 0.4, 0.0),
)
"""Default arm: reach 0.51 m from the shoulder axis, total mass 1.52 kg."""
