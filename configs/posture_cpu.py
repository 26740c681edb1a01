"""Small CPU config (2 CPU cores): the `posture` task on the C MuJoCo backend.

Override any field: ``python train.py --set ppo.num_iterations=50 --set env.reward.scales.reach=2``.
Why these values: docs/decisions.md ("Posture CPU config").
"""
from jaxemg.posture.config import PhysicsConfig
from jaxemg.posture.task_configs import posture_task
from jaxemg.posture.train_config import TrainConfig
from jaxemg.rl.run_config import RunConfig
from jaxemg.rl.ppo import PPOConfig

CONFIG = TrainConfig(
    env=posture_task(physics=PhysicsConfig(backend="mujoco")),  # C MuJoCo: ~20x MJX on 2 CPU cores
    ppo=PPOConfig(num_envs=256, unroll_length=32, num_minibatches=4, update_epochs=4, learning_rate=3e-4,
                  lr_schedule="linear", actor_hidden=(128, 128, 64), critic_hidden=(256, 128, 64), gamma=0.97,
                  init_log_std=-1.2, ent_coef=0.002, num_iterations=600),
    run=RunConfig(name="posture_cpu", checkpoint_every=25),
)
