"""The default env config of each posture task (as Playground gives each env its own
``default_config``): :data:`TASK_CONFIGS` maps a task name to its constructor.

  posture  base in place: choose stand / crouch for the target and hold still under the arm's
           scripted motion (6 s episodes); a residual cost keeps the legs near the nominal poses.
  stance   additionally walk to the paper's stance (x*, y*, psi*) up to ~1 m away (10 s
           episodes): the wide and narrow stance kernels, standing still there (settle), a
           heavier and narrower mode-height term, and no pushes in an episode's last second.

Each constructor takes keyword overrides of :class:`~jaxemg.posture.config.PostureEnvConfig`'s
top-level fields (``posture_task(physics=PhysicsConfig(backend="mujoco"))``). Why the weights
are what they are: docs/decisions.md.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

from jaxemg.posture.config import PostureEnvConfig, RandomizationConfig, RewardConfig, RewardScales


TRANSFER_RANGES = dict(damping_scale=(0.5, 10.0), contact_time_scale=(0.75, 2.0), contact_dmin_scale=(0.05, 1.0),
                       contact_width_scale=(1.0, 20.0),
                       log_uniform=("damping_scale", "contact_dmin_scale", "contact_width_scale"))
"""The randomization both tasks train with beyond RandomizationConfig's defaults: leg damping
0.5-10x log-uniform and the floor's contact softness (docs/decisions.md, "Posture randomization
for transfer")."""
SWITCH_MARGIN = 2.0
"""Weight of the switch_margin reward term in both tasks (same section)."""


def posture_task(**fields) -> PostureEnvConfig:
    """The "posture" task's env config (module docstring), with ``fields`` replaced."""
    cfg = PostureEnvConfig(task="posture", episode_length=300,
                           reward=RewardConfig(scales=RewardScales(residual=-0.3, switch_margin=SWITCH_MARGIN)),
                           randomization=RandomizationConfig(**TRANSFER_RANGES))
    return dataclasses.replace(cfg, **fields)


def stance_task(**fields) -> PostureEnvConfig:
    """The "stance" task's env config (module docstring), with ``fields`` replaced."""
    scales = RewardScales(stance=2.0, stance_fine=2.0, settle=3.0, mode_height=3.0, drift=0.0,
                          switch_margin=SWITCH_MARGIN)
    cfg = PostureEnvConfig(task="stance", episode_length=500,
                           reward=RewardConfig(scales=scales, height_sigma=0.025),
                           randomization=RandomizationConfig(push_quiet_end=1.0, **TRANSFER_RANGES))
    return dataclasses.replace(cfg, **fields)


TASK_CONFIGS: dict[str, Callable[..., PostureEnvConfig]] = {"posture": posture_task, "stance": stance_task}
"""Task name -> its default env config constructor."""
