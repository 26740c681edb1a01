"""Large GPU config of the posture task: the `stance` task (walk to the paper's stance, then
choose stand/crouch), longer episodes. Meant for 8,192+ MJX envs on one GPU."""
from jaxemg.config import apply_overrides
from jaxemg.posture.config import PostureEnvConfig

CONFIG = apply_overrides(PostureEnvConfig(), [
    "task=stance",
    "episode_length=500",
    "reward.scales.stance=2.0",
    "reward.scales.drift=0.0",
])
