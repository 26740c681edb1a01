"""Small CPU config of the posture task (2 CPU cores): the `posture` task, short episodes.

The PPO settings join this file with the training issue; today it holds the env config.
Override any field from the command line: ``python train.py --set env.reward.scales.reach=2``.
"""
from jaxemg.posture.config import PostureEnvConfig

CONFIG = PostureEnvConfig(task="posture", episode_length=300)
