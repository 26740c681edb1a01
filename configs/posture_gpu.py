"""Large GPU config: the `stance` task (walk to the paper's stance, then choose stand/crouch)
with 8,192 MJX envs on one GPU.

Override any field: ``python train.py --config configs/posture_gpu.py --set ppo.num_envs=4096``.
Why these values and what they reach: docs/decisions.md ("Stance task reward") and
docs/results.md.
"""
from jaxemg.posture.config import PhysicsConfig
from jaxemg.posture.task_configs import stance_task
from jaxemg.posture.train_config import TrainConfig
from jaxemg.rl.run_config import RunConfig
from jaxemg.rl.ppo import PPOConfig

CONFIG = TrainConfig(
    env=stance_task(physics=PhysicsConfig(backend="mjx")),
    ppo=PPOConfig(num_envs=8192, unroll_length=20, num_minibatches=32, update_epochs=4, learning_rate=3e-4,
                  gamma=0.97, init_log_std=-1.0, num_iterations=1200),
    run=RunConfig(name="posture_gpu", checkpoint_every=100),
)
