"""The privileged-state rung of issue 31: the VLA's diffusion expert on proprioception + object
poses (no images), trained on scripted demos of one task and run closed loop.

  python studies/vla_privileged.py --task banana_to_bowl --demos 50 --steps 3000 --trials 50 \\
      --seed0 500 --json runs/vla_privileged.json

Demos: seeds ``--demo-seed`` upward (only successful expert episodes kept; no images, so they are
fast; ``--workers`` processes; ``--demo-cache FILE.npz`` keeps them for the next run); training:
``--steps`` Adam steps in jitted ``lax.scan`` blocks on the default JAX device (a GPU runs the
policy's matmuls at JAX's default precision, TF32 on Hopper: a network, not geometry), with an
optional warm-up + cosine schedule and EMA weights; trials: at every ``--eval-at`` step, each
``--modes`` entry ("execK": receding horizon, K actions per chunk; "ens": temporal ensembling,
:mod:`jaxemg.trials.ensemble`) on scene seeds ``--seed0`` upward (keep them clear of the demo
seeds; tuning seeds < 10000, report on >= 10000), run by ``--workers`` CPU processes. Prints
one table per evaluation and writes every trial, the losses and the config to ``--json``.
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
import numpy as np  # noqa: E402
from flax import serialization  # noqa: E402

from jaxemg import config as C  # noqa: E402
from jaxemg.policy import normalizer as N  # noqa: E402
from jaxemg.policy import state_policy as SP  # noqa: E402
from jaxemg.policy.config import EXPERT_PRESETS, ExpertConfig  # noqa: E402
from jaxemg.policy.train_state import init_train_state  # noqa: E402
from jaxemg.parallel import cpu_pool  # noqa: E402
from jaxemg.sim import demos as DM  # noqa: E402
from jaxemg.sim import expert as E  # noqa: E402
from jaxemg.trials import ensemble as TE  # noqa: E402
from jaxemg.trials import rollout as R  # noqa: E402
from jaxemg.sim import task_scene as TS  # noqa: E402
from jaxemg.trials import summary as S  # noqa: E402
from jaxemg.trials.trace import grasp_trace  # noqa: E402
from studies.train_args import add_training_args, optimizer  # noqa: E402


DEMO_KEYS = ("proprio", "object_poses", "pad_pos", "actions")
"""The per-episode arrays the state policy trains on (and the demo cache holds)."""


def demos(task: str, n: int, seed0: int, workers: int = 1, expert: dict | None = None) -> list[dict]:
    """``n`` successful expert episodes of ``task``: the first ``n`` successes of seeds
    ``seed0, seed0 + 1, ...`` (no images; ``jaxemg.sim.demos.generate`` in ``workers`` processes)."""
    cfg, eps = E.ScriptedExpertConfig(image_size=(0, 0), **(expert or {})), []
    with cpu_pool(workers) as ex:
        s = DM.generate(task, n, None, seed0, cfg, executor=ex, batch=2 * workers, episodes_out=eps)
    if s["kept"] < n:
        raise RuntimeError(f"the expert succeeded in only {s['kept']} of {s['tried']} {task} episodes")
    return [{**{k: getattr(ep, k) for k in DEMO_KEYS}, "seed": ep.seed} for ep in eps]


def expert_fields(args) -> dict:
    fields = {"gripper_settle": args.gripper_settle, "gripper_ramp": not args.no_gripper_ramp,
              "action_noise": args.action_noise}
    quiet = tuple(x for x in args.noise_quiet.split(",") if x)
    if quiet:                      # only when set: demo caches made before the option stay valid
        fields["action_noise_quiet"] = quiet
    return fields


def cached_demos(args) -> list[dict]:
    key = f"{args.task}_{args.demos}_{args.demo_seed}_{json.dumps(expert_fields(args), sort_keys=True)}_v2"
    if args.demo_cache and os.path.exists(args.demo_cache):
        z = np.load(args.demo_cache, allow_pickle=False)
        if str(z["key"]) == key:
            return [{k: z[f"{k}_{i}"] for k in DEMO_KEYS} for i in range(int(z["n"]))]
        print(f"{args.demo_cache} holds {z['key']}, not {key}: regenerating", file=sys.stderr)
    eps = demos(args.task, args.demos, args.demo_seed, args.workers, expert_fields(args))
    if args.demo_cache:
        arrays = {f"{k}_{i}": e[k] for i, e in enumerate(eps) for k in DEMO_KEYS}
        np.savez(args.demo_cache, key=key, n=len(eps), **arrays)
    return eps


def expert_config(spec: str) -> ExpertConfig:
    """A preset name (``EXPERT_PRESETS``) or ``width,depth,heads`` (mlp ratio 4, 256 time features)."""
    if spec in EXPERT_PRESETS:
        return EXPERT_PRESETS[spec]
    try:
        w, d, h = (int(v) for v in spec.split(","))
    except ValueError:
        raise SystemExit(f"--expert: a preset {sorted(EXPERT_PRESETS)} or 'width,depth,heads', got {spec!r}")
    return ExpertConfig(width=w, depth=d, heads=h).validate()


def trial_job(cfg, params, stats, mode: str, task: str, seeds: list[int], seed: int, threshold: bool,
              latch: float = 0.0) -> list[dict]:
    actor = SP.StateActor(cfg, params, stats, seed=seed)
    rc = R.RolloutConfig(execute=1 if mode == "ens" else int(mode[4:]), gripper_threshold=threshold,
                         gripper_latch=latch)
    if mode == "ens":
        actor = TE.TemporalEnsemble(actor)
    return [R.run_trial(actor, task, s, rc)[0].to_dict() for s in seeds]


def run_trials(ex, cfg, params, stats, args, label: str) -> list[dict]:
    """Every mode's trials, split over the pool; method label ``{label}_{mode}``."""
    params, stats = jax.device_get(params), jax.device_get(stats)
    seeds = list(range(args.seed0, args.seed0 + args.trials))
    parts = np.array_split(seeds, max(1, args.workers))
    actor_seed = args.seed if args.actor_seed is None else args.actor_seed
    futs = {(m, i): ex.submit(trial_job, cfg, params, stats, m, args.task, [int(s) for s in p], actor_seed,
                              args.gripper_threshold, args.gripper_latch)
            for m in args.modes.split(",") for i, p in enumerate(parts) if len(p)}
    out = []
    for (m, _), f in futs.items():
        for t in f.result():
            t["method"] = f"{label}_{m}"
            out.append(t)
    return out


