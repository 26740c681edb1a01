"""Policy checkpoints: parameters + normalisation statistics + config, one orbax step each.

Uses :mod:`jaxemg.rl.checkpoint` (atomic orbax saves under ``RUN_DIR/checkpoints``). The state
is ``{"params": ..., "stats": PolicyStats}`` (the min-max statistics travel with the weights,
so inference needs nothing else); the JSON meta holds the resolved :class:`PolicyConfig`, the
stage (1 or 2) and anything the caller adds.
"""
from __future__ import annotations

import os

from jaxemg import config as C
from jaxemg.policy import model as M
from jaxemg.policy.config import PolicyConfig
from jaxemg.rl import checkpoint as ckpt


def save(run_dir: str | os.PathLike, step: int, cfg: PolicyConfig, stage: int, params: dict,
         stats: M.PolicyStats, meta: dict | None = None, max_to_keep: int | None = 3) -> str:
    """Writes checkpoint ``step``; returns its directory."""
    if stage not in (1, 2):
        raise ValueError(f"stage: expected 1 or 2, got {stage!r}")
    full = {"config": C.to_dict(cfg), "stage": int(stage), **(meta or {})}
    return ckpt.save(run_dir, step, {"params": params, "stats": stats}, full, max_to_keep)


def restore(run_dir: str | os.PathLike, step: int | None = None):
    """(cfg, stage, params, stats, meta) of checkpoint ``step`` (default: latest)."""
    meta = ckpt.restore_meta(run_dir, step)
    cfg = C.from_dict(PolicyConfig, meta["config"])
    stage = int(meta["stage"])
    like = {"params": M.param_shapes(cfg, stage == 2), "stats": M.identity_stats(cfg)}
    state, meta = ckpt.restore(run_dir, like, step)
    return cfg, stage, state["params"], state["stats"], meta
