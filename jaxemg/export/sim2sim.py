"""Sim-to-sim check: the exported policy in plain C MuJoCo on the height-shift protocol.

  python -m jaxemg.export.sim2sim EXPORT_DIR [--episodes N] [--seed S] [--out FILE.json]
                                  [--runtime onnx|numpy] [--window S] [--shift-time S]
                                  [--initial-mode stand|crouch] [--method policy|rule_switch]

Reads only the export directory (``deploy.json``, ``policy.onnx`` or ``policy_weights.npz``,
``model.xml``) and imports neither JAX nor MJX: ``mujoco.MjModel.from_xml_path`` and
``mj_step``, the policy through onnxruntime (``--runtime numpy``: the numpy runtime), the
observation rebuilt in numpy from ``MjData`` per the manifest's layout, the leg targets from
:class:`jaxemg.export.runtime.PostureController` (the env's blend and target rules).

Protocol (``eval_protocol`` of the manifest = ``jaxemg.posture.evaluation.EvalConfig`` at
export; flags override a few fields): nominal robot (no randomization, pushes, observation
noise or latency). Each episode starts upright at the origin in ``initial_mode`` (base
``modes.heights[mode] + 5 mm``, legs at the nominal pose, arm stowed, at rest), with the target
``target_ahead`` ahead and ``target_lateral`` to a random side (+- ``target_jitter``), on the
floor (``object_height`` above platform0) until ``shift_time`` and above platform1 from then on.
The arm runs the scripted payload motion of ``arm.motion`` (smoothstep moves between random
goals around the ready pose, numpy-seeded); fingers are held at 0. Every ``control.ctrl_dt``
the policy acts on the 58-d observation and the model runs ``control.n_substeps`` physics
steps holding ctrl = (12 leg targets, 6 arm targets, 0, 0). An episode succeeds when, at the
end of the window, it has not fallen (tilt > termination.max_tilt or base below
termination.min_base_height at any step), the target is reachable (arm.min_reach <
|target - shoulder| < arm.reach), the commanded mode is the rule's (crouch iff target z <
modes.crouch_below) with the blend finished, and the base is within height_tol of that mode's
height and slower than speed_tol (both averaged over the trailing settle_window), as
:mod:`jaxemg.posture.evaluation` judges. Rates carry 95% Wilson intervals.

The episodes are drawn with numpy (episode ``i`` of seed ``s``: ``SeedSequence(s).spawn``), so
they are not the same draws as evaluate.py's JAX-seeded episodes; the distribution is.
Writes FILE.json (default EXPORT_DIR/sim2sim.json) and prints a markdown table.
Exit status: 0 done, 2 bad export directory or arguments.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from typing import Callable

import mujoco
import numpy as np

from jaxemg.export import runtime as R
from jaxemg.export.manifest import FILENAME, MODES, Manifest, ManifestError
from jaxemg.posture import outcomes as O
from jaxemg.stats import format_rate, jsonable, rate

METHODS = ("policy", "rule_switch")


class Sim2SimError(RuntimeError):
    """A problem with the export directory or the arguments; the message names it."""


@dataclasses.dataclass(frozen=True)
class Protocol:
    """The evaluation protocol as sim2sim runs it (manifest ``eval_protocol`` + overrides)."""

    episodes: int
    seed: int
    shift_time: float
    window: float
    object_height: float
    initial_mode: int
    height_tol: float
    speed_tol: float
    settle_window: float
    target_ahead: float
    target_lateral: float
    target_jitter: float
    settings: tuple[tuple[str, float, float], ...]

    @classmethod
    def from_manifest(cls, m: Manifest, **overrides) -> "Protocol":
        e = m.eval_protocol
        p = cls(episodes=int(e["episodes"]), seed=int(e["seed"]), shift_time=float(e["shift_time"]),
                window=float(e["window"]), object_height=float(e["object_height"]),
                initial_mode=MODES.index(e["initial_mode"]), height_tol=float(e["height_tol"]),
                speed_tol=float(e["speed_tol"]), settle_window=float(e["settle_window"]),
                target_ahead=float(e["target_ahead"]), target_lateral=float(e["target_lateral"]),
                target_jitter=float(e["target_jitter"]),
                settings=tuple((s["name"], float(s["platform0"]), float(s["platform1"])) for s in e["settings"]))
        p = dataclasses.replace(p, **{k: v for k, v in overrides.items() if v is not None})
        if p.episodes < 1:
            raise Sim2SimError(f"--episodes must be >= 1, got {p.episodes}")
        if p.shift_time < 0 or p.window <= 0:
            raise Sim2SimError(f"shift_time ({p.shift_time}) must be >= 0 and window ({p.window}) > 0")
        return p

    def steps(self, ctrl_dt: float) -> tuple[int, int]:
        """(shift step, total control steps), as ``EvalConfig.steps``."""
        shift = int(round(self.shift_time / ctrl_dt))
        return shift, shift + int(round(self.window / ctrl_dt))


# ---------------------------------------------------------------------------- episode scripts
def target_offset(rng: np.random.Generator, p: Protocol) -> np.ndarray:
    """(2,) target xy in the start pose's footprint frame: (ahead + u1, side (lateral + u2))."""
    side = 1.0 if rng.random() < 0.5 else -1.0
    jit = rng.uniform(-p.target_jitter, p.target_jitter, 2)
    return np.array([p.target_ahead + jit[0], side * (p.target_lateral + jit[1])])


