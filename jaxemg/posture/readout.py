"""What the posture env reads from its physics backend after a step (backend-neutral;
:mod:`jaxemg.posture.physics` lists the backends)."""
from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Readout:
    """What the env reads from physics after a step.

    Attributes:
      qpos: (nq,) generalized positions (free base pos world m + quat wxyz, joints rad).
      qvel: (nv,) generalized velocities (base linear world m/s, base angular body-frame rad/s, joints).
      foot_pos: (4, 3) foot sphere centres, world frame, m (FL, FR, RL, RR).
      actuator_force: (nu,) actuator forces before gear, N or Nm.
      joint_torque: (12,) leg joint torques from the actuators (after gear), Nm.
    """

    qpos: jax.Array
    qvel: jax.Array
    foot_pos: jax.Array
    actuator_force: jax.Array
    joint_torque: jax.Array
