"""One deployed control step of the whole system as one jitted function (issue 32 item 2).

:func:`make_deployed_step` returns ``step(state, sensors, arm_obs) -> (state, StepOutput)``, a
``jax.jit`` of: the posture observation from the measured quantities (the export's field
layout, :meth:`jaxemg.export.runtime.PostureController.observation`'s rules: the leg angles
relative to the current blend's nominal pose, the previous action, the blend), the exported
actor MLP (or the rule switch), the mode blend and the leg servo targets
(:meth:`~jaxemg.export.runtime.PostureController.apply`'s rules), and the arm: the action of
the current VLA chunk at this tick's time, a new chunk sampled
(:func:`jaxemg.policy.model.sample_actions`, inside ``lax.cond``) when the executed part of the
chunk (``execute`` actions at the VLA's rate) is used up. The step runs at the posture rate
(``ctrl_dt``, 50 Hz); the arm's action index is ``floor(ticks * ctrl_dt / vla_dt)`` since the
chunk was sampled. The host only reads the sensors and the camera and writes the servo targets.

The numpy driver (:class:`jaxemg.system.posture_driver.PostureDriver`) and the trial actor
(:class:`jaxemg.trials.rollout.CheckpointActor`) are the references it is tested against.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.grounding.cues import Cues
from jaxemg.policy import model as M
from jaxemg.rl.networks import ACTIVATIONS



@struct.dataclass
class PostureNet:
    """The export's actor and controller constants as arrays (float32; legs in MuJoCo order FL,
    FR, RL, RR). ``hidden`` / ``loc`` / ``switch``: (kernel, bias) layers, empty ``hidden`` and
    None heads for the rule switch (zero residuals, crouch iff h* > 0.5)."""

    hidden: tuple
    loc: tuple | None
    switch: tuple | None
    obs_mean: jax.Array            # (N,)
    obs_std: jax.Array             # (N,)
    nominal: jax.Array             # (2, 12) stand / crouch nominal pose, rad
    targets: jax.Array             # (2, 12) stand / crouch servo targets at zero residual, rad
    lo: jax.Array                  # (12,) joint range, rad
    hi: jax.Array
    obs_clip: float = struct.field(pytree_node=False, default=5.0)
    residual_scale: float = struct.field(pytree_node=False, default=0.0)
    residual_clip: float = struct.field(pytree_node=False, default=1.0)
    switch_threshold: float = struct.field(pytree_node=False, default=0.0)
    rate: float = struct.field(pytree_node=False, default=1.0)
    activation: str = struct.field(pytree_node=False, default="elu")
    slices: tuple = struct.field(pytree_node=False, default=())       # ((name, start, stop), ...)
    ctrl_dt: float = struct.field(pytree_node=False, default=0.02)

    @classmethod
    def from_export(cls, export) -> "PostureNet":
        """From a :class:`jaxemg.system.posture_driver.PostureExport` (its numpy weights, or the rule)."""
        from jaxemg.export.runtime import PostureController

        c = PostureController(export.manifest, None, batch=1)
        w = export.policy
        if w is not None and not hasattr(w, "hidden"):
            raise ValueError("the deployed step needs the export's numpy weights (PostureExport.load(..., runtime='numpy'))")
        j = lambda layer: tuple(jnp.asarray(a) for a in layer)  # noqa: E731
        return cls(hidden=tuple(j(h) for h in w.hidden) if w is not None else (),
                   loc=j(w.loc) if w is not None else None, switch=j(w.switch) if w is not None else None,
                   obs_mean=jnp.asarray(w.obs_mean if w is not None else np.zeros(c.obs_size, np.float32)),
                   obs_std=jnp.asarray(w.obs_std if w is not None else np.ones(c.obs_size, np.float32)),
                   nominal=jnp.asarray(c.nominal), targets=jnp.asarray(c.targets), lo=jnp.asarray(c.lo),
                   hi=jnp.asarray(c.hi), obs_clip=float(w.obs_clip) if w is not None else 5.0,
                   residual_scale=float(c.residual_scale), residual_clip=float(c.residual_clip),
                   switch_threshold=float(c.switch_threshold), rate=float(c.rate),
                   activation=w.activation if w is not None else "elu",
                   slices=tuple((k, s.start, s.stop) for k, s in c.slices.items()),
                   ctrl_dt=float(export.manifest.control["ctrl_dt"]))


@struct.dataclass
class Sensors:
    """What the posture step measures (SI units): ``gravity`` (3,) and ``gyro`` (3,) base frame;
    ``leg_pos`` / ``leg_vel`` (12,) rad, rad/s, MuJoCo order; ``arm_pos`` (6,) rad; ``target``
    (3,) m, base frame; ``stance_err`` (3,) goal minus base (m, m, rad); ``target_height`` () m
    above the floor; ``stance_mode`` () h* (1 crouch, 0 stand)."""

    gravity: jax.Array
    gyro: jax.Array
    leg_pos: jax.Array
    leg_vel: jax.Array
    arm_pos: jax.Array
    target: jax.Array
    stance_err: jax.Array
    target_height: jax.Array
    stance_mode: jax.Array


@struct.dataclass
class ArmObs:
    """The VLA's observation: ``images`` (F, H, W, 3) float32 in [0, 1]; ``proprio`` (7,) arm
    joints (rad) + gripper opening (m); ``instruction`` (D,) embedding; ``cues`` the field's
    :class:`~jaxemg.grounding.cues.Cues` without batch axis (None for a stage-1 / RGB policy)."""

    images: jax.Array
    proprio: jax.Array
    instruction: jax.Array
    cues: Cues | None = None


@struct.dataclass
class DeployState:
    """``blend`` () mode blend (0 stand .. 1 crouch); ``last`` (13,) previous executed posture
    action; ``chunk`` (T, 7) current VLA chunk; ``tick`` () posture steps since it was sampled
    (-1: none yet); ``key`` the sampling key; ``chunks`` () chunks sampled so far."""

    blend: jax.Array
    last: jax.Array
    chunk: jax.Array
    tick: jax.Array
    key: jax.Array
    chunks: jax.Array


@struct.dataclass
class StepOutput:
    """``legs`` (12,) servo targets, rad, MuJoCo order; ``mode`` () 0/1; ``blend`` (); ``arm``
    (6,) arm joint targets, rad; ``gripper`` () the VLA's raw gripper command (1 open);
    ``new_chunk`` () whether this step sampled a chunk."""

    legs: jax.Array
    mode: jax.Array
    blend: jax.Array
    arm: jax.Array
    gripper: jax.Array
    new_chunk: jax.Array


def initial_state(mode: int, chunk: int, key: jax.Array) -> DeployState:
    """The state at start in ``mode`` (0 stand, 1 crouch; blend finished, previous action zero
    residuals + that mode's switch), no chunk yet (``chunk`` = the VLA's chunk length)."""
    last = jnp.zeros(13, jnp.float32).at[12].set(1.0 if mode == 1 else -1.0)
    return DeployState(blend=jnp.float32(mode), last=last, chunk=jnp.zeros((chunk, 7), jnp.float32),
                       tick=jnp.int32(-1), key=key, chunks=jnp.int32(0))


def posture_observation(net: PostureNet, blend, last, s: Sensors) -> jax.Array:
    """(N,) the actor observation of the export's layout (module docstring)."""
    nominal = net.nominal[0] * (1 - blend) + net.nominal[1] * blend
    parts = {"gravity": s.gravity, "gyro": s.gyro, "leg_pos": s.leg_pos - nominal, "leg_vel": s.leg_vel,
             "arm_pos": s.arm_pos, "last_action": last, "mode": blend[None], "target": s.target,
             "stance_err": s.stance_err, "target_height": jnp.reshape(s.target_height, (1,)),
             "stance_mode": jnp.reshape(s.stance_mode, (1,))}
    return jnp.concatenate([jnp.asarray(parts[name], jnp.float32).reshape(stop - start)
                            for name, start, stop in sorted(net.slices, key=lambda x: x[1])])