def print_traces(cfg, params, stats, args, trials: list[dict]) -> None:
    """``--trace K``: reruns the first K failed trials of the first mode with the record on and
    prints their grasp traces (jaxemg.trials.trace; the state actor is deterministic per seed)."""
    mode = args.modes.split(",")[0]
    failed = [t["seed"] for t in trials if t["method"].endswith(f"_{mode}") and not t["success"]][:args.trace]
    for seed in failed:
        actor = SP.StateActor(cfg, params, stats, seed=args.seed if args.actor_seed is None else args.actor_seed)
        if mode == "ens":
            actor = TE.TemporalEnsemble(actor)
        rc = R.RolloutConfig(execute=1 if mode == "ens" else int(mode[4:]), gripper_threshold=args.gripper_threshold,
                             gripper_latch=args.gripper_latch)
        res, rec = R.run_trial(actor, args.task, seed, rc, record=True)
        scene = TS.build_task_scene(args.task, seed)
        print(f"seed {seed} ({mode}): {res.failure or 'success'}; close offset {res.close_offset_cm:.1f} cm")
        print("\n".join(grasp_trace(rec, [o.class_name for o in scene.objects])), flush=True)


def save(args, cfg, data, losses, trials, t0) -> None:
    """Writes ``--json`` (after every evaluation, so a killed run keeps what it measured)."""
    if not args.json:
        return
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as f:
        json.dump({"args": vars(args), "config": C.to_dict(cfg), "demo_samples": len(data["proprio"]),
                   "device": jax.devices()[0].device_kind, "losses": losses, "summary": S.summarize(trials),
                   "trials": trials, "wall_s": time.time() - t0}, f, indent=1, default=str)


def train_and_evaluate(args, cfg, data, t_start: float) -> tuple[list, list]:
    stats = SP.fit_stats(data)
    key = jax.random.PRNGKey(args.seed)
    tx = optimizer(args)
    ts = init_train_state(SP.init(cfg, data["state"].shape[1], jax.random.fold_in(key, 0)), tx)
    dev = {k: jnp.asarray(v) for k, v in data.items()}
    block = min(args.block, args.steps)
    loop = SP.make_train_loop(cfg, tx, args.batch, block, args.ema)
    evals = sorted({int(s) for s in args.eval_at.split(",") if s} | {args.steps})
    losses, trials, done, t0 = [], [], 0, time.time()
    with cpu_pool(args.workers) as ex:
        while done < args.steps:
            ts, ls = loop(ts, stats, dev, jax.random.fold_in(key, done + 1))
            done += block
            losses.append((done, float(jnp.mean(ls))))
            print(f"\rstep {done}/{args.steps} loss {losses[-1][1]:.4f} ({time.time() - t0:.0f} s)",
                  end="", file=sys.stderr, flush=True)
            if any(done >= e > done - block for e in evals):
                print(file=sys.stderr)
                t1 = time.time()
                new = run_trials(ex, cfg, ts.ema, stats, args, f"step{done}")   # ema == params for --ema 0
                print(S.markdown(S.summarize(new)) + f"\n({time.time() - t1:.0f} s of trials)", flush=True)
                trials += new
                save(args, cfg, data, losses, trials, t_start)
                print_traces(cfg, jax.device_get(ts.ema), jax.device_get(stats), args, new)
    if args.save_params:
        with open(args.save_params, "wb") as f:
            f.write(serialization.msgpack_serialize(jax.device_get(
                {"params": ts.ema, "stats": serialization.to_state_dict(stats)})))
    return losses, trials


