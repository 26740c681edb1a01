"""Typed configuration of a posture-policy training run (env + PPO + run bookkeeping)."""
from __future__ import annotations

import dataclasses

from jaxemg.posture.config import PostureEnvConfig
from jaxemg.rl.ppo import PPOConfig
from jaxemg.rl.run_config import RunConfig


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A full training run: ``python train.py --config configs/posture_cpu.py``."""

    env: PostureEnvConfig = PostureEnvConfig()
    """The posture environment."""
    ppo: PPOConfig = PPOConfig()
    """PPO hyper-parameters; ``ppo.num_iterations`` is the run's length."""
    run: RunConfig = RunConfig()
    """Run directory, seed and checkpointing."""
