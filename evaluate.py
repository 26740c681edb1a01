#!/usr/bin/env python3
"""Evaluate a posture-policy run: ``python evaluate.py RUN_DIR [--episodes N] [--seed S]``.

Checkpoints arrive with the PPO issue (#3); until then this checks its arguments and exits
with status 2 after saying so.
"""
from __future__ import annotations

import argparse
import os
import sys


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", help="run directory written by train.py")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not os.path.isdir(args.run_dir):
        print(f"evaluate.py: run directory {args.run_dir!r} does not exist", file=sys.stderr)
        return 2
    print("evaluate.py: evaluation arrives with the PPO issue (#3); nothing was evaluated.", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
