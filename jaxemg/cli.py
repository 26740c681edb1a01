"""Shared command-line pieces of train.py and evaluate.py."""
from __future__ import annotations

import argparse
import json
import os

from jaxemg import config as C

DEFAULT_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "posture_cpu.py")


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=DEFAULT_CONFIG, help="config file defining CONFIG (default: configs/posture_cpu.py)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set reward.scales.reach=2.0 (repeatable)")
    p.add_argument("--help-config", action="store_true", help="list every config field with its value and doc, then exit")


def resolve_config(args: argparse.Namespace):
    """Loads ``--config`` and applies ``--set``; raises ConfigError/FileNotFoundError with the bad name."""
    cfg = C.load_config_file(args.config)
    return C.apply_overrides(cfg, args.overrides)


def is_policy_run(run_dir: str) -> bool:
    """Whether ``run_dir`` holds a VLA policy run (its config.json says ``"kind": "policy"``;
    posture runs and directories without a config.json are not)."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        return False
    with open(path) as f:
        return json.load(f).get("kind") == "policy"