def posture_action(net: PostureNet, obs: jax.Array, stance_mode) -> jax.Array:
    """(13,) residuals in [-1, 1] + switch channel (+-1) of the actor (deterministic), or the
    rule's (zero residuals, crouch iff ``stance_mode`` > 0.5)."""
    if net.loc is None:
        return jnp.concatenate([jnp.zeros(12, jnp.float32), jnp.where(stance_mode > 0.5, 1.0, -1.0)[None]])
    hp = jax.lax.Precision.HIGHEST         # the reference runs float32 numpy: no TF32 on GPUs
    h = jnp.clip((obs - net.obs_mean) / net.obs_std, -net.obs_clip, net.obs_clip)
    for k, b in net.hidden:
        h = ACTIVATIONS[net.activation](jnp.dot(h, k, precision=hp) + b)
    loc = jnp.clip(jnp.dot(h, net.loc[0], precision=hp) + net.loc[1], -1.0, 1.0)
    logit = jnp.dot(h, net.switch[0], precision=hp) + net.switch[1]
    return jnp.concatenate([loc, jnp.where(logit > 0, 1.0, -1.0)])


def make_deployed_step(net: PostureNet, vla_cfg, semantic: bool, vla_params, vla_stats, execute: int,
                       vla_dt: float):
    """The jitted step of the module docstring for the posture ``net`` and the VLA (``vla_cfg``
    :class:`~jaxemg.policy.config.PolicyConfig`, ``semantic`` stage 2, its params and stats;
    ``execute`` actions of each chunk executed, one per ``vla_dt`` s)."""
    if not 1 <= execute <= vla_cfg.expert.chunk:
        raise ValueError(f"execute must be in [1, {vla_cfg.expert.chunk}], got {execute}")
    ticks_per_action = vla_dt / net.ctrl_dt

    def sample(arm: ArmObs, key):
        o = M.Observation(images=arm.images[None], proprio=arm.proprio[None], instruction=arm.instruction[None])
        cues = jax.tree_util.tree_map(lambda x: x[None], arm.cues) if semantic else None
        return M.sample_actions(vla_cfg, semantic, vla_params, vla_stats, o, cues, key)[0].astype(jnp.float32)

    @jax.jit
    def step(state: DeployState, s: Sensors, arm: ArmObs) -> tuple[DeployState, StepOutput]:
        obs = posture_observation(net, state.blend, state.last, s)
        a = posture_action(net, obs, s.stance_mode)
        res = jnp.clip(a[:12], -net.residual_clip, net.residual_clip)
        mode = (a[12] > net.switch_threshold).astype(jnp.float32)
        blend = state.blend + jnp.clip(mode - state.blend, -net.rate, net.rate)
        legs = jnp.clip(net.targets[0] * (1 - blend) + net.targets[1] * blend + net.residual_scale * res,
                        net.lo, net.hi)
        # the arm: index of this tick's action in the chunk; a new chunk when the executed part is used
        index = action_index(state.tick, ticks_per_action, jnp)
        new = (state.tick < 0) | (index >= execute)
        key = jax.random.fold_in(state.key, state.chunks)
        chunk = jax.lax.cond(new, lambda: sample(arm, key), lambda: state.chunk)
        tick = jnp.where(new, 0, state.tick)
        index = jnp.where(new, 0, index)
        act = chunk[index]
        out = StepOutput(legs=legs, mode=mode.astype(jnp.int32), blend=blend, arm=act[:6], gripper=act[6],
                         new_chunk=new)
        nxt = DeployState(blend=blend, last=jnp.concatenate([res, a[12:13]]), chunk=chunk, tick=tick + 1,
                          key=state.key, chunks=state.chunks + new.astype(jnp.int32))
        return nxt, out

    return step


def action_index(ticks, ticks_per_action: float, xp=np):
    """Index of the chunk action at ``ticks`` posture ticks after the chunk was sampled
    (``floor(ticks / ticks_per_action)``, negative ticks as 0), int32; ``xp`` numpy (the host) or
    jax.numpy (inside the step): one rule for both."""
    return xp.floor(xp.maximum(ticks, 0) / ticks_per_action + 1e-6).astype(xp.int32)


def chunk_period(ctrl_dt: float, vla_dt: float, execute: int) -> int:
    """Posture ticks between two chunk samples: the first tick whose action index reaches ``execute``."""
    return int(math.ceil(execute * vla_dt / ctrl_dt - 1e-6))
