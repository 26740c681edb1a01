"""Evaluation of a posture policy against the paper's height-shift settings and two baselines.

This module holds the protocol, its episodes, the batched rollout and the per-episode numbers;
the policy of a run directory comes from :mod:`jaxemg.posture.policy_loading`, the reports
(eval.json, eval.md, plots) from :mod:`jaxemg.posture.eval_report`.

Protocol (``python evaluate.py RUN_DIR``; every number is a field of :class:`EvalConfig`):

* **Settings** (the paper's table): the target object starts on the floor (platform 0 cm) and
  at ``shift_time`` = 1.0 s moves onto a platform of 30, 60 or 75 cm ("0->30", "0->60",
  "0->75"). The object centre is ``object_height`` = 0.05 m above the platform top, so the
  target is at 0.05 m before the shift and at 0.35 / 0.65 / 0.80 m after it (world z =
  footprint z = height above the floor). The target xy is the paper's stance offset from the
  start pose, ``target_ahead`` = d_x = 0.35 m ahead and ``target_lateral`` = d_y = 0.20 m to a
  random side, each +- ``target_jitter`` = 0.02 m (the robot has walked to its stance and then
  the target moves up). The rollout lasts ``shift_time + window`` (1 s + 4 s) and is judged at
  the end of the window.
* **Episodes**: ``episodes`` fixed-seed episodes per setting. Episode ``i`` is the ``i``-th
  env reset (keys from ``seed``) whose sampled initial mode is ``initial_mode`` (crouch by
  default: the rule's mode for the 0-cm target; the env draws stand/crouch 50/50 and the other resets are skipped, so the episodes
  are exactly the env's reset distribution conditioned on the initial mode). Its domain
  randomization (robot parameters, payload, latency, initial pose noise, pushes, observation
  noise) and in-episode randomness (push times/directions, scripted arm moves) are what the
  run's env config draws (``--set env.randomization.enabled=false`` evaluates the nominal
  robot). Only ``info.target`` (and, for a ``stance``-task run, the stance goal, set to the
  start pose) is overwritten, and the first observation recomputed. The same episodes, with
  the same target xy, run for every setting and every method (paired comparison).
* **Methods**, batched in one vmapped, jitted ``lax.scan`` rollout:
  ``policy`` (the trained actor, deterministic: mean residuals, switch = crouch iff the
  switch logit > 0); ``rule_switch`` (zero residuals, switch = crouch iff the current target
  is below ``env.crouch_below`` = 0.30 m above the floor, read from the env's target plan);
  ``no_posture_control`` (zero residuals, the initial mode kept: the paper's w/o Base-RL).
  All act through the env (latency, PD servos, clipping) like the policy.

Per episode, at control step k after the shift, the **success conditions** are:
  no fall so far (tilt > 0.8 rad, base below 0.10 m or non-finite physics, at any step of the
  episode, the 0-cm phase included); the target reachable by the arm (the env's analytic shell
  ``0.10 m < |target - shoulder| < 0.51 m``, metric ``reachable``); the commanded mode equal to
  the rule's mode for the current target with the stand/crouch blend finished; the base height
  within ``height_tol`` = 2 cm of that mode's kinematic height (stand 0.335 m, crouch 0.178 m);
  the base linear speed below ``speed_tol`` = 0.15 m/s; height error and speed are means over
  the trailing ``settle_window`` = 0.5 s, not reaching back before the shift (a push in the
  last instant is no failure, a sagging or still-moving base is).
**Success** = all conditions hold at the last step of the window (4 s after the shift).
**Settle time** = time after the shift from which they hold at every step to the end of the
window (0 if they already hold when the shift happens; NaN if they do not hold at the end).
**Height error** = |base height - rule mode's height| at the end of the window (episodes that
did not fall). **Fall rate** = episodes with a fall at any step. Rates carry 95% Wilson
score intervals (:func:`jaxemg.stats.wilson`).

Geometry of these settings (level base, shoulder at +0.182 m above the base origin and 0.02 m
ahead, reach 0.51 m; r = horizontal target distance from the shoulder, 0.36-0.41 m at the
stance offset): the 0.05 m target is out of reach from stand (shoulder at 0.517 m) and within
reach from crouch (shoulder at 0.36 m) when r < 0.40 m; the 0.35 and 0.65 m targets are within
reach from stand; the 0.80 m target from stand only for r < 0.42 m (a thin margin: a base that
sags under payload loses it), from crouch never. Every post-shift target is at or above 0.30 m,
so the rule says stand after the shift in all three settings: from the default crouch start
no posture control stays crouched, off the rule's mode (the paper's w/o Base-RL: 0 %), while
the rule switch stands up (0.6 s blend). ``--initial-mode stand`` starts standing instead (the
rule switch then crouches for the 0-cm phase). With the domain randomization of the CPU config
(100 episodes, seed 0) the rule switch scores 99 / 99 / 91 % and no posture control 0 / 0 / 0 %;
tests/test_evaluate.py checks the baselines episode by episode against this geometry on the
nominal robot (with a wider target box so that both sides of the reach boundary occur).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.posture import outcomes as O, tasks
from jaxemg.posture.policy_loading import RunError
from jaxemg.precision import highest_precision
from jaxemg.stats import rate
from jaxemg.robot.stance import CROUCH, STAND
from jaxemg.robot.transforms import rot_z, yaw_of_quat

METHODS: tuple[str, ...] = ("policy", "rule_switch", "no_posture_control")
METHOD_LABELS = {"policy": "trained policy", "rule_switch": "rule switch",
                 "no_posture_control": "no posture control (w/o Base-RL)"}
POLICY, RULE_SWITCH, NO_POSTURE_CONTROL = range(3)
MODE_NAMES = ("stand", "crouch")


class EvalError(RunError):
    """A problem with the evaluation's arguments; the message names it. (Problems with the run
    directory or its checkpoints are its base class, :class:`RunError`.)"""


@dataclasses.dataclass(frozen=True)
class Setting:
    """One height shift: platform height before and after the shift, m."""

    name: str
    platform0: float
    platform1: float


SETTINGS: tuple[Setting, ...] = (Setting("0->30", 0.0, 0.30), Setting("0->60", 0.0, 0.60),
                                 Setting("0->75", 0.0, 0.75))


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The evaluation protocol (module docstring)."""

    episodes: int = 100
    """Episodes per setting (the same ones for every method)."""
    seed: int = 0
    """Seed of the episodes (resets, randomization, target xy)."""
    shift_time: float = 1.0
    """When the target moves from platform0 to platform1, s after reset."""
    window: float = 4.0
    """Evaluation window (time budget) after the shift, s; judged at its end."""
    object_height: float = 0.05
    """Object centre above the platform top, m."""
    initial_mode: int = CROUCH
    """Mode at reset (0 stand, 1 crouch). Crouch: the robot has prepared for the 0-cm target,
    which the paper's rule (z_obj < 0.30 m) says is a crouch."""
    target_ahead: float = 0.35
    """Target x ahead of the start pose (footprint frame), m: the paper's stance offset d_x (the
    robot stands where the stance rule put it for the target)."""
    target_lateral: float = 0.20
    """|target y| (random side), m: the paper's stance offset d_y."""
    target_jitter: float = 0.02
    """Uniform half-width added to the target x and |y|, m (the base's stance tracking error)."""
    height_tol: float = 0.02
    """Settled: base height within this of the rule mode's height (mean over ``settle_window``), m."""
    speed_tol: float = 0.15
    """Settled: base linear speed below this (mean over ``settle_window``), m/s. Under the default
    randomization a standing base sways at a few cm/s (payload arm moves) and pushes kick it by up
    to 0.4 m/s; 0.15 accepts the sway and rejects a base still moving from a switch."""
    settle_window: float = 0.5
    """Height error and speed are averaged over this trailing window, s, so that a push in the
    last instant before the judgement (which the base recovers from in ~0.3 s) is not a failure
    while a sagging or still-moving base is."""
    settings: tuple[Setting, ...] = SETTINGS
    methods: tuple[str, ...] = METHODS

    def validate(self) -> None:
        if self.episodes < 1:
            raise EvalError(f"--episodes must be >= 1, got {self.episodes}")
        if self.shift_time < 0 or self.window <= 0:
            raise EvalError(f"shift_time ({self.shift_time}) must be >= 0 and window ({self.window}) > 0")
        if self.target_jitter < 0 or self.target_ahead <= 0:
            raise EvalError(f"target_ahead ({self.target_ahead}) must be > 0 and target_jitter "
                            f"({self.target_jitter}) >= 0")
        if self.initial_mode not in (STAND, CROUCH):
            raise EvalError(f"initial_mode must be {STAND} (stand) or {CROUCH} (crouch)")
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise EvalError(f"unknown methods {bad}; known: {list(METHODS)}")

    def steps(self, ctrl_dt: float) -> tuple[int, int]:
        """(shift step, total control steps of a rollout)."""
        shift = int(round(self.shift_time / ctrl_dt))
        return shift, shift + int(round(self.window / ctrl_dt))


