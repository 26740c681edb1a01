#!/usr/bin/env python3
"""Train the posture policy: ``python train.py [--config configs/posture_cpu.py] [--set key=value ...]``.

Today this validates the config and builds the environment; the PPO trainer arrives with
the training issue (#3), so the command exits with status 2 after saying so.
"""
from __future__ import annotations

import argparse
import sys

from jaxemg import config as C
from jaxemg.cli import add_config_args, resolve_config


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p)
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a run (arrives with the PPO trainer)")
    args = p.parse_args(argv)
    try:
        cfg = resolve_config(args)
    except (C.ConfigError, FileNotFoundError) as e:
        print(f"train.py: config error: {e}", file=sys.stderr)
        return 2
    if args.help_config:
        print("\n".join(C.describe(cfg)))
        return 0
    from jaxemg.posture.env import PostureEnv

    env = PostureEnv(cfg)
    print(f"config OK: task={cfg.task}, episode_length={cfg.episode_length}, obs={env.observation_size}, "
          f"privileged={env.privileged_observation_size}, actions={env.action_size}, "
          f"mode heights stand/crouch = {env.info.heights[0]:.3f}/{env.info.heights[1]:.3f} m")
    print("train.py: training arrives with the PPO issue (#3); nothing was trained.", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
