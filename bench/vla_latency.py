"""VLA chunk latency: observation encoding + semantic injector + 10 DDIM steps, batch 1.

One jitted call of :data:`jaxemg.policy.model.sample_actions` (stage-2 policy: the observation
encoder, E_img / E_pose on the grounding cues, Proj, adapters after the injected blocks, and
the ScaleDP expert inside the DDIM ``lax.scan``) from a raw observation (2 wrist frames,
proprio, instruction embedding) and the cues to the denormalised (1, 15, 7) action chunk.
Per size and dtype: compile + first call, then ``--warmup`` calls, then the median (and min)
of ``--repeats`` calls, each with ``block_until_ready``. "encode" times the observation
encoder + semantic encoder alone (same protocol) to show what the expert costs.

bfloat16 rows store the parameters in bfloat16 (cast once before timing) and compute in
bfloat16 (LayerNorm statistics, softmax and the DDIM update stay float32). Parameters are
random (the init); timings do not depend on their values.

  PYTHONPATH=. python bench/vla_latency.py --sizes test,Ti,S --dtypes float32,bfloat16   # CPU
  PYTHONPATH=. python bench/vla_latency.py --sizes Ti,S,B,H --json out.json             # GPU
  PYTHONPATH=. python bench/vla_latency.py --sizes H --injected last5,all --json out.json  # adapters
  PYTHONPATH=. python bench/vla_latency.py --sizes config:configs/policy_eval_cpu.py    # a trained config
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

from bench._common import machine, machine_line, table, time_calls  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg.policy import model as M  # noqa: E402
from jaxemg.policy.config import InjectorConfig, PolicyConfig, expert_preset  # noqa: E402


def _encode(cfg: PolicyConfig, params, stats, obs, cues):
    model = M.Policy(cfg, True)
    return model.apply({"params": params}, M.normalize_observation(stats, obs), M.normalize_cues(stats, cues),
                       method=M.Policy.encode)


def policy_config(size: str, dtype: str, injected, layer_norm: str = "ordered") -> PolicyConfig:
    """The benchmarked policy: an expert preset ``size`` with the default encoders (96x128
    images), or ``config:FILE``, the ``policy`` of a training config (its image size, encoders
    and expert: the chunk time of a trained config); ``injected`` and ``dtype`` replace theirs."""
    if size.startswith("config:"):
        base = C.load_config_file(size[len("config:"):]).policy
        expert = dataclasses.replace(base.expert, layer_norm=layer_norm)
        return dataclasses.replace(base, expert=expert, injector=dataclasses.replace(base.injector, injected=injected),
                                   dtype=dtype).validate()
    expert = dataclasses.replace(expert_preset(size), layer_norm=layer_norm)
    return PolicyConfig(expert=expert, injector=InjectorConfig(injected=injected), dtype=dtype).validate()


def measure(size: str, dtype: str, injected, batch: int, warmup: int, repeats: int, encode: bool,
            layer_norm: str = "ordered") -> dict:
    cfg = policy_config(size, dtype, injected, layer_norm)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    params = M.init_stage2(cfg, jax.random.fold_in(key, 1), M.init_stage1(cfg, key))
    if dtype == "bfloat16":
        params = jax.tree_util.tree_map(lambda v: v.astype(jnp.bfloat16) if jnp.issubdtype(v.dtype, jnp.floating)
                                        else v, params)
    jax.block_until_ready(params)
    init_s = time.perf_counter() - t0
    stats = M.identity_stats(cfg, pose=True)        # a stage-2 run's statistics (r_t normalised too)
    obs, cues = M.random_inputs(cfg, batch, jax.random.fold_in(key, 2))
    sample_key = jax.random.PRNGKey(3)
    first, med, best = time_calls(lambda p, o, c, k: M.sample_actions(cfg, True, p, stats, o, c, k),
                                  (params, obs, cues, sample_key), warmup, repeats)
    row = {"size": size, "image_size": list(cfg.obs.image_size), "dtype": dtype, "layer_norm": layer_norm,
           "width": cfg.expert.width, "depth": cfg.expert.depth,
           "injected": list(cfg.injected_blocks), "params": M.count_params(params),
           "expert_params": M.count_params(params["expert"]), "batch": batch,
           "sample_steps": cfg.diffusion.sample_steps, "init_s": init_s, "compile_first_s": first,
           "chunk_ms_median": med * 1e3, "chunk_ms_min": best * 1e3}
    if encode:
        enc = jax.jit(_encode, static_argnums=0)
        _, emed, _ = time_calls(lambda p, o, c: enc(cfg, p, stats, o, c), (params, obs, cues), warmup, repeats)
        row["encode_ms_median"] = emed * 1e3
    return row


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="test,Ti,S", help="comma-separated expert sizes (test, Ti, S, B, L, H) "
                    "or config:FILE (a training config's policy, e.g. config:configs/policy_eval_cpu.py)")
    ap.add_argument("--dtypes", default="float32,bfloat16")
    ap.add_argument("--injected", default="last5", help='comma-separated injection modes ("none", "last5", "all")')
    ap.add_argument("--layer-norm", default="ordered", choices=["ordered", "native"],
                    help="expert LayerNorm statistics (ExpertConfig.layer_norm)")
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--no-encode", action="store_true", help="skip the encode-only timing")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    info = machine()
    print(machine_line(info), flush=True)
    rows = []
    for size in [s for s in args.sizes.split(",") if s]:
        for injected in [m for m in args.injected.split(",") if m]:
            for dtype in [d for d in args.dtypes.split(",") if d]:
                r = measure(size, dtype, injected, args.batch, args.warmup, args.repeats, not args.no_encode,
                            args.layer_norm)
                print(json.dumps(r), flush=True)
                rows.append(r)
    print()
    print(table(["size", "image", "d x L", "params (M)", "dtype", "LN", "injected", "chunk ms (median)", "min",
                 "encode ms", "compile s"],
                [[r["size"], "x".join(map(str, r["image_size"])), f"{r['width']} x {r['depth']}",
                  f"{r['params'] / 1e6:.1f}", r["dtype"], r["layer_norm"],
                  f"{len(r['injected'])} blocks", f"{r['chunk_ms_median']:.1f}", f"{r['chunk_ms_min']:.1f}",
                  f"{r['encode_ms_median']:.1f}" if "encode_ms_median" in r else "-",
                  f"{r['compile_first_s']:.1f}"] for r in rows]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "args": vars(args), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main()
