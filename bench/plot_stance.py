"""Plot stance training logs written by ``bench/posture_train.py --csv``.

One log: episode success, target reachable and distance to the stance (x*, y*) against wall
time and env steps. Several logs (``--labels`` names them): their episode success and stance
distance against wall time, one line each (a reward comparison), smoothed over ``--smooth``
iterations.

  python bench/plot_stance.py docs/data/stance_gpu_h100_4c46a13.csv docs/figures/stance_gpu_h100.png
  python bench/plot_stance.py a.csv b.csv out.png --labels "stance,stance + settle"
"""
from __future__ import annotations

import argparse
import csv

import numpy as np


def _load(path: str) -> dict:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{path}: no rows")
    for k in ("wall_s", "env_steps", "episode_success", "reachable", "stance_dist"):
        if k not in rows[0]:
            raise SystemExit(f"{path}: column {k!r} missing (not a bench/posture_train.py --csv log?)")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def _smooth(t: np.ndarray, x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Trailing n-point moving average of x, with the times t of each window's last point."""
    if n <= 1 or len(x) < n:
        return t, x
    return t[n - 1:], np.convolve(x, np.ones(n) / n, mode="valid")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+", metavar="CSV ... PNG", help="one or more logs, then the output image")
    ap.add_argument("--goal", type=float, default=0.9, help="success goal drawn as a line")
    ap.add_argument("--labels", default=None, help="comma-separated names of the logs (several logs)")
    ap.add_argument("--smooth", type=int, default=25, help="moving-average window, iterations (several logs)")
    args = ap.parse_args(argv)
    if len(args.paths) < 2:
        ap.error("give at least one CSV and the output PNG")
    csvs, png = args.paths[:-1], args.paths[-1]
    logs = [_load(p) for p in csvs]
    labels = args.labels.split(",") if args.labels else csvs
    if len(labels) != len(csvs):
        ap.error(f"--labels: {len(labels)} names for {len(csvs)} logs")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    if len(logs) == 1:
        col = logs[0]
        ax[0].plot(col["wall_s"], col["episode_success"], lw=0.8, label="episode success")
        ax[0].plot(col["wall_s"], col["reachable"], lw=0.8, label="target reachable (steps)")
        ax[1].plot(col["env_steps"] / 1e6, col["stance_dist"], lw=0.8)
        ax[1].set_xlabel("env steps, millions")
    else:
        for col, lab in zip(logs, labels):
            ax[0].plot(*_smooth(col["wall_s"], col["episode_success"], args.smooth), lw=1.0, label=lab)
            ax[1].plot(*_smooth(col["wall_s"], col["stance_dist"], args.smooth), lw=1.0, label=lab)
        ax[0].set_ylabel(f"episode success (trailing {args.smooth}-iteration mean)")
        ax[1].set_xlabel("training wall time, s (after compile)")
        ax[1].legend(fontsize=8)
    ax[0].axhline(args.goal, color="k", ls="--", lw=0.8, label=f"goal {args.goal:.0%}")
    ax[0].set_xlabel("training wall time, s (after compile)")
    ax[0].set_ylim(0, 1.02)
    ax[0].legend(loc="lower right", fontsize=8)
    ax[1].set_ylabel("mean distance to (x*, y*), m")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")


if __name__ == "__main__":
    main()
