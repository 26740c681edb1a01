"""C-MuJoCo physics backend of the posture env, behind ``jax.pure_callback``.

:class:`CMujocoPhysics` has the five methods of :class:`jaxemg.posture.physics_mjx.MjxPhysics`
(see that module), so ``PostureEnv`` runs unchanged under ``jit``/``vmap``/``lax.scan``.
Every method is written for one env; under ``vmap`` the callbacks use
``vmap_method="broadcast_all"``, so one host call sees the whole batch (any leading batch
shape: unbatched, one vmap, nested vmaps) and steps it on C MuJoCo's thread pool
(``mujoco.batch.Batch``, one simulation per env, bit-identical to a loop of ``mj_step``).

Physics state (:class:`CMujocoState`, one env):
  * ``time, qpos, qvel, act, qacc_warmstart``: float32 views that JAX code reads and edits
    (the env adds push kicks to ``qvel``; tests ``replace(qpos=...)``).
  * ``exact``: the float64 bit patterns (as uint32 pairs) of those five fields as the host
    last wrote them, i.e. C MuJoCo's full physics state plus the solver warm start. x64 is
    off in this project, so float32 is all JAX can carry; the host takes each element from
    ``exact`` when it still rounds to the float32 field (untouched since the host wrote it)
    and from the float32 field otherwise (edited in JAX). Untouched trajectories are
    therefore bit-identical to plain C MuJoCo in float64; an edited element continues from
    its float32 value. The warm start matters: the model solves with 1 Newton iteration, so
    the result of a step depends on where the solver starts (MJX carries it too).
  * ``foot_pos, actuator_force, joint_torque``: what :class:`Readout` needs, from the last
    substep (as with ``mj_step`` and ``mjx.step``, they describe the state before the last
    integration).

Per-env domain randomization: ``randomized(dr)`` returns the :class:`DRParams` themselves.
On the host, each batch size has a ``Batch`` whose per-simulation model fields are written
exactly as :func:`jaxemg.posture.randomization.apply` writes them into the MJX model (floor
friction; body mass/inertia scales; payload merged into the gripper body's mass and com;
kp/kd x motor strength into gainprm/biasprm; torque limits x motor strength into
forcerange; leg damping/armature scales; qpos0 offsets). Derived
constants are not recomputed (no ``mj_setConst``), as in MJX. The parameters of each row
are cached; a call rewrites only the rows whose parameters differ from the cache (one
vectorized comparison), which after the first step are the envs that were reset.

``init`` computes positions only (like ``mjx.kinematics`` in ``MjxPhysics.init``) on its own
simulations, into which it writes each row's ``qpos0``: of the randomized fields only
``qpos0`` enters the site positions (MuJoCo's kinematics uses ``qpos - qpos0`` for hinges).
It has no row cache: ``step_autoreset`` calls it every step with freshly sampled parameters.
Autoreset of unstable simulations is disabled, so a blow-up shows as NaN (as in MJX) and
the env's NaN guard handles it. The callbacks have no derivatives (``jax.grad`` through the
physics needs MJX).
"""
from __future__ import annotations

import collections
import copy
import functools
import os
import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from jaxemg.posture.model_info import ModelInfo
from jaxemg.posture.readout import Readout
from jaxemg.posture.randomization import DRParams

try:  # mujoco >= 4.0: many simulations on one C thread pool
    from mujoco import batch as mj_batch
except ImportError:  # pragma: no cover - older mujoco: plain mj_step loop
    mj_batch = None

_LEGS_DOF = slice(6, 18)
_LEGS_QPOS = slice(7, 19)
# model fields written per env (randomization.apply writes the same set into mjx.Model)
DR_FIELDS = ("geom_friction", "geom_solref", "geom_solimp", "body_mass", "body_inertia", "body_ipos", "actuator_gainprm",
             "actuator_biasprm", "actuator_forcerange", "dof_damping", "dof_armature", "qpos0")


