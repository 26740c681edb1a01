"""Data-parallel PPO over a 1-D device mesh (axis ``"data"``), on one host or several.

Layout of a :class:`jaxemg.rl.ppo.TrainState` on the mesh (:func:`state_specs`): the env batch
(``env_state``, ``episode_return``, ``episode_length``, leading axis ``num_envs``) is split
into equal contiguous blocks, ``P("data")``; everything else (parameters, optimizer state,
normalizers, rng, counters) is replicated, ``P()``. ``ppo.num_envs`` must be divisible by the
device count (:func:`check_divisible`).

One iteration (:func:`make_update`) is ``jax.jit(shard_map(trainer.update(axis_name="data")))``:
every device rolls out its own envs (the env step, MJX or the C backend's ``pure_callback``,
runs on its shard with no communication), then the collectives of
:func:`jaxemg.rl.ppo.make_train`'s ``update`` make the learning step global: normalizer
statistics of the global batch, advantage normalization with the global minibatch's mean and
std, the ``pmean`` of the gradients (= the gradient of the global minibatch loss), global
metrics. Parameters stay replicated: every device applies the same Adam step to the same
all-reduced gradient.

Why shard_map with per-shard shuffling (rather than ``jit`` with sharding annotations and one
global permutation): the collectives are explicit and small (one gradient all-reduce per
minibatch step, a few sums per iteration), so scaling does not depend on how XLA's sharding
propagation partitions the env step inside ``lax.scan``, and nothing moves the batch between
devices; a global permutation would all-to-all the whole batch every epoch. The price: each
device shuffles its own ``num_envs / D * unroll_length`` samples and minibatch ``j`` is slice
``j`` of every shard (a uniform random minibatch stratified by shard, same size as on one
device). Each shard also draws its own rollout/shuffle keys (the iteration's keys folded with
the shard index). A D-device run is therefore identical *in distribution* to the one-device run
of the same config (same global batch, minibatch size and update count; the initial env states
are the one-device ones, split), not bitwise equal. :func:`reference_update` computes the
D-shard program exactly on one device (``vmap`` over a leading shard axis with the same
collectives); tests/test_sharding.py checks the sharded update against it, the sharded
minibatch step against the plain one on the global minibatch, and the normalizer merge against
the global batch. A run is reproducible for a given seed and device count. With one device the
runner uses the plain ``jit(trainer.update)`` (bitwise the single-device algorithm).

Multi-host: every process calls :func:`initialize_distributed` (``jax.distributed.initialize``)
before anything touches a device, then runs the same program; the mesh is the first N local
devices of every process (:func:`select_devices`). Each process computes the same initial state
from the seed and contributes its blocks (:func:`put_state`); :func:`gather_state` (a
collective: every process calls it) brings the global state to host memory, and only process 0
writes checkpoints and logs (``jaxemg.rl.runner``).
"""
from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from jaxemg.config import ConfigError

AXIS = "data"
SHARDED_FIELDS = ("env_state", "episode_return", "episode_length")
"""TrainState fields split over the mesh along their leading (env) axis."""


def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None) -> bool:
    """``jax.distributed.initialize(coordinator, num_processes, process_id)`` for a multi-host run.

    Must run before anything touches a device. All three None: single process, nothing done
    (returns False). On CPU the cross-process collectives use gloo
    (``jax_cpu_collectives_implementation``).
    """
    if coordinator is None and num_processes is None and process_id is None:
        return False
    if coordinator is None or num_processes is None or process_id is None:
        raise ConfigError("multi-host launch needs all of --coordinator HOST:PORT, --num-processes P and "
                          f"--process-id I (got {coordinator!r}, {num_processes!r}, {process_id!r})")
    if not 0 <= int(process_id) < int(num_processes):
        raise ConfigError(f"--process-id {process_id} must be in [0, {num_processes})")
    if jax.config.jax_cpu_collectives_implementation in (None, "", "none"):  # CPU processes need one
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=int(num_processes),
                               process_id=int(process_id))
    return True


def select_devices(devices: str | int | None = "all") -> list:
    """The mesh devices: the first N local devices of every process (``"all"``/None: all local).

    Raises ConfigError naming the available count when N is not an integer in [1, local count].
    """
    local = jax.local_devices()
    if devices is None or devices == "all":
        n = len(local)
    else:
        try:
            n = int(devices)
        except (TypeError, ValueError):
            raise ConfigError(f"--devices must be 'all' or an integer, got {devices!r}") from None
        if not 1 <= n <= len(local):
            raise ConfigError(f"--devices {n}: must be between 1 and the {len(local)} available local "
                              f"{local[0].platform} device(s)")
    by_process = {}
    for d in sorted(jax.devices(), key=lambda d: (d.process_index, d.id)):
        by_process.setdefault(d.process_index, []).append(d)
    return [d for p in sorted(by_process) for d in by_process[p][:n]]


