#!/usr/bin/env python3
"""Evaluate a posture-policy run on the paper's height shifts (0->30, 0->60, 0->75 cm).

  python evaluate.py RUN_DIR [--checkpoint STEP] [--episodes N] [--seed S] [--out DIR]
                     [--set env.key=value ...] [--window 4.0] [--initial-mode stand|crouch]

Loads RUN_DIR/config.json and the latest (or --checkpoint) checkpoint, runs N fixed-seed
episodes per setting for the trained policy (deterministic), the rule switch (zero residuals,
crouch iff the target is below 0.30 m above the floor) and no posture control (zero residuals,
initial mode kept: w/o Base-RL), all on the same episodes, with the run's domain randomization.
Writes OUT/eval.json, OUT/eval.md, OUT/learning_curve.png, OUT/success.png (OUT defaults to
RUN_DIR/eval) and prints the markdown tables. The protocol and the success definition are in
jaxemg/posture/evaluation.py. ``--set`` changes the evaluation env only (env.* keys), e.g.
``--set env.physics.backend=mujoco`` or ``--set env.randomization.enabled=false``.
Exit status: 0 done, 2 bad run directory, checkpoint or arguments.
"""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", help="run directory written by train.py")
    p.add_argument("--checkpoint", type=int, default=None, metavar="STEP", help="checkpoint step (default: latest)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per setting (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes (default 0)")
    p.add_argument("--out", default=None, metavar="DIR", help="output directory (default RUN_DIR/eval)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override an env config field for evaluation, e.g. --set env.physics.backend=mujoco")
    p.add_argument("--window", type=float, default=None, metavar="S",
                   help="evaluation window after the shift, s (default 4.0)")
    p.add_argument("--initial-mode", choices=("stand", "crouch"), default="stand",
                   help="mode at reset (default stand, as in the paper's settings)")
    args = p.parse_args(argv)

    from jaxemg.posture import evaluation as E

    ecfg = E.EvalConfig(episodes=args.episodes, seed=args.seed,
                        initial_mode=E.MODE_NAMES.index(args.initial_mode),
                        **({} if args.window is None else {"window": args.window}))
    try:
        blob = E.run_evaluation(args.run_dir, ecfg, checkpoint=args.checkpoint, out_dir=args.out,
                                overrides=args.overrides, command=["evaluate.py", *argv])
    except E.EvalError as e:
        print(f"evaluate.py: {e}", file=sys.stderr)
        return 2
    print(blob["markdown"])
    print(f"wrote {blob['out_dir']}/eval.json, eval.md, success.png"
          + (", learning_curve.png" if blob["files"]["learning_curve"] else " (no metrics.csv: no learning curve)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
