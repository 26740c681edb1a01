"""MuJoCo-MJX physics backend of the posture env (JAX; the GPU engine): its handle is the
randomized ``mjx.Model`` (:mod:`jaxemg.posture.physics` describes the backend methods)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from jaxemg.posture import randomization
from jaxemg.posture.model_info import ModelInfo
from jaxemg.posture.mjx_import import mjx
from jaxemg.posture.readout import Readout
from jaxemg.precision import highest_precision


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