def make_mesh(devices) -> Mesh:
    """1-D mesh with axis ``"data"`` over ``devices`` (a list, or anything :func:`select_devices` takes)."""
    if devices is None or isinstance(devices, (str, int)):
        devices = select_devices(devices)
    return Mesh(np.asarray(devices), (AXIS,))


def check_divisible(num_envs: int, num_devices: int) -> None:
    if num_envs % num_devices:
        raise ConfigError(f"ppo.num_envs={num_envs} is not divisible by the {num_devices} devices of the mesh "
                          f"(use a multiple of {num_devices}, or --devices N with N dividing {num_envs})")


def state_specs(state) -> Any:
    """A TrainState of PartitionSpecs (a prefix of ``state``): ``P("data")`` for the env fields."""
    return state.replace(**{f.name: (P(AXIS) if f.name in SHARDED_FIELDS else P())
                            for f in state.__dataclass_fields__.values()})


def shardings(state, mesh: Mesh) -> Any:
    """``state``'s tree with a NamedSharding per leaf (zero-size leaves, e.g. MuJoCo's empty
    ``act``, replicated: XLA returns them so, and a layout change would recompile the update)."""
    return jax.tree.map(lambda spec, sub: jax.tree.map(
        lambda x: NamedSharding(mesh, spec if np.size(x) else P()), sub), state_specs(state), state)


def put_state(state, mesh: Mesh) -> Any:
    """A full (host- or device-local) TrainState as global arrays on ``mesh``.

    Multi-host: every process passes the same full state and contributes its own blocks.
    """
    def put(x, sharding):
        if jax.process_count() == 1:
            return jax.device_put(x, sharding)
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree.map(put, state, shardings(state, mesh))


def gather_state(state) -> Any:
    """The global value of every leaf as numpy (multi-host: a collective, all processes call it)."""
    leaves, treedef = jax.tree.flatten(state)
    remote = [i for i, x in enumerate(leaves)
              if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated]
    out = [np.asarray(x.addressable_data(0)) if isinstance(x, jax.Array) and not x.is_fully_addressable
           else np.asarray(jax.device_get(x)) for x in leaves]
    if remote:
        mesh = leaves[remote[0]].sharding.mesh
        gathered = jax.jit(lambda t: t, out_shardings=NamedSharding(mesh, P()))([leaves[i] for i in remote])
        for i, g in zip(remote, gathered):
            out[i] = np.asarray(g.addressable_data(0))
    return jax.tree.unflatten(treedef, out)


def make_update(trainer, mesh: Mesh) -> Callable:
    """Jitted ``update(state) -> (state, metrics)`` of one PPO iteration over ``mesh``.

    ``state`` is laid out by :func:`put_state`; metrics come back replicated.
    """
    check_divisible(trainer.config.num_envs, mesh.size)
    specs = state_specs(jax.eval_shape(trainer.init, jax.random.PRNGKey(0)))
    # check_vma=False: the gradients inside are per-shard and explicitly pmean'd (with the
    # varying-axes check on, grad would already psum them through the replicated parameters).
    fn = jax.shard_map(functools.partial(trainer.update, axis_name=AXIS), mesh=mesh, in_specs=(specs,),
                       out_specs=(specs, P()), check_vma=False)
    return jax.jit(fn)


def reference_update(trainer, num_shards: int) -> Callable:
    """The ``num_shards``-shard update computed on one device (the oracle of the sharded one).

    Same program and collectives as :func:`make_update`, under ``vmap(axis_name="data")`` over a
    leading shard axis: env fields (B, ...) are viewed as (num_shards, B / num_shards, ...).
    ``update(state) -> (state, metrics)`` on an ordinary single-device state; jitted.
    """
    check_divisible(trainer.config.num_envs, num_shards)
    like = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    axes = like.replace(**{f.name: (0 if f.name in SHARDED_FIELDS else None)
                           for f in like.__dataclass_fields__.values()})

    def split(x):
        return x.reshape((num_shards, x.shape[0] // num_shards) + x.shape[1:])

    def merge(x):
        return x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])

    def update(state):
        state = state.replace(**{f: jax.tree.map(split, getattr(state, f)) for f in SHARDED_FIELDS})
        new, metrics = jax.vmap(functools.partial(trainer.update, axis_name=AXIS), in_axes=(axes,),
                                out_axes=(axes, None), axis_name=AXIS)(state)
        return new.replace(**{f: jax.tree.map(merge, getattr(new, f)) for f in SHARDED_FIELDS}), metrics

    return jax.jit(update)