# ---------------------------------------------------------------------------- episodes
_JIT_CACHE: dict[tuple[int, str], tuple[Any, Any]] = {}


def _jitted(env, name: str, make: Callable[[], Any]) -> Any:
    """One jitted function per (env, name), so repeated evaluations reuse their executables."""
    key = (id(env), name)
    hit = _JIT_CACHE.get(key)
    if hit is None or hit[0] is not env:
        hit = _JIT_CACHE[key] = (env, make())
    return hit[1]


def _concat(trees):
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=0), *trees)


def _take(tree, idx):
    """Rows ``idx`` of every leaf, gathered on the host (eager device gathers would compile one
    small program per leaf shape)."""
    idx = np.asarray(idx)
    return jax.tree.map(lambda x: np.asarray(x)[idx], jax.device_get(tree))


def initial_states(env, episodes: int, seed: int, initial_mode: int = STAND, max_rounds: int = 64):
    """The first ``episodes`` env resets (keys from ``seed``) whose initial mode is ``initial_mode``;
    a batched EnvState (episodes, ...)."""
    reset = _jitted(env, "reset", lambda: jax.jit(jax.vmap(env.reset)))
    chunk = 2 * episodes + 16
    root = jax.random.PRNGKey(seed)
    got, count = [], 0
    for r in range(max_rounds):
        states = reset(jax.random.split(jax.random.fold_in(root, r), chunk))
        idx = np.nonzero(np.asarray(states.info.mode) == initial_mode)[0][: episodes - count]
        if idx.size:
            got.append(_take(states, idx))
            count += idx.size
        if count == episodes:
            return _concat(got) if len(got) > 1 else got[0]
    raise EvalError(f"found only {count} of {episodes} resets with initial mode {MODE_NAMES[initial_mode]} "
                    f"in {max_rounds * chunk} resets")


