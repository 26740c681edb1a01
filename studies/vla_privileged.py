"""The privileged-state rung of issue 31: the VLA's diffusion expert on proprioception + object
poses (no images), trained on scripted demos of one task and run closed loop.

  python studies/vla_privileged.py --task banana_to_bowl --demos 50 --steps 3000 --trials 50 \
      --seed0 500 --json runs/vla_privileged.json

Demos: seeds ``--demo-seed`` upward (only successful expert episodes kept; no images, so they are
fast); trials: scene seeds ``--seed0`` upward (keep them clear of the demo seeds; tuning seeds
< 10000, report on >= 10000). Prints the trial table (success, collisions, false / missed grasps
with Wilson intervals) and writes the trial records, losses and config to ``--json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from jaxemg import config as C  # noqa: E402
from jaxemg.policy import state_policy as SP  # noqa: E402
from jaxemg.sim import expert as E  # noqa: E402
from jaxemg.trials import rollout as R  # noqa: E402
from jaxemg.trials import summary as S  # noqa: E402


def demos(task: str, n: int, seed0: int) -> list[dict]:
    """``n`` successful expert episodes of ``task`` from seed ``seed0`` upward (no images)."""
    cfg, out, seed = E.ScriptedExpertConfig(image_size=(0, 0)), [], seed0
    while len(out) < n:
        ep = E.run_episode(task, seed, cfg)
        seed += 1
        if ep.success:
            out.append({"proprio": ep.proprio, "object_poses": ep.object_poses, "actions": ep.actions})
        if seed - seed0 > 3 * n:
            raise RuntimeError(f"the expert succeeded in only {len(out)} of {seed - seed0} {task} episodes")
    return out


def train(cfg: SP.StatePolicyConfig, data: dict, steps: int, batch: int, lr: float, seed: int):
    """(params, stats, losses every 100 steps) after ``steps`` Adam steps on ``data``."""
    stats = SP.fit_stats(data)
    key = jax.random.PRNGKey(seed)
    params = SP.init(cfg, data["state"].shape[1], jax.random.fold_in(key, 0))
    tx = optax.adamw(lr, weight_decay=1e-6)
    opt_state, step = tx.init(params), SP.make_train_step(cfg, tx)
    rng, n, losses = np.random.default_rng(seed), len(data["proprio"]), []
    for s in range(steps):
        idx = rng.integers(0, n, batch)
        b = {k: v[idx] for k, v in data.items()}
        params, opt_state, loss = step(params, opt_state, stats, b, jax.random.fold_in(key, s + 1))
        if (s + 1) % 100 == 0 or s + 1 == steps:
            losses.append((s + 1, float(loss)))
            print(f"\rstep {s + 1}/{steps} loss {float(loss):.4f}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return params, stats, losses


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="banana_to_bowl")
    ap.add_argument("--demos", type=int, default=50, help="successful expert demos")
    ap.add_argument("--demo-seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed0", type=int, default=500, help="first trial scene seed")
    ap.add_argument("--execute", type=int, default=R.RolloutConfig().execute, help="actions executed per chunk")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    cfg = SP.StatePolicyConfig()
    t0 = time.time()
    eps = demos(args.task, args.demos, args.demo_seed)
    data = SP.samples(eps, cfg.expert.chunk)
    print(f"{len(eps)} demos, {len(data['proprio'])} samples, state size {data['state'].shape[1]} "
          f"({time.time() - t0:.0f} s)", file=sys.stderr)
    params, stats, losses = train(cfg, data, args.steps, args.batch, args.lr, args.seed)
    actor = SP.StateActor(cfg, params, stats, seed=args.seed)
    trials = S.evaluate_methods({"state": actor}, [args.task], args.trials, args.seed0,
                                R.RolloutConfig(execute=args.execute))
    rows = S.summarize(trials)
    print(S.markdown(rows))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "config": C.to_dict(cfg), "demo_samples": len(data["proprio"]),
                       "losses": losses, "summary": rows, "trials": trials,
                       "wall_s": time.time() - t0}, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