@struct.dataclass
class CMujocoState:
    """C-MuJoCo physics state of one env (see module docstring). float32 unless noted.

    Attributes:
      time: () s.  qpos: (nq,).  qvel: (nv,).  act: (na,).  qacc_warmstart: (nv,).
      exact: (2 * (1 + nq + 2 nv + na),) uint32, float64 bits of [time, qpos, qvel, act,
        qacc_warmstart] as last written by the host.
      foot_pos: (4, 3) m.  actuator_force: (nu,).  joint_torque: (12,) = qfrc_actuator[6:18].
    """

    time: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array
    qacc_warmstart: jax.Array
    exact: jax.Array
    foot_pos: jax.Array
    actuator_force: jax.Array
    joint_torque: jax.Array


def param_vector(p: DRParams) -> jax.Array:
    """The model-changing parameters of one env as one float32 vector (host layout)."""
    f = lambda x: jnp.ravel(jnp.asarray(x, jnp.float32))  # noqa: E731
    return jnp.concatenate([f(p.floor_friction), f(p.mass_scale), f(p.payload_mass), f(p.payload_com),
                            f(p.kp_scale), f(p.kd_scale), f(p.motor_strength), f(p.damping_scale),
                            f(p.armature_scale), f(p.joint_offset), f(p.contact_time_scale),
                            f(p.contact_dmin_scale), f(p.contact_width_scale)])


def _param_cuts(nbody: int) -> np.ndarray:
    """Split points of :func:`param_vector`'s layout."""
    return np.cumsum(_param_sizes(nbody)[:-1])


def _param_sizes(nbody: int) -> list[int]:
    """Sizes of :func:`param_vector`'s parts, in its order."""
    return [1, nbody, 1, 3, 1, 1, 12, 12, 12, 12, 1, 1, 1]


def write_dr_fields(nominal: dict[str, np.ndarray], params: np.ndarray, info: ModelInfo,
                    nbody: int) -> dict[str, np.ndarray]:
    """Model fields of ``len(params)`` envs, ``randomization.apply`` on the host (float64).

    Args:
      nominal: the nominal model's arrays of :data:`DR_FIELDS`.
      params: (n, k) rows of :func:`param_vector`.
    Returns:
      {field: (n, *field shape)}.
    """
    p = params.astype(np.float64)
    n = p.shape[0]
    fric, ms, pm, pc, kp, kd, strength, damp, arm, off, c_time, c_dmin, c_width = np.split(
        p, _param_cuts(nbody), axis=1)
    tile = lambda name: np.repeat(nominal[name][None], n, axis=0)  # noqa: E731
    g = info.gripper_body
    out = {}
    out["geom_friction"] = tile("geom_friction")
    out["geom_friction"][:, info.floor_geom, 0] = fric[:, 0]
    out["geom_solref"] = tile("geom_solref")
    out["geom_solref"][:, info.floor_geom, 0] *= c_time[:, 0]
    out["geom_solimp"] = tile("geom_solimp")
    out["geom_solimp"][:, info.floor_geom, 0] *= c_dmin[:, 0]
    out["geom_solimp"][:, info.floor_geom, 2] *= c_width[:, 0]
    mass = nominal["body_mass"][None] * ms
    out["body_inertia"] = nominal["body_inertia"][None] * ms[:, :, None]
    m0, c0 = mass[:, g], nominal["body_ipos"][g][None]
    m1 = m0 + pm[:, 0]
    com = (m0[:, None] * c0 + pm * pc) / m1[:, None]
    mass[:, g] = m1
    out["body_mass"] = mass
    out["body_ipos"] = tile("body_ipos")
    out["body_ipos"][:, g] = com
    out["actuator_gainprm"] = tile("actuator_gainprm")
    out["actuator_gainprm"][:, :12, 0] = info.leg_kp * kp * strength
    out["actuator_biasprm"] = tile("actuator_biasprm")
    out["actuator_biasprm"][:, :12, 1] = -info.leg_kp * kp * strength
    out["actuator_biasprm"][:, :12, 2] = -info.leg_kd * kd * strength
    out["actuator_forcerange"] = tile("actuator_forcerange")
    limit = np.asarray(info.torque_limit, np.float64)[None, :] * strength
    out["actuator_forcerange"][:, :12, 0] = -limit
    out["actuator_forcerange"][:, :12, 1] = limit
    out["dof_damping"] = tile("dof_damping")
    out["dof_damping"][:, _LEGS_DOF] *= damp
    out["dof_armature"] = tile("dof_armature")
    out["dof_armature"][:, _LEGS_DOF] *= arm
    out["qpos0"] = tile("qpos0")
    out["qpos0"][:, _LEGS_QPOS] += off
    return out