def target_offset(key: jax.Array, ecfg: EvalConfig) -> jax.Array:
    """(2,) target xy in the start pose's footprint frame, m: (d_x, +-d_y) plus uniform jitter."""
    k_side, k_jit = jax.random.split(key)
    side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0)
    jit = jax.random.uniform(k_jit, (2,), jnp.float32, -ecfg.target_jitter, ecfg.target_jitter)
    return jnp.stack([ecfg.target_ahead + jit[0], side * (ecfg.target_lateral + jit[1])])


@highest_precision
def place_target(env, state, platform0, platform1, ecfg: EvalConfig, shift_step: int):
    """One env's reset state with the target plan of a height-shift setting (pure, vmappable).

    The target xy is :func:`target_offset` from the start pose (drawn from the episode's own
    key, so identical across settings and methods); the stance goal is the start pose (the
    robot is already at its stance). Everything else of the reset is kept; the first
    observation is recomputed for the new target.
    """
    info = state.info
    f32 = jnp.float32
    yaw = yaw_of_quat(env.physics.readout(state.physics).qpos[3:7])
    rel = target_offset(jax.random.fold_in(info.rng, 0x7A), ecfg)
    xy = info.start_xy + rot_z(yaw) @ rel
    goal = jnp.concatenate([info.start_xy, yaw[None]]).astype(info.stance_goal.dtype)
    p0, p1 = jnp.asarray(platform0, f32), jnp.asarray(platform1, f32)
    h = ecfg.object_height
    target = tasks.TargetPlan(xy=xy, z0=p0 + h, z1=p1 + h, platform0=p0,
                              platform1=p1, shift_step=jnp.asarray(shift_step, jnp.int32))
    target = jax.tree.map(lambda new, old: new.astype(old.dtype), target, info.target)
    info = info.replace(target=target, stance_goal=goal)
    return env.observe(state.replace(info=info), jax.random.fold_in(info.rng, 0x0B))