def arm_script(rng: np.random.Generator, n_steps: int, m: Manifest) -> np.ndarray:
    """(n_steps, 6) arm servo targets of the scripted payload motion (``posture.tasks``'s rules:
    a smoothstep move from the stow pose to a goal ``ready + U(-amp, amp)`` clipped to the joint
    range, lasting ``max(1, int(U(move_time) / ctrl_dt))`` steps, then the next move from there)."""
    mo, dt = m.arm["motion"], float(m.control["ctrl_dt"])
    stow, ready = np.asarray(m.arm["stow"], np.float64), np.asarray(m.arm["ready"], np.float64)
    amp = np.asarray(mo["amplitude"], np.float64)
    rng_lo, rng_hi = np.asarray(m.joints["arm_range"], np.float64).T

    def goal():
        return np.clip(ready + rng.uniform(-1.0, 1.0, 6) * amp, rng_lo, rng_hi)

    def duration():
        return max(1, int(rng.uniform(*mo["move_time"]) / dt))

    enabled = bool(mo["enabled"])
    q_from, q_to, t0, dur = stow, (goal() if enabled else stow), 0, duration()
    out = np.empty((n_steps, 6))
    for k in range(n_steps):
        if enabled and k >= t0 + dur:
            q_from, q_to, t0, dur = q_to, goal(), k, duration()
        s = min(max((k - t0) / dur, 0.0), 1.0)
        out[k] = q_from + (q_to - q_from) * (s * s * (3.0 - 2.0 * s))
    return out


# ---------------------------------------------------------------------------- physics <-> observation
def _sl(pair) -> slice:
    return slice(int(pair[0]), int(pair[1]))


@dataclasses.dataclass(frozen=True)
class Layout:
    """Index ranges into qpos / qvel / ctrl (manifest ``model``)."""

    pos: slice
    quat: slice
    legs_q: slice
    arm_q: slice
    linvel: slice
    angvel: slice
    legs_v: slice
    legs_u: slice
    arm_u: slice
    fingers_u: slice

    @classmethod
    def from_manifest(cls, m: Manifest) -> "Layout":
        q, v, u = m.model["qpos"], m.model["qvel"], m.model["ctrl"]
        return cls(pos=_sl(q["base_pos"]), quat=_sl(q["base_quat_wxyz"]), legs_q=_sl(q["legs"]), arm_q=_sl(q["arm"]),
                   linvel=_sl(v["base_linvel_world"]), angvel=_sl(v["base_angvel_body"]), legs_v=_sl(v["legs"]),
                   legs_u=_sl(u["legs"]), arm_u=_sl(u["arm"]), fingers_u=_sl(u["fingers"]))


