"""Recording the evaluation's episodes for a video: the exact episodes of
:func:`jaxemg.posture.evaluation.episode_batch`, replayed by a jitted, vmapped ``lax.scan`` over
``env.step`` (step 1 of :mod:`jaxemg.posture.video`'s pipeline)."""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np

from jaxemg.posture.video_config import VideoError


# ---------------------------------------------------------------------------- recording
@dataclasses.dataclass
class Recording:
    """Host arrays of filmed rollouts; B episodes, T control steps (T + 1 states with the reset one).

    Attributes:
      qpos: (B, T + 1, nq) robot qpos after 0..T steps (NaN rows where the physics blew up).
      target: (B, T + 1, 3) target position, m.  platform: (B, T + 1) platform height, m.
      mode: (B, T + 1) commanded mode (0 stand, 1 crouch).  blend: (B, T + 1).
      records: ``evaluation.make_rollout``'s records {name: (T, B)} (record t = after t + 1 steps)
        plus ``ok`` (``evaluation.step_ok``: every success condition holds).
      outcomes: ``evaluation.episode_outcomes`` of ``records`` {name: (B,)} (success, settle_time, ...).
      method, setting: (B,) names.  episode: (B,) episode index within its setting.
      joint_offset: (B, 12) randomized leg encoder offsets (render model qpos0).
      start_yaw: (B,) rad.  dt: control step, s.  shift_step: control step of the shift.
    """

    qpos: np.ndarray
    target: np.ndarray
    platform: np.ndarray
    mode: np.ndarray
    blend: np.ndarray
    records: dict
    outcomes: dict
    method: list
    setting: list
    episode: np.ndarray
    joint_offset: np.ndarray
    start_yaw: np.ndarray
    dt: float
    shift_step: int

    @property
    def steps(self) -> int:
        return self.qpos.shape[1] - 1


def make_recorder(env, policy: Callable | None, n_steps: int, ecfg) -> Callable:
    """Jitted ``recorder(states (B, ...), methods (B,)) -> (snapshots {name: (T + 1, B, ...)},
    records {name: (T, B)})``: ``evaluation.make_rollout``'s rollout (same actions, the same
    records, which the evaluation's host functions judge) that also records qpos, target,
    platform, mode and blend of the reset state and after every step."""
    import jax
    import jax.numpy as jnp

    from jaxemg.posture import evaluation as E


    def snapshot(s):
        step = s.info.step
        return dict(qpos=env.physics.readout(s.physics).qpos, target=s.info.target.position(step),
                    platform=s.info.target.platform(step), mode=s.info.mode, blend=s.info.blend)

    def one(state, fallen, method, initial_mode):
        base = E.baseline_action(env, state, method, initial_mode)
        if policy is None:
            action = base
        else:
            action = jnp.where(method == E.POLICY, jnp.asarray(policy(state.obs), jnp.float32), base)
        nxt, fallen, rec = E.step_and_record(env, state, fallen, action)
        return nxt, fallen, snapshot(nxt), rec

    @jax.jit
    def recorder(states, methods):
        initial_mode = states.info.mode

        def body(carry, _):
            s, fallen = carry
            s, fallen, snap, rec = jax.vmap(one)(s, fallen, methods, initial_mode)
            return (s, fallen), (snap, rec)

        first = jax.vmap(snapshot)(states)
        fallen0 = jnp.zeros(methods.shape, bool)
        _, (snaps, recs) = jax.lax.scan(body, (states, fallen0), None, length=n_steps)
        snaps = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b], 0), first, snaps)
        return snaps, recs

    return recorder


def select_episodes(env, ecfg, episodes: int = 1, methods: Sequence[str] = ("policy",)):
    """The evaluation's own episode states for the first ``episodes`` episodes of every setting and
    the given methods: (states (B, ...), method ids, setting ids, episode ids), ordered (method,
    setting, episode) like ``evaluation.episode_batch`` (which builds them, with ``ecfg``'s
    episode count, so episode i is the evaluation's episode i)."""
    import jax

    from jaxemg.posture import evaluation as E

    if not 1 <= episodes <= ecfg.episodes:
        raise VideoError(f"video episodes must be in [1, {ecfg.episodes}] (the evaluation's episodes), got {episodes}")
    bad = [m for m in methods if m not in E.METHODS]
    if bad or not methods:
        raise VideoError(f"video methods {list(methods)}: unknown {bad}; known: {list(E.METHODS)}")
    ev = dataclasses.replace(ecfg, methods=tuple(methods))
    states, m_ids, s_ids, e_ids = E.episode_batch(env, ev)
    idx = np.nonzero(e_ids < episodes)[0]
    states = jax.tree.map(lambda x: np.asarray(x)[idx], jax.device_get(states))
    return states, m_ids[idx], s_ids[idx], e_ids[idx]


def record(env, policy: Callable | None, ecfg, episodes: int = 1, methods: Sequence[str] = ("policy",),
           recorder: Callable | None = None) -> Recording:
    """Rolls out the chosen evaluation episodes (:func:`select_episodes`) and records them.

    ``policy(obs (58,)) -> action (13,)``, as for ``evaluation.evaluate`` (may be None when no
    ``policy`` episode is filmed). ``recorder``: a :func:`make_recorder` result to reuse.
    """
    import jax
    import jax.numpy as jnp

    from jaxemg.posture import evaluation as E
    from jaxemg.robot.transforms import yaw_of_quat

    ecfg.validate()
    if "policy" in methods and policy is None:
        raise VideoError("filming the 'policy' method needs a policy function")
    states, m_ids, s_ids, e_ids = select_episodes(env, ecfg, episodes, methods)
    shift, total = ecfg.steps(env.dt)
    recorder = recorder or make_recorder(env, policy, total, ecfg)
    snaps, recs = jax.device_get(recorder(states, jnp.asarray(m_ids)))
    snaps = {k: np.swapaxes(np.asarray(v), 0, 1) for k, v in snaps.items()}  # (B, T + 1, ...)
    recs = {k: np.asarray(v) for k, v in recs.items()}
    outcomes = E.episode_outcomes(recs, shift, env.dt, ecfg)
    # every success condition at record t, judged as episode_outcomes judges them (trailing means
    # not reaching back across the shift)
    recs["ok"] = E.step_ok(recs, ecfg, env.dt, start=max(shift - 1, 0))
    qpos0 = np.asarray(states.physics.qpos)[:, 3:7]
    return Recording(
        qpos=snaps["qpos"].astype(np.float64), target=snaps["target"].astype(np.float64),
        platform=snaps["platform"].astype(np.float64), mode=snaps["mode"], blend=snaps["blend"],
        records=recs, outcomes=outcomes,
        method=[E.METHODS[i] for i in m_ids], setting=[ecfg.settings[i].name for i in s_ids],
        episode=np.asarray(e_ids), joint_offset=np.asarray(states.info.dr.joint_offset, np.float64),
        start_yaw=np.asarray(yaw_of_quat(jnp.asarray(qpos0)), np.float64), dt=float(env.dt), shift_step=shift)
