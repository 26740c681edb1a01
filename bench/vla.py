"""Closed-loop evaluation of VLA policy methods (issue 7 item 5): trials per method and task.

Each method is a trained policy run directory (``train.py --config configs/policy_cpu.py ...``;
stage 2 runs read the simulation's ground-truth cues, :mod:`jaxemg.policy.sim_cues`); every
method runs the same scene seeds ``--seed0 ..``. Prints the table (success, collision-free and
false-grasp rates with 95 % Wilson intervals, time to success, chunk latency) and writes
``--json`` (trials + summary), ``--jsonl`` (one line per trial as it finishes; rerunning with
the same file resumes) and ``--plot`` (success bars with error bars).

  PYTHONPATH=. MUJOCO_GL=egl python bench/vla.py \\
      --method none=runs/s2_none --method last5=runs/s2_last5 --method all=runs/s2_all \\
      --tasks cluttered_banana_to_bowl --trials 50 --json vla.json --plot vla.png

``--method hold`` adds the do-nothing baseline (arm holds its start pose).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench._common import machine, machine_line  # noqa: E402
from jaxemg.policy import evaluation as EV  # noqa: E402
from jaxemg.policy import rollout as R  # noqa: E402
from jaxemg.policy import tasks as TK  # noqa: E402


def _actor(spec: str):
    label, _, path = spec.partition("=")
    if label == "hold" and not path:
        return label, R.HoldActor()
    if not path:
        raise SystemExit(f"--method {spec!r}: expected LABEL=RUN_DIR (or 'hold')")
    if not os.path.isdir(path):
        raise SystemExit(f"--method {spec!r}: no run directory {path}")
    return label, R.CheckpointActor(path, label=label)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--method", action="append", required=True, help="LABEL=RUN_DIR (repeat), or 'hold'")
    p.add_argument("--tasks", default=",".join(TK.TASKS), help="comma list of tasks")
    p.add_argument("--trials", type=int, default=50, help="trials per method and task")
    p.add_argument("--seed0", type=int, default=10_000, help="first scene seed (keep clear of the demo seeds)")
    p.add_argument("--execute", type=int, default=R.RolloutConfig().execute, help="actions executed per chunk")
    p.add_argument("--time-budget", type=float, default=0.0, help="trial length, s (0 = per-task default)")
    p.add_argument("--json", default=None)
    p.add_argument("--jsonl", default=None)
    p.add_argument("--plot", default=None)
    args = p.parse_args(argv)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    for t in tasks:
        TK.get_task(t)
    actors = dict(_actor(s) for s in args.method)
    cfg = R.RolloutConfig(execute=args.execute, time_budget=args.time_budget).validate()
    trials = EV.evaluate_methods(actors, tasks, args.trials, args.seed0, cfg, args.jsonl)
    rows = EV.summarize(trials)
    mach = machine()
    print(machine_line(mach))
    print(EV.markdown(rows))
    blob = {"machine": mach, "rollout": dataclasses.asdict(cfg), "seed0": args.seed0, "trials_per_cell": args.trials,
            "methods": {k: a.__class__.__name__ for k, a in actors.items()},
            "runs": {s.partition("=")[0]: s.partition("=")[2] for s in args.method}, "summary": rows, "trials": trials}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(blob, f, indent=1)
    if args.plot:
        EV.plot(rows, args.plot, f"closed loop, {args.trials} trials per bar, commit {mach['commit']}")
        print(f"wrote {args.plot}")
    return blob


if __name__ == "__main__":
    main()
