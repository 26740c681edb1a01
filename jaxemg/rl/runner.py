"""Runs a training job: run directory, resolved config, progress, metrics, checkpoints, resume.

``RUN_DIR`` layout::

  config.json        the resolved TrainConfig (jaxemg.config.save_json)
  metrics.csv        one row per PPO iteration (appended on resume)
  tb/                TensorBoard events (optional)
  checkpoints/<it>/  orbax checkpoints: full TrainState + meta (config, iteration, env steps, actor)
  checkpoints_damaged/<it>/  damaged checkpoints a resume moved aside (only if there were any)

Each PPO iteration is one call of a jitted ``update``, so a run resumed from a checkpoint
continues exactly as the uninterrupted run would have (same state, same rng stream).
A resume continues from the newest checkpoint that reads: damaged newer ones are named in one
line each and moved to ``checkpoints_damaged/`` (kept, never deleted), so that the run saves
those steps afresh (:mod:`jaxemg.rl.checkpoint`); if none reads it stops with
:class:`jaxemg.rl.checkpoint.NoReadableCheckpoint`.

Several devices (``devices``, default all local ones): the update runs data-parallel over a
device mesh (:mod:`jaxemg.rl.sharding`); the env batch is split, parameters are replicated.
Checkpoints hold the global state gathered to host memory, written once (by process 0 of a
multi-host run, which alone writes config.json, metrics and progress), and restore onto any
device count (resuming with another count continues in distribution, not bitwise). The device
and process counts are recorded in config.json (``launch``) and in every checkpoint's meta.
"""
from __future__ import annotations

import csv
import datetime
import functools
import math
import os
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg import config as C
from jaxemg.rl import checkpoint as ckpt
from jaxemg.rl import saved_actor, sharding
from jaxemg.rl.ppo import make_train


class TrainingDiverged(RuntimeError):
    """Loss, gradients or parameters became non-finite; the last good checkpoint is kept."""


def new_run_dir(runs_dir: str, name: str) -> str:
    path = os.path.join(runs_dir, name)
    if os.path.exists(path):
        path = f"{path}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    os.makedirs(path, exist_ok=False)
    return path


def bar(frac: float, width: int = 30) -> str:
    """The progress bar's body: ``width`` characters, '#' for the done fraction, '.' for the rest."""
    n = int(width * frac)
    return "#" * n + "." * (width - n)


class Progress:
    """One-line progress bar on stderr (a newline every ``every`` s when not a terminal)."""

    def __init__(self, total: int, start: int = 0, stream=sys.stderr, every: float = 10.0):
        self.total, self.start, self.stream, self.every = total, start, stream, every
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.tty = getattr(stream, "isatty", lambda: False)()

    def update(self, it: int, env_steps: int, steps_per_s: float, ret: float, success: float, force=False) -> None:
        now = time.perf_counter()
        if not force and not self.tty and now - self.last < self.every:
            return
        self.last = now
        done = it - self.start
        rate = done / max(now - self.t0, 1e-9)
        eta = (self.total - it) / rate if rate > 0 else float("inf")
        eta_s = "--" if not math.isfinite(eta) else str(datetime.timedelta(seconds=int(eta)))
        line = (f"[{bar(it / max(self.total, 1))}] it {it}/{self.total} | {env_steps:,} steps | {steps_per_s:,.0f} steps/s | "
                f"return {ret:.2f} | success {success:.2f} | ETA {eta_s}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


class MetricsLog:
    """metrics.csv (+ TensorBoard) writer; the CSV header is fixed by the first row."""

    def __init__(self, run_dir: str, tensorboard: bool):
        self.path = os.path.join(run_dir, "metrics.csv")
        self.fields: list[str] | None = None
        if os.path.exists(self.path):
            with open(self.path) as f:
                self.fields = next(csv.reader(f), None)
        self.tb = None
        if tensorboard:
            try:
                from tensorboardX import SummaryWriter
                self.tb = SummaryWriter(os.path.join(run_dir, "tb"))
            except ImportError:  # optional: the CSV is the record
                self.tb = None

    def write(self, row: dict[str, float]) -> None:
        if self.fields is None:
            self.fields = list(row)
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(self.fields)
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.fields])
        if self.tb is not None:
            for k, v in row.items():
                if k != "iteration" and isinstance(v, float) and math.isfinite(v):
                    self.tb.add_scalar(k, v, int(row["iteration"]))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def truncate_metrics(run_dir: str, iteration: int) -> None:
    """Drops CSV rows after ``iteration`` (rows written after the checkpoint we resume from)."""
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        return
    with open(path) as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    header, body = rows[0], rows[1:]
    i = header.index("iteration")
    keep = [r for r in body if r and int(float(r[i])) <= iteration]
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        csv.writer(f).writerows([header] + keep)
    os.replace(tmp, path)