def observe(ctrl: R.PostureController, layout: Layout, qpos: np.ndarray, qvel: np.ndarray,
            target_world: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Actor observations (B, 58) from MuJoCo states (B, nq), (B, nv) (what the env observes).

    ``target_world`` (B, 3) target positions, ``goal`` (B, 3) stance goals (x, y, yaw; the start
    pose for the posture task). The blend and previous action come from ``ctrl``."""
    pos, quat = qpos[:, layout.pos], qpos[:, layout.quat]
    return ctrl.observation(
        gravity=R.gravity_in_base(quat), gyro=qvel[:, layout.angvel], leg_pos=qpos[:, layout.legs_q],
        leg_vel=qvel[:, layout.legs_v], arm_pos=qpos[:, layout.arm_q],
        target=R.world_to_base(quat, pos, target_world), stance_err=R.stance_error(goal, pos, quat),
        target_height=target_world[:, 2])


def initial_qpos(model: mujoco.MjModel, m: Manifest, layout: Layout, mode: int) -> np.ndarray:
    """The env's nominal reset pose: upright at the origin, base at the mode's height + 5 mm, legs
    at the mode's nominal pose, arm stowed (as ``PostureEnv.reset`` with randomization off)."""
    q = model.qpos0.copy()
    q[layout.pos] = (0.0, 0.0, float(np.float32(m.modes["heights"][mode]) + np.float32(0.005)))
    q[layout.quat] = (1.0, 0.0, 0.0, 0.0)
    q[layout.legs_q] = m.leg("modes.nominal", mode)
    q[layout.arm_q] = np.asarray(m.arm["stow"], np.float32)
    return q


# ---------------------------------------------------------------------------- outcomes
def outcomes(r: dict[str, np.ndarray], p: Protocol, shift: int, ctrl_dt: float) -> dict[str, np.ndarray]:
    """Per-episode outcomes (B,) from records (T, B), as evaluate.py (:mod:`jaxemg.posture.outcomes`)."""
    return O.episode_outcomes(r, shift, ctrl_dt, p.height_tol, p.speed_tol, p.settle_window)


def _nanstat(x, fn) -> float | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else None


# ---------------------------------------------------------------------------- rollout
def _load(export_dir: str, method: str, runtime: str, initial_mode: str | None,
          edit_model: Callable[[mujoco.MjModel], mujoco.MjModel] | None = None, **protocol_args):
    """(manifest, protocol, model, policy or None, layout) of the export in ``export_dir``;
    ``edit_model``: applied to the loaded model.xml (e.g. a robot variant); ``protocol_args``: the
    Protocol overrides (episodes, seed, window, shift_time)."""
    if method not in METHODS:
        raise Sim2SimError(f"method must be one of {METHODS}, got {method!r}")
    if not os.path.isdir(export_dir):
        raise Sim2SimError(f"export directory {export_dir!r} does not exist")
    try:
        m = Manifest.load(os.path.join(export_dir, FILENAME), verify_files=True)
    except ManifestError as e:
        raise Sim2SimError(str(e)) from e
    p = Protocol.from_manifest(m, **protocol_args,
                               initial_mode=None if initial_mode is None else MODES.index(initial_mode))
    model = mujoco.MjModel.from_xml_path(os.path.join(export_dir, m.files["model_xml"]))
    if abs(model.opt.timestep - float(m.control["timestep"])) > 1e-12:
        raise Sim2SimError(f"model.xml timestep {model.opt.timestep} != control.timestep {m.control['timestep']}")
    if edit_model is not None:
        model = edit_model(model)
    policy = R.load_policy(export_dir, runtime, m) if method == "policy" else None
    layout = Layout.from_manifest(m)
    for name, sl, size in (("qpos", layout.arm_q, model.nq), ("qvel", layout.legs_v, model.nv),
                           ("ctrl", layout.fingers_u, model.nu)):
        if sl.stop > size:
            raise Sim2SimError(f"manifest model.{name} ranges exceed model.xml's {name} size {size}")
    return m, p, model, policy, layout


def _episodes(p: Protocol, m: Manifest, total: int):
    """Episodes shared by all settings: target offsets (N, 2) m, arm scripts (N, T, 6) rad, and per
    batch row (B = settings x N) its episode, its setting and the target heights before / after
    the shift (m above the floor)."""
    S, N = len(p.settings), p.episodes
    seqs = np.random.SeedSequence(p.seed).spawn(N)
    rel, arms = np.zeros((N, 2)), []
    for i, sq in enumerate(seqs):
        g = np.random.default_rng(sq)
        rel[i] = target_offset(g, p)
        arms.append(arm_script(g, total, m))
    arm = np.stack(arms)                                           # (N, T, 6)
    ep = np.tile(np.arange(N), S)                                  # batch row -> episode
    st = np.repeat(np.arange(S), N)                                # batch row -> setting
    z0 = np.array([s[1] for s in p.settings])[st] + p.object_height
    z1 = np.array([s[2] for s in p.settings])[st] + p.object_height
    return rel, arm, ep, st, z0, z1


def simulate(model, m: Manifest, p: Protocol, policy, layout: Layout, method: str, plan, shift: int,
              total: int) -> tuple[dict, float]:
    """Steps every rollout in C MuJoCo; (per-step records (total, B), wall seconds)."""
    rel, arm, ep, st, z0, z1 = plan
    B = len(ep)
    n_sub = int(m.control["n_substeps"])
    xy, goal = rel[ep], np.zeros((B, 3))                           # start pose = origin, yaw 0

    def target_at(k: int) -> np.ndarray:
        return np.concatenate([xy, (z1 if k >= shift else z0)[:, None]], 1)

    ctrl = R.PostureController(m, policy, batch=B)
    ctrl.reset(p.initial_mode)
    datas = [mujoco.MjData(model) for _ in range(B)]
    q0 = initial_qpos(model, m, layout, p.initial_mode)
    mocap = int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, m.model["target_body"])])
    for d in datas:
        d.qpos[:] = q0
        d.qvel[:] = 0.0
        mujoco.mj_forward(model, d)
    judge = _Judge(m, layout, total, B)
    alive = np.ones(B, bool)
    qpos = np.stack([d.qpos for d in datas])
    qvel = np.stack([d.qvel for d in datas])
    t_start = time.perf_counter()
    for k in range(total):
        tgt = target_at(k)
        if method == "policy":
            out = ctrl.act(observe(ctrl, layout, qpos, qvel, tgt, goal))
        else:  # zero residuals, the rule's switch for the current target
            a = np.zeros((B, 13), np.float32)
            a[:, 12] = np.where(tgt[:, 2] < judge.crouch_below, 1.0, -1.0)
            out = ctrl.apply(a)
        nxt = target_at(k + 1)
        for b, d in enumerate(datas):
            if not alive[b]:
                continue
            d.ctrl[layout.legs_u] = out.targets_mujoco[b]
            d.ctrl[layout.arm_u] = arm[ep[b], k]
            d.ctrl[layout.fingers_u] = 0.0
            d.mocap_pos[mocap] = nxt[b]
            mujoco.mj_step(model, d, nstep=n_sub)
        qpos = np.stack([d.qpos for d in datas])
        qvel = np.stack([d.qvel for d in datas])
        bad = ~(np.all(np.isfinite(qpos), 1) & np.all(np.isfinite(qvel), 1))
        alive &= ~bad
        qpos[bad], qvel[bad] = 0.0, 0.0  # as the env's NaN guard: zeroed state, counted as a fall
        judge.record(k, qpos, qvel, bad, nxt, out)
    return judge.rec, time.perf_counter() - t_start


