"""Plot a stance training log written by ``bench/posture_train.py --csv``: episode success,
target reachable and distance to the stance (x*, y*) against wall time and env steps.

  python bench/plot_stance.py docs/data/stance_gpu_h100_4c46a13.csv docs/figures/stance_gpu_h100.png
"""
from __future__ import annotations

import argparse
import csv

import numpy as np


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("csv")
    ap.add_argument("png")
    ap.add_argument("--goal", type=float, default=0.9, help="success goal drawn as a line")
    args = ap.parse_args(argv)
    with open(args.csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{args.csv}: no rows")
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(col["wall_s"], col["episode_success"], lw=0.8, label="episode success")
    ax[0].plot(col["wall_s"], col["reachable"], lw=0.8, label="target reachable (steps)")
    ax[0].axhline(args.goal, color="k", ls="--", lw=0.8, label=f"goal {args.goal:.0%}")
    ax[0].set_xlabel("training wall time, s (after compile)")
    ax[0].set_ylim(0, 1.02)
    ax[0].legend(loc="lower right", fontsize=8)
    ax[1].plot(col["env_steps"] / 1e6, col["stance_dist"], lw=0.8)
    ax[1].set_xlabel("env steps, millions")
    ax[1].set_ylabel("mean distance to (x*, y*), m")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.png, dpi=110)
    print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
