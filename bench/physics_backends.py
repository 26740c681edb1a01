"""Env steps/s of PostureEnv per physics backend (MJX vs C MuJoCo behind pure_callback).

Times ``jit(lax.scan(vmap(env.step_autoreset)))`` over ``--steps`` control steps with random
actions and the default config (full domain randomization), for each batch size and backend,
and prints a markdown table with the CPU model, date and git commit. Each (backend, size)
runs in its own subprocess, so one measurement's memory and thread pools do not slow the next
(measured: C MuJoCo at 1024 envs ran 1.8x slower right after MJX in the same process).

  PYTHONPATH=. python bench/physics_backends.py [--sizes 64 256 1024] [--backends mjx mujoco]
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bench._common import commit, cpu_model  # noqa: E402
from jaxemg.config import apply_overrides  # noqa: E402
from jaxemg.posture.config import PostureEnvConfig  # noqa: E402
from jaxemg.posture.env import PostureEnv  # noqa: E402


def git_commit() -> str:
    return commit()


def bench(backend: str, n: int, steps: int, repeats: int) -> dict:
    env = PostureEnv(apply_overrides(PostureEnvConfig(), [f"physics.backend={backend}"]))
    reset = jax.jit(jax.vmap(env.reset))

    @jax.jit
    def rollout(state, actions):
        def body(s, a):
            s = jax.vmap(env.step_autoreset)(s, a)
            return s, s.reward
        return jax.lax.scan(body, state, actions)

    key = jax.random.PRNGKey(0)
    state = jax.block_until_ready(reset(jax.random.split(key, n)))
    acts = [jax.random.uniform(jax.random.fold_in(key, r), (steps, n, 13), minval=-1.0, maxval=1.0)
            for r in range(repeats + 1)]
    t0 = time.perf_counter()
    state, rew = jax.block_until_ready(rollout(state, acts[0]))  # compile + first run
    first = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        state, rew = jax.block_until_ready(rollout(state, acts[r + 1]))
        times.append(time.perf_counter() - t0)
    assert bool(jnp.all(jnp.isfinite(rew))), f"{backend}: non-finite rewards"
    best = min(times)
    return dict(backend=backend, n=n, compile_s=first - best, sec=best, env_sps=n * steps / best,
                phys_sps=n * steps * env.n_substeps / best)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--backends", nargs="+", default=["mjx", "mujoco"], choices=["mjx", "mujoco"])
    ap.add_argument("--steps", type=int, default=50, help="control steps per scan")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls after the compiling one (best is reported)")
    ap.add_argument("--one", nargs=2, metavar=("BACKEND", "ENVS"), help=argparse.SUPPRESS)  # subprocess mode
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(bench(args.one[0], int(args.one[1]), args.steps, args.repeats)))
        return
    rows = []
    for n in args.sizes:
        for b in args.backends:
            cmd = [sys.executable, os.path.abspath(__file__), "--one", b, str(n), "--steps", str(args.steps),
                   "--repeats", str(args.repeats)]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                sys.exit(f"{b} {n} envs failed:\n{res.stderr[-3000:]}")
            r = json.loads(res.stdout.strip().splitlines()[-1])
            rows.append(r)
            print(f"# {b:6s} {n:5d} envs: {r['env_sps']:9.0f} env steps/s  (compile ~{r['compile_s']:.1f} s)",
                  flush=True)
    print()
    print(f"CPU: {cpu_model()} ({os.cpu_count()} cores); date {datetime.date.today().isoformat()}; "
          f"commit {git_commit()}; jax {jax.__version__}, mujoco {mujoco.__version__}")
    print(f"`jit(scan(vmap(PostureEnv.step_autoreset)))`, {args.steps} control steps per call, random actions, "
          f"default config (full DR); best of {args.repeats} calls after the compiling one.")
    print()
    print("| backend | envs | env steps/s | physics steps/s | s per call | compile + first call, s | speed-up vs mjx |")
    print("|---|---|---|---|---|---|---|")
    base = {r["n"]: r["env_sps"] for r in rows if r["backend"] == "mjx"}
    for r in rows:
        up = f"{r['env_sps'] / base[r['n']]:.1f}x" if r["n"] in base else "-"
        print(f"| {r['backend']} | {r['n']} | {r['env_sps']:,.0f} | {r['phys_sps']:,.0f} | {r['sec']:.2f} | "
              f"{r['compile_s'] + r['sec']:.1f} | {up} |")


if __name__ == "__main__":
    main()
