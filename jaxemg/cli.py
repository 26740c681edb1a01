"""Shared command-line pieces of train.py and evaluate.py: config arguments and the registry of
run kinds (:data:`RUN_KINDS`) both dispatch through."""
from __future__ import annotations

import argparse
import dataclasses
import importlib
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


@dataclasses.dataclass(frozen=True)
class RunKind:
    """One kind of training run: its config class (``module:Class``, imported on use) and how a
    run directory's config.json becomes that config (``loader``: ``module:function(run_dir)``)."""

    name: str
    config_class: str
    loader: str

    def config_type(self) -> type:
        module, cls = self.config_class.split(":")
        return getattr(importlib.import_module(module), cls)

    def load(self, run_dir: str):
        module, fn = self.loader.split(":")
        return getattr(importlib.import_module(module), fn)(run_dir)


RUN_KINDS: dict[str, RunKind] = {
    "posture": RunKind("posture", "jaxemg.posture.train_config:TrainConfig", "jaxemg.cli:load_posture_run_config"),
    "policy": RunKind("policy", "jaxemg.policy.training:PolicyTrainConfig", "jaxemg.policy.training:load_run_config"),
}
"""The run kinds train.py trains and evaluate.py evaluates; config.json's ``kind`` is a key."""


def config_kind(cfg) -> str:
    """The :data:`RUN_KINDS` key of a config (ConfigError naming the known config classes)."""
    for name, kind in RUN_KINDS.items():
        if isinstance(cfg, kind.config_type()):
            return name
    known = ", ".join(k.config_class.split(":")[1] for k in RUN_KINDS.values())
    raise C.ConfigError(f"a {type(cfg).__name__} is not a run config (known: {known})")


def run_kind(run_dir: str) -> str:
    """The kind of the run in ``run_dir``: its config.json's ``kind`` ("posture" for runs written
    before config.json named it). FileNotFoundError if there is no config.json, ConfigError for
    an unreadable one or an unknown kind."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir!r} is not a run directory (no config.json)")
    try:
        with open(path) as f:
            kind = json.load(f).get("kind", "posture")
    except (json.JSONDecodeError, AttributeError, UnicodeDecodeError) as e:
        raise C.ConfigError(f"{path} is not a readable run config ({type(e).__name__}: {e})") from None
    if kind not in RUN_KINDS:
        raise C.ConfigError(f"{path}: unknown run kind {kind!r} (known: {', '.join(RUN_KINDS)})")
    return kind


def load_run_config(run_dir: str):
    """(kind, resolved config) of the run in ``run_dir`` (:func:`run_kind`, then its loader)."""
    kind = run_kind(run_dir)
    return kind, RUN_KINDS[kind].load(run_dir)


def load_posture_run_config(run_dir: str):
    """The TrainConfig of a posture run directory (its config.json)."""
    from jaxemg.posture.train_config import TrainConfig

    return C.load_json(TrainConfig, os.path.join(run_dir, "config.json"))