class _Judge:
    """Per-step records of the rollouts (fallen, reachable, mode_ok, height_err, speed, mode), from
    the manifest's heights, switch rule, arm reach and termination limits."""

    def __init__(self, m: Manifest, layout: Layout, total: int, B: int):
        self.layout = layout
        self.heights = np.asarray(m.modes["heights"], np.float64)
        self.crouch_below = float(m.modes["crouch_below"])
        self.offset = np.asarray(m.arm["shoulder_offset"], np.float64)
        self.reach, self.min_reach = float(m.arm["reach"]), float(m.arm["min_reach"])
        self.cos_tilt, self.min_h = math.cos(float(m.termination["max_tilt"])), float(m.termination["min_base_height"])
        self.rec = {k: np.zeros((total, B), bool) for k in ("fallen", "reachable", "mode_ok")}
        self.rec.update({k: np.zeros((total, B)) for k in ("height_err", "speed")})
        self.rec["mode"] = np.zeros((total, B), np.int64)
        self.fallen = np.zeros(B, bool)

    def record(self, k: int, qpos, qvel, bad, nxt, out) -> None:
        layout, rec = self.layout, self.rec
        Rm = R.quat_to_rot(np.where(bad[:, None], [1.0, 0, 0, 0], qpos[:, layout.quat]))
        pos = qpos[:, layout.pos]
        self.fallen |= (Rm[:, 2, 2] < self.cos_tilt) | (pos[:, 2] < self.min_h) | bad
        rule = (nxt[:, 2] < self.crouch_below).astype(np.int64)
        shoulder = pos + np.einsum("bij,j->bi", Rm, self.offset)
        dist = np.linalg.norm(nxt - shoulder, axis=1)
        rec["fallen"][k] = self.fallen
        rec["reachable"][k] = np.minimum(self.reach - dist, dist - self.min_reach) > 0
        rec["mode_ok"][k] = (out.mode == rule) & (np.abs(out.blend - rule) < 1e-3)
        rec["height_err"][k] = np.abs(pos[:, 2] - self.heights[rule])
        rec["speed"][k] = np.linalg.norm(qvel[:, layout.linvel], axis=1)
        rec["mode"][k] = out.mode


