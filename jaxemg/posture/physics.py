"""Physics backends of the posture env.

The env logic (observations, rewards, termination, reset) is written against a
backend-neutral :class:`Readout` (qpos, qvel, foot positions, actuator forces); only
stepping differs between backends. A backend has five pure methods:

  randomized(dr) -> handle            the per-env physical parameters, in the backend's form
  init(handle, qpos, qvel, ctrl) -> physics state
  step(handle, state, ctrl, n_substeps) -> physics state
  set_qvel(state, qvel) -> physics state
  readout(state) -> Readout

``MjxPhysics`` runs MuJoCo-MJX (JAX; the GPU engine): its handle is the randomized
``mjx.Model``. A C-MuJoCo backend behind ``jax.pure_callback`` (faster on small CPUs)
plugs in through the same methods.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from flax import struct

from jaxemg.posture import randomization
from jaxemg.posture.model_info import ModelInfo
from jaxemg.posture.mjx_import import mjx
from jaxemg.precision import highest_precision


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


class MjxPhysics:
    """MuJoCo-MJX backend. ``model`` is the nominal ``mjx.Model``; per-env randomized
    models are derived from it by :func:`jaxemg.posture.randomization.apply`."""

    name = "mjx"

    def __init__(self, mj_model: mujoco.MjModel, info: ModelInfo):
        self.mj_model = mj_model
        self.info = info
        self.model = mjx.put_model(mj_model, impl="jax")
        self._data0 = mjx.make_data(self.model)

    def randomized(self, dr: randomization.DRParams) -> mjx.Model:
        """The nominal MJX model with one env's randomized parameters written in."""
        return randomization.apply(self.model, dr, self.info)

    @highest_precision
    def init(self, model: mjx.Model, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array) -> mjx.Data:
        """Physics state at (qpos, qvel) with positions (kinematics) computed; the first
        ``step`` runs the full forward dynamics, so a costly ``mjx.forward`` is skipped."""
        d = self._data0.replace(qpos=qpos, qvel=qvel, ctrl=ctrl)
        return mjx.kinematics(model, d)

    @highest_precision
    def step(self, model: mjx.Model, data: mjx.Data, ctrl: jax.Array, n_substeps: int) -> mjx.Data:
        """``n_substeps`` physics steps holding ``ctrl`` (servo targets)."""
        data = data.replace(ctrl=ctrl)
        return jax.lax.fori_loop(0, n_substeps, lambda _, d: mjx.step(model, d), data)

    @staticmethod
    def set_qvel(data: mjx.Data, qvel: jax.Array) -> mjx.Data:
        return data.replace(qvel=qvel)

    def readout(self, data: mjx.Data) -> Readout:
        return Readout(
            qpos=data.qpos, qvel=data.qvel,
            foot_pos=data.site_xpos[jnp.asarray(self.info.foot_sites)],
            actuator_force=data.actuator_force,
            joint_torque=data.qfrc_actuator[6:18],
        )


def make_physics(name: str, mj_model: mujoco.MjModel, info: ModelInfo):
    """Backend by config name: "mjx" (MuJoCo-MJX) or "mujoco" (C MuJoCo via pure_callback)."""
    if name == "mjx":
        return MjxPhysics(mj_model, info)
    if name == "mujoco":
        from jaxemg.posture.physics_c import CMujocoPhysics
        return CMujocoPhysics(mj_model, info)
    raise ValueError(f"unknown physics backend {name!r}; use 'mjx' or 'mujoco'")
