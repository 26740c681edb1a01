"""The deployed control step (jaxemg.system.deployed_step): latency per posture tick and per
chunk tick, against its parts measured in the same run.

Rows: the jitted step on a tick that only runs the posture policy (observation, actor MLP,
blend, leg targets, the arm's action read from the chunk), on a tick that also samples a VLA
chunk (``lax.cond``), and the peers: the numpy posture controller of the export (what
``PostureDriver.command`` runs per tick, without reading MjData) and
:func:`jaxemg.policy.model.sample_actions` alone. Ratios: step / numpy posture, chunk tick /
sample alone (the fusion's overhead). Parameters are random where they are not given (latency
does not depend on their values); ``--hidden`` replaces the export's actor by a random one of
that architecture (the posture configs' sizes: cpu 128,128,64, the default 256,128,64).

  PYTHONPATH=. python bench/deployed_step.py --posture EXPORT_DIR --vla config:configs/policy_eval_cpu.py
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import machine, machine_line, table, time_calls, write_json  # noqa: E402
from bench.vla_latency import policy_config  # noqa: E402
from jaxemg.export.runtime import PolicyWeights, PostureController  # noqa: E402
from jaxemg.policy import model as M  # noqa: E402
from jaxemg.system import deployed_step as D  # noqa: E402
from jaxemg.system.posture_driver import PostureExport  # noqa: E402


def _random_actor(export: PostureExport, hidden: tuple[int, ...]) -> PostureExport:
    rng = np.random.default_rng(0)
    n = int(export.manifest.observation["size"])
    dims = (n, *hidden)
    f = lambda *s: (rng.standard_normal(s) / np.sqrt(s[0])).astype(np.float32)  # noqa: E731
    w = PolicyWeights(hidden=tuple((f(a, b), np.zeros(b, np.float32)) for a, b in zip(dims[:-1], dims[1:])),
                      loc=(f(dims[-1], 12), np.zeros(12, np.float32)), switch=(f(dims[-1], 1), np.zeros(1, np.float32)),
                      activation="elu", obs_mean=np.zeros(n, np.float32), obs_std=np.ones(n, np.float32),
                      obs_clip=5.0, log_std=np.zeros(12, np.float32))
    return dataclasses.replace(export, policy=w)


def measure(export: PostureExport, vla: str, execute: int, repeats: int) -> dict:
    net = D.PostureNet.from_export(export)
    cfg = policy_config(vla, "float32", "last5")
    key = jax.random.PRNGKey(0)
    params = M.init_stage2(cfg, jax.random.fold_in(key, 1), M.init_stage1(cfg, key))
    stats = M.identity_stats(cfg, pose=True)
    obs, cues = M.random_inputs(cfg, 1, jax.random.fold_in(key, 2))
    arm = D.ArmObs(images=obs.images[0], proprio=obs.proprio[0], instruction=obs.instruction[0],
                   cues=jax.tree_util.tree_map(lambda x: x[0], cues))
    step = D.make_deployed_step(net, cfg, True, params, stats, execute, 1 / 30)
    rng = np.random.default_rng(1)
    s = D.Sensors(gravity=np.float32([0, 0, -1]), gyro=rng.standard_normal(3).astype(np.float32),
                  leg_pos=rng.standard_normal(12).astype(np.float32), leg_vel=rng.standard_normal(12).astype(np.float32),
                  arm_pos=np.zeros(6, np.float32), target=np.float32([0.4, 0, 0.1]), stance_err=np.zeros(3, np.float32),
                  target_height=np.float32(0.35), stance_mode=np.float32(0.0))
    s = jax.tree_util.tree_map(jnp.asarray, s)
    t0 = time.perf_counter()
    fresh = D.initial_state(0, cfg.expert.chunk, key)
    jax.block_until_ready(step(fresh, s, arm))
    compile_s = time.perf_counter() - t0
    warm, _ = step(fresh, s, arm)                         # a chunk sampled: the next ticks only read it
    posture_tick = time_calls(lambda: step(warm, s, arm)[1].legs, repeats=repeats)[1]
    chunk_tick = time_calls(lambda: step(fresh, s, arm)[1].legs, repeats=max(3, repeats // 10))[1]
    sample = jax.jit(lambda p, o, c, k: M.sample_actions(cfg, True, p, stats, o, c, k))
    sample_s = time_calls(lambda: sample(params, obs, cues, key), repeats=max(3, repeats // 10))[1]
    ref = PostureController(export.manifest, export.policy)
    ref.reset(0)
    o = ref.observation(*(np.asarray(x) for x in (s.gravity, s.gyro, s.leg_pos, s.leg_vel, s.arm_pos, s.target,
                                                  s.stance_err)), target_height=0.35, stance_mode=0.0)
    numpy_step = (lambda: ref.act(o)) if export.policy is not None else (lambda: ref.apply(np.zeros(13, np.float32)))
    numpy_s = time_calls(numpy_step, repeats=repeats)[1]
    hidden = [int(b.shape[0]) for _, b in net.hidden]
    return {"vla": vla, "image_size": list(cfg.obs.image_size), "actor_hidden": hidden, "execute": execute,
            "compile_s": compile_s, "posture_tick_ms": 1e3 * posture_tick, "chunk_tick_ms": 1e3 * chunk_tick,
            "numpy_posture_ms": 1e3 * numpy_s, "sample_alone_ms": 1e3 * sample_s}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--posture", required=True, help="posture export directory")
    ap.add_argument("--hidden", default="", help="random actor of these hidden sizes, e.g. 256,128,64 (default: the export's)")
    ap.add_argument("--vla", default="config:configs/policy_eval_cpu.py", help="comma list of sizes or config:FILE (bench/vla_latency.py)")
    ap.add_argument("--execute", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    export = PostureExport.load(args.posture, "policy")
    if args.hidden:
        export = _random_actor(export, tuple(int(h) for h in args.hidden.split(",")))
    info = machine()
    print(machine_line(info), flush=True)
    rows = [measure(export, v, args.execute, args.repeats) for v in args.vla.split(",") if v]
    print(table(["VLA", "image", "actor", "posture tick ms", "numpy posture ms", "ratio", "chunk tick ms",
                 "sample alone ms", "ratio", "compile s"],
                [[r["vla"], "x".join(map(str, r["image_size"])), ",".join(map(str, r["actor_hidden"])),
                  f"{r['posture_tick_ms']:.3f}", f"{r['numpy_posture_ms']:.3f}",
                  f"{r['posture_tick_ms'] / r['numpy_posture_ms']:.2f}", f"{r['chunk_tick_ms']:.1f}",
                  f"{r['sample_alone_ms']:.1f}", f"{r['chunk_tick_ms'] / r['sample_alone_ms']:.2f}",
                  f"{r['compile_s']:.1f}"] for r in rows]))
    write_json(args.json, {"machine": info, "args": vars(args), "rows": rows})
    return rows


if __name__ == "__main__":
    main()
