"""Small CPU config (2 CPU cores): the `posture` task on the C MuJoCo backend.

Override any field: ``python train.py --set ppo.num_iterations=50 --set env.reward.scales.reach=2``.
"""
from jaxemg.config import apply_overrides
from jaxemg.posture.train_config import TrainConfig

CONFIG = apply_overrides(TrainConfig(), [
    "run.name=posture_cpu",
    "env.task=posture",
    "env.episode_length=300",
    "env.physics.backend=mujoco",   # ~20x faster than MJX on 2 CPU cores (docs/benchmarks.md)
    "ppo.num_envs=256",
    "ppo.unroll_length=32",
    "ppo.num_minibatches=4",
    "ppo.update_epochs=4",
    "ppo.learning_rate=3e-4",
    "ppo.actor_hidden=[128, 128, 64]",
    "ppo.critic_hidden=[256, 128, 64]",
    "ppo.gamma=0.97",
    # Low exploration noise: the deterministic policy acts on observations (last_action) much like
    # the stochastic one it was trained as; with the default std 0.6 the deterministic switch
    # stayed crouched after 0->30 (docs/results.md, tuning log).
    "ppo.init_log_std=-1.2",
    "ppo.ent_coef=0.002",
    "env.reward.scales.residual=-0.3",  # stay near the nominal poses unless it pays
    "ppo.num_iterations=600",
    # Learning rate decayed linearly to 0 over the run: with a constant 3e-4 the last updates
    # still moved the deterministic switch, and the final checkpoint's 0->30 success depended on
    # the CPU's float rounding (82 % on a 2-core AMD EPYC against 100 % on the Xeon it was tuned
    # on, same seed; checkpoints 550 / 575 gave 93 / 95 %). Linear decay: 98-99 % on both seeds
    # there (docs/results.md, "The CPU recipe on another CPU"). The decay runs over
    # ppo.num_iterations: `--resume RUN --set ppo.num_iterations=N` spreads it over N instead.
    "ppo.lr_schedule=linear",
    "run.checkpoint_every=25",
])