def _meta(cfg, state, extra: dict) -> dict:
    """A checkpoint's meta: the resolved config, counters, versions and the actor's network
    (``actor``: :func:`jaxemg.rl.saved_actor.actor_meta`, read by ``restore_actor``)."""
    return {"config": C.to_dict(cfg), "config_type": f"{type(cfg).__module__}.{type(cfg).__qualname__}",
            "iteration": int(state.iteration), "env_steps": int(state.env_steps),
            "actor": saved_actor.actor_meta(cfg.ppo, int(np.shape(state.obs_stats.mean)[-1])),
            "jax": jax.__version__, **extra}


def save_checkpoint(run_dir: str, step: int, state, meta: dict, max_to_keep: int) -> None:
    """Writes checkpoint ``step`` once: the state gathered to host memory (every process must call
    this: the gather is a collective), saved by process 0 only."""
    if not all(x.is_fully_addressable and len(x.sharding.device_set) == 1
               for x in jax.tree.leaves(state) if isinstance(x, jax.Array)):
        state = sharding.gather_state(state)
    if jax.process_index() == 0:
        ckpt.save(run_dir, step, state, meta, max_to_keep=max_to_keep)


def _empty_leaves_as_arrays(state):
    """A restored state with its zero-size leaves as arrays: checkpoints store none (orbax cannot),
    so a restore into an ``eval_shape`` structure gives them back as ShapeDtypeStructs; an empty
    array of that shape and dtype is all init would have made."""
    return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype) if isinstance(x, jax.ShapeDtypeStruct) else x, state)


@functools.lru_cache(maxsize=4)
def compiled_steps(env, ppo_cfg, mesh) -> tuple[Any, Callable, Callable]:
    """(trainer, jitted init, jitted or sharded update) for one (env, PPO config, mesh).

    Memoized (the last 4 setups, keyed on the env object's identity, the frozen config and the
    mesh), so calling :func:`train` again in one process (resume after a stop, a notebook, the
    tests) reuses the compiled update instead of tracing and compiling it again. The functions
    are pure; the cache changes no result.
    """
    trainer = make_train(env, ppo_cfg)
    update = jax.jit(trainer.update) if mesh.size == 1 else sharding.make_update(trainer, mesh)
    return trainer, jax.jit(trainer.init), update


def _refuse_slim(run_dir) -> None:
    """CheckpointError (train.py: one line, exit 2) when ``run_dir`` is a policy-only copy
    (:mod:`jaxemg.rl.slim`): nothing to resume."""
    if ckpt.steps(run_dir) and ckpt.restore_meta(run_dir, warn=None).get("slim"):
        raise ckpt.CheckpointError(f"{run_dir} is a policy-only copy (python -m jaxemg.rl.slim: no "
                                   f"environment state); it evaluates and exports but does not resume: "
                                   f"resume the original run")


