"""Forward and inverse kinematics of the 6-DoF arm, in pure JAX (float32).

The chain is read from an :class:`~jaxemg.robot.arm_params.ArmParams` table, the same
table :mod:`jaxemg.robot.builder` turns into the MuJoCo model, so FK here matches
``mujoco.mj_kinematics`` of the built model (see ``tests/test_arm_kinematics.py``):

* ``arm_mount`` sits at ``arm.mount_pos`` in the Go2 base frame, axes parallel to the base.
* Every link body sits at ``link.pos`` in its parent frame with identity orientation
  relative to the parent at q = 0; its hinge passes through the body origin, along
  ``link.axis`` (link frame). So ``R_i = R_{i-1} @ Rot(axis_i, q_i)`` and
  ``p_i = p_{i-1} + R_{i-1} @ pos_i``.
* Site ``tcp`` is at ``arm.tcp_pos`` in the last link frame with the link's orientation.
* Site ``wrist_cam_cv`` is at ``arm.camera_pos`` in the last link frame; its axes are an
  OpenCV camera frame (x right, y down, z forward) looking along the link's +x pitched
  down by ``arm.camera_pitch``.

Conventions: lengths in metres, angles in radians, quaternions wxyz, rotation matrices
map the local frame into the world frame (columns = local axes in world coordinates).
When the base pose is omitted, everything is expressed in the Go2 base frame.

All functions take one configuration; batch with :func:`jax.vmap`. ``forward_kinematics``
and ``solve_ik`` are jitted with the arm table (and the IK iteration count) static.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.robot.arm_params import ARM, ArmParams
from jaxemg.precision import highest_precision
from jaxemg.robot.transforms import camera_rotation, quat_to_rot, rot_to_quat

NUM_JOINTS = 6
_ACTIVE_SET_PASSES = 3
F32 = jnp.float32


# ----------------------------------------------------------------------------- rotations


@highest_precision
def rotation_error(target_rot: jax.Array, rot: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Rotation that takes ``rot`` to ``target_rot``, as a world-frame rotation vector.

    Args:
      target_rot: (..., 3, 3) desired orientation (local-to-world).
      rot: (..., 3, 3) current orientation (local-to-world).
    Returns:
      (vec, angle): vec (..., 3) axis * angle of ``target_rot @ rot.T`` in world
      coordinates, radians; angle (...,) its magnitude in [0, pi], radians. Accurate for
      small angles (computed from the quaternion, not from the trace).
    """
    R_err = jnp.einsum("...ij,...kj->...ik", jnp.asarray(target_rot, F32), jnp.asarray(rot, F32))
    q = rot_to_quat(R_err)
    w, v = q[..., 0], q[..., 1:]
    n = jnp.linalg.norm(v, axis=-1)
    angle = 2.0 * jnp.arctan2(n, w)
    # angle / n -> 2 / w as n -> 0 (w -> 1); w >= 0 and w ~ 1 whenever n is tiny.
    scale = jnp.where(n > 1e-6, angle / jnp.maximum(n, 1e-6), 2.0 / jnp.maximum(w, 1e-6))
    return v * scale[..., None], angle


