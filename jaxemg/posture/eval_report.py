"""The report of a posture evaluation: markdown tables, eval.json, plots, and
:func:`run_evaluation` (a run directory in, OUT/eval.json, eval.md, learning_curve.png,
success.png out). The protocol and the numbers are :mod:`jaxemg.posture.evaluation`'s; the
policy comes from :mod:`jaxemg.posture.policy_loading`.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from typing import Sequence

import numpy as np

from jaxemg.posture.evaluation import METHOD_LABELS, MODE_NAMES, EvalConfig, evaluate
from jaxemg.posture.policy_loading import load_run
from jaxemg.stats import format_rate, jsonable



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
                cells.append(format_rate(c[key], 1))
            elif key == "height_error":
                cells.append(_num(100 * c["height_error_m"]["mean"], ".2f"))
            elif key == "switch_first_right":
                cells.append(format_rate(c[key], 1) if key in c else "n/a")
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
        "## Switch on the rule's side at the first step that sees the shifted target, %", "",
        "Below 100 %: in the other episodes the first command after the shift keeps the old mode and the "
        "switch comes later, with the leg motion that follows (issue 33's missing margin).", "",
        markdown_table(results, ecfg, "switch_first_right"), "",
    ]
    return "\n".join(parts)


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
    blob = jsonable(blob)
    with open(os.path.join(out_dir, "eval.json"), "w") as f:
        json.dump(blob, f, indent=1, allow_nan=False)
    with open(os.path.join(out_dir, "eval.md"), "w") as f:
        f.write(md)
    blob["markdown"] = md
    blob["out_dir"] = out_dir
    return blob
