"""IK of wrist-camera poses with the robot base fixed (active view acquisition, step 2).

:func:`camera_ik`: IK of each *camera* pose, with the robot's base fixed. The camera is
rigidly attached to the last link, so the camera target (R_wc, c) is turned into the TCP target
R_tcp = R_wc R_c^T, p_tcp = c + R_tcp (tcp - cam) (last-link offsets of :class:`ArmParams`) and
solved by the tested :func:`solve_ik` (full pose) from several seeds (the current q,
``ik_seeds``' fixed ones, random ones); the errors are then measured on the camera frame of the
FK of each solution and the feasible solution (limits, < 1 cm, < 5 deg) closest to the current
q in joint space is kept. :func:`fk_camera_T_cw` is the achieved pose (FK of a solution).

Frames: world z up; cameras OpenCV (x right, y down, z forward), ``T_cw`` world-to-camera;
metres and radians. Config: :class:`jaxemg.grounding.config.ViewPlanConfig`.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.grounding.config import ViewPlanConfig
from jaxemg.precision import highest_precision
from jaxemg.robot import arm_kinematics as ak
from jaxemg.robot.arm_params import ARM
from jaxemg.robot.transforms import camera_rotation

F32 = jnp.float32


@struct.dataclass
class CameraIK:
    """IK of C camera poses. q: (C, 6) rad; T_cw: (C, 4, 4) achieved OpenCV world-to-camera
    (FK of q); pos_err: (C,) m and rot_err: (C,) rad of the camera frame vs the target;
    feasible: (C,) bool (limits, ik_pos_tol, ik_rot_tol)."""

    q: jax.Array
    T_cw: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    feasible: jax.Array


@highest_precision
def _tcp_from_camera(R_wc, c):
    """TCP target (pos (3,), rot (3, 3)) whose wrist camera has orientation R_wc and centre c."""
    R_c = jnp.asarray(camera_rotation(ARM.camera_pitch)[1], F32)
    R_tcp = R_wc @ R_c.T
    offset = jnp.asarray(np.subtract(ARM.tcp_pos, ARM.camera_pos), F32)
    return c + R_tcp @ offset, R_tcp


@highest_precision
def fk_camera_T_cw(q, base_pos=None, base_quat=None) -> jax.Array:
    """(4, 4) float32 OpenCV world-to-camera transform of the wrist camera at joints q (6,)."""
    fk = ak.forward_kinematics(q, base_pos, base_quat)
    Rt = fk.cam_rot.T
    top = jnp.concatenate([Rt, -(Rt @ fk.cam_pos)[:, None]], axis=1)
    return jnp.concatenate([top, jnp.asarray([[0.0, 0.0, 0.0, 1.0]], F32)], axis=0)


@functools.partial(jax.jit, static_argnames=("iterations",))
@highest_precision
def _camera_ik(T_cw, seeds, q_ref, base_pos, base_quat, pos_tol, rot_tol, iterations):
    lo, hi = ak.joint_limits()

    def one(T):
        R_wc = T[:3, :3].T
        c = -R_wc @ T[:3, 3]
        p_tcp, R_tcp = _tcp_from_camera(R_wc, c)
        res = jax.vmap(lambda s: ak.solve_ik(p_tcp, s, base_pos, base_quat, R_tcp,
                                             iterations=iterations))(seeds)
        fk = jax.vmap(lambda q: ak.forward_kinematics(q, base_pos, base_quat))(res.q)
        pos_err = jnp.linalg.norm(fk.cam_pos - c, axis=-1)
        _, rot_err = ak.rotation_error(jnp.broadcast_to(R_wc, fk.cam_rot.shape), fk.cam_rot)
        within = jnp.all((res.q >= lo - 1e-6) & (res.q <= hi + 1e-6), axis=-1)
        ok = within & (pos_err < pos_tol) & (rot_err < rot_tol)
        dist = jnp.linalg.norm(res.q - q_ref, axis=-1)
        key = jnp.where(ok, dist, 1e6 + pos_err + 0.1 * rot_err)
        b = jnp.argmin(key)
        q = res.q[b]
        return CameraIK(q=q, T_cw=fk_camera_T_cw(q, base_pos, base_quat), pos_err=pos_err[b],
                        rot_err=rot_err[b], feasible=ok[b])

    return jax.vmap(one)(T_cw)


def camera_ik(T_cw_targets, q_current, base_pos=None, base_quat=None,
              cfg: ViewPlanConfig = ViewPlanConfig()) -> CameraIK:
    """IK of wrist-camera poses with the base fixed (module docstring, step 2).

    Args:
      T_cw_targets: (C, 4, 4) OpenCV world-to-camera targets (world frame).
      q_current: (6,) current arm joints, rad (first seed; ties go to the closest solution).
      base_pos: (3,) Go2 base position, m; base_quat: (4,) wxyz (None = origin / identity).
      cfg: tolerances, seeds and iterations.
    Returns:
      :class:`CameraIK` (jax arrays, leading axis C).
    """
    q_current = jnp.asarray(q_current, F32)
    seeds = jnp.concatenate([q_current[None], ak.ik_seeds(num_random=cfg.ik_random_seeds)], axis=0)
    bp = jnp.zeros(3, F32) if base_pos is None else jnp.asarray(base_pos, F32)
    bq = jnp.asarray([1.0, 0, 0, 0], F32) if base_quat is None else jnp.asarray(base_quat, F32)
    T = jnp.asarray(T_cw_targets, F32)
    c = T.shape[0]
    if T.ndim != 3 or T.shape[1:] != (4, 4) or c == 0:
        raise ValueError(f"T_cw_targets: expected shape (C >= 1, 4, 4), got {tuple(T.shape)}")
    # Pad C to a power of two (>= 16) with copies of the first target: candidate grids of
    # different sizes then share one compiled IK (its compile, ~5-9 s on a 2-core CPU, is most
    # of a small plan's time); the padding rows are dropped.
    width = max(16, 1 << (c - 1).bit_length())
    T = jnp.concatenate([T, jnp.broadcast_to(T[:1], (width - c, 4, 4))]) if width > c else T
    out = _camera_ik(T, seeds, q_current, bp, bq, float(cfg.ik_pos_tol), float(cfg.ik_rot_tol),
                     int(cfg.ik_iterations))
    return jax.tree.map(lambda x: x[:c], out)