def _axis_angle_rotmat(axis: np.ndarray, angle: jax.Array) -> jax.Array:
    """(3, 3) rotation by ``angle`` (scalar, rad) about the fixed unit ``axis`` (3,) (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    K = jnp.asarray(K, F32)
    return jnp.eye(3, dtype=F32) + jnp.sin(angle) * K + (1.0 - jnp.cos(angle)) * (K @ K)


# ----------------------------------------------------------------------------- table access


def body_names(arm: ArmParams = ARM) -> tuple[str, ...]:
    """MuJoCo body names in ``ArmFK.link_pos`` order: ``("arm_mount", <six links>)``."""
    return ("arm_mount",) + tuple(link.name for link in arm.links)


def joint_limits(arm: ArmParams = ARM) -> tuple[jax.Array, jax.Array]:
    """(lower (6,), upper (6,)) joint limits of the arm, radians, float32."""
    lo = jnp.asarray([link.range[0] for link in arm.links], F32)
    hi = jnp.asarray([link.range[1] for link in arm.links], F32)
    return lo, hi


def _unit_axes(arm: ArmParams) -> np.ndarray:
    axes = np.asarray([link.axis for link in arm.links], np.float64)
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


def _base_frame(base_pos, base_quat) -> tuple[jax.Array, jax.Array]:
    p = jnp.zeros(3, F32) if base_pos is None else jnp.asarray(base_pos, F32)
    R = jnp.eye(3, dtype=F32) if base_quat is None else quat_to_rot(base_quat)
    return p, R


# ----------------------------------------------------------------------------- forward kinematics


@struct.dataclass
class ArmFK:
    """Forward kinematics of one arm configuration (world frame, or base frame if no base pose).

    Attributes:
      link_pos: (7, 3) origins of ``arm_mount`` and the six link bodies, metres
        (order of :func:`body_names`). Link i's joint (i = 1..6) passes through ``link_pos[i]``.
      link_rot: (7, 3, 3) orientations of the same bodies (body-to-world).
      joint_axis: (6, 3) unit joint axes J1..J6 in the world frame.
      tcp_pos: (3,) tool centre point (site ``tcp``), metres.
      tcp_rot: (3, 3) TCP orientation (= last link orientation), body-to-world.
      cam_pos: (3,) wrist camera optical centre (site ``wrist_cam_cv``), metres.
      cam_rot: (3, 3) OpenCV camera-to-world rotation (columns: x right, y down, z forward).
    """

    link_pos: jax.Array
    link_rot: jax.Array
    joint_axis: jax.Array
    tcp_pos: jax.Array
    tcp_rot: jax.Array
    cam_pos: jax.Array
    cam_rot: jax.Array


@functools.partial(jax.jit, static_argnames=("arm",))
@highest_precision
def forward_kinematics(q: jax.Array, base_pos: jax.Array | None = None,
                       base_quat: jax.Array | None = None, arm: ArmParams = ARM) -> ArmFK:
    """Forward kinematics of the arm.

    Args:
      q: (6,) joint angles J1..J6 (``qpos[19:25]``), radians. Not clamped to the limits.
      base_pos: (3,) Go2 base position in the world (``qpos[0:3]``), metres; None = origin.
      base_quat: (4,) Go2 base orientation wxyz (``qpos[3:7]``); None = identity.
        With both None the result is in the Go2 base frame.
      arm: arm table (static).
    Returns:
      :class:`ArmFK` with float32 arrays.
    """
    q = jnp.asarray(q, F32)
    if q.shape != (NUM_JOINTS,):
        raise ValueError(f"q must have shape (6,), got {q.shape}; batch with jax.vmap")
    axes = _unit_axes(arm)
    p, R = _base_frame(base_pos, base_quat)
    p = p + R @ jnp.asarray(arm.mount_pos, F32)
    positions, rotations, world_axes = [p], [R], []
    for i, link in enumerate(arm.links):
        p = p + R @ jnp.asarray(link.pos, F32)
        world_axes.append(R @ jnp.asarray(axes[i], F32))  # rotation about the axis keeps it fixed
        R = R @ _axis_angle_rotmat(axes[i], q[i])
        positions.append(p)
        rotations.append(R)
    tcp_pos = p + R @ jnp.asarray(arm.tcp_pos, F32)
    cam_pos = p + R @ jnp.asarray(arm.camera_pos, F32)
    cam_rot = R @ jnp.asarray(camera_rotation(arm.camera_pitch)[1], F32)
    return ArmFK(link_pos=jnp.stack(positions), link_rot=jnp.stack(rotations),
                 joint_axis=jnp.stack(world_axes), tcp_pos=tcp_pos, tcp_rot=R,
                 cam_pos=cam_pos, cam_rot=cam_rot)


def jacobian_from_fk(fk: ArmFK) -> jax.Array:
    """Geometric TCP Jacobian from an :class:`ArmFK`.

    Returns:
      (6, 6) matrix; rows 0:3 = d tcp_pos / dq (m/rad), rows 3:6 = angular velocity of the
      TCP frame per joint rate (rad/rad), both in the FK's frame (world or base); columns J1..J6.
    """
    lin = jnp.cross(fk.joint_axis, fk.tcp_pos[None, :] - fk.link_pos[1:])  # (6, 3)
    return jnp.concatenate([lin.T, fk.joint_axis.T], axis=0)


@highest_precision
def tcp_jacobian(q: jax.Array, base_pos: jax.Array | None = None, base_quat: jax.Array | None = None,
                 arm: ArmParams = ARM) -> jax.Array:
    """(6, 6) geometric Jacobian of the TCP at ``q`` (see :func:`jacobian_from_fk`)."""
    return jacobian_from_fk(forward_kinematics(q, base_pos, base_quat, arm))


# ----------------------------------------------------------------------------- inverse kinematics


@struct.dataclass
class IKResult:
    """Result of an IK solve.

    Attributes:
      q: (6,) joint angles, radians (inside the joint limits).
      pos_err: () TCP position error ``|target_pos - tcp_pos|``, metres.
      rot_err: () TCP orientation error angle, radians (0 for position-only IK).
      within_limits: () bool, every joint inside its limits.
      feasible: () bool, ``within_limits and pos_err < pos_tol and rot_err < rot_tol``.
    """

    q: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    within_limits: jax.Array
    feasible: jax.Array


def _ik_errors(fk: ArmFK, target_pos, target_rot):
    e_pos = target_pos - fk.tcp_pos
    if target_rot is None:
        return e_pos, None, jnp.zeros((), F32)
    e_rot, angle = rotation_error(target_rot, fk.tcp_rot)
    return e_pos, e_rot, angle


@functools.partial(jax.jit, static_argnames=("arm", "iterations"))
@highest_precision
def solve_ik(target_pos: jax.Array, q_init: jax.Array, base_pos: jax.Array | None = None,
             base_quat: jax.Array | None = None, target_rot: jax.Array | None = None,
             arm: ArmParams = ARM, iterations: int = 80, damping: float = 0.03,
             rot_weight: float = 0.3, pos_tol: float = 1e-3, rot_tol: float = 1e-2,
             max_step: float = 0.5) -> IKResult:
    """Damped-least-squares IK of the TCP, fixed iteration count (``lax.scan``), vmap-friendly.

    Each iteration: ``dq = J^T (J J^T + damping^2 I)^-1 e`` with the geometric Jacobian J and
    error e = [target_pos - tcp_pos; rot_weight * rotvec(target_rot tcp_rot^T)] (position
    rows only when ``target_rot`` is None); joints sitting at a limit whose step would push
    them further out are dropped from J for that step; the step is scaled to norm
    <= ``max_step`` and the result clamped to the joint limits. The best iterate (lowest
    weighted error) is returned.

    Args:
      target_pos: (3,) TCP target, metres, in the world frame (or base frame if no base pose).
      q_init: (6,) start configuration, radians (clamped to the limits first).
      base_pos: (3,) base position in the world, metres; None = base frame.
      base_quat: (4,) base orientation wxyz; None = identity.
      target_rot: (3, 3) desired TCP orientation (TCP-to-world) or None for position-only.
      arm: arm table (static).
      iterations: number of DLS iterations (static).
      damping: DLS damping, metres (error units).
      rot_weight: metres per radian of orientation error in the stacked error.
      pos_tol: position tolerance for ``feasible``, metres.
      rot_tol: orientation tolerance for ``feasible``, radians (ignored when position-only).
      max_step: largest joint step norm per iteration, radians.
    Returns:
      :class:`IKResult`.
    """
    lo, hi = joint_limits(arm)
    target_pos = jnp.asarray(target_pos, F32)
    if target_rot is not None:
        target_rot = jnp.asarray(target_rot, F32)
    q0 = jnp.clip(jnp.asarray(q_init, F32), lo, hi)
    m = 3 if target_rot is None else 6
    eye = jnp.eye(m, dtype=F32)

    def errors(q):
        fk = forward_kinematics(q, base_pos, base_quat, arm)
        e_pos, e_rot, angle = _ik_errors(fk, target_pos, target_rot)
        J = jacobian_from_fk(fk)
        if e_rot is None:
            e, J = e_pos, J[:3]
        else:
            e = jnp.concatenate([e_pos, rot_weight * e_rot])
            J = jnp.concatenate([J[:3], rot_weight * J[3:]], axis=0)
        cost = jnp.sum(e_pos ** 2) + (rot_weight * angle) ** 2
        return e, J, cost

    def dls(J, e):
        return J.T @ jnp.linalg.solve(J @ J.T + damping ** 2 * eye, e)

    def step(carry, _):
        q, best_q, best_cost = carry
        e, J, cost = errors(q)
        better = cost < best_cost
        best_q = jnp.where(better, q, best_q)
        best_cost = jnp.where(better, cost, best_cost)
        # Active set: joints at a limit that the step pushes outwards are frozen for this
        # step, and the step is recomputed with the others (a few passes, fixed count).
        at_lo, at_hi = q <= lo + 1e-6, q >= hi - 1e-6
        free = jnp.ones(NUM_JOINTS, F32)
        dq = dls(J, e)
        for _ in range(_ACTIVE_SET_PASSES):
            free = free * (1.0 - ((at_lo & (dq < 0)) | (at_hi & (dq > 0))).astype(F32))
            dq = dls(J * free[None, :], e) * free
        norm = jnp.linalg.norm(dq)
        dq = dq * jnp.minimum(1.0, max_step / jnp.maximum(norm, 1e-12))
        return (jnp.clip(q + dq, lo, hi), best_q, best_cost), None

    init = (q0, q0, jnp.asarray(jnp.inf, F32))
    (q_last, best_q, best_cost), _ = jax.lax.scan(step, init, None, length=iterations)
    _, _, last_cost = errors(q_last)
    q = jnp.where(last_cost <= best_cost, q_last, best_q)

    fk = forward_kinematics(q, base_pos, base_quat, arm)
    e_pos, _, rot_err = _ik_errors(fk, target_pos, target_rot)
    pos_err = jnp.linalg.norm(e_pos)
    within = jnp.all((q >= lo - 1e-6) & (q <= hi + 1e-6))
    feasible = within & (pos_err < pos_tol)
    if target_rot is not None:
        feasible = feasible & (rot_err < rot_tol)
    return IKResult(q=q, pos_err=pos_err, rot_err=rot_err, within_limits=within, feasible=feasible)


@functools.partial(jax.jit, static_argnames=("arm", "iterations"))
@highest_precision
def solve_ik_multi_seed(target_pos: jax.Array, seeds: jax.Array, base_pos: jax.Array | None = None,
                        base_quat: jax.Array | None = None, target_rot: jax.Array | None = None,
                        arm: ArmParams = ARM, iterations: int = 80, damping: float = 0.03,
                        rot_weight: float = 0.3, pos_tol: float = 1e-3, rot_tol: float = 1e-2,
                        max_step: float = 0.5) -> IKResult:
    """IK from several start configurations (vmapped over the seeds); returns the best one.

    The best result is the feasible one with the lowest ``pos_err + rot_weight * rot_err``;
    if none is feasible, the one with the lowest such error. For full-pose targets use
    more seeds, e.g. ``ik_seeds(num_random=16)``.

    Args:
      target_pos: (3,) TCP target, metres (world, or base frame if no base pose).
      seeds: (S, 6) start configurations, radians (e.g. :func:`ik_seeds`).
      base_pos, base_quat, target_rot, arm, iterations, damping, rot_weight, pos_tol,
        rot_tol, max_step: as in :func:`solve_ik` (shared by all seeds).
    Returns:
      :class:`IKResult` of the chosen seed (shapes as for a single solve).
    """
    seeds = jnp.asarray(seeds, F32)
    results = jax.vmap(lambda s: solve_ik(target_pos, s, base_pos, base_quat, target_rot, arm,
                                          iterations, damping, rot_weight, pos_tol, rot_tol,
                                          max_step))(seeds)
    err = results.pos_err + rot_weight * results.rot_err
    best = jnp.argmin(jnp.where(results.feasible, err, err + 1e6))
    return jax.tree_util.tree_map(lambda x: x[best], results)


def ik_seeds(arm: ArmParams = ARM, num_random: int = 0, seed: int = 0) -> jax.Array:
    """Deterministic IK start configurations.

    Returns:
      (8 + num_random, 6) float32, radians: ``arm.ready``, ``arm.stow``, six fixed
      configurations spread over the workspace (forward up/down, elbow up/down, to either
      side), then ``num_random`` configurations uniform within the limits from a fixed
      numpy generator ``seed``. All clamped to the joint limits.
    """
    fixed = [
        arm.ready,
        arm.stow,
        (0.0, -0.8, 1.4, 0.0, 0.6, 0.0),    # forward, elbow up, above the shoulder
        (0.0, 0.4, 0.8, 0.0, 0.4, 0.0),     # forward and down
        (0.0, 0.9, -1.2, 0.0, 0.8, 0.0),    # forward low, elbow bent the other way
        (1.2, -0.3, 1.0, 0.0, 0.5, 0.0),    # to the left
        (-1.2, -0.3, 1.0, 0.0, 0.5, 0.0),   # to the right
        (0.0, -0.2, 0.3, 1.2, 0.6, -1.2),   # nearly stretched, wrist rolled
    ]
    lo = np.asarray([l.range[0] for l in arm.links])
    hi = np.asarray([l.range[1] for l in arm.links])
    seeds = np.asarray(fixed, np.float64)
    if num_random > 0:
        rng = np.random.default_rng(seed)
        seeds = np.concatenate([seeds, rng.uniform(lo, hi, size=(num_random, NUM_JOINTS))])
    return jnp.asarray(np.clip(seeds, lo, hi), F32)
