"""A trained posture policy from its run directory, without building a trainer.

:func:`load_policy` serves evaluation, export and video: the saved :class:`TrainConfig`
(``RUN_DIR/config.json``), the checkpoint's actor parameters and observation normalizer, the
actor's network (saved beside the parameters in the checkpoint meta; for runs written before
that, taken from the saved config's ``ppo`` section: :func:`jaxemg.rl.saved_actor.actor_spec`)
and the deterministic policy ``policy(obs (58,)) -> action (13,)``. :func:`load_run` adds what
an evaluation needs (the env, with ``env.*`` overrides). Without a named checkpoint the newest
checkpoint that reads is used; a damaged newer one is named in one line on stderr
(:mod:`jaxemg.rl.checkpoint`). Every problem raises :class:`RunError` with a one-line message.
"""
from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any, Callable, Sequence

import jax

from jaxemg.rl import checkpoint as ckpt
from jaxemg.rl import saved_actor as SA


class RunError(RuntimeError):
    """A problem with a run directory or its checkpoints; the message (one line) names it."""


@functools.lru_cache(maxsize=8)
def env_for(env_cfg):
    """The ``PostureEnv`` of an env config, built once per process (the last 8 configs).

    The env's methods are pure functions of its config, so sharing one object changes no
    result; it lets a second evaluation of the same run and env config in one process (a
    notebook, the tests) reuse the compiled reset, target placement and rollout (they are
    cached per env object)."""
    from jaxemg.posture.env import PostureEnv

    return PostureEnv(env_cfg)


def read_config(run_dir: str):
    """The saved TrainConfig of a run directory; :class:`RunError` naming the path when it is no
    run directory or its config is unreadable."""
    from jaxemg import config as C
    from jaxemg.posture.train_config import TrainConfig

    if not os.path.isdir(run_dir):
        raise RunError(f"run directory {run_dir!r} does not exist")
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise RunError(f"{run_dir!r} is not a run directory (no config.json)")
    try:
        return C.load_json(TrainConfig, path)
    except (C.ConfigError, ValueError, KeyError) as e:
        raise RunError(f"cannot read {path!r}: {e}") from e


@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    """A checkpoint's deterministic posture policy (:func:`load_policy`)."""

    run_dir: str
    config: Any
    """The saved TrainConfig (config.json)."""
    step: int
    """The checkpoint read (PPO iteration)."""
    meta: dict
    """The checkpoint's meta (resolved config, iteration, env_steps, actor, versions)."""
    spec: SA.ActorSpec
    """The actor network and its observation clip."""
    actor_params: Any
    """Flax parameters ``{"params": {...}}`` of :class:`jaxemg.rl.networks.Actor`."""
    obs_stats: Any
    """The actor observation normalizer (:class:`jaxemg.rl.normalizer.RunningStats`)."""

    @property
    def policy(self) -> Callable:
        """``policy(obs (..., N)) -> action (..., 13)``, deterministic: a ``jax.tree_util.Partial``
        of :class:`jaxemg.rl.saved_actor.DeterministicActor` over the parameters, so evaluations
        of every checkpoint of one network with the same env share one compiled rollout
        (``evaluation.compiled_rollout``). (As program inputs rather than folded constants, the
        parameters can give actions that differ in the last float32 bit from a closure over them.)"""
        return jax.tree_util.Partial(SA.DeterministicActor(self.spec), self.actor_params, self.obs_stats)


def load_policy(run_dir: str, step: int | None = None,
                warn: Callable[[str], None] | None = ckpt.warn_stderr) -> LoadedPolicy:
    """The policy of checkpoint ``step`` of a posture run (default: the newest that reads; a
    damaged newer one and the fallback are reported through ``warn``, one line each).

    Reads config.json and the actor's part of the checkpoint only (no trainer, no env): a
    checkpoint stays usable when other parts of the state change between code versions.
    Raises :class:`RunError` naming the problem: no run directory, no (such) checkpoint, no
    checkpoint that reads, the named one damaged, or an actor network the checkpoint does not
    describe (a run written before the network was saved, whose config lacks it).
    """
    saved = read_config(run_dir)
    available = ckpt.steps(run_dir)
    if not available:
        raise RunError(f"run {run_dir!r} has no checkpoints (nothing under {os.path.join(run_dir, 'checkpoints')})")
    if step is not None and step not in available:
        raise RunError(f"run {run_dir!r} has no checkpoint {step}; available: {available}")
    try:
        spec, params, stats, step, meta = SA.restore_actor(run_dir, step, warn)
    except (ValueError, FileNotFoundError) as e:  # CheckpointError is a ValueError
        raise RunError(str(e)) from e
    return LoadedPolicy(run_dir=run_dir, config=saved, step=int(step), meta=meta, spec=spec,
                        actor_params=params, obs_stats=stats)


def load_run(run_dir: str, checkpoint: int | None = None, overrides: Sequence[str] = (),
             warn: Callable[[str], None] | None = ckpt.warn_stderr):
    """(saved TrainConfig, eval TrainConfig, eval env, deterministic policy fn, checkpoint step, meta).

    ``overrides`` (``env.*`` keys) change the evaluation env only (built once per env config in
    a process: :func:`env_for`). The policy is :attr:`LoadedPolicy.policy`. Raises
    :class:`RunError` naming the problem (also for an actor whose input size is not the env's
    observation size).
    """
    from jaxemg import config as C

    saved = read_config(run_dir)
    bad = [o for o in overrides if not o.strip().startswith("env.")]
    if bad:
        raise RunError(f"--set {bad[0]!r}: evaluate.py only overrides the env (keys env.*)")
    try:
        cfg = C.apply_overrides(saved, list(overrides))
    except C.ConfigError as e:
        raise RunError(f"bad --set: {e}") from e
    loaded = load_policy(run_dir, checkpoint, warn)
    env = env_for(cfg.env)
    if loaded.spec.obs_size != env.observation_size:
        raise RunError(f"checkpoint {loaded.step} of {run_dir!r}: the actor reads {loaded.spec.obs_size} "
                       f"observations, the env gives {env.observation_size}")
    return saved, cfg, env, loaded.policy, loaded.step, loaded.meta
