"""Large GPU config: the `stance` task (walk to the paper's stance, then choose stand/crouch)
with 8,192 MJX envs on one GPU.

Reward: the wide stance kernel (2.0) plus the narrow stance_fine (2.0) and settle (3.0) terms,
and a heavier, narrower mode_height (3.0, sigma 2.5 cm against the 2 cm success tolerance); no
pushes in an episode's last second (randomization.push_quiet_end).
Measured (docs/results.md, GPU stance runs): success at 80 s of training 0.48 with the wide
kernel alone (H100), 0.56 with stance_fine (H100 and H200), 0.80 with stance_fine + settle
(H200), which then plateaued at 0.85 for 300 s with the base height the failing condition;
with the mode_height change and the quiet end: >= 0.90 (15-s mean) from 99 s of training on,
0.94 over the last 30 s of 310 s (H200, 2026-12-23)."""
from jaxemg.config import apply_overrides
from jaxemg.posture.train_config import TrainConfig

CONFIG = apply_overrides(TrainConfig(), [
    "run.name=posture_gpu",
    "env.task=stance",
    "env.episode_length=500",
    "env.reward.scales.stance=2.0",
    "env.reward.scales.stance_fine=2.0",
    "env.reward.scales.settle=3.0",
    "env.reward.scales.mode_height=3.0",
    "env.reward.height_sigma=0.025",
    "env.randomization.push_quiet_end=1.0",
    "env.reward.scales.drift=0.0",
    "env.physics.backend=mjx",
    "ppo.num_envs=8192",
    "ppo.unroll_length=20",
    "ppo.num_minibatches=32",
    "ppo.update_epochs=4",
    "ppo.learning_rate=3e-4",
    "ppo.gamma=0.97",
    "ppo.init_log_std=-1.0",
    "ppo.num_iterations=1200",
    "run.checkpoint_every=100",
])
