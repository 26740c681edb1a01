"""Throughput of the full PostureEnv vs the raw ``mjx.step`` ceiling on the same model.

Full env: ``jit(scan(vmap(env.step_autoreset)))`` with uniform random actions, full domain
randomization (per-env models), pushes, latency, observation noise and auto-reset.
Ceiling: ``jit(scan(vmap(mjx.step)))`` on the nominal model of the same env, with random
leg targets held for each control period, at full float32 matmul precision like the env's physics
(``jaxemg.precision``; ``make_raw(..., precision="default")`` gives JAX's default, TF32 on Hopper).
ratio = env steps/s x substeps / physics steps/s.

  python bench/posture_env.py --envs 64,256,1024          # CPU
  python bench/posture_env.py --envs 1024,4096,8192       # GPU
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from bench._common import machine, table, timed  # noqa: E402
from jaxemg.posture.env import PostureEnv  # noqa: E402
from jaxemg.posture.mjx_import import mjx  # noqa: E402


def make_full(env: PostureEnv, steps: int):
    @jax.jit
    def run(state, key):
        def body(carry, _):
            s, k = carry
            k, ka = jax.random.split(k)
            a = jax.random.uniform(ka, (s.obs.shape[0], env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step_autoreset)(s, a)
            return (s, k), s.reward.mean()
        (state, key), r = jax.lax.scan(body, (state, key), None, length=steps)
        return state, r
    return run


def make_raw(env: PostureEnv, steps: int, precision: str = "highest"):
    """jit(scan(vmap(mjx.step))) over ``steps`` control periods, traced under
    ``jax.default_matmul_precision(precision)``."""
    mx = env.physics.model
    n_sub = env.n_substeps
    stand = jnp.asarray(env.info.targets[0])
    arm = jnp.asarray(env.info.arm_stow)

    def run(data, key):
        def control(carry, _):
            d, k = carry
            k, ka = jax.random.split(k)
            legs = stand + 0.3 * jax.random.uniform(ka, (d.qpos.shape[0], 12), minval=-1.0, maxval=1.0)
            ctrl = jnp.concatenate([legs, jnp.broadcast_to(arm, (legs.shape[0], 6)), jnp.zeros((legs.shape[0], 2))], 1)
            d = d.replace(ctrl=ctrl)
            d = jax.lax.fori_loop(0, n_sub, lambda _, x: jax.vmap(mjx.step, in_axes=(None, 0))(mx, x), d)
            return (d, k), d.qpos[:, 2].mean()
        (data, key), z = jax.lax.scan(control, (data, key), None, length=steps)
        return data, z

    def traced(data, key):
        with jax.default_matmul_precision(precision):
            return run(data, key)
    return jax.jit(traced)


def raw_data(env: PostureEnv, n: int):
    d0 = mjx.make_data(env.physics.model)
    qpos = jnp.asarray(env.info.keyframe_qpos[0], jnp.float32)
    d0 = d0.replace(qpos=qpos)
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), d0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="64,256,1024", help="comma-separated env counts")
    p.add_argument("--steps", type=int, default=50, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default=None, help="also write results as JSON here")
    args = p.parse_args(argv)
    env = PostureEnv()
    info = machine()
    full, raw = make_full(env, args.steps), make_raw(env, args.steps)
    rows, results = [], []
    for n in [int(x) for x in args.envs.split(",")]:
        state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
        c_env, t_env, _ = timed(full, state, jax.random.PRNGKey(1), repeats=args.repeats)
        c_raw, t_raw, _ = timed(raw, raw_data(env, n), jax.random.PRNGKey(2), repeats=args.repeats)
        env_sps = n * args.steps / t_env
        raw_pps = n * args.steps * env.n_substeps / t_raw
        ratio = env_sps * env.n_substeps / raw_pps
        results.append(dict(envs=n, env_steps_per_s=env_sps, env_physics_steps_per_s=env_sps * env.n_substeps,
                            raw_physics_steps_per_s=raw_pps, ratio=ratio, compile_env_s=c_env, compile_raw_s=c_raw))
        rows.append([n, f"{env_sps:,.0f}", f"{env_sps * env.n_substeps:,.0f}", f"{raw_pps:,.0f}", f"{ratio:.0%}",
                     f"{c_env:.0f} / {c_raw:.0f}"])
        print(f"envs={n}: env {env_sps:,.0f} steps/s, raw {raw_pps:,.0f} physics steps/s, ratio {ratio:.0%}", flush=True)
    print()
    print(f"Machine: {info['device']}; CPU {info['cpu']}; jax {info['jax']}; {info['date']}; commit {info['commit']}")
    print(f"{env.n_substeps} physics substeps per control step, {args.steps} control steps per timed call, best of {args.repeats}")
    print()
    print(table(["envs", "full env steps/s", "= physics steps/s", "raw mjx.step physics steps/s", "ratio",
                 "compile s (env / raw)"], rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "substeps": env.n_substeps, "results": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