def _setting_results(o: dict, p: Protocol, st: np.ndarray) -> dict:
    results = {}
    for si, (name, _, _) in enumerate(p.settings):
        sel = st == si
        c = {k: v[sel] for k, v in o.items()}
        results[name] = {
            "episodes": int(sel.sum()), "success": rate(c["success"]), "fall": rate(c["fell"]),
            "reachable_end": rate(c["reachable_end"]), "mode_ok_end": rate(c["mode_ok_end"]),
            "height_error_m": {"mean": _nanstat(c["height_error"], np.mean),
                               "median": _nanstat(c["height_error"], np.median)},
            "settle_time_s": {"median": _nanstat(c["settle_time"], np.median),
                              "settled": int(np.isfinite(c["settle_time"]).sum())},
            "per_episode": {"success": c["success"].astype(int).tolist(), "fell": c["fell"].astype(int).tolist()},
        }
    return results


def run(export_dir: str, episodes: int | None = None, seed: int | None = None, runtime: str = "onnx",
        method: str = "policy", window: float | None = None, shift_time: float | None = None,
        initial_mode: str | None = None, log: Callable[[str], None] = print,
        edit_model: Callable[[mujoco.MjModel], mujoco.MjModel] | None = None, robot: str = "nominal") -> dict:
    """Runs the protocol on the export in ``export_dir``; returns the JSON-ready result.
    ``edit_model`` changes the loaded model.xml (``robot`` names it in the result)."""
    m, p, model, policy, layout = _load(export_dir, method, runtime, initial_mode, edit_model, episodes=episodes,
                                        seed=seed, window=window, shift_time=shift_time)
    ctrl_dt, n_sub = float(m.control["ctrl_dt"]), int(m.control["n_substeps"])
    shift, total = p.steps(ctrl_dt)
    plan = _episodes(p, m, total)
    rec, wall = simulate(model, m, p, policy, layout, method, plan, shift, total)
    B = len(plan[2])
    o = outcomes(rec, p, shift, ctrl_dt)
    blob = {
        "export_dir": os.path.abspath(export_dir),
        "source": {k: v for k, v in m.source.items() if k != "config"},
        "method": method, "runtime": runtime if method == "policy" else None, "robot": robot,
        "protocol": dataclasses.asdict(p) | {"initial_mode": MODES[p.initial_mode], "shift_step": shift,
                                             "rollout_steps": total, "ctrl_dt": ctrl_dt, "n_substeps": n_sub,
                                             "episode_seeding": "numpy SeedSequence(seed).spawn(episodes)"},
        "settings": [{"name": s[0], "platform0": s[1], "platform1": s[2]} for s in p.settings],
        "results": _setting_results(o, p, plan[3]),
        "target_xy": plan[0].tolist(),
        "timing": {"wall_s": wall, "control_steps_per_s": total * B / max(wall, 1e-9)},
    }
    blob["markdown"] = markdown_table(blob)
    log(f"sim2sim: {B} rollouts x {total} control steps in {wall:.1f} s")
    return blob



