"""Training options shared by the issue-31 studies (vla_privileged.py, vla_image.py): the
optimizer flags and the AdamW (+ warm-up / cosine, + gradient clip) they build."""
from __future__ import annotations

import argparse

import optax

from jaxemg.policy.training import PolicyTrainConfig, base_optimizer


def add_training_args(ap: argparse.ArgumentParser, steps: int, block: int) -> None:
    """--steps --block --batch --lr --cosine --warmup --weight-decay --ema --seed."""
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--block", type=int, default=block, help="training steps per jitted scan")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--cosine", action="store_true", help="linear warm-up then cosine decay to 0")
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--weight-decay", type=float, default=1e-6)
    ap.add_argument("--ema", type=float, default=0.0, help="EMA decay of the evaluated weights (0 = none)")
    ap.add_argument("--seed", type=int, default=0, help="training seed")


def optimizer(args, grad_clip: float = 0.0) -> optax.GradientTransformation:
    """train.py's optimizer (:func:`jaxemg.policy.training.base_optimizer`) for these flags: AdamW
    at ``--lr``, with ``--cosine`` a warm-up over ``--warmup`` steps then a cosine decay to 0 at
    ``--steps`` (without it a constant rate, no warm-up), after a global-norm clip at
    ``grad_clip`` when > 0."""
    cfg = PolicyTrainConfig(steps=args.steps, learning_rate=args.lr, weight_decay=args.weight_decay,
                            grad_clip=grad_clip, lr_schedule="cosine" if args.cosine else "constant",
                            warmup_steps=args.warmup if args.cosine else 0).validate()
    return base_optimizer(cfg)
