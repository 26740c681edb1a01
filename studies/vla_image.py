"""The image rung of issue 31 on one machine: wrist-image demos in parallel, stage-1 training of
the VLA in jitted ``lax.scan`` blocks with the demos on the device, closed-loop trials in
parallel, one JSON.

  MUJOCO_GL=egl python studies/vla_image.py --config configs/policy_eval_cpu.py \\
      --set "policy.obs.image_size=(48,64)" --tasks banana_to_bowl --demos 200 \\
      --action-noise 0.01 --steps 36000 --batch 256 --shift 3 --trials 100 --seed0 500 \\
      --workers 15 --run-dir runs/img --json runs/img.json

Demos: seeds ``--demo-seed`` upward per task, successful expert episodes only, rendered at the
config's ``policy.obs.image_size`` by ``--workers`` spawned processes (``--demo-cache FILE.npz``
keeps them). Training (:mod:`jaxemg.policy.device_train`): AdamW, optional warm-up + cosine
decay, EMA, random image shifts of ``--shift`` pixels, gradient clipping as the config says.
At every ``--eval-at`` step (and the last) the EMA weights are saved as a policy checkpoint in
``--run-dir`` (``train.py``'s format: ``evaluate``-able, ``studies/vla.py --method L=RUN``) and
each ``--modes`` entry ("execK": K actions per chunk) runs ``--trials`` scenes per task from
``--seed0`` (tuning seeds < 10000; report on >= 10000), in worker processes on the CPU.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxemg import config as C  # noqa: E402
from jaxemg.parallel import cpu_pool  # noqa: E402
from jaxemg.policy import checkpoint as PC  # noqa: E402
from jaxemg.policy import device_data as DD  # noqa: E402
from jaxemg.policy import device_train as DT  # noqa: E402
from jaxemg.policy import model as M  # noqa: E402
from jaxemg.policy.dataset import fit_stats, load_demos  # noqa: E402
from jaxemg.policy.train_state import init_train_state  # noqa: E402
from jaxemg.sim import demos as DM  # noqa: E402
from jaxemg.sim import expert as E  # noqa: E402
from jaxemg.trials import parallel as P  # noqa: E402
from jaxemg.trials import rollout as R  # noqa: E402
from jaxemg.trials import summary as S  # noqa: E402
from studies.train_args import add_training_args, optimizer  # noqa: E402

DEMO_KEYS = ("images", "proprio", "actions", "instruction_embedding")


def demos(ex, task: str, n: int, seed0: int, workers: int, expert: dict) -> list[dict]:
    """The first ``n`` successful expert episodes of ``task`` from ``seed0`` (``expert``:
    ScriptedExpertConfig fields), rendered in ``ex``'s processes (``jaxemg.sim.demos.generate``)."""
    eps = []
    s = DM.generate(task, n, None, seed0, E.ScriptedExpertConfig(**expert), executor=ex, batch=2 * workers,
                    episodes_out=eps)
    if s["kept"] < n:
        raise RuntimeError(f"the expert succeeded in only {s['kept']} of {s['tried']} {task} episodes")
    out = []
    for ep in eps:
        d = DM.episode_arrays(ep)
        out.append({**{k: d[k] for k in DEMO_KEYS}, "meta": json.loads(str(d["meta"]))})
    return out


def expert_fields(args, image_size) -> dict:
    fields = {"image_size": tuple(image_size), "action_noise": args.action_noise}
    quiet = tuple(x for x in args.noise_quiet.split(",") if x)
    if quiet:
        fields["action_noise_quiet"] = quiet
    return fields


def cached_demos(ex, args, image_size) -> list[dict]:
    if args.demos_dir:
        return load_demos(args.demos_dir, tuple(args.tasks.split(",")), args.demos)
    expert = expert_fields(args, image_size)
    key = json.dumps({"tasks": args.tasks, "demos": args.demos, "seed": args.demo_seed, **expert}, sort_keys=True)
    if args.demo_cache and os.path.exists(args.demo_cache):
        z = np.load(args.demo_cache, allow_pickle=False)
        if str(z["key"]) == key:
            return [{**{k: z[f"{k}_{i}"] for k in DEMO_KEYS}, "meta": json.loads(str(z[f"meta_{i}"]))}
                    for i in range(int(z["n"]))]
        print(f"{args.demo_cache} holds other demos: regenerating", file=sys.stderr)
    eps = []
    for task in args.tasks.split(","):
        eps += demos(ex, task, args.demos, args.demo_seed, args.workers, expert)
    if args.demo_cache:
        arrays = {f"{k}_{i}": e[k] for i, e in enumerate(eps) for k in DEMO_KEYS}
        arrays.update({f"meta_{i}": np.asarray(json.dumps(e["meta"])) for i, e in enumerate(eps)})
        np.savez(args.demo_cache, key=key, n=len(eps), **arrays)
    return eps


