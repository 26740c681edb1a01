"""Evaluation of a posture policy against the paper's height-shift settings and two baselines.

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

import csv
import dataclasses
import functools
import json
import math
import os
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.posture import outcomes as O, tasks
from jaxemg.precision import highest_precision
from jaxemg.stats import rate
from jaxemg.robot.stance import CROUCH, STAND
from jaxemg.robot.transforms import rot_z, yaw_of_quat

METHODS: tuple[str, ...] = ("policy", "rule_switch", "no_posture_control")
METHOD_LABELS = {"policy": "trained policy", "rule_switch": "rule switch",
                 "no_posture_control": "no posture control (w/o Base-RL)"}
POLICY, RULE_SWITCH, NO_POSTURE_CONTROL = range(3)
MODE_NAMES = ("stand", "crouch")


class EvalError(RuntimeError):
    """A problem with the run directory, checkpoint or arguments; the message names it."""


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
    """One jitted function (or trainer) per (env, name), so repeated evaluations reuse their
    executables."""
    key = (id(env), name)
    hit = _JIT_CACHE.get(key)
    if hit is None or hit[0] is not env:
        hit = _JIT_CACHE[key] = (env, make())
    return hit[1]


@functools.lru_cache(maxsize=8)
def env_for(env_cfg):
    """The ``PostureEnv`` of an env config, built once per process (the last 8 configs).

    The env's methods are pure functions of its config, so sharing one object changes no
    result; it lets a second evaluation of the same run and env config in one process (a
    notebook, the tests) reuse the compiled reset, target placement and rollout (they are
    cached per env object)."""
    from jaxemg.posture.env import PostureEnv

    return PostureEnv(env_cfg)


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
    rec = dict(fallen=fallen, reachable=m["reachable"] > 0, mode_ok=mode_ok,
               height_err=jnp.abs(ro.qpos[2] - heights[rule]), speed=jnp.linalg.norm(ro.qvel[0:3]),
               mode=nxt.info.mode)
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
    ``speed`` (|base linear velocity|, m/s), ``mode`` (commanded).

    A ``policy`` that is a ``jax.tree_util.Partial`` (as :func:`load_run` returns) runs through
    :func:`compiled_rollout`, compiled once per process; any other callable is traced into a
    new jitted function (its closed-over arrays are constants of that program).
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


# ---------------------------------------------------------------------------- reports
def _pct(r: dict) -> str:
    return f"{100 * r['rate']:.1f} [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}]"


def _num(x: float, fmt: str) -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def markdown_table(results: dict, ecfg: EvalConfig, key: str = "success") -> str:
    """Rows = methods, columns = settings; cells 'rate % [lo, hi]' (95% Wilson)."""
    names = [s.name for s in ecfg.settings]
    lines = ["| method | " + " | ".join(f"{n} cm" for n in names) + " |",
             "|---|" + "---|" * len(names)]
    for m in ecfg.methods:
        cells = []
        for n in names:
            c = results[m][n]
            if key in ("success", "fall", "reachable_end", "mode_ok_end", "reachable_pre_shift"):
                cells.append(_pct(c[key]))
            elif key == "height_error":
                cells.append(_num(100 * c["height_error_m"]["mean"], ".2f"))
            elif key == "settle_time":
                st = c["settle_time_s"]
                cells.append(f"{_num(st['median'], '.2f')} ({st['settled']}/{c['episodes']})")
            else:
                raise KeyError(key)
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_report(results: dict, ecfg: EvalConfig, header: dict) -> str:
    n = ecfg.episodes
    init = MODE_NAMES[ecfg.initial_mode]
    parts = [
        f"# Posture evaluation: {header.get('run_dir', '')} (checkpoint {header.get('checkpoint')})", "",
        f"{n} episodes per cell (same episodes for every method), seed {ecfg.seed}, initial mode {init}, "
        f"target {ecfg.object_height:.2f} m above the platform, {ecfg.target_ahead:.2f} m ahead and "
        f"{ecfg.target_lateral:.2f} m aside (+- {ecfg.target_jitter:.2f} m) of the start pose, shift at {ecfg.shift_time:g} s, judged "
        f"{ecfg.window:g} s after the shift; domain randomization "
        f"{'on' if header.get('randomization', True) else 'off'} (as configured).", "",
        "## Success rate, % [95% Wilson interval]", "",
        "Success: no fall; at the end of the window the target is reachable by the arm, the base is in the "
        f"rule's mode (crouch iff the target is below {header.get('crouch_below', 0.30):.2f} m above the floor) "
        f"with the switch finished, within {100 * ecfg.height_tol:g} cm of that mode's height and slower than "
        f"{ecfg.speed_tol:g} m/s (both averaged over the last {ecfg.settle_window:g} s).", "",
        markdown_table(results, ecfg, "success"), "",
        "## Fall rate, % [95% Wilson interval]", "", markdown_table(results, ecfg, "fall"), "",
        "## Target reachable at the end of the window, %", "", markdown_table(results, ecfg, "reachable_end"), "",
        "## Target reachable just before the shift (0 cm target), %", "",
        markdown_table(results, ecfg, "reachable_pre_shift"), "",
        "## Height error at the end of the window (vs the rule mode's height), cm, mean over non-fallen", "",
        markdown_table(results, ecfg, "height_error"), "",
        "## Settle time after the shift, s: median over settled episodes (settled / episodes)", "",
        markdown_table(results, ecfg, "settle_time"), "",
    ]
    return "\n".join(parts)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def plot_learning_curve(metrics_csv: str, path: str) -> bool:
    """Episode return and env/reachable vs env steps from a run's metrics.csv; False if absent."""
    if not os.path.exists(metrics_csv):
        return False
    with open(metrics_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return False

    def col(name):
        return np.array([float(r[name]) if r.get(name) not in (None, "") else np.nan for r in rows])

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = col("env_steps")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, name, label in ((axes[0], "episode_return", "episode return"),
                            (axes[1], "env/reachable", "target reachable (fraction of steps)")):
        y = col(name) if name in rows[0] else np.full(len(rows), np.nan)
        ok = np.isfinite(y)
        ax.plot(steps[ok], y[ok], lw=1.2)
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if "env/reachable" in rows[0]:
        axes[1].set_ylim(0, 1.02)
    fig.suptitle(os.path.basename(os.path.dirname(os.path.abspath(metrics_csv))))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_success(results: dict, ecfg: EvalConfig, path: str) -> None:
    """Grouped bars: success rate per setting and method, 95% Wilson error bars."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s.name for s in ecfg.settings]
    x = np.arange(len(names))
    w = 0.8 / len(ecfg.methods)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, m in enumerate(ecfg.methods):
        r = [results[m][n]["success"] for n in names]
        y = np.array([c["rate"] for c in r])
        err = np.array([[c["rate"] - c["lo"] for c in r], [c["hi"] - c["rate"] for c in r]])
        ax.bar(x + (i - (len(ecfg.methods) - 1) / 2) * w, y, w, yerr=err, capsize=3, label=METHOD_LABELS[m])
    ax.set_xticks(x, [f"{n} cm" for n in names])
    ax.set_ylim(0, 1.22)
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_ylabel("success rate")
    ax.set_title(f"{ecfg.episodes} episodes per bar, 95% Wilson intervals")
    ax.legend(fontsize=8, loc="upper center", ncol=len(ecfg.methods), frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------- run directories
def read_run(run_dir: str, checkpoint: int | None = None):
    """(saved TrainConfig, checkpoint step) of a run directory (default: the latest checkpoint).

    Raises :class:`EvalError` naming the path when it is no run directory, its config is
    unreadable, it has no checkpoints, or not the requested one.
    """
    from jaxemg import config as C
    from jaxemg.posture.train_config import TrainConfig
    from jaxemg.rl import checkpoint as ckpt

    if not os.path.isdir(run_dir):
        raise EvalError(f"run directory {run_dir!r} does not exist")
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise EvalError(f"{run_dir!r} is not a run directory (no config.json)")
    try:
        saved = C.load_json(TrainConfig, path)
    except (C.ConfigError, ValueError, KeyError) as e:
        raise EvalError(f"cannot read {path!r}: {e}") from e
    available = ckpt.steps(run_dir)
    if not available:
        raise EvalError(f"run {run_dir!r} has no checkpoints (nothing under {os.path.join(run_dir, 'checkpoints')})")
    if checkpoint is not None and checkpoint not in available:
        raise EvalError(f"run {run_dir!r} has no checkpoint {checkpoint}; available: {available}")
    return saved, available[-1] if checkpoint is None else checkpoint


def restore_policy(run_dir: str, saved, step: int, env=None):
    """(trainer, TrainState whose actor_params and obs_stats are the checkpoint's (the other
    fields are shape placeholders), meta) for the saved config; ``env`` defaults to
    ``PostureEnv(saved.env)`` (:func:`env_for`). Only the policy and its normalizer are read, so
    a checkpoint stays usable when other parts of the state change between code versions. The
    trainer is built once per (env, PPO config) in a process (its functions are pure)."""
    from jaxemg.rl import checkpoint as ckpt
    from jaxemg.rl.ppo import make_train

    env = env if env is not None else env_for(saved.env)

    def setup():
        trainer = make_train(env, saved.ppo)
        return trainer, jax.eval_shape(trainer.init, jax.random.PRNGKey(0))

    # One trainer (and state structure) per (env, PPO config): load_run's policy is a function
    # of the trainer, so the same trainer lets a second evaluation reuse the compiled rollout.
    trainer, like = _jitted(env, f"trainer:{saved.ppo!r}", setup)
    try:
        fields, meta = ckpt.restore_fields(run_dir, like, ("actor_params", "obs_stats"), step)
    except (ValueError, FileNotFoundError) as e:
        raise EvalError(str(e)) from e
    return trainer, like.replace(**fields), meta


def load_run(run_dir: str, checkpoint: int | None = None, overrides: Sequence[str] = ()):
    """(saved TrainConfig, eval TrainConfig, eval env, deterministic policy fn, checkpoint step, meta).

    ``overrides`` (``env.*`` keys) change the evaluation env only; the checkpoint is restored
    with the saved config. Raises :class:`EvalError` naming the problem. The policy,
    ``policy(obs (58,)) -> action (13,)``, is a ``jax.tree_util.Partial`` holding the
    checkpoint's actor parameters and normalizer (the trainer's deterministic ``policy_fn``), so
    evaluations of any checkpoint of the run with the same env config share one compiled rollout
    (:func:`compiled_rollout`). (As program inputs rather than folded constants, the parameters
    can give actions that differ in the last float32 bit from a closure over them.)
    """
    from jaxemg import config as C

    saved, step = read_run(run_dir, checkpoint)
    bad = [o for o in overrides if not o.strip().startswith("env.")]
    if bad:
        raise EvalError(f"--set {bad[0]!r}: evaluate.py only overrides the env (keys env.*)")
    try:
        cfg = C.apply_overrides(saved, list(overrides))
    except C.ConfigError as e:
        raise EvalError(f"bad --set: {e}") from e
    env = env_for(cfg.env)
    trainer, state, meta = restore_policy(run_dir, saved, step, env if cfg.env == saved.env else None)
    policy = jax.tree_util.Partial(_DeterministicPolicy(trainer), state.actor_params, state.obs_stats)
    return saved, cfg, env, policy, step, meta


class _DeterministicPolicy:
    """``fn(actor_params, obs_stats, obs) -> action``: ``trainer.policy_fn(state,
    deterministic=True)`` with the parameters as arguments. Equal (and hashing alike) for the
    same trainer object, so a ``Partial`` of it is one cache key of :func:`compiled_rollout`."""

    __slots__ = ("trainer",)

    def __init__(self, trainer):
        self.trainer = trainer

    def __call__(self, actor_params, obs_stats, obs):
        params = _PolicyParams(actor_params=actor_params, obs_stats=obs_stats)
        return self.trainer.policy_fn(params, deterministic=True)(obs)

    def __eq__(self, other):
        return isinstance(other, _DeterministicPolicy) and other.trainer is self.trainer

    def __hash__(self):
        return hash(id(self.trainer))


@dataclasses.dataclass(frozen=True)
class _PolicyParams:
    """The two TrainState fields that ``Trainer.policy_fn`` reads."""

    actor_params: Any
    obs_stats: Any


def config_summary(cfg) -> dict:
    e = cfg.env
    return {"task": e.task, "backend": e.physics.backend, "episode_length": e.episode_length,
            "ctrl_dt": e.physics.ctrl_dt, "randomization": e.randomization.enabled,
            "push_velocity": list(e.randomization.push_velocity), "max_latency": e.randomization.max_latency,
            "arm_motion": e.arm_motion.enabled, "crouch_below": e.crouch_below,
            "residual_scale": e.action.residual_scale, "mode_transition_time": e.action.mode_transition_time,
            "actor_hidden": list(cfg.ppo.actor_hidden), "num_envs": cfg.ppo.num_envs,
            "num_iterations": cfg.ppo.num_iterations}


def run_evaluation(run_dir: str, ecfg: EvalConfig, checkpoint: int | None = None, out_dir: str | None = None,
                   overrides: Sequence[str] = (), command: Sequence[str] = ()) -> dict:
    """Loads a run, evaluates it, writes OUT/eval.json, eval.md, learning_curve.png, success.png.

    Returns the eval.json content (with ``markdown`` holding eval.md's text).
    """
    ecfg.validate()
    saved, cfg, env, policy, step, meta = load_run(run_dir, checkpoint, overrides)
    results, _ = evaluate(env, policy, ecfg)
    out_dir = out_dir or os.path.join(run_dir, "eval")
    os.makedirs(out_dir, exist_ok=True)
    header = {"run_dir": run_dir, "checkpoint": step, "randomization": cfg.env.randomization.enabled,
              "crouch_below": cfg.env.crouch_below}
    md = markdown_report(results, ecfg, header)
    curve = plot_learning_curve(os.path.join(run_dir, "metrics.csv"), os.path.join(out_dir, "learning_curve.png"))
    plot_success(results, ecfg, os.path.join(out_dir, "success.png"))
    shift, total = ecfg.steps(env.dt)
    blob = {
        "command": list(command), "run_dir": os.path.abspath(run_dir), "checkpoint": step,
        "checkpoint_env_steps": meta.get("env_steps"), "overrides": list(overrides),
        "config": config_summary(cfg),
        "protocol": {
            "episodes": ecfg.episodes, "seed": ecfg.seed, "shift_time_s": ecfg.shift_time,
            "window_s": ecfg.window, "shift_step": shift, "rollout_steps": total,
            "object_height_m": ecfg.object_height, "initial_mode": MODE_NAMES[ecfg.initial_mode],
            "height_tol_m": ecfg.height_tol, "speed_tol_mps": ecfg.speed_tol, "settle_window_s": ecfg.settle_window,
            "target_ahead_m": ecfg.target_ahead, "target_lateral_m": ecfg.target_lateral,
            "target_jitter_m": ecfg.target_jitter,
            "mode_heights_m": [float(h) for h in env.info.heights],
            "success": ("no fall at any step; at the last step of the window: target reachable "
                        "(0.10 m < |target - shoulder| < arm reach), commanded mode = rule mode "
                        "(crouch iff target z < crouch_below) with the blend finished, |base z - mode height| < "
                        "height_tol and |base linear velocity| < speed_tol, both as means over the last "
                        "settle_window (not reaching back before the shift)"),
            "settle_time": "first time after the shift from which the success conditions hold to the end; "
                           "null if they do not hold at the end",
            "intervals": "95% Wilson score",
        },
        "settings": [dataclasses.asdict(s) for s in ecfg.settings],
        "methods": {m: METHOD_LABELS[m] for m in ecfg.methods},
        "results": results,
        "files": {"markdown": "eval.md", "success_plot": "success.png",
                  "learning_curve": "learning_curve.png" if curve else None},
    }
    blob = _jsonable(blob)
    with open(os.path.join(out_dir, "eval.json"), "w") as f:
        json.dump(blob, f, indent=1, allow_nan=False)
    with open(os.path.join(out_dir, "eval.md"), "w") as f:
        f.write(md)
    blob["markdown"] = md
    blob["out_dir"] = out_dir
    return blob
