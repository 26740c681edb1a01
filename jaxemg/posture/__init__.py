"""The base posture task of the paper as a pure JAX env (MJX or C MuJoCo physics), its configs,
evaluation protocol, videos and the loading of trained posture policies.

Modules:
  env.py            PostureEnv: pure reset(key) / step(state, action), jit + vmap
  config.py         PostureEnvConfig (every field documented); task_configs.py: each task's
                    default config (posture, stance); train_config.py: TrainConfig = env + PPO + run
  tasks.py          episode scripts: target placement, height shifts, arm payload motion
  rewards.py        reward terms, one small function each
  observations.py   observation layout (actor 58, privileged 88)
  randomization.py  domain randomization parameters and their effect on the model
  physics.py        backend factory; physics_mjx.py (MJX), physics_c.py (C MuJoCo behind
                    jax.pure_callback), readout.py (what the env reads), model_info.py
  evaluation.py     the height-shift protocol and baselines; outcomes.py: per-episode judgement;
                    eval_report.py: tables, eval.json, plots; policy_loading.py: a run's policy
  video.py          evaluate.py --video
  brax_adapter.py   the env as a brax.envs.Env; mjx_import.py: mujoco.mjx without start-up noise
"""