class _Sims:
    """``n`` simulations on the host: ``mujoco.batch.Batch`` or, without it, a model pool and
    an ``mj_step`` loop. Both expose (n, ...) float64 state arrays and derived outputs."""

    def __init__(self, model: mujoco.MjModel, n: int, nthread: int, expand: tuple[str, ...]):
        self.n = n
        if mj_batch is not None:
            b = mj_batch.Batch(model, nsim=n, nthread=nthread)
            b.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
            self.batch = b
            self.state = {k: b.bind(k) for k in ("time", "qpos", "qvel", "act", "qacc_warmstart", "ctrl")}
            self.out = {k: b.bind(k) for k in ("site_xpos", "actuator_force", "qfrc_actuator")}
            self.fields = {k: b.expand(k) for k in expand}
        else:  # tests/test_physics_c.py runs this path too
            self.batch = None
            self.models = [copy.copy(model) for _ in range(n)]
            self.data = mujoco.MjData(model)
            d = self.data
            self.state = {k: np.zeros((n,) + np.shape(getattr(d, k))) for k in
                          ("time", "qpos", "qvel", "act", "qacc_warmstart", "ctrl")}
            self.out = {k: np.zeros((n,) + getattr(d, k).shape) for k in
                        ("site_xpos", "actuator_force", "qfrc_actuator")}
            self.fields = {k: np.stack([getattr(m, k) for m in self.models]) for k in expand}

    def write_fields(self, rows: np.ndarray, values: dict[str, np.ndarray]) -> None:
        for k, v in values.items():
            self.fields[k][rows] = v
        if self.batch is None:
            for j, r in enumerate(rows):
                for k, v in values.items():
                    getattr(self.models[r], k)[...] = v[j]

    def run(self, nstep: int) -> None:
        """``nstep`` mj_steps per simulation, or ``mj_fwdPosition`` when ``nstep == 0``."""
        if self.batch is not None:
            if nstep == 0:
                self.batch.forward(stage=mujoco.mjtStage.mjSTAGE_POS)
            else:
                self.batch.step(nstep=nstep)
            return
        d = self.data
        for i, m in enumerate(self.models):
            d.time = self.state["time"][i]
            for k in ("qpos", "qvel", "act", "qacc_warmstart", "ctrl"):
                getattr(d, k)[...] = self.state[k][i]
            if nstep == 0:
                mujoco.mj_fwdPosition(m, d)
            for _ in range(nstep):
                mujoco.mj_step(m, d)
            self.state["time"][i] = d.time
            for k in ("qpos", "qvel", "act", "qacc_warmstart"):
                self.state[k][i] = getattr(d, k)
            for k in self.out:
                self.out[k][i] = getattr(d, k)


