#!/usr/bin/env python3
"""Train the posture policy with PPO, or the diffusion VLA policy (two stages).

  python train.py [--config configs/posture_cpu.py] [--set key=value ...] [--resume RUN_DIR]
                  [--devices all|N] [--coordinator HOST:PORT --num-processes P --process-id I]
  python train.py --config configs/policy_cpu.py [--set stage=2 --set init_from=RUN_DIR] [--set ...]

A config file whose CONFIG is a jaxemg.policy.training.PolicyTrainConfig trains the VLA policy
(stage 1: encoder + expert on scripted demos; stage 2: the injector on a frozen stage 1; see
jaxemg/policy/training.py for the run directory); ``--resume`` and ``--stop-after`` work for
both kinds of run (a policy run continues at its checkpoint's step), the device options are
for the posture PPO only.

``--devices`` (default all local devices) trains data-parallel: ``ppo.num_envs`` is split over
the devices (it must be divisible by their number), parameters are replicated, gradients
averaged (jaxemg/rl/sharding.py). Multi-host: start the same command on every host with
``--coordinator`` (host:port of process 0), ``--num-processes`` and that host's
``--process-id`` (or the env vars JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID);
``ppo.num_envs`` is then the global count over all hosts' devices and only process 0 writes
the run directory (resuming needs it readable by every host, e.g. a shared filesystem).

Writes runs/<name>/ (config.json, metrics.csv, tb/, checkpoints/). ``--resume RUN_DIR``
continues a run from its latest checkpoint with its saved config (``--set`` may still
override, e.g. ``--set ppo.num_iterations=400`` to extend it); damaged checkpoints are named
and moved to RUN_DIR/checkpoints_damaged/ (kept), the run continues from the newest one that
reads. Exit status: 0 done, 2 bad config or arguments or no checkpoint that reads,
3 training diverged (NaN/inf; the last good checkpoint is kept),
130 interrupted (resume with --resume).
"""
from __future__ import annotations

import argparse
import os
import sys

from jaxemg import config as C
from jaxemg.cli import add_config_args, config_kind, load_run_config, resolve_config


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p)
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue this run from its latest checkpoint")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="stop after N new iterations (writes a checkpoint; resume later)")
    p.add_argument("--devices", default="all", metavar="all|N",
                   help="local devices to train on, data-parallel (default: all)")
    env = os.environ.get
    p.add_argument("--coordinator", default=env("JAX_COORDINATOR_ADDRESS"), metavar="HOST:PORT",
                   help="multi-host: address of process 0's coordinator (jax.distributed.initialize)")
    p.add_argument("--num-processes", type=int, default=env("JAX_NUM_PROCESSES"), metavar="P",
                   help="multi-host: number of processes")
    p.add_argument("--process-id", type=int, default=env("JAX_PROCESS_ID"), metavar="I",
                   help="multi-host: this process's index in [0, P)")
    args = p.parse_args(argv)
    from jaxemg.rl import sharding

    try:  # before anything touches a device
        sharding.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    except C.ConfigError as e:
        print(f"train.py: {e}", file=sys.stderr)
        return 2
    try:
        if args.resume:
            kind, cfg = load_run_config(args.resume)
            cfg = C.apply_overrides(cfg, args.overrides)
        else:
            cfg = resolve_config(args)
            try:
                kind = config_kind(cfg)
            except C.ConfigError as e:
                raise C.ConfigError(f"{args.config!r}: {e}") from None
    except (C.ConfigError, FileNotFoundError) as e:
        print(f"train.py: config error: {e}", file=sys.stderr)
        return 2
    if args.help_config:
        print("\n".join(C.describe(cfg)))
        return 0
    if args.stop_after is not None and args.stop_after < 1:
        print("train.py: --stop-after must be >= 1", file=sys.stderr)
        return 2
    return TRAINERS[kind](cfg, args)


def _train_posture(cfg, args) -> int:
    """A posture PPO run of ``cfg`` (TrainConfig): new, or ``--resume``d; data-parallel over
    ``--devices``."""
    from jaxemg.rl import sharding

    try:
        devices = sharding.select_devices(args.devices)
        sharding.check_divisible(cfg.ppo.num_envs, len(devices))
    except C.ConfigError as e:
        print(f"train.py: {e}", file=sys.stderr)
        return 2

    import jax

    from jaxemg.posture.env import PostureEnv
    from jaxemg.rl import runner

    primary = jax.process_index() == 0
    env = PostureEnv(cfg.env)
    if primary:
        print(f"devices={len(devices)} ({devices[0].platform}, {jax.process_count()} process(es)) "
              f"task={cfg.env.task} backend={cfg.env.physics.backend} envs={cfg.ppo.num_envs} "
              f"iterations={cfg.ppo.num_iterations} ({cfg.ppo.num_iterations * cfg.ppo.batch_size:,} env steps); "
              f"obs {env.observation_size}, critic obs {env.privileged_observation_size}, actions {env.action_size}")
    run_dir = args.resume or (runner.new_run_dir(cfg.run.runs_dir, cfg.run.name) if primary else None)
    return _guarded_train(lambda: runner.train(cfg, env, run_dir=run_dir, resume=bool(args.resume),
                                               stop_after=args.stop_after, devices=args.devices,
                                               kind="posture")[1],
                          run_dir, announce=primary)


def _guarded_train(train, run_dir: str | None, announce: bool = True) -> int:
    """Runs ``train() -> run directory`` with train.py's exit codes: 0 (prints the run directory
    when ``announce``), 2 config error, 3 diverged, 130 interrupted (with the resume command of
    ``run_dir``)."""
    from jaxemg.rl import checkpoint as ckpt
    from jaxemg.rl import runner

    try:
        run_dir = train()
    except ckpt.CheckpointError as e:  # e.g. --resume of a run none of whose checkpoints reads
        print(f"train.py: {e}", file=sys.stderr)
        return 2
    except (C.ConfigError, FileNotFoundError) as e:
        print(f"train.py: config error: {e}", file=sys.stderr)
        return 2
    except runner.TrainingDiverged as e:
        print(f"train.py: training diverged: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"\ntrain.py: interrupted; continue from the last checkpoint with: "
              f"python train.py --resume {run_dir or '<run dir>'}", file=sys.stderr)
        return 130
    if announce:
        print(f"run directory: {run_dir}")
    return 0


def _train_policy(cfg, args) -> int:
    """A VLA policy run (stage 1 or 2) of ``cfg`` (PolicyTrainConfig): new, or ``--resume``d."""
    from jaxemg.policy import training as PT
    from jaxemg.rl import runner

    run_dir = args.resume
    try:
        cfg.check_run()
        if run_dir is None:
            run_dir = runner.new_run_dir(cfg.run.runs_dir, cfg.run.name)
    except (C.ConfigError, FileNotFoundError) as e:
        print(f"train.py: config error: {e}", file=sys.stderr)
        return 2
    return _guarded_train(lambda: PT.train(cfg, run_dir, resume=bool(args.resume), stop_after=args.stop_after)[1],
                          run_dir)


TRAINERS = {"posture": _train_posture, "policy": _train_policy}
"""How each :data:`jaxemg.cli.RUN_KINDS` kind trains."""


if __name__ == "__main__":
    sys.exit(main())
