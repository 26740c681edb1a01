"""Training options shared by the issue-31 studies (vla_privileged.py, vla_image.py): the
optimizer flags and the AdamW (+ warm-up / cosine, + gradient clip) they build."""
from __future__ import annotations

import argparse

import optax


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
    """AdamW at ``--lr`` (with ``--cosine``: warm-up over ``--warmup`` steps, then cosine decay to 0
    at ``--steps``), after a global-norm clip at ``grad_clip`` when > 0."""
    lr = args.lr
    if args.cosine:
        lr = optax.warmup_cosine_decay_schedule(0.0, args.lr, args.warmup, args.steps, end_value=0.0)
    opt = optax.adamw(lr, weight_decay=args.weight_decay)
    return optax.chain(optax.clip_by_global_norm(grad_clip), opt) if grad_clip > 0 else opt