def episode_batch(env, ecfg: EvalConfig):
    """All rollouts of an evaluation as one batch, ordered (method, setting, episode).

    Returns (states (B, ...), method ids (B,), setting ids (B,), episode ids (B,)),
    B = len(methods) * len(settings) * episodes.
    """
    ecfg.validate()
    base = initial_states(env, ecfg.episodes, ecfg.seed, ecfg.initial_mode)
    shift, _ = ecfg.steps(env.dt)
    S, N = len(ecfg.settings), ecfg.episodes
    p0 = np.repeat([s.platform0 for s in ecfg.settings], N).astype(np.float32)
    p1 = np.repeat([s.platform1 for s in ecfg.settings], N).astype(np.float32)
    tiled = _take(base, np.tile(np.arange(N), S))
    # place_target reads only these fields of ecfg: configs that share them share the program
    placement = (ecfg.target_ahead, ecfg.target_lateral, ecfg.target_jitter, ecfg.object_height)
    place = _jitted(env, f"place:{placement}:{shift}", lambda: jax.jit(jax.vmap(
        lambda s, a, b: place_target(env, s, a, b, ecfg, shift))))
    per_setting = place(tiled, jnp.asarray(p0), jnp.asarray(p1))
    M = len(ecfg.methods)
    states = _take(per_setting, np.tile(np.arange(S * N), M))
    methods = np.repeat([METHODS.index(m) for m in ecfg.methods], S * N).astype(np.int32)
    settings = np.tile(np.repeat(np.arange(S), N), M).astype(np.int32)
    episodes = np.tile(np.arange(N), M * S).astype(np.int32)
    return states, methods, settings, episodes


# ---------------------------------------------------------------------------- rollout
def baseline_action(env, state, method, initial_mode):
    """(13,) zero residuals with the rule's switch (RULE_SWITCH) or the initial mode's (otherwise)."""
    target = state.info.target.position(state.info.step)
    rule = target[2] < env.cfg.crouch_below  # the env's rule_mode (footprint z = world z)
    crouch = jnp.where(method == RULE_SWITCH, rule, initial_mode == CROUCH)
    return jnp.zeros(13, jnp.float32).at[12].set(jnp.where(crouch, 1.0, -1.0))


def step_and_record(env, state, fallen, action):
    """One ``env.step`` and its record (:mod:`jaxemg.posture.outcomes` fields); pure, one env.

    Returns (next state, fallen so far, record dict)."""
    heights = jnp.asarray(env.info.heights, jnp.float32)
    nxt = env.step(state, action)
    ro = env.physics.readout(nxt.physics)
    m = nxt.metrics
    fallen = fallen | (m["fell"] > 0)
    rule = m["rule_mode"].astype(jnp.int32)
    mode_ok = (nxt.info.mode == rule) & (jnp.abs(nxt.info.blend - rule.astype(jnp.float32)) < 1e-3)
    side = jnp.where(rule == 1, 1.0, -1.0)
    rec = dict(fallen=fallen, reachable=m["reachable"] > 0, mode_ok=mode_ok,
               height_err=jnp.abs(ro.qpos[2] - heights[rule]), speed=jnp.linalg.norm(ro.qvel[0:3]),
               mode=nxt.info.mode, switch_margin=side * (action[12] - env.cfg.action.switch_threshold))
    return nxt, fallen, rec


def _rollout(env, n_steps: int, policy, states, methods):
    def one(state, fallen, method, initial_mode):
        a_pol = jnp.asarray(policy(state.obs), jnp.float32)
        action = jnp.where(method == POLICY, a_pol, baseline_action(env, state, method, initial_mode))
        return step_and_record(env, state, fallen, action)

    initial_mode = states.info.mode

    def body(carry, _):
        s, fallen = carry
        s, fallen, rec = jax.vmap(one)(s, fallen, methods, initial_mode)
        return (s, fallen), rec

    fallen0 = jnp.zeros(methods.shape, bool)
    _, recs = jax.lax.scan(body, (states, fallen0), None, length=n_steps)
    return recs


def compiled_rollout(env, n_steps: int) -> Callable:
    """The jitted ``rollout(policy, states, methods) -> records`` of :func:`make_rollout` for a
    ``jax.tree_util.Partial`` policy, one per (env object, n_steps) in a process.

    The policy is an argument: its arrays (e.g. the checkpoint's parameters) are inputs of the
    compiled program, its function is part of the cache key (jit's pytree structure), so every
    evaluation with the same env, rollout length, policy function and batch shape reuses one
    executable (``_cache_size()`` counts them)."""
    return _jitted(env, f"rollout:{int(n_steps)}",
                   lambda: jax.jit(functools.partial(_rollout, env, int(n_steps))))