class CMujocoPhysics:
    """C-MuJoCo backend (see module docstring).

    Args:
      mj_model: the nominal model (not modified; the backend works on copies).
      info: its :class:`ModelInfo`.
      nthread: host threads stepping the batch (default: CPU count, at most 8).
    """

    name = "mujoco"

    def __init__(self, mj_model: mujoco.MjModel, info: ModelInfo, nthread: int | None = None):
        m = copy.copy(mj_model)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        extra = mujoco.mjtState.mjSTATE_HISTORY | mujoco.mjtState.mjSTATE_PLUGIN | mujoco.mjtState.mjSTATE_PLASTIC
        if mujoco.mj_stateSize(m, int(extra)):
            raise NotImplementedError("CMujocoPhysics carries time/qpos/qvel/act/warmstart only; this model "
                                      "has history, plugin or plastic state")
        self.mj_model = mj_model
        self.info = info
        self._model = m
        self.nthread = nthread or min(os.cpu_count() or 1, 8)
        nq, nv, na, nu = m.nq, m.nv, m.na, m.nu
        self._sizes = (1, nq, nv, na, nv)  # time, qpos, qvel, act, qacc_warmstart
        self._nx = sum(self._sizes)
        self._nominal = {k: np.array(getattr(m, k), np.float64) for k in DR_FIELDS}
        self._nparam = sum(_param_sizes(m.nbody))
        self._feet = np.asarray(info.foot_sites)
        f32 = jnp.float32
        self._state_spec = CMujocoState(
            time=jax.ShapeDtypeStruct((), f32), qpos=jax.ShapeDtypeStruct((nq,), f32),
            qvel=jax.ShapeDtypeStruct((nv,), f32), act=jax.ShapeDtypeStruct((na,), f32),
            qacc_warmstart=jax.ShapeDtypeStruct((nv,), f32),
            exact=jax.ShapeDtypeStruct((2 * self._nx,), jnp.uint32),
            foot_pos=jax.ShapeDtypeStruct((4, 3), f32), actuator_force=jax.ShapeDtypeStruct((nu,), f32),
            joint_torque=jax.ShapeDtypeStruct((12,), f32))
        self._lock = threading.Lock()  # XLA may run independent callbacks concurrently
        self._step_sims: collections.OrderedDict[int, tuple[_Sims, np.ndarray]] = collections.OrderedDict()
        self._init_sims: collections.OrderedDict[int, _Sims] = collections.OrderedDict()
        self.max_sizes = 8  # batch sizes kept on the host (least recently used dropped)
        self.stats = collections.Counter()  # host calls and rewritten DR rows, for tests and logs

    # ------------------------------------------------------------------ JAX side
    def randomized(self, dr: DRParams) -> DRParams:
        """The handle is the parameter struct itself; the host writes it into its models."""
        return dr

    def init(self, handle: DRParams, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array) -> CMujocoState:
        """State at (qpos, qvel) with positions computed (warm start zero, forces zero)."""
        del ctrl  # step sets it
        spec = (self._state_spec.time, self._state_spec.exact, self._state_spec.foot_pos)
        offset = jnp.asarray(handle.joint_offset, jnp.float32)
        time, exact, foot = jax.pure_callback(self._init_host, spec, offset, jnp.asarray(qpos, jnp.float32),
                                              jnp.asarray(qvel, jnp.float32), vmap_method="broadcast_all")
        nv, na, nu = self._model.nv, self._model.na, self._model.nu
        z = lambda n: jnp.zeros((n,), jnp.float32)  # noqa: E731
        return CMujocoState(time=time, qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32),
                            act=z(na), qacc_warmstart=z(nv), exact=exact, foot_pos=foot,
                            actuator_force=z(nu), joint_torque=z(12))

    def step(self, handle: DRParams, state: CMujocoState, ctrl: jax.Array, n_substeps: int) -> CMujocoState:
        """``n_substeps`` mj_steps holding ``ctrl``, with this env's randomized model."""
        fn = functools.partial(self._step_host, int(n_substeps))
        return jax.pure_callback(
            fn, self._state_spec, param_vector(handle), state.time, state.qpos, state.qvel, state.act,
            state.qacc_warmstart, state.exact, jnp.asarray(ctrl, jnp.float32), vmap_method="broadcast_all")

    @staticmethod
    def set_qvel(state: CMujocoState, qvel: jax.Array) -> CMujocoState:
        return state.replace(qvel=qvel)

    @staticmethod
    def readout(state: CMujocoState) -> Readout:
        return Readout(qpos=state.qpos, qvel=state.qvel, foot_pos=state.foot_pos,
                       actuator_force=state.actuator_force, joint_torque=state.joint_torque)

    # ------------------------------------------------------------------ host side
    def _lru(self, cache: collections.OrderedDict, n: int, make):
        if n in cache:
            cache.move_to_end(n)
        else:
            cache[n] = make()
            while len(cache) > self.max_sizes:
                cache.popitem(last=False)
        return cache[n]

    def _pack(self, sims: _Sims, lead: tuple[int, ...]):
        """Host float64 state of ``sims`` -> (time, qpos, qvel, act, ws float32, exact bits)."""
        s = sims.state
        x = np.concatenate([s["time"].reshape(sims.n, 1), s["qpos"], s["qvel"], s["act"], s["qacc_warmstart"]], 1)
        exact = np.ascontiguousarray(x, np.float64).view(np.uint32).reshape(lead + (2 * self._nx,))
        parts = np.split(x.astype(np.float32), np.cumsum(self._sizes)[:-1], axis=1)
        time, qpos, qvel, act, ws = (p.reshape(lead + p.shape[1:]) for p in parts)
        return time.reshape(lead), qpos, qvel, act, ws, exact

    def _init_host(self, offset, qpos, qvel):
        qpos, qvel = np.asarray(qpos), np.asarray(qvel)
        lead = qpos.shape[:-1]
        n = int(np.prod(lead, dtype=np.int64))
        with self._lock:
            self.stats["init_calls"] += 1
            sims = self._lru(self._init_sims, n, lambda: _Sims(self._model, n, self.nthread, expand=("qpos0",)))
            qpos0 = np.repeat(self._nominal["qpos0"][None], n, axis=0)
            qpos0[:, _LEGS_QPOS] += np.asarray(offset, np.float64).reshape(n, 12)
            sims.write_fields(np.arange(n), {"qpos0": qpos0})
            s = sims.state
            s["time"][...] = 0.0
            s["qpos"][...] = qpos.reshape(n, self._model.nq)
            s["qvel"][...] = qvel.reshape(n, self._model.nv)
            s["act"][...] = 0.0
            s["qacc_warmstart"][...] = 0.0
            sims.run(0)
            time, *_, exact = self._pack(sims, lead)
            foot = sims.out["site_xpos"][:, self._feet].astype(np.float32).reshape(lead + (4, 3))
        return time, exact, foot

    def _step_host(self, n_substeps, params, time, qpos, qvel, act, ws, exact, ctrl):
        lead = np.shape(qpos)[:-1]
        n = int(np.prod(lead, dtype=np.int64))
        flat = lambda a: np.asarray(a).reshape(n, np.size(a) // max(n, 1))  # noqa: E731
        params = flat(params)
        hi = np.concatenate([flat(time), flat(qpos), flat(qvel), flat(act), flat(ws)], 1)
        x = np.ascontiguousarray(flat(exact)).view(np.float64)
        # exact float64 where the float32 field is untouched since the host wrote it
        x = np.where(x.astype(np.float32) == hi, x, hi.astype(np.float64))
        with self._lock:
            self.stats["step_calls"] += 1
            sims, cached = self._lru(self._step_sims, n, lambda: (
                _Sims(self._model, n, self.nthread, expand=DR_FIELDS), np.full((n, self._nparam), np.nan, np.float32)))
            rows = np.flatnonzero(np.any(params != cached, axis=1))
            if rows.size:
                sims.write_fields(rows, write_dr_fields(self._nominal, params[rows], self.info, self._model.nbody))
                cached[rows] = params[rows]
                self.stats["rows_written"] += int(rows.size)
            s = sims.state
            t, q, v, a, w = np.split(x, np.cumsum(self._sizes)[:-1], axis=1)
            s["time"][...] = t[:, 0]
            s["qpos"][...] = q
            s["qvel"][...] = v
            s["act"][...] = a
            s["qacc_warmstart"][...] = w
            s["ctrl"][...] = flat(ctrl)
            sims.run(n_substeps)
            time, qpos, qvel, act, ws, exact = self._pack(sims, lead)
            o = sims.out
            f32 = np.float32
            foot = o["site_xpos"][:, self._feet].astype(f32).reshape(lead + (4, 3))
            force = o["actuator_force"].astype(f32).reshape(lead + (-1,))
            torque = o["qfrc_actuator"][:, _LEGS_DOF].astype(f32).reshape(lead + (12,))
        return CMujocoState(time=time, qpos=qpos, qvel=qvel, act=act, qacc_warmstart=ws, exact=exact,
                            foot_pos=foot, actuator_force=force, joint_torque=torque)
