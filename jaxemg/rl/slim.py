"""A policy-only copy of a training run: every checkpoint without the environment state.

A checkpoint holds the whole training state (:mod:`jaxemg.rl.checkpoint`), the state of every
parallel environment included: for the GPU config's 8,192 MJX envs that is most of a ~98 MiB
checkpoint, while the actor, critic, optimizer and normalizer are a few MiB. The slim copy keeps
everything but the ``env_state.*`` leaves (parameters, optimizer state, normalizer statistics,
rng, counters and the JSON meta with the resolved config), so ``evaluate.py``, ``python -m
jaxemg.export`` and the system loop read it as they read the run; its meta says ``slim`` and a
resume from it stops with a one-line error (the environments would have to start afresh).

  python -m jaxemg.rl.slim runs/posture_gpu --out runs/posture_gpu_slim [--steps 1100,1200]

Files at the top of the run (config.json, metrics.csv, ...) are copied; tb/ and damaged
checkpoints are not.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys

from jaxemg.rl import checkpoint as ckpt

DROPPED_PREFIX = "env_state"
"""Flat checkpoint keys starting with this are left out of the slim copy."""


def slim_run(run_dir: str | os.PathLike, out: str | os.PathLike, steps: list[int] | None = None) -> list[int]:
    """Writes the policy-only copy of ``run_dir`` (module docstring) into ``out`` (a new or empty
    directory); ``steps``: the checkpoints to copy (default: all). Returns the steps written.
    Raises FileExistsError when ``out`` holds anything, FileNotFoundError naming the available
    steps when one is missing, :class:`jaxemg.rl.checkpoint.DamagedCheckpoint` when one does
    not read (nothing of that step is written)."""
    run_dir, out = os.fspath(run_dir), os.fspath(out)
    if os.path.abspath(run_dir) == os.path.abspath(out):
        raise ValueError(f"--out must differ from the run directory {run_dir!r}")
    if os.path.isdir(out) and os.listdir(out):
        raise FileExistsError(f"{out!r} is not empty; give a new directory")
    available = ckpt.steps(run_dir)
    if not available:
        raise FileNotFoundError(f"run {run_dir!r} has no finished checkpoint")
    todo = available if steps is None else [ckpt.resolve_step(run_dir, s) for s in steps]
    os.makedirs(out, exist_ok=True)
    for name in sorted(os.listdir(run_dir)):
        src = os.path.join(run_dir, name)
        if os.path.isfile(src):
            shutil.copy2(src, os.path.join(out, name))
    for s in todo:
        values, meta = ckpt.read_all(run_dir, s)
        kept = {k: v for k, v in values.items() if not k.startswith(DROPPED_PREFIX)}
        ckpt.save(out, s, kept, {**meta, "slim": {"from": os.path.abspath(run_dir),
                                                  "dropped": sorted(set(values) - set(kept))}},
                  max_to_keep=None)
    return todo


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="run directory (RUN/checkpoints/<step>)")
    p.add_argument("--out", required=True, help="new directory for the copy")
    p.add_argument("--steps", default="", help="comma-separated checkpoint steps (default: all)")
    args = p.parse_args(argv)
    try:
        steps = [int(x) for x in args.steps.split(",") if x.strip()] or None
    except ValueError:
        p.error(f"--steps: expected comma-separated integers, got {args.steps!r}")
    try:
        done = slim_run(args.run, args.out, steps)
    except (FileExistsError, FileNotFoundError, ValueError, ckpt.DamagedCheckpoint) as e:
        print(f"slim: {e}", file=sys.stderr)
        return 2
    print(f"wrote checkpoints {done} of {args.run} without the environment state into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
