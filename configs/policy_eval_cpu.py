"""CPU config of the closed-loop injection comparison (studies/vla.py; docs/history/results_notebook.md,
section "VLA policy: closed-loop injection comparison").

A 12-block expert (so that "last5" = blocks 7..11 and "all" = 0..11 differ, unlike the 6-block
test size), 24x32 wrist images with spatial-softmax readouts (ObsEncoderConfig.pool), 100
stage-1 demos per task. Trains on 2 CPU cores in tens of minutes per stage. The whole comparison
(demos with cues at 24x32 in DEMOS; a directory of 50 per task is grown to 100)::

  python -m jaxemg.sim.demos --num 100 --height 24 --width 32 --cues --action-noise 0.01 --out DEMOS
  python train.py --config configs/policy_eval_cpu.py --set demos_dir=DEMOS
  for m in none last5 all; do
    python train.py --config configs/policy_eval_cpu.py --set demos_dir=DEMOS --set stage=2 \\
        --set init_from=runs/policy_eval_cpu --set policy.injector.injected=$m --set run.name=s2_$m
  done
  python studies/vla.py --method none=runs/s2_none --method last5=runs/s2_last5 --method all=runs/s2_all \\
      --trials 50 --json vla.json --plot vla.png

Stage 2 (10 demos per task, as in the paper) trains only the injector and the action head
(``none``: the action head alone, the DexVLA-like baseline fine-tuned on the same demos); pass
``--set steps=5000`` for the 5k steps of docs/results.md ("VLA policy").

Runs before 2026-12-24 (the injection comparisons of docs/results.md) trained without the
image-rung recipe: add ``--set demo_action_noise=0.0 --set image_shift=0 --set lr_schedule=constant
--set ema_decay=0.0`` to reproduce them.

The first comparison (docs/history/results_notebook.md, section "VLA policy: closed-loop
injection comparison") used this config with 50 demos per task and mean-pooled image readouts: ``--set stage1_demos=50 --set policy.obs.pool=mean
--set policy.injector.pool=mean``.
"""
from jaxemg.policy.config import ExpertConfig, InjectorConfig, ObsEncoderConfig, PolicyConfig
from jaxemg.policy.training import PolicyTrainConfig
from jaxemg.rl.run_config import RunConfig

CONFIG = PolicyTrainConfig(
    run=RunConfig(name="policy_eval_cpu", log_every=200, checkpoint_every=2000, tensorboard=False),
    stage=1,
    policy=PolicyConfig(
        expert=ExpertConfig(width=64, depth=12, heads=4, mlp_ratio=2.0, time_freq_dim=64),
        obs=ObsEncoderConfig(image_size=(24, 32), channels=(16, 32), hidden=64, cond_dim=64, instruction_dim=16),
        injector=InjectorConfig(sem_dim=32, channels=(16, 32), pose_hidden=32),
    ),
    stage1_demos=100,
    stage2_demos=10,
    steps=20_000,
    batch_size=64,
    learning_rate=1e-3,
    warmup_steps=500,
    # the image rung's recipe (docs/results.md, "Image rung, second look"; docs/decisions.md):
    # DART demos, random 2-px image shifts, cosine decay, EMA weights
    demo_action_noise=0.01,
    image_shift=2,
    lr_schedule="cosine",
    ema_decay=0.999,
)