def make_rollout(env, policy: Callable[[jax.Array], jax.Array], n_steps: int, ecfg: EvalConfig) -> Callable:
    """Jitted ``rollout(states (B, ...), methods (B,)) -> records {name: (n_steps, B)}``.

    Record ``t`` describes the state after ``t + 1`` control steps: ``fallen`` (a fall at any step so far), ``reachable``, ``mode_ok`` (commanded
    mode = rule mode, blend finished), ``height_err`` (|base z - rule mode height|, m),
    ``speed`` (|base linear velocity|, m/s), ``mode`` (commanded), ``switch_margin`` (the step's switch
    action minus the threshold, signed so that > 0 is the rule's side for the target after the step;
    a deterministic policy commands +-1, so its sign is what carries information).

    A ``policy`` that is a ``jax.tree_util.Partial`` (as
    :func:`jaxemg.posture.policy_loading.load_run` returns) runs through :func:`compiled_rollout`,
    compiled once per process; any other callable is traced into a new jitted function (its
    closed-over arrays are constants of that program).
    """
    if isinstance(policy, jax.tree_util.Partial):
        return functools.partial(compiled_rollout(env, n_steps), policy)
    return jax.jit(functools.partial(_rollout, env, n_steps, policy))


# ---------------------------------------------------------------------------- metrics
def step_ok(r: dict, ecfg: EvalConfig, ctrl_dt: float, start: int = 0) -> np.ndarray:
    """:func:`jaxemg.posture.outcomes.step_ok` with the tolerances of ``ecfg``."""
    return O.step_ok(r, ecfg.height_tol, ecfg.speed_tol, O.window_steps(ecfg.settle_window, ctrl_dt), start)


def episode_outcomes(recs: dict, shift_step: int, ctrl_dt: float, ecfg: EvalConfig) -> dict[str, np.ndarray]:
    """Per-episode outcomes (B,) from rollout records (T, B) (:mod:`jaxemg.posture.outcomes`)."""
    return O.episode_outcomes(recs, shift_step, ctrl_dt, ecfg.height_tol, ecfg.speed_tol, ecfg.settle_window)


def _nanstat(x: np.ndarray, fn) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else float("nan")


def summarize(out: dict[str, np.ndarray], methods: np.ndarray, settings: np.ndarray, ecfg: EvalConfig) -> dict:
    """{method: {setting name: numbers}} (rates with Wilson intervals)."""
    res: dict[str, dict[str, Any]] = {}
    for m in ecfg.methods:
        res[m] = {}
        for si, s in enumerate(ecfg.settings):
            sel = (methods == METHODS.index(m)) & (settings == si)
            o = {k: v[sel] for k, v in out.items()}
            res[m][s.name] = {
                "episodes": int(sel.sum()),
                "success": rate(o["success"]),
                "fall": rate(o["fell"]),
                "height_error_m": {"mean": _nanstat(o["height_error"], np.mean),
                                   "median": _nanstat(o["height_error"], np.median)},
                "settle_time_s": {"mean": _nanstat(o["settle_time"], np.mean),
                                  "median": _nanstat(o["settle_time"], np.median),
                                  "settled": int(np.isfinite(o["settle_time"]).sum())},
                "reachable_end": rate(o["reachable_end"]),
                "mode_ok_end": rate(o["mode_ok_end"]),
                "reachable_pre_shift": rate(o["reachable_pre_shift"]),
                "crouch_pre_shift": rate(o["mode_pre_shift"] == CROUCH),
                "switch_first_right": rate(o["switch_margin_first"] > 0),
                "per_episode": {"success": o["success"].astype(int).tolist(),
                                "settle_time_s": [None if not np.isfinite(t) else round(float(t), 4)
                                                  for t in o["settle_time"]]},
            }
    return res


def evaluate(env, policy: Callable, ecfg: EvalConfig) -> tuple[dict, dict]:
    """Runs every method on every setting; returns (summary, per-episode outcomes (B,)).

    ``policy(obs (58,)) -> action (13,)`` (only used by the ``policy`` method). The outcomes
    also carry ``method``, ``setting`` (ids), ``target_xy`` (B, 2) and ``start_pose`` (B, 3:
    x, y, yaw) of every rollout.
    """
    ecfg.validate()
    shift, total = ecfg.steps(env.dt)
    states, methods, settings, _ = episode_batch(env, ecfg)
    rollout = make_rollout(env, policy, total, ecfg)
    recs = rollout(states, jnp.asarray(methods))
    out = episode_outcomes(jax.device_get(recs), shift, env.dt, ecfg)
    out["method"], out["setting"] = methods, settings
    out["target_xy"] = np.asarray(states.info.target.xy)
    out["start_pose"] = np.concatenate([np.asarray(states.info.start_xy),
                                        np.asarray(yaw_of_quat(jnp.asarray(states.physics.qpos[:, 3:7])))[:, None]], 1)
    return summarize(out, methods, settings, ecfg), out
