"""Data-parallel PPO scaling: env steps/s including PPO updates on 1, 2, 4, 8 devices.

Weak scaling at a fixed per-device env count: for each device count N (counts above the
available local devices are skipped with a message), the config's ``ppo.num_envs`` becomes
``N * --envs-per-device`` (everything else as in ``--config`` / ``--set``: unroll length,
epochs, minibatch count, so a minibatch holds N times the samples and an iteration makes the
same number of Adam steps). One iteration = the runner's update: ``jit(trainer.update)`` on
one device, :func:`jaxemg.rl.sharding.make_update` (shard_map over the mesh of the first N
devices) otherwise: rollout, GAE, normalizers and all SGD steps with gradient all-reduces.
After one compiling call, ``--iters`` iterations are timed; steps/s = num_envs x unroll_length
/ median iteration time; efficiency = steps/s(N) / (N x steps/s(1)).

  python bench/scaling.py                         # configs/posture_gpu.py, 8,192 envs per GPU, 1,2,4,8
  python bench/scaling.py --devices 1,2,4,8 --envs-per-device 4096 --iters 5 --json out.json
  XLA_FLAGS=--xla_force_host_platform_device_count=2 python bench/scaling.py --devices 1,2 \\
      --config configs/posture_cpu.py --envs-per-device 16 --iters 2 --set ppo.unroll_length=8  # CPU smoke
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

from bench._common import machine, machine_line, table  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg.posture.env import PostureEnv  # noqa: E402
from jaxemg.rl import sharding  # noqa: E402
from jaxemg.rl.ppo import make_train  # noqa: E402


def measure(env, ppo_cfg, n_devices: int, iters: int, seed: int = 0) -> dict:
    """Compile + ``iters`` timed iterations on the first ``n_devices`` local devices."""
    trainer = make_train(env, ppo_cfg)
    t0 = time.perf_counter()
    state = jax.jit(trainer.init)(jax.random.PRNGKey(seed))
    if n_devices == 1:
        update = jax.jit(trainer.update)
    else:
        mesh = sharding.make_mesh(jax.local_devices()[:n_devices])
        update = sharding.make_update(trainer, mesh)
        state = sharding.put_state(state, mesh)
    state, m = jax.block_until_ready(update(state))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(iters):
        t = time.perf_counter()
        state, m = jax.block_until_ready(update(state))
        times.append(time.perf_counter() - t)
    dt = float(np.median(times))
    return {"devices": n_devices, "num_envs": ppo_cfg.num_envs, "unroll_length": ppo_cfg.unroll_length,
            "steps_per_s": ppo_cfg.batch_size / dt, "iteration_s_median": dt, "iteration_s": times,
            "compile_s": compile_s, "nonfinite": bool(m["nonfinite"])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/posture_gpu.py")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--devices", default="1,2,4,8", help="comma-separated device counts (default 1,2,4,8)")
    p.add_argument("--envs-per-device", type=int, default=8192, metavar="N")
    p.add_argument("--iters", type=int, default=5, help="timed iterations per device count")
    p.add_argument("--json", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)

    cfg = C.apply_overrides(C.load_config_file(args.config), args.overrides)
    env = PostureEnv(cfg.env)
    available = jax.local_device_count()
    counts = sorted({int(c) for c in args.devices.split(",")})
    rows = []
    for n in counts:
        if n > available:
            print(f"skipping {n} devices: only {available} available", flush=True)
            continue
        ppo_cfg = C.override(cfg.ppo, f"num_envs={n * args.envs_per_device}")
        r = measure(env, ppo_cfg, n, args.iters, cfg.run.seed)
        rows.append(r)
        print(f"{n} device(s): {r['steps_per_s']:,.0f} env steps/s ({r['iteration_s_median']:.3f} s / iteration, "
              f"compile {r['compile_s']:.0f} s)", flush=True)
    base = next((r["steps_per_s"] for r in rows if r["devices"] == 1), None)
    for r in rows:
        r["efficiency"] = None if base is None else r["steps_per_s"] / (r["devices"] * base)
    info = machine()
    print(machine_line(info))
    print(table(["devices", "envs (per device)", "env steps/s (incl. PPO)", "speed-up", "efficiency",
                 "s / iteration", "compile s"],
                [[r["devices"], f"{r['num_envs']:,} ({args.envs_per_device:,})", f"{r['steps_per_s']:,.0f}",
                  "-" if base is None else f"{r['steps_per_s'] / base:.2f}x",
                  "-" if r["efficiency"] is None else f"{r['efficiency']:.0%}",
                  f"{r['iteration_s_median']:.3f}", f"{r['compile_s']:.0f}"] for r in rows]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "config": args.config, "overrides": args.overrides,
                       "envs_per_device": args.envs_per_device, "iters": args.iters, "available_devices": available,
                       "results": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
