"""The actor of a PPO checkpoint, without a trainer: its network is saved beside its parameters.

Training checkpoints (:mod:`jaxemg.rl.runner`) carry ``meta["actor"]`` (:func:`actor_meta`:
layer sizes, activation, observation size and clip); :func:`restore_actor` rebuilds the
network from it (:class:`ActorSpec`), reads the actor parameters and observation normalizer
of the state (``actor_params``, ``obs_stats`` of :class:`jaxemg.rl.ppo.TrainState`) and checks
them against it. Checkpoints written before the entry existed take the network from the
resolved config's ``ppo`` section and the stored normalizer's size, or fail naming what is
missing. :class:`DeterministicActor` is the deterministic policy of a spec.
"""
from __future__ import annotations

import dataclasses
import os
import types
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg.rl import checkpoint as ckpt
from jaxemg.rl import distributions as D
from jaxemg.rl import normalizer as N
from jaxemg.rl.checkpoint import CheckpointError
from jaxemg.rl.networks import Actor


@dataclasses.dataclass(frozen=True)
class ActorSpec:
    """The actor network of a checkpoint (:class:`jaxemg.rl.networks.Actor`) and its input
    normalization: enough to rebuild the deterministic policy from the stored parameters."""

    hidden: tuple[int, ...]
    """Hidden layer sizes."""
    activation: str
    """Hidden activation (a key of ``networks.ACTIVATIONS``)."""
    obs_size: int
    """Size N of the raw actor observation."""
    obs_clip: float
    """Normalized observations are clipped to [-obs_clip, obs_clip]."""
    init_log_std: float = -0.5
    """Initial log-std of training (the stored ``log_std`` parameter is what inference uses)."""
    state_dependent_std: bool = False
    """Log-std head (True) or a free (12,) parameter (False)."""

    def module(self) -> Actor:
        return Actor(hidden=tuple(self.hidden), activation=self.activation, init_log_std=self.init_log_std,
                     state_dependent_std=self.state_dependent_std)

    def param_shapes(self) -> Any:
        """The actor parameters' structure as ShapeDtypeStructs (no computation)."""
        return jax.eval_shape(lambda: self.module().init(jax.random.PRNGKey(0),
                                                         jnp.zeros((1, self.obs_size), jnp.float32)))

    def to_meta(self) -> dict:
        return {"network": "jaxemg.rl.networks.Actor", "hidden": [int(h) for h in self.hidden],
                "activation": self.activation, "obs_size": int(self.obs_size), "obs_clip": float(self.obs_clip),
                "init_log_std": float(self.init_log_std), "state_dependent_std": bool(self.state_dependent_std),
                "action_size": D.ACTION_SIZE}


def actor_meta(ppo_cfg, obs_size: int) -> dict:
    """The ``meta["actor"]`` entry of a training checkpoint: the actor of ``ppo_cfg`` (a
    :class:`jaxemg.rl.ppo.PPOConfig`, as ``make_train`` builds it) on ``obs_size`` observations."""
    return ActorSpec(hidden=tuple(ppo_cfg.actor_hidden), activation=ppo_cfg.activation, obs_size=int(obs_size),
                     obs_clip=float(ppo_cfg.obs_clip), init_log_std=float(ppo_cfg.init_log_std)).to_meta()


ACTOR_KEYS = ("hidden", "activation", "obs_size", "obs_clip")
LEGACY_PPO_KEYS = ("actor_hidden", "activation", "obs_clip")


def actor_spec(meta: dict, obs_size: int | None = None, where: str = "checkpoint") -> ActorSpec:
    """The :class:`ActorSpec` of a checkpoint's meta: its ``actor`` entry, or, for checkpoints
    written before that entry existed, the resolved config's ``ppo`` section with ``obs_size``
    (the stored normalizer's size). Raises :class:`CheckpointError` naming what is missing."""
    a = meta.get("actor")
    if isinstance(a, dict):
        missing = [k for k in ACTOR_KEYS if k not in a]
        if missing:
            raise CheckpointError(f"{where}: its meta's 'actor' entry lacks {', '.join(missing)}")
        return ActorSpec(hidden=tuple(int(h) for h in a["hidden"]), activation=str(a["activation"]),
                         obs_size=int(a["obs_size"]), obs_clip=float(a["obs_clip"]),
                         init_log_std=float(a.get("init_log_std", -0.5)),
                         state_dependent_std=bool(a.get("state_dependent_std", False)))
    ppo = (meta.get("config") or {}).get("ppo")
    ppo = ppo if isinstance(ppo, dict) else {}
    missing = [f"config.ppo.{k}" for k in LEGACY_PPO_KEYS if k not in ppo]
    if obs_size is None:
        missing.append("the actor normalizer (obs_stats.mean)")
    if missing:
        raise CheckpointError(f"{where} has no 'actor' entry in its meta (written by an older version) and lacks "
                              f"{', '.join(missing)}, so its actor network is unknown")
    return ActorSpec(hidden=tuple(int(h) for h in ppo["actor_hidden"]), activation=str(ppo["activation"]),
                     obs_size=int(obs_size), obs_clip=float(ppo["obs_clip"]),
                     init_log_std=float(ppo.get("init_log_std", -0.5)))


@dataclasses.dataclass(frozen=True)
class DeterministicActor:
    """``fn(actor_params, obs_stats, obs (..., N)) -> action (..., 13)``: the distribution's
    mode (clipped residual locs, switch = +1 iff logit > 0) of the actor of ``spec`` on the
    normalized observation, as ``Trainer.policy_fn(state, deterministic=True)`` computes it.
    Equal (and hashing alike) for equal specs, so a ``jax.tree_util.Partial`` of it over the
    parameters is one jit cache key for every checkpoint of a network."""

    spec: ActorSpec

    def __call__(self, actor_params, obs_stats, obs):
        x = N.normalize(obs_stats, jnp.asarray(obs, jnp.float32), clip=self.spec.obs_clip)
        return D.mode(self.spec.module().apply(actor_params, x))


def restore_actor(run_dir: str | os.PathLike, step: int | None = None, warn: Callable[[str], None] | None = ckpt.warn_stderr
                  ) -> tuple[ActorSpec, Any, N.RunningStats, int, dict]:
    """(spec, actor_params, obs_stats, step, meta) of checkpoint ``step`` (default: the newest
    that reads) of a PPO run, without a trainer: the network from :func:`actor_spec`, the
    parameters and normalizer checked against it. ``jax.tree_util.Partial(DeterministicActor(spec),
    actor_params, obs_stats)`` is the deterministic policy."""
    (values, meta), s, _ = ckpt.newest_readable(run_dir, lambda s: ckpt.read_all(run_dir, s), step, warn)
    where = f"checkpoint {s} of {os.fspath(run_dir)!r}"
    mean = values.get(ckpt.leaf_key((jax.tree_util.GetAttrKey("obs_stats"), jax.tree_util.GetAttrKey("mean"))))
    spec = actor_spec(meta, None if mean is None else int(np.shape(mean)[-1]), where)
    like = types.SimpleNamespace(actor_params=spec.param_shapes(), obs_stats=N.init(spec.obs_size))
    fields = ckpt.subtrees(values, like, ("actor_params", "obs_stats"), where)
    return spec, fields["actor_params"], fields["obs_stats"], s, meta