def load_params(path: str) -> tuple[dict, SP.StateStats]:
    """(params, stats) of a ``--save-params`` file."""
    with open(path, "rb") as f:
        d = serialization.msgpack_restore(f.read())
    return d["params"], SP.StateStats(**{k: N.MinMaxStats(**v) for k, v in d["stats"].items()})


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="banana_to_bowl")
    ap.add_argument("--demos", type=int, default=50, help="successful expert demos")
    ap.add_argument("--demo-seed", type=int, default=0)
    ap.add_argument("--gripper-settle", type=float, default=E.ScriptedExpertConfig.gripper_settle,
                    help="expert's hold before the gripper closes / opens, s")
    ap.add_argument("--noise-quiet", default="", help="comma-separated plan phases in which the DART noise "
                    f"fades out (ScriptedExpertConfig.action_noise_quiet; {','.join(E.PHASES)})")
    ap.add_argument("--action-noise", type=float, default=E.ScriptedExpertConfig.action_noise,
                    help="expert's DART exploration noise on the executed arm targets, rad")
    ap.add_argument("--no-gripper-ramp", action="store_true", help="expert switches the gripper command at once")
    ap.add_argument("--gripper-threshold", action="store_true", help="trials apply the gripper command as binary")
    ap.add_argument("--trace", type=int, default=0, help="print the grasp traces of the first K failed trials")
    ap.add_argument("--gripper-latch", type=float, default=0.0,
                    help="trials: binary gripper with hysteresis, reopened above this command (RolloutConfig.gripper_latch)")
    ap.add_argument("--demo-cache", default=None, help=".npz file to reuse demos across runs")
    ap.add_argument("--expert", default="test", help="expert preset or 'width,depth,heads'")
    ap.add_argument("--hidden", type=int, default=SP.StatePolicyConfig.hidden)
    ap.add_argument("--cond-dim", type=int, default=SP.StatePolicyConfig.cond_dim)
    ap.add_argument("--actions", default="absolute", choices=SP.ACTION_MODES, help="arm target representation")
    ap.add_argument("--state", default="world", choices=SP.STATE_MODES, help="state encoder input")
    add_training_args(ap, steps=3000, block=500)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed0", type=int, default=500, help="first trial scene seed")
    ap.add_argument("--modes", default=f"exec{R.RolloutConfig().execute}",
                    help="comma list of execK (K actions per chunk) and ens (temporal ensembling)")
    ap.add_argument("--eval-at", default="", help="comma list of training steps with trials (and the last)")
    ap.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2) - 1))
    ap.add_argument("--json", default=None)
    ap.add_argument("--load-params", default=None,
                    help="evaluate these weights (a --save-params file of the same config) instead of training")
    ap.add_argument("--sample-steps", type=int, default=SP.StatePolicyConfig.diffusion.sample_steps, help="DDIM steps")
    ap.add_argument("--spacing", default=SP.StatePolicyConfig.diffusion.spacing, help="DDIM timestep spacing")
    ap.add_argument("--actor-seed", type=int, default=None, help="sampling seed of the trials (default: --seed)")
    ap.add_argument("--save-params", default=None, help="write the evaluated weights + stats here (msgpack)")
    args = ap.parse_args(argv)
    for m in args.modes.split(","):
        if m != "ens" and not (m.startswith("exec") and m[4:].isdigit() and int(m[4:]) >= 1):
            ap.error(f"--modes: {m!r} is neither execK nor ens")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    diffusion = dataclasses.replace(SP.StatePolicyConfig.diffusion, sample_steps=args.sample_steps,
                                    spacing=args.spacing).validate()
    cfg = SP.StatePolicyConfig(expert=dataclasses.replace(expert_config(args.expert), chunk=15, action_dim=7),
                               hidden=args.hidden, cond_dim=args.cond_dim, actions=args.actions,
                               state=args.state, diffusion=diffusion).validate()
    t0 = time.time()
    eps = cached_demos(args)
    data = SP.samples(eps, cfg.expert.chunk, cfg.actions, cfg.state)
    print(f"{len(eps)} demos, {len(data['proprio'])} samples, state size {data['state'].shape[1]} "
          f"({time.time() - t0:.0f} s); device {jax.devices()[0].device_kind}", file=sys.stderr)
    if args.load_params:
        params, stats = load_params(args.load_params)
        with cpu_pool(args.workers) as ex:
            trials = run_trials(ex, cfg, params, stats, args, "loaded")
        print(S.markdown(S.summarize(trials)), flush=True)
        save(args, cfg, data, [], trials, t0)
        print_traces(cfg, params, stats, args, trials)
    else:
        train_and_evaluate(args, cfg, data, t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
