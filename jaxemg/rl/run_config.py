"""The run contract shared by every training run (posture PPO and VLA policy): where a run
writes, its seed, and how often it logs and checkpoints. A run directory holds config.json
(the resolved config, with ``kind`` naming the run type: :data:`jaxemg.cli.RUN_KINDS`),
metrics.csv, checkpoints/ and, with ``tensorboard``, tb/."""
from __future__ import annotations

import dataclasses

from jaxemg.config import require


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Where and how often a run writes."""

    name: str = "posture"
    """Run directory name under ``runs_dir`` (a timestamp suffix is added unless it is new)."""
    runs_dir: str = "runs"
    """Parent directory of run directories."""
    seed: int = 0
    """Seed of the whole run (initialisation, env resets or batch order, shuffles, noise)."""
    log_every: int = 1
    """A metrics.csv row every this many iterations / steps (and always at the last)."""
    checkpoint_every: int = 25
    """Write a checkpoint every this many iterations / steps (and always at the end)."""
    keep_checkpoints: int = 3
    """Newest checkpoints kept on disk."""
    tensorboard: bool = True
    """Also write metrics as TensorBoard events (``RUN_DIR/tb``)."""

    def validate(self) -> None:
        require(self.log_every >= 1, f"run.log_every={self.log_every} must be >= 1")
        require(self.checkpoint_every >= 1, f"run.checkpoint_every={self.checkpoint_every} must be >= 1")
        require(self.keep_checkpoints >= 1, f"run.keep_checkpoints={self.keep_checkpoints} must be >= 1")
        require(bool(self.name) and "/" not in self.name, f"run.name={self.name!r} must be a plain directory name")
