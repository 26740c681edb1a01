"""Diffusion VLA manipulation policy with late-block semantic injection (pure JAX / flax.linen):
the model, its training and its checkpoints. The tasks, the scripted expert and the demos it
trains on are simulation (:mod:`jaxemg.sim`); closed-loop trials are :mod:`jaxemg.trials`.

Modules:
  config.py       PolicyConfig = ExpertConfig (ScaleDP Ti/S/B/L/H presets + "test") +
                  ObsEncoderConfig + InjectorConfig (injected blocks: none / last5 / all /
                  first5_after_early / explicit indices) + DiffusionConfig (DDIM recipe).
  diffusion.py    squaredcos_cap_v2 betas (float32), q(x_t | x_0), DDIM step (eta 0), the
                  lax.scan sampler; "leading" / "trailing" timestep spacing.
  normalizer.py   min-max to [-1, 1] (constant dimensions only centred); stats as a pytree.
  dit.py          ScaleDP expert: AdaLN-Zero DiT blocks, non-causal attention over the chunk,
                  adapters after the injected blocks; fusion-independent LayerNorm.
  obs_encoder.py  VLM stand-in: 2 wrist frames + proprio + offline instruction embedding -> cond.
  injector.py     E_img / E_pose -> z_sem, adapters A_l.
  layers.py       dtypes, initialisers.
  model.py        Policy (stage 1 / stage 2), per-module init, init_stage2 (Proj zero: outputs
                  bitwise equal to stage 1), freezing through optax.multi_transform,
                  sample_actions (jitted chunk inference).
  train.py        epsilon-MSE loss and the jitted train step.
  checkpoint.py   params + normalisation stats + config in one orbax checkpoint.
  dataset.py      demos -> samples: 2 frames + proprio + instruction, 15-step chunk (last action
                  repeated, mask), ground-truth stand-in cues for stage 2; min-max stats; seeded batches.
  training.py     PolicyTrainConfig; stage 1 / stage 2 loops (train.py --config configs/policy_cpu.py),
                  metrics.csv, self-describing checkpoints; offline action-MSE metric (evaluate.py).
"""