def run_trials(ex, args, step: int) -> list[dict]:
    """``--trials`` scenes per task and ``--modes`` entry of the checkpoint at ``step``, in ``ex``."""
    tasks, out = args.tasks.split(","), []
    for mode in args.modes.split(","):
        spec = P.ActorSpec(f"step{step}_{mode}", args.run_dir, step)
        out += P.evaluate_specs([spec], tasks, args.trials, args.seed0, R.RolloutConfig(execute=int(mode[4:])), ex,
                                args.workers, progress=False)
    return out


def save_json(args, pcfg, n_samples, losses, trials, t0, timing) -> None:
    if not args.json:
        return
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as f:
        json.dump({"args": vars(args), "policy": C.to_dict(pcfg), "demo_samples": n_samples,
                   "device": jax.devices()[0].device_kind, "losses": losses, "timing": timing,
                   "summary": S.summarize(trials), "trials": trials, "wall_s": time.time() - t0}, f,
                  indent=1, default=str)


def main(argv=None) -> dict:
    args = parse(argv)
    t_start = time.time()
    tcfg = C.apply_overrides(C.load_config_file(args.config), args.set)
    pcfg = tcfg.policy.validate()
    timing = {}
    with cpu_pool(args.workers) as ex:
        eps = cached_demos(ex, args, pcfg.obs.image_size)
        timing["demos_s"] = time.time() - t_start
        stats = fit_stats(eps)
        demos_dev = jax.device_put(DD.pack(pcfg, eps))
        n = demos_dev.size
        print(f"{len(eps)} demos, {n} samples, images {pcfg.obs.image_size} ({timing['demos_s']:.0f} s); "
              f"device {jax.devices()[0].device_kind}", file=sys.stderr)
        tx = optimizer(args, tcfg.grad_clip)
        key = jax.random.PRNGKey(args.seed)
        ts = init_train_state(M.init_stage1(pcfg, jax.random.fold_in(key, 0)), tx)
        print(f"{M.count_params(ts.params):,} parameters", file=sys.stderr)
        block = min(args.block, args.steps)
        loop = DT.make_train_loop(pcfg, tx, args.batch, block, args.shift, args.ema)
        evals = sorted({int(s) for s in args.eval_at.split(",") if s} | {args.steps})
        losses, trials, done, t0, train_s = [], [], 0, time.time(), 0.0
        while done < args.steps:
            t1 = time.time()
            ts, ls = loop(ts, stats, demos_dev, jax.random.fold_in(key, done + 1))
            losses.append((done + block, float(jnp.mean(ls))))
            train_s += time.time() - t1
            done += block
            print(f"\rstep {done}/{args.steps} loss {losses[-1][1]:.4f} ({time.time() - t0:.0f} s)",
                  end="", file=sys.stderr, flush=True)
            if any(done >= e > done - block for e in evals):
                print(file=sys.stderr)
                PC.save(args.run_dir, done, pcfg, 1, jax.device_get(ts.ema), jax.device_get(stats),
                        {"step": done, "study": "vla_image", "args": vars(args)}, None)
                if args.trials > 0:
                    t2 = time.time()
                    new = run_trials(ex, args, done)
                    print(S.markdown(S.summarize(new)) + f"\n({time.time() - t2:.0f} s of trials)", flush=True)
                    trials += new
                timing["train_s"] = train_s
                save_json(args, pcfg, n, losses, trials, t_start, timing)
    return {"losses": losses, "trials": trials}


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/policy_eval_cpu.py", help="a policy training config (its policy "
                    "and grad_clip are used)")
    ap.add_argument("--set", action="append", default=[], help="config override, e.g. policy.obs.image_size=(48,64)")
    ap.add_argument("--tasks", default="banana_to_bowl", help="comma-separated tasks (demos and trials)")
    ap.add_argument("--demos", type=int, default=100, help="successful expert demos per task")
    ap.add_argument("--demo-seed", type=int, default=0)
    ap.add_argument("--action-noise", type=float, default=0.0, help="DART noise, rad (ScriptedExpertConfig.action_noise)")
    ap.add_argument("--noise-quiet", default="", help="plan phases where the DART noise fades out, e.g. grasp,close")
    ap.add_argument("--demo-cache", default="")
    ap.add_argument("--demos-dir", default="", help="read the first --demos demos per task from DIR/<task>/*.npz "
                    "(python -m jaxemg.sim.demos, train.py's RUN_DIR/demos) instead of generating them")
    add_training_args(ap, steps=20000, block=1000)
    ap.add_argument("--shift", type=int, default=0, help="random image shift, pixels (0: none)")
    ap.add_argument("--trials", type=int, default=50, help="trials per task and mode (0: train only)")
    ap.add_argument("--seed0", type=int, default=500, help="first trial scene seed")
    ap.add_argument("--modes", default="exec8", help="comma-separated execK modes")
    ap.add_argument("--eval-at", default="", help="comma-separated extra evaluation steps")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--run-dir", required=True, help="where the checkpoints go")
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    for m in args.modes.split(","):
        if not (m.startswith("exec") and m[4:].isdigit() and int(m[4:]) >= 1):
            ap.error(f"--modes: {m!r} is not execK")
    return args


if __name__ == "__main__":
    main()
