"""Tiny CPU config of the diffusion VLA policy (2 CPU cores, ~1-2 min per stage).

Stage 1 (pretrain the observation encoder + expert on the scripted demos of all four tasks):
  python train.py --config configs/policy_cpu.py
Stage 2 (freeze it, train the semantic injector + action head, 10 demos per task in the paper;
2 here):
  python train.py --config configs/policy_cpu.py --set stage=2 --set init_from=runs/policy_cpu \
      --set run.name=policy_cpu_s2

Demos are generated into RUN_DIR/demos (seeded, 24x32 wrist images, ground-truth cues) unless
``--set demos_dir=DIR`` points at demos of ``python -m jaxemg.sim.demos --height 24 --width 32
--cues``. Every field: ``python train.py --config
configs/policy_cpu.py --help-config`` (jaxemg/policy/training.py, PolicyTrainConfig).
"""

from jaxemg.policy.training import PolicyTrainConfig, cpu_policy
from jaxemg.rl.run_config import RunConfig

CONFIG = PolicyTrainConfig(
    run=RunConfig(name="policy_cpu", log_every=100, checkpoint_every=500, tensorboard=False),
    stage=1,
    policy=cpu_policy(),            # "test" expert (6 blocks, width 32), 24x32 images
    stage1_demos=2,                 # per task ("many" in a real run: e.g. 50)
    stage2_demos=2,                 # per task (paper: 10)
    steps=2000,
    batch_size=16,
    learning_rate=1e-3,
)
