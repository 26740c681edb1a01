"""Self-describing checkpoints: one orbax step directory per save under ``RUN_DIR/checkpoints``.

Each checkpoint holds the full training state pytree (parameters, optimizer state,
normalizer statistics, rng, step counters, env state) under ``state`` and a JSON ``meta``
(resolved config, step, versions, observation layout), so evaluation and export need
nothing but the run directory. Orbax writes every save into a temporary directory and
renames it when complete, so an interrupted write never replaces or corrupts the last good
checkpoint; ``latest_step`` only sees finished ones.
"""
from __future__ import annotations

import os
import re
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


def _dir(run_dir: str | os.PathLike) -> str:
    return os.path.join(os.path.abspath(os.fspath(run_dir)), "checkpoints")


def manager(run_dir: str | os.PathLike, max_to_keep: int | None = 3, create: bool = True) -> ocp.CheckpointManager:
    """Checkpoint manager of a run (keeps the newest ``max_to_keep`` checkpoints).

    In a multi-process JAX run the manager is local to the calling process (no cross-process
    barriers): states are saved as host arrays by process 0 alone (``runner.save_checkpoint``)
    and every process reads checkpoints on its own.
    """
    path = _dir(run_dir)
    if not create and not os.path.isdir(path):
        raise FileNotFoundError(f"no checkpoints directory at {path!r}")
    extra = {}
    if jax.process_count() > 1:
        me = jax.process_index()
        extra["multiprocessing_options"] = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
    return ocp.CheckpointManager(path, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create,
                                                                            **extra))


def _flat(tree: Any) -> dict[str, Any]:
    """{readable path: leaf} of the non-empty leaves (orbax cannot store zero-size arrays, and
    MuJoCo states have some, e.g. ``act`` of a model without actuator activations)."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if np.size(leaf) == 0:
            continue
        out[leaf_key(path)] = leaf
    return out


def leaf_key(path) -> str:
    """The flat checkpoint key of a pytree leaf path (``jax.tree_util`` key path -> "a.b_0")."""
    return re.sub(r"[^A-Za-z0-9_.]+", "_", jax.tree_util.keystr(path)).strip("_.") or "leaf"


def save(run_dir: str | os.PathLike, step: int, state: Any, meta: dict, max_to_keep: int | None = 3) -> str:
    """Writes checkpoint ``step`` (blocking until it is complete); returns its directory."""
    with manager(run_dir, max_to_keep) as mgr:
        mgr.save(int(step), args=ocp.args.Composite(state=ocp.args.StandardSave(_flat(state)),
                                                    meta=ocp.args.JsonSave(meta)))
        mgr.wait_until_finished()
    return os.path.join(_dir(run_dir), str(int(step)))


def steps(run_dir: str | os.PathLike) -> list[int]:
    """Finished checkpoint steps of a run, oldest first ([] if none)."""
    if not os.path.isdir(_dir(run_dir)):
        return []
    with manager(run_dir, create=False) as mgr:
        return sorted(mgr.all_steps())


def latest_step(run_dir: str | os.PathLike) -> int | None:
    s = steps(run_dir)
    return s[-1] if s else None


def resolve_step(run_dir, step):
    """``step`` (None: the latest) checked against the run's finished checkpoints; raises
    FileNotFoundError naming what is available."""
    available = steps(run_dir)
    if not available:
        raise FileNotFoundError(f"run {os.fspath(run_dir)!r} has no finished checkpoint under {_dir(run_dir)!r}")
    if step is None:
        return available[-1]
    if int(step) not in available:
        raise FileNotFoundError(f"run {os.fspath(run_dir)!r} has no checkpoint {step}; available: {available}")
    return int(step)


def restore_meta(run_dir: str | os.PathLike, step: int | None = None) -> dict:
    """The JSON ``meta`` of checkpoint ``step`` (default: latest)."""
    step = resolve_step(run_dir, step)
    with manager(run_dir, create=False) as mgr:
        return mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


def restore(run_dir: str | os.PathLike, like: Any, step: int | None = None) -> tuple[Any, dict]:
    """(state, meta) of checkpoint ``step`` (default: latest); ``like`` is a pytree with the
    state's structure, shapes and dtypes (e.g. a freshly initialised state, or its eval_shape)."""
    step = resolve_step(run_dir, step)
    flat_like = _flat(like)
    abstract = {k: ocp.utils.to_shape_dtype_struct(v) for k, v in flat_like.items()}
    with manager(run_dir, create=False) as mgr:
        try:
            out = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                                            meta=ocp.args.JsonRestore()))
        except (ValueError, KeyError) as e:
            raise ValueError(f"checkpoint {step} of {os.fspath(run_dir)!r} does not match the expected state "
                             f"structure (different config or code version?): {e}") from e
    values = out["state"]
    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    rebuilt = []
    for path, leaf in leaves:
        if np.size(leaf) == 0:
            rebuilt.append(leaf)
            continue
        rebuilt.append(values[leaf_key(path)])
    return jax.tree_util.tree_unflatten(treedef, rebuilt), out["meta"]


def restore_fields(run_dir: str | os.PathLike, like: Any, fields: tuple[str, ...],
                   step: int | None = None) -> tuple[dict[str, Any], dict]:
    """({field: subtree}, meta) for the named top-level fields of a dataclass state (e.g.
    ``("actor_params", "obs_stats")``), ignoring the rest of the checkpoint.

    Evaluation and export need only the policy and its normalizer, so a checkpoint stays
    readable after code changes that alter other parts of the state (env metrics, optimizer).
    ``like`` gives the fields' structure, shapes and dtypes; a missing or differently shaped
    leaf raises ValueError naming it.
    """
    step = resolve_step(run_dir, step)
    with manager(run_dir, create=False) as mgr:
        out = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                        meta=ocp.args.JsonRestore()))
    values = out["state"]
    result = {}
    for field in fields:
        sub = getattr(like, field)
        leaves, treedef = jax.tree_util.tree_flatten_with_path(sub)
        rebuilt = []
        for path, leaf in leaves:
            key = leaf_key((jax.tree_util.GetAttrKey(field),) + tuple(path))
            if key not in values:
                raise ValueError(f"checkpoint {step} of {os.fspath(run_dir)!r} has no entry {key!r} "
                                 f"(field {field!r} of a different network or code version?)")
            v = np.asarray(values[key])
            if v.shape != tuple(np.shape(leaf)):
                raise ValueError(f"checkpoint {step} of {os.fspath(run_dir)!r}: {key!r} has shape {v.shape}, "
                                 f"expected {tuple(np.shape(leaf))} (different config?)")
            rebuilt.append(v.astype(leaf.dtype))
        result[field] = jax.tree_util.tree_unflatten(treedef, rebuilt)
    return result, out["meta"]
