"""PPO training throughput vs the raw ``mjx.step`` ceiling, and time-to-success of a training run.

Part 1 (throughput): ``jit(trainer.update)`` of the config (rollout of ``num_envs`` x
``unroll_length`` env steps with the full env, GAE, ``update_epochs`` x ``num_minibatches``
SGD steps) timed over ``--iters`` iterations after compilation; the ceiling is
``bench/posture_env.py``'s raw ``vmap(mjx.step)`` scan on the same model with the same env
count and the same number of control steps, measured in the same process, at full float32
matmul precision like the env's physics (``--ceiling-precisions highest,default`` also times it at
JAX's default, TF32 on Hopper GPUs: the cost of full precision in the raw physics).
ratio = training env steps/s x substeps / raw physics steps/s (the first ceiling).

Part 2 (``--train-minutes M``): keeps training from the same state for M minutes of wall time
and logs, per iteration, wall time, env steps, episode return and the fraction of the episodes
ending in the rollout that ended in success (``episode_success``: the env's success conditions
at the time-out step, see ``jaxemg/posture/env.py``); reports the first time its 5-iteration mean
reaches ``--success-goal``.

  python bench/posture_train.py                                   # configs/posture_gpu.py
  python bench/posture_train.py --train-minutes 6 --csv out.csv
  python bench/posture_train.py --config configs/posture_cpu.py --set ppo.num_envs=64  # CPU check
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, table  # noqa: E402
from bench.posture_env import make_raw, raw_data  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg.posture.env import PostureEnv, end_fraction, episode_success  # noqa: E402
from jaxemg.rl.ppo import make_train  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/posture_gpu.py")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--iters", type=int, default=5, help="timed training iterations (part 1)")
    p.add_argument("--train-minutes", type=float, default=0.0, help="part 2: train this long, log success")
    p.add_argument("--success-goal", type=float, default=0.9)
    p.add_argument("--stop-after-goal", type=float, default=-1.0,
                   help="part 2: stop this many seconds after the goal is reached (< 0: train the full time)")
    p.add_argument("--csv", default=None, help="part 2 log (CSV)")
    p.add_argument("--json", default=None, help="write all results as JSON here")
    p.add_argument("--ceiling-precisions", default="highest",
                   help="matmul precisions of the raw mjx.step ceiling, comma-separated (the first sets the ratio)")
    args = p.parse_args(argv)

    cfg = C.apply_overrides(C.load_config_file(args.config), args.overrides)
    env = PostureEnv(cfg.env)
    trainer = make_train(env, cfg.ppo)
    info = machine()
    n, T = cfg.ppo.num_envs, cfg.ppo.unroll_length
    batch = n * T

    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.PRNGKey(cfg.run.seed)))
    update = jax.jit(trainer.update)
    state, m = jax.block_until_ready(update(state))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.iters):
        t = time.perf_counter()
        state, m = jax.block_until_ready(update(state))
        times.append(time.perf_counter() - t)
    train_sps = batch / float(np.median(times))

    data = raw_data(env, n)
    ceilings = {}
    for prec in args.ceiling_precisions.split(","):
        raw = make_raw(env, T, prec)
        jax.block_until_ready(raw(data, jax.random.PRNGKey(2)))
        raw_t = []
        for i in range(3):
            t = time.perf_counter()
            jax.block_until_ready(raw(data, jax.random.PRNGKey(3 + i)))
            raw_t.append(time.perf_counter() - t)
        ceilings[prec] = batch * env.n_substeps / min(raw_t)
        print(f"raw mjx.step ceiling at matmul precision {prec}: {ceilings[prec]:,.0f} physics steps/s", flush=True)
    raw_pps = next(iter(ceilings.values()))
    ratio = train_sps * env.n_substeps / raw_pps
    result = {"machine": info, "config": args.config, "overrides": args.overrides, "num_envs": n,
              "unroll_length": T, "update_epochs": cfg.ppo.update_epochs, "num_minibatches": cfg.ppo.num_minibatches,
              "substeps": env.n_substeps, "train_env_steps_per_s": train_sps, "raw_physics_steps_per_s": raw_pps,
              "ratio": ratio, "ceilings_by_precision": ceilings, "compile_s": compile_s, "iteration_s_median": float(np.median(times))}
    print(f"Machine: {info['device']}; CPU {info['cpu']}; jax {info['jax']}; {info['date']}; commit {info['commit']}")
    print(table(["config", "envs x unroll", "training env steps/s (incl. PPO)", "= physics steps/s",
                 "raw mjx.step physics steps/s", "ratio", "s / iteration", "compile s"],
                [[args.config, f"{n} x {T}", f"{train_sps:,.0f}", f"{train_sps * env.n_substeps:,.0f}",
                  f"{raw_pps:,.0f}", f"{ratio:.0%}", f"{np.median(times):.2f}", f"{compile_s:.0f}"]]), flush=True)

    if args.train_minutes > 0:
        rows, start = [], time.perf_counter()
        reached = None
        log = open(args.csv, "w", newline="") if args.csv else None  # written row by row: a killed run keeps its log
        writer = None
        while time.perf_counter() - start < 60 * args.train_minutes and int(state.iteration) < cfg.ppo.num_iterations:
            state, m = update(state)
            m = jax.device_get(m)
            wall = time.perf_counter() - start
            row = {"iteration": int(state.iteration), "wall_s": wall, "env_steps": int(state.env_steps),
                   "episode_return": float(m.get("episode_return", np.nan)), "episode_success": episode_success(m),
                   "reachable": float(m.get("env/reachable", np.nan)), "fell": float(m.get("env/fell", np.nan)),
                   "stance_dist": float(m.get("env/stance_dist", np.nan))}
            for k in sorted(m):  # per success condition: fraction of the ended episodes passing it
                if k.startswith("env/pass_") and k.endswith("_end"):
                    row[k[len("env/"):]] = end_fraction(m, k)
            if "env/late_push_end" in m:  # episodes pushed in their last second, and success without them
                row["late_push"] = end_fraction(m, "env/late_push_end")
                row["height_err_end"] = end_fraction(m, "env/height_err_end")
                rest = float(m["env/episode_end"]) - float(m["env/late_push_end"])
                row["success_no_late_push"] = ((float(m["env/success_end"]) - float(m["env/success_late_push_end"]))
                                               / rest if rest > 0 else float("nan"))
            rows.append(row)
            if log is not None:
                if writer is None:
                    writer = csv.DictWriter(log, fieldnames=list(row))
                    writer.writeheader()
                writer.writerow(row)
                log.flush()
            recent = [r["episode_success"] for r in rows[-5:]]
            if reached is None and len(recent) == 5 and np.nanmean(recent) >= args.success_goal:
                reached = row
            if reached is not None and args.stop_after_goal >= 0 and wall - reached["wall_s"] >= args.stop_after_goal:
                break
            if row["iteration"] % 10 == 0:
                print(f"it {row['iteration']} {wall:6.0f}s steps {row['env_steps']:,} return {row['episode_return']:.2f} "
                      f"success {row['episode_success']:.3f} reachable {row['reachable']:.3f} "
                      f"stance_dist {row['stance_dist']:.3f} pass "
                      + " ".join(f"{k[5:-4]} {v:.2f}" for k, v in row.items() if k.startswith("pass_"))
                      + (f" late_push {row['late_push']:.2f} success_no_late_push {row['success_no_late_push']:.3f}"
                         f" height_err_end {100 * row['height_err_end']:+.2f} cm" if "late_push" in row else ""), flush=True)
        result["training"] = {"rows": len(rows), "final": rows[-1] if rows else None, "reached_goal": reached,
                              "success_goal": args.success_goal, "minutes": args.train_minutes}
        print(f"success goal {args.success_goal}: " + (f"reached at iteration {reached['iteration']}, "
              f"{reached['wall_s']:.0f} s, {reached['env_steps']:,} env steps" if reached else "not reached") +
              (f"; final success {rows[-1]['episode_success']:.3f} at {rows[-1]['wall_s']:.0f} s" if rows else ""))
        if log is not None:
            log.close()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
