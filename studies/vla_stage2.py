"""Stage 2 of the image VLA (``train.py --set stage=2``'s job) in jitted ``lax.scan`` blocks with
the demos and their cues on the device: the GPU path of issue 31's acceptance pipeline, where
``train.py``'s step-per-call loop ran 29 steps/s on an H200 (5k steps: 174 s).

  python studies/vla_stage2.py --config configs/policy_eval_cpu.py --set demos_dir=DEMOS \\
      --set stage=2 --set init_from=runs/s1 --set "tasks=(banana_to_bowl,)" \\
      --set policy.injector.injected=last5 --set steps=5000 --run-dir runs/s2_last5

The config is ``train.py``'s (stage 2, ``init_from`` = a stage-1 run, ``stage2_demos`` per task
from ``demos_dir``, ``stage2_cues``, the optimizer, ``ema_decay``, ``normalize_pose``,
``batch_size``, ``steps``); as in ``train.py`` the policy is the stage-1 run's with this config's
injector, the frozen stage-1 weights stay bitwise unchanged (:func:`jaxemg.policy.model.stage2_optimizer`),
images are not shifted unless ``--shift`` (then the cue maps move with them), and the pose
normaliser is fitted on these demos. ``--set "stage2_trainable=(*,)"`` trains every parameter
and ``init_from`` may be a stage-2 run (continued with its injector): with both, a cue-aware
pass on many demos between stage 1 and the few-shot stage 2 (``studies/device_vla.sh``'s
``CUE_STEPS``). Unlike ``train.py``
each step draws its batch with replacement on the device (:mod:`jaxemg.policy.device_train`).
The run directory gets ``config.json`` and the final (EMA) weights as a policy checkpoint, the
format ``studies/vla.py --method L=RUN`` and ``evaluate`` read.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxemg import config as C  # noqa: E402
from jaxemg.policy import checkpoint as PC  # noqa: E402
from jaxemg.policy import device_data as DD  # noqa: E402
from jaxemg.policy import device_train as DT  # noqa: E402
from jaxemg.policy import model as M  # noqa: E402
from jaxemg.policy import training as TR  # noqa: E402
from jaxemg.policy.dataset import load_demos  # noqa: E402
from jaxemg.policy.train_state import init_train_state  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/policy_eval_cpu.py", help="a policy training config")
    ap.add_argument("--set", action="append", default=[], help="config override (as train.py's --set)")
    ap.add_argument("--block", type=int, default=1000, help="steps per jitted scan block")
    ap.add_argument("--shift", type=int, default=0, help="random image (and cue map) shift, pixels")
    ap.add_argument("--run-dir", required=True, help="the stage-2 run directory (created)")
    args = ap.parse_args(argv)
    try:
        cfg = C.apply_overrides(C.load_config_file(args.config), args.set)
        if cfg.stage != 2 or not cfg.demos_dir:
            raise C.ConfigError("studies/vla_stage2.py trains stage 2 from demos: set stage=2, init_from=RUN and "
                                "demos_dir=DIR")
        t0 = time.time()
        k_init, k_train = jax.random.split(jax.random.PRNGKey(cfg.run.seed))
        pcfg, params, stats = TR.stage2_start(cfg, k_init)
        cfg = dataclasses.replace(cfg, policy=pcfg)
        eps = load_demos(cfg.demos_dir, tuple(cfg.tasks), cfg.stage2_demos)
    except (C.ConfigError, ValueError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None
    os.makedirs(args.run_dir, exist_ok=True)
    C.save_json(cfg, os.path.join(args.run_dir, "config.json"), {"kind": "policy"})
    stats = TR.stage2_stats(cfg, stats, eps)
    demos = jax.device_put(DD.pack(pcfg, eps, cues=cfg.stage2_cues))
    tx = M.stage2_optimizer(TR.base_optimizer(cfg), params, cfg.stage2_trainable)
    n_train = sum(int(x.size) for x, lab in zip(jax.tree_util.tree_leaves(params),
                                                jax.tree_util.tree_leaves(M.stage2_labels(params, cfg.stage2_trainable)))
                  if lab == "train")
    ts = init_train_state(params, tx)
    block = min(args.block, cfg.steps)
    if cfg.steps % block:
        raise SystemExit(f"error: steps {cfg.steps} is not a multiple of --block {block}")
    if n_train == 0:
        raise SystemExit(f"error: stage2_trainable {cfg.stage2_trainable} matches no parameter")
    loop = DT.make_train_loop(pcfg, tx, cfg.batch_size, block, args.shift, cfg.ema_decay, semantic=True)
    print(f"stage 2: {len(eps)} episodes ({len(cfg.tasks)} tasks), {demos.size} samples, injected "
          f"{pcfg.injector.injected}, {n_train:,} of {M.count_params(params):,} parameters trained, "
          f"{cfg.steps} steps x {cfg.batch_size} on {jax.devices()[0].device_kind}",
          file=sys.stderr)
    losses, done, t1 = [], 0, time.time()
    while done < cfg.steps:
        ts, ls = loop(ts, stats, demos, jax.random.fold_in(k_train, done + 1))
        done += block
        losses.append((done, float(jnp.mean(ls))))
        if not jnp.isfinite(losses[-1][1]):
            raise SystemExit(f"error: stage 2 diverged by step {done} (mean loss {losses[-1][1]})")
        print(f"step {done}/{cfg.steps} loss {losses[-1][1]:.4f} ({time.time() - t1:.0f} s)", file=sys.stderr)
    weights = ts.ema if cfg.ema_decay > 0 else ts.params
    PC.save(args.run_dir, done, pcfg, 2, jax.device_get(weights), jax.device_get(stats),
            {"step": done, "study": "vla_stage2", "train_config": C.to_dict(cfg)}, None)
    out = {"run_dir": args.run_dir, "losses": losses, "train_s": time.time() - t1, "wall_s": time.time() - t0}
    with open(os.path.join(args.run_dir, "stage2.json"), "w") as f:
        json.dump(out, f, indent=1)
    print(f"run directory: {args.run_dir} ({out['train_s']:.0f} s of training)", file=sys.stderr)
    return out


if __name__ == "__main__":
    main()
