"""Physics backends of the posture env.

The env logic (observations, rewards, termination, reset) is written against a
backend-neutral :class:`Readout` (qpos, qvel, foot positions, actuator forces); only
stepping differs between backends. A backend has five pure methods:

  randomized(dr) -> handle            the per-env physical parameters, in the backend's form
  init(handle, qpos, qvel, ctrl) -> physics state
  step(handle, state, ctrl, n_substeps) -> physics state
  set_qvel(state, qvel) -> physics state
  readout(state) -> Readout

``MjxPhysics`` (physics_mjx.py) runs MuJoCo-MJX (JAX; the GPU engine): its handle is the
randomized ``mjx.Model``. ``CMujocoPhysics`` (physics_c.py) runs C MuJoCo behind
``jax.pure_callback`` (faster on small CPUs) through the same methods. :class:`Readout` is in
readout.py.
"""

import mujoco

from jaxemg.posture.model_info import ModelInfo
from jaxemg.posture.physics_c import CMujocoPhysics
from jaxemg.posture.physics_mjx import MjxPhysics


def make_physics(name: str, mj_model: mujoco.MjModel, info: ModelInfo):
    """Backend by config name: "mjx" (MuJoCo-MJX) or "mujoco" (C MuJoCo via pure_callback)."""
    if name == "mjx":
        return MjxPhysics(mj_model, info)
    if name == "mujoco":
        return CMujocoPhysics(mj_model, info)
    raise ValueError(f"unknown physics backend {name!r}; use 'mjx' or 'mujoco'")
