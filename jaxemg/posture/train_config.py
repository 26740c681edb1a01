"""Typed configuration of a posture-policy training run (env + PPO + run bookkeeping)."""
from __future__ import annotations

import dataclasses

from jaxemg.config import require
from jaxemg.posture.config import PostureEnvConfig
from jaxemg.rl.ppo import PPOConfig


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Where and how often a run writes."""

    name: str = "posture"
    """Run directory name under ``runs_dir`` (a timestamp suffix is added unless it is new)."""
    runs_dir: str = "runs"
    """Parent directory of run directories."""
    seed: int = 0
    """Seed of the whole run (env resets, initialisation, minibatch shuffles)."""
    checkpoint_every: int = 25
    """Write a checkpoint every this many PPO iterations (and always at the end)."""
    keep_checkpoints: int = 3
    """Newest checkpoints kept on disk."""
    tensorboard: bool = True
    """Also write metrics as TensorBoard events (``RUN_DIR/tb``)."""

    def validate(self) -> None:
        require(self.checkpoint_every >= 1, f"run.checkpoint_every={self.checkpoint_every} must be >= 1")
        require(self.keep_checkpoints >= 1, f"run.keep_checkpoints={self.keep_checkpoints} must be >= 1")
        require(bool(self.name) and "/" not in self.name, f"run.name={self.name!r} must be a plain directory name")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A full training run: ``python train.py --config configs/posture_cpu.py``."""

    env: PostureEnvConfig = PostureEnvConfig()
    """The posture environment."""
    ppo: PPOConfig = PPOConfig()
    """PPO hyper-parameters; ``ppo.num_iterations`` is the run's length."""
    run: RunConfig = RunConfig()
    """Run directory, seed and checkpointing."""