def train(cfg, env, run_dir: str | None = None, resume: bool = False, stop_after: int | None = None,
          meta: dict | None = None, log: Callable[[str], None] = print, devices: str | int | None = "all",
          kind: str | None = None) -> tuple[Any, str]:
    """Trains ``env`` with PPO for ``cfg.ppo.num_iterations`` iterations (minus those already
    done when ``resume``), writing into ``run_dir``. ``stop_after`` ends this call after that
    many new iterations (a checkpoint is written). ``devices``: "all" (default) or N local
    devices per process (:func:`jaxemg.rl.sharding.select_devices`). Returns (final TrainState,
    run_dir); with several devices the state's env fields are sharded over the mesh. ``kind``:
    the run type written into config.json (train.py passes its :data:`jaxemg.cli.RUN_KINDS` key).

    Raises :class:`TrainingDiverged` on non-finite loss/gradients/parameters (nothing is
    saved for the bad iteration; the previous checkpoint stays the latest), ConfigError when
    ``devices`` is unavailable or does not divide ``ppo.num_envs``.
    """
    mesh = sharding.make_mesh(sharding.select_devices(devices))
    sharding.check_divisible(cfg.ppo.num_envs, mesh.size)
    primary = jax.process_index() == 0
    launch = {"devices": int(mesh.size), "processes": int(jax.process_count())}
    meta = {**launch, **(meta or {})}
    if not primary:
        log = lambda *_: None  # noqa: E731
    if run_dir is None:  # other processes never write; pass run_dir (e.g. --resume) to them for resuming
        run_dir = new_run_dir(cfg.run.runs_dir, cfg.run.name) if primary else os.path.join(cfg.run.runs_dir,
                                                                                           cfg.run.name)
    if primary:
        os.makedirs(run_dir, exist_ok=True)
        extra = {"launch": launch} if kind is None else {"kind": kind, "launch": launch}
        C.save_json(cfg, os.path.join(run_dir, "config.json"), extra=extra)
    _, init, update = compiled_steps(env, cfg.ppo, mesh)
    key = jax.random.PRNGKey(cfg.run.seed)
    if resume:
        # The restore needs only the state's structure (on the device init would use: the key's):
        # no init compiled and run before a resume.
        like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=x.weak_type,
                                                           sharding=key.sharding), jax.eval_shape(init, key))
        _refuse_slim(run_dir)
        # The newest checkpoint that reads: damaged newer ones are reported and moved aside (kept,
        # by process 0), so that this run saves their steps afresh (rl.checkpoint's docstring).
        state, saved = ckpt.restore(run_dir, like, warn=log, set_aside_damaged=primary)
        state = _empty_leaves_as_arrays(state)
        if primary:
            truncate_metrics(run_dir, int(state.iteration))
        log(f"resumed {run_dir} at iteration {int(state.iteration)} ({int(state.env_steps):,} env steps)")
    else:
        state = init(key)  # on this process's first device
    if mesh.size > 1:
        state = sharding.put_state(state, mesh)
        log(f"data-parallel over {mesh.size} devices ({launch['processes']} process(es)): "
            f"{cfg.ppo.num_envs // mesh.size} envs per device")
    else:
        # A fresh state is uncommitted, a restored one committed to its device, and jit compiles
        # once per committedness: commit both, so that a resume reuses the compiled update.
        state = jax.device_put(state, mesh.devices.flat[0])
    total = cfg.ppo.num_iterations
    start = int(state.iteration)
    end = total if stop_after is None else min(total, start + stop_after)
    if start >= total:
        log(f"run already complete ({start}/{total} iterations)")
        return state, run_dir
    metrics_log = MetricsLog(run_dir, cfg.run.tensorboard) if primary else None
    progress = Progress(total, start) if primary else None
    batch = cfg.ppo.batch_size
    # Columns the env derives from an iteration's metrics (PostureEnv: episode_success), if any.
    derived = getattr(env, "derived_metrics", lambda row: {})
    it = start
    last_saved = start if resume else None
    try:
        while it < end:
            t0 = time.perf_counter()
            new_state, m = update(state)
            m = jax.device_get(m)
            dt = time.perf_counter() - t0
            if bool(m["nonfinite"]):
                bad = [k for k, v in m.items() if k != "nonfinite" and not np.all(np.isfinite(v))]
                raise TrainingDiverged(
                    f"non-finite values at iteration {it + 1} ({', '.join(bad) or 'parameters/gradients'}); "
                    f"stopped; last good checkpoint: {ckpt.latest_step(run_dir)} in {run_dir}")
            state = new_state
            it = int(state.iteration)
            row = {"iteration": float(it), "env_steps": float(state.env_steps), "seconds": dt,
                   "steps_per_s": batch / dt}
            row.update({k: float(v) for k, v in m.items() if k != "nonfinite"})
            row.update(derived(row))
            ret = row.get("episode_return", float("nan"))
            if primary:
                if it % cfg.run.log_every == 0 or it == end:
                    metrics_log.write(row)
                progress.update(it, int(state.env_steps), batch / dt, ret, row.get("episode_success", float("nan")),
                                force=it == end)
            if it % cfg.run.checkpoint_every == 0 or it == end:
                save_checkpoint(run_dir, it, state, _meta(cfg, state, meta), cfg.run.keep_checkpoints)
                last_saved = it
    finally:
        if primary:
            progress.close()
            metrics_log.close()
    log(f"trained {it - start} iterations ({int(state.env_steps):,} env steps total); checkpoint {last_saved} "
        f"in {run_dir}")
    return state, run_dir
