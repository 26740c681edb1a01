"""A generic PPO trainer (knows no env: an env is any object with pure ``reset`` / ``step`` over
pytrees, :mod:`jaxemg.rl.ppo`'s docstring) and its run machinery.

Modules:
  ppo.py          PPOConfig, TrainState, make_train (the wiring of the pieces below)
  rollout.py      the rollout with auto-reset (Transition)
  ppo_loss.py     clipped surrogate + value loss + entropy, one Adam step
  ppo_update.py   one PPO iteration and its metrics
  gae.py          GAE with separate termination and truncation
  distributions.py  the hybrid action: Gaussian residuals x Bernoulli switch
  networks.py     actor and critic MLPs
  normalizer.py   running observation statistics
  collectives.py, tree_util.py  statistics over shards; strong dtypes, finiteness
  sharding.py     data-parallel update over a device mesh (shard_map), multi-host
  checkpoint.py   self-describing orbax checkpoints; damaged ones reported, not fatal
  saved_actor.py  the actor of a checkpoint without a trainer
  runner.py       a training run: run directory, progress, metrics.csv, checkpoints, resume
"""
