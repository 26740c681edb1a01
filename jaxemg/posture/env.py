"""PostureEnv: the Go2 + arm base-posture task as pure JAX functions.

``env.reset(key) -> EnvState`` and ``env.step(state, action) -> EnvState`` are pure,
jit- and vmap-able (one env per call; batch with ``jax.vmap``). Control runs at
``1 / physics.ctrl_dt`` Hz with PD position targets:

  leg targets = trimmed nominal pose of the active mode + residual_scale * clip(a[:12], -1, 1)
  mode        = crouch if a[12] > switch_threshold else stand (blended over mode_transition_time)

Arm joints follow a scripted payload motion (tasks.py); the policy does not command them.
Domain randomization parameters are drawn at every reset and written into the MJX
model inside the step (randomization.py), so each env simulates its own robot.
Observation layout: observations.py. Reward terms: rewards.py.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from flax import struct

from jaxemg.posture import observations as obs_layout
from jaxemg.posture import randomization, rewards, tasks
from jaxemg.robot import stance as stance_mod
from jaxemg.posture.config import PostureEnvConfig
from jaxemg.posture.model_info import ModelInfo, model_info
from jaxemg.precision import highest_precision
from jaxemg.rng import uniform_many
from jaxemg.posture.physics import make_physics
from jaxemg.posture.readout import Readout
from jaxemg.robot import builder
from jaxemg.robot.transforms import quat_to_rot, rot_z, wrap_angle, yaw_of_quat, yaw_quat


@struct.dataclass
class EnvInfo:
    """Per-env bookkeeping carried in the state (all arrays; shapes for one env).

    Attributes:
      rng: PRNG key for in-episode randomness.
      step: () int32 control steps since reset.
      mode: () int32 commanded mode (0 stand, 1 crouch).  blend: () float in [0, 1].
      target: TargetPlan.  arm: ArmPlan.
      stance_goal: (3,) x*, y* (world, m), psi* (rad); posture task: the start pose.
      start_xy: (2,) base xy at reset, m.
      last_action: (13,).  action_buffer: (max_latency + 1, 13), newest first.
      prev_foot_pos: (4, 3) m.  dr: DRParams.  truncated: () float 1 on time-out.
      pushed: () float 1 on a step with a push.  nan: () float 1 when physics produced NaN.
    """

    rng: jax.Array
    step: jax.Array
    mode: jax.Array
    blend: jax.Array
    target: tasks.TargetPlan
    arm: tasks.ArmPlan
    stance_goal: jax.Array
    start_xy: jax.Array
    last_action: jax.Array
    action_buffer: jax.Array
    prev_foot_pos: jax.Array
    dr: randomization.DRParams
    truncated: jax.Array
    pushed: jax.Array
    nan: jax.Array


@struct.dataclass
class EnvState:
    """State of one env: physics, observations, last reward/done, metrics, info."""

    physics: Any
    obs: jax.Array
    privileged_obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: EnvInfo


LATE_PUSH_S = 1.0
"""Window of the late_push_end diagnostic: a push this many seconds or less before the time-out."""
SUCCESS_CONDITIONS = ("reachable", "mode", "height", "still")
"""Success conditions of every task (besides not falling), as named in the pass_<c>_end metrics."""
STANCE_CONDITIONS = ("stance_pos", "stance_yaw")
"""Extra success conditions of the stance task."""


def end_fraction(metrics, key: str) -> float:
    """metrics[key] / metrics["env/episode_end"] of a PPO iteration's batch-mean metrics: the
    fraction of the episodes ended in its rollout for which the per-step flag ``key`` (set only
    on time-out steps, e.g. "env/success_end", "env/pass_still_end") held; NaN when no episode
    ended."""
    ends = float(metrics.get("env/episode_end", 0.0))
    return float(metrics[key]) / ends if ends > 0 else float("nan")


def episode_success(metrics) -> float:
    """Fraction of the episodes that ended in a PPO iteration's rollout with success
    (end_fraction of ``env/success_end``). The one definition behind train.py's progress bar and
    bench/posture_train.py."""
    return end_fraction(metrics, "env/success_end")


class PostureEnv:
    """The posture environment (see module docstring). Construct once; methods are pure."""

    action_size = obs_layout.ACTION_SIZE
    observation_size = obs_layout.ACTOR_SIZE
    privileged_observation_size = obs_layout.PRIVILEGED_SIZE

    def __init__(self, cfg: PostureEnvConfig = PostureEnvConfig(), mj_model: mujoco.MjModel | None = None):
        self.cfg = cfg
        p = cfg.physics
        if mj_model is None:
            mj_model = builder.build_model(
                scene=builder.SceneParams(timestep=p.timestep, solver_iterations=p.solver_iterations,
                                          ls_iterations=p.ls_iterations),
                gains=builder.LegGains(kp=p.leg_kp, kd=p.leg_kd))
        if abs(mj_model.opt.timestep - p.timestep) > 1e-9:
            raise ValueError(f"model timestep {mj_model.opt.timestep} != physics.timestep {p.timestep}")
        self.mj_model = mj_model
        self.info: ModelInfo = model_info(mj_model)
        self.physics = make_physics(p.backend, mj_model, self.info)
        self.dt = p.ctrl_dt
        self.n_substeps = p.n_substeps
        lo, hi = self.info.leg_range[:, 0], self.info.leg_range[:, 1]
        mid, half = (lo + hi) / 2, (hi - lo) / 2 * cfg.reward.soft_limit_factor
        self._soft = (jnp.asarray(mid - half), jnp.asarray(mid + half))

    # ------------------------------------------------------------------ helpers
    def _nominal(self, blend):
        i = self.info
        t = jnp.asarray(i.targets[0]) * (1 - blend) + jnp.asarray(i.targets[1]) * blend
        q = jnp.asarray(i.nominal[0]) * (1 - blend) + jnp.asarray(i.nominal[1]) * blend
        h = i.heights[0] * (1 - blend) + i.heights[1] * blend
        return t, q, h

    def _rule_mode(self, target_pos):
        return (target_pos[2] < self.cfg.crouch_below).astype(jnp.int32)

    def _observe(self, ro: Readout, info: EnvInfo, key: jax.Array):
        """(actor obs (58,), privileged obs (88,), quantities for rewards)."""
        cfg = self.cfg
        pos, quat = ro.qpos[0:3], ro.qpos[3:7]
        R = quat_to_rot(quat)
        gravity = R.T @ jnp.array([0.0, 0.0, -1.0])
        gyro = ro.qvel[3:6]
        _, q_nom, _ = self._nominal(info.blend)
        leg_pos = ro.qpos[7:19] - q_nom
        leg_vel = ro.qvel[6:18]
        arm_pos = ro.qpos[19:25]
        target = info.target.position(info.step)
        target_b = R.T @ (target - pos)
        yaw = yaw_of_quat(quat)
        dxy = rot_z(-yaw) @ (info.stance_goal[:2] - pos[:2])
        stance_err = jnp.concatenate([dxy, wrap_angle(info.stance_goal[2] - yaw)[None]])
        mode = info.blend[None]
        height = target[2:3]  # world z = height above the floor
        h_star = lambda z: (z < cfg.crouch_below).astype(jnp.float32)  # noqa: E731  stance mode h*, 1 = crouch
        clean = [gravity, gyro, leg_pos, leg_vel, arm_pos, info.last_action, mode, target_b, stance_err, height,
                 h_star(height)]
        actor = clean
        n = cfg.randomization.obs_noise
        if cfg.randomization.enabled:
            ks = jax.random.split(key, 7)
            scale = info.dr.obs_noise_scale
            # (key index, signal, half-width); one batched draw for those with noise
            parts = [(0, gravity, n.gravity), (1, gyro, n.gyro), (2, leg_pos, n.joint_pos), (3, leg_vel, n.joint_vel),
                     (4, arm_pos, n.joint_pos), (5, target_b, n.target), (6, height, n.target)]
            on = [p for p in parts if p[2] > 0]
            draws = iter(uniform_many([ks[j] for j, _, _ in on], [(x.shape, -1.0, 1.0) for _, x, _ in on]))
            g_o, w_o, lp_o, lv_o, a_o, t_o, h_o = (x + scale * s * next(draws) if s > 0 else x for _, x, s in parts)
            # h* follows the measured height (as on the robot)
            actor = [g_o, w_o, lp_o, lv_o, a_o, info.last_action, mode, t_o, stance_err, h_o, h_star(h_o)]
        foot_h = ro.foot_pos[:, 2] - self.info.foot_radius
        contact = (foot_h < cfg.reward.contact_height).astype(jnp.float32)
        lin_vel_b = R.T @ ro.qvel[0:3]
        extra = [lin_vel_b, pos[2:3], contact, foot_h, randomization.as_vector(info.dr), info.pushed[None],
                 (info.step / cfg.episode_length).astype(jnp.float32)[None]]
        obs = jnp.concatenate(actor).astype(jnp.float32)
        priv = jnp.concatenate(clean + extra).astype(jnp.float32)
        aux = dict(gravity=gravity, gyro=gyro, pos=pos, quat=quat, target=target, stance_err=stance_err,
                   contact=contact)
        return obs, priv, aux

    # ------------------------------------------------------------------ API
    def derived_metrics(self, metrics) -> dict[str, float]:
        """Columns the trainer adds to an iteration's metrics row (rl.runner calls it when an env
        has it): ``episode_success`` when the row has ``env/success_end``."""
        return {"episode_success": episode_success(metrics)} if "env/success_end" in metrics else {}

    @highest_precision
    def reset(self, key: jax.Array) -> EnvState:
        """Samples randomization, initial mode and pose, target plan; returns the first state."""
        cfg, i = self.cfg, self.info
        ks = jax.random.split(key, 9)
        nbody = self.mj_model.nbody
        dr = randomization.sample(ks[0], cfg.randomization, i, nbody, self.dt)
        model = self.physics.randomized(dr)
        rc = cfg.randomization
        # one batched draw: bernoulli(ks[1]) is uniform(ks[1]) < 0.5; the initial pose noise
        specs = [((), 0.0, 1.0)] + ([((), -rc.init_yaw, rc.init_yaw), ((2,), -rc.init_xy, rc.init_xy),
                                      ((12,), -rc.init_joint_noise, rc.init_joint_noise)] if rc.enabled else [])
        draws = uniform_many([ks[1], ks[2], ks[3], ks[4]][:len(specs)], specs)
        mode = (draws[0] < 0.5).astype(jnp.int32)
        qpos = jnp.asarray(i.keyframe_qpos, jnp.float32)[mode]
        yaw, xy = (draws[1], draws[2]) if rc.enabled else (0.0, jnp.zeros(2))
        legs = qpos[7:19]
        if rc.enabled:
            legs = legs + draws[3]
        legs = jnp.clip(legs, i.leg_range[:, 0], i.leg_range[:, 1])
        qpos = qpos.at[0:2].set(xy).at[2].add(0.005).at[3:7].set(yaw_quat(yaw)).at[7:19].set(legs)
        qvel = jnp.zeros(self.mj_model.nv, jnp.float32)
        arm = tasks.arm_start(ks[5], cfg, i)
        qpos = qpos.at[19:25].set(arm.q_from)
        target = tasks.sample_target(ks[6], cfg, xy, yaw)
        if cfg.task == "stance":
            st = stance_mod.stance_in_world(target.position(jnp.int32(0)), qpos[0:3], qpos[3:7],
                                            d_x=cfg.stance_dx, d_y=cfg.stance_dy, crouch_below=cfg.crouch_below)
            goal = jnp.stack([st.x, st.y, st.psi])
        else:
            goal = jnp.concatenate([xy, jnp.asarray(yaw)[None]])
        switch = jnp.where(mode == 1, 1.0, -1.0)
        last = jnp.zeros(13, jnp.float32).at[12].set(switch)
        ctrl = jnp.concatenate([jnp.asarray(i.targets, jnp.float32)[mode], arm.q_from, jnp.zeros(2)])
        phys = self.physics.init(model, qpos, qvel, ctrl)
        ro = self.physics.readout(phys)
        info = EnvInfo(
            rng=ks[7], step=jnp.int32(0), mode=mode, blend=mode.astype(jnp.float32), target=target, arm=arm,
            stance_goal=goal, start_xy=xy, last_action=last,
            action_buffer=jnp.tile(last, (rc.max_latency + 1, 1)), prev_foot_pos=ro.foot_pos, dr=dr,
            truncated=jnp.zeros(()), pushed=jnp.zeros(()), nan=jnp.zeros(()))
        obs, priv, _ = self._observe(ro, info, ks[8])
        metrics = {k: jnp.zeros(()) for k in self.metric_names()}
        return EnvState(physics=phys, obs=obs, privileged_obs=priv, reward=jnp.zeros(()), done=jnp.zeros(()),
                        metrics=metrics, info=info)

    @highest_precision
    def observe(self, state: EnvState, key: jax.Array) -> EnvState:
        """``state`` with ``obs`` and ``privileged_obs`` recomputed from its physics and info
        (for callers that edit a state, e.g. evaluation placing its own target)."""
        obs, priv, _ = self._observe(self.physics.readout(state.physics), state.info, key)
        return state.replace(obs=obs, privileged_obs=priv)

    def metric_names(self) -> list[str]:
        scales = self.cfg.reward.scales
        terms = [f"reward/{k}" for k in rewards.TERMS if getattr(scales, k) != 0.0]
        conds = SUCCESS_CONDITIONS + (STANCE_CONDITIONS if self.cfg.task == "stance" else ())
        return terms + ["reach_score", "reachable", "height_error", "mode", "rule_mode", "fell", "stance_dist",
                        "success", "success_end", "episode_end"] + [f"pass_{c}_end" for c in conds] + [
                        "late_push_end", "success_late_push_end", "height_err_end"]

    @highest_precision
    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One control step: latency, PD targets, pushes, ``n_substeps`` physics steps, obs, reward, done."""
        cfg, i = self.cfg, self.info
        info = state.info
        rng, k_push, k_arm, k_obs = jax.random.split(info.rng, 4)
        action = jnp.asarray(action, jnp.float32)
        if action.shape != (self.action_size,):
            raise ValueError(f"action must have shape ({self.action_size},), got {action.shape}")
        action = jnp.concatenate([jnp.clip(action[:12], -1.0, 1.0), action[12:13]])
        buf = jnp.concatenate([action[None], info.action_buffer[:-1]], 0)
        applied = buf[jnp.clip(info.dr.latency, 0, buf.shape[0] - 1)]
        mode = (applied[12] > cfg.action.switch_threshold).astype(jnp.int32)
        rate = self.dt / cfg.action.mode_transition_time
        blend = info.blend + jnp.clip(mode.astype(jnp.float32) - info.blend, -rate, rate)
        t_nom, _, h_nom = self._nominal(blend)
        leg_t = jnp.clip(t_nom + cfg.action.residual_scale * applied[:12], i.leg_range[:, 0], i.leg_range[:, 1])
        arm_plan = tasks.arm_advance(k_arm, info.arm, info.step, cfg, i)
        ctrl = jnp.concatenate([leg_t, tasks.arm_target(arm_plan, info.step), jnp.zeros(2)])

        model = self.physics.randomized(info.dr)
        phys = state.physics
        quiet = int(round(cfg.randomization.push_quiet_end / cfg.physics.ctrl_dt))
        push = (info.step > 0) & (info.step % info.dr.push_interval == 0) & (info.step < cfg.episode_length - quiet)
        ang = jax.random.uniform(k_push, (), jnp.float32, 0.0, 2 * jnp.pi)
        kick = jnp.where(push, info.dr.push_velocity, 0.0) * jnp.stack([jnp.cos(ang), jnp.sin(ang)])
        phys = self.physics.set_qvel(phys, phys.qvel.at[0:2].add(kick))
        phys = self.physics.step(model, phys, ctrl, self.n_substeps)
        ro = self.physics.readout(phys)
        bad = ~(jnp.all(jnp.isfinite(ro.qpos)) & jnp.all(jnp.isfinite(ro.qvel)))
        ro = jax.tree.map(lambda x: jnp.where(bad, jnp.zeros_like(x), x), ro)

        step = info.step + 1
        new_info = info.replace(rng=rng, step=step, mode=mode, blend=blend, arm=arm_plan, last_action=action,
                                action_buffer=buf, prev_foot_pos=ro.foot_pos, pushed=push.astype(jnp.float32),
                                nan=bad.astype(jnp.float32))
        obs, priv, aux = self._observe(ro, new_info, k_obs)
        base_h = aux["pos"][2]
        tilt_cos = -aux["gravity"][2]
        fell = (tilt_cos < jnp.cos(cfg.termination.max_tilt)) | (base_h < cfg.termination.min_base_height) | bad
        truncated = (step >= cfg.episode_length) & ~fell
        reach = stance_mod.reachability(aux["target"], aux["pos"], aux["quat"], min_reach=0.10,
                                        softness=cfg.reward.reach_softness)
        rule = self._rule_mode(aux["target"])
        ctx = rewards.RewardContext(
            reach_margin=reach.margin, base_height=base_h, mode_height=h_nom, mode=mode, rule_mode=rule,
            stance_err=aux["stance_err"], drift=aux["pos"][:2] - info.start_xy, gravity=aux["gravity"],
            lin_vel=ro.qvel[0:3], ang_vel=aux["gyro"], torque=ro.joint_torque, joint_vel=ro.qvel[6:18],
            joint_pos=ro.qpos[7:19], soft_lo=self._soft[0], soft_hi=self._soft[1], action=action,
            last_action=info.last_action, foot_contact=aux["contact"],
            foot_vel=(ro.foot_pos - info.prev_foot_pos) / self.dt,
            switched=(mode != info.mode).astype(jnp.float32), fell=fell.astype(jnp.float32),
            switch_logit=action[12] - cfg.action.switch_threshold, target_height=aux["target"][2],
            crouch_below=jnp.float32(cfg.crouch_below))
        reward, parts = rewards.total(ctx, cfg.reward, self.dt)
        sc = cfg.success
        conds = {"reachable": reach.reachable,
                 "mode": (mode == rule) & (jnp.abs(blend - mode.astype(jnp.float32)) < 1e-3),
                 "height": jnp.abs(base_h - h_nom) < sc.height_tol,
                 "still": jnp.linalg.norm(ro.qvel[0:3]) < sc.speed_tol}
        if cfg.task == "stance":
            conds["stance_pos"] = jnp.linalg.norm(aux["stance_err"][:2]) < sc.stance_pos_tol
            conds["stance_yaw"] = jnp.abs(aux["stance_err"][2]) < sc.stance_yaw_tol
        ok = ~fell
        for c in conds.values():
            ok = ok & c
        metrics = dict(parts)
        # pass_<condition>_end: that success condition holds at a time-out step; over
        # episode_end, the fraction of ended episodes passing it (which condition fails).
        metrics.update({f"pass_{k}_end": (c & truncated).astype(jnp.float32) for k, c in conds.items()})
        # Diagnostics at the time-out: late_push_end, a push in the last LATE_PUSH_S (the last push is
        # the last multiple of the push period before the quiet end); the signed height error.
        cap = jnp.minimum(info.step, cfg.episode_length - quiet - 1)
        last = cap - cap % info.dr.push_interval
        late = truncated & (last > 0) & (info.step - last < int(round(LATE_PUSH_S / cfg.physics.ctrl_dt)))
        metrics.update({"late_push_end": late.astype(jnp.float32),
                        "success_late_push_end": (late & ok).astype(jnp.float32),
                        "height_err_end": jnp.where(truncated, base_h - h_nom, 0.0)})
        metrics.update({
            "reach_score": reach.score, "reachable": reach.reachable.astype(jnp.float32),
            "height_error": jnp.abs(base_h - h_nom), "mode": mode.astype(jnp.float32),
            "rule_mode": rule.astype(jnp.float32), "fell": fell.astype(jnp.float32),
            "stance_dist": jnp.linalg.norm(aux["stance_err"][:2]),
            # success: the conditions hold this step; success_end / episode_end: at the last step of
            # an episode (time-out; a fall ends the episode unsuccessfully). Their batch-mean ratio is
            # the fraction of episodes that end in success.
            "success": ok.astype(jnp.float32), "success_end": (ok & truncated).astype(jnp.float32),
            "episode_end": (fell | truncated).astype(jnp.float32),
        })
        new_info = new_info.replace(truncated=truncated.astype(jnp.float32))
        done = (fell | truncated).astype(jnp.float32)
        return EnvState(physics=phys, obs=jnp.where(bad, 0.0, obs), privileged_obs=jnp.where(bad, 0.0, priv),
                        reward=jnp.where(bad, 0.0, reward), done=done, metrics=metrics, info=new_info)

    def step_autoreset(self, state: EnvState, action: jax.Array) -> EnvState:
        """``step``, then envs that are done start a new episode (their reward/done are kept).

        The returned state's ``obs`` is the new episode's first observation where done.
        """
        nxt = self.step(state, action)
        key = jax.random.fold_in(nxt.info.rng, 7)
        fresh = self.reset(key)
        pick = lambda a, b: jnp.where(nxt.done > 0, a, b)  # noqa: E731
        physics = jax.tree.map(pick, fresh.physics, nxt.physics)
        info = jax.tree.map(pick, fresh.info, nxt.info)
        info = info.replace(truncated=nxt.info.truncated, nan=nxt.info.nan)
        return nxt.replace(physics=physics, info=info, obs=pick(fresh.obs, nxt.obs),
                           privileged_obs=pick(fresh.privileged_obs, nxt.privileged_obs))