def _num(x, fmt: str) -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def markdown_table(blob: dict) -> str:
    """One row per setting: success and fall rates (95% Wilson), reachability, mode, height error, settle time."""
    p = blob["protocol"]
    what = "exported policy" if blob["method"] == "policy" else "rule switch (zero residuals)"
    lines = [f"Sim-to-sim (plain C MuJoCo, {what}{', ' + blob['runtime'] if blob['runtime'] else ''}): "
             f"{p['episodes']} episodes per setting, seed {p['seed']}, start {p['initial_mode']}, "
             f"{blob.get('robot', 'nominal')} robot.", "",
             "| setting | success % [95% CI] | fall % [95% CI] | reachable at end % | mode ok at end % "
             "| height error cm | settle s (settled) |",
             "|---|---|---|---|---|---|---|"]
    for name, c in blob["results"].items():
        he = c["height_error_m"]["mean"]
        stt = c["settle_time_s"]
        lines.append(f"| {name} cm | {format_rate(c['success'], 1)} | {format_rate(c['fall'], 1)} | {100 * c['reachable_end']['rate']:.1f} "
                     f"| {100 * c['mode_ok_end']['rate']:.1f} | {_num(None if he is None else 100 * he, '.2f')} "
                     f"| {_num(stt['median'], '.2f')} ({stt['settled']}/{c['episodes']}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(prog="python -m jaxemg.export.sim2sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("export_dir", help="directory written by python -m jaxemg.export")
    ap.add_argument("--episodes", type=int, default=None, help="episodes per setting (default: the manifest's)")
    ap.add_argument("--seed", type=int, default=None, help="seed of the episodes (default: the manifest's)")
    ap.add_argument("--out", default=None, metavar="FILE.json", help="result file (default EXPORT_DIR/sim2sim.json)")
    ap.add_argument("--runtime", choices=("onnx", "numpy"), default="onnx",
                    help="onnx: policy.onnx through onnxruntime (default); numpy: policy_weights.npz")
    ap.add_argument("--method", choices=METHODS, default="policy",
                    help="policy (default) or rule_switch (zero residuals, rule switch: checks the harness)")
    ap.add_argument("--window", type=float, default=None, metavar="S", help="window after the shift, s")
    ap.add_argument("--shift-time", type=float, default=None, metavar="S", help="time of the height shift, s")
    ap.add_argument("--initial-mode", choices=MODES, default=None, help="mode at reset (default: the manifest's)")
    args = ap.parse_args(argv)
    try:
        blob = run(args.export_dir, args.episodes, args.seed, args.runtime, args.method, args.window,
                   args.shift_time, args.initial_mode)
    except (Sim2SimError, ImportError) as e:
        print(f"python -m jaxemg.export.sim2sim: {e}", file=sys.stderr)
        return 2
    out = args.out or os.path.join(args.export_dir, "sim2sim.json")
    blob["command"] = ["python", "-m", "jaxemg.export.sim2sim", *argv]
    with open(out, "w") as f:
        json.dump(jsonable(blob), f, indent=1, allow_nan=False)
    print(blob["markdown"])
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
