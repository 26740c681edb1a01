"""Self-describing checkpoints: one orbax step directory per save under ``RUN_DIR/checkpoints``.

Each checkpoint holds the full training state pytree (parameters, optimizer state,
normalizer statistics, rng, step counters, env state) under ``state`` and a JSON ``meta``
(resolved config, step, versions, observation layout, the actor's network: see
:mod:`jaxemg.rl.saved_actor`), so evaluation and export need nothing but the run directory.
Orbax writes every save into a temporary directory and renames it when complete, so an
interrupted write never replaces or corrupts the last good checkpoint; ``latest_step`` only
sees finished ones. :func:`save` never writes over a
step that exists (FileExistsError; orbax alone would skip the save silently).

Damaged checkpoints (a finished step directory whose files no longer read: a truncated or
missing array file, unreadable JSON) raise :class:`DamagedCheckpoint`, whose one-line message
names the step directory and the failing read. Every reader given ``step=None`` (the latest)
falls back to the newest checkpoint that reads, reporting each damaged one and the fallback
through ``warn`` (one line each), and raises :class:`NoReadableCheckpoint` (one line) when none
reads; a named step never falls back. Nothing here deletes or rewrites a damaged checkpoint.
A resume (``set_aside_damaged=True``) moves the damaged steps newer than the one it continues
from to ``RUN_DIR/checkpoints_damaged/<step>`` (:func:`set_aside`), so that the continued run
saves those steps afresh and retention (``max_to_keep``) counts only good checkpoints.
"""
from __future__ import annotations

import contextlib
import gc
import io
import os
import re
import sys
import time
import types
from collections.abc import Mapping
from typing import Any, Callable, Sequence, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

T = TypeVar("T")
DAMAGED_DIR = "checkpoints_damaged"
"""Directory of a run (beside ``checkpoints``) that damaged checkpoints are moved to on resume."""


def _dir(run_dir: str | os.PathLike) -> str:
    return os.path.join(os.path.abspath(os.fspath(run_dir)), "checkpoints")


def step_dir(run_dir: str | os.PathLike, step: int) -> str:
    """The directory of checkpoint ``step`` of a run."""
    return os.path.join(_dir(run_dir), str(int(step)))


def warn_stderr(message: str) -> None:
    """The default ``warn`` of the readers: the line on stderr."""
    print(message, file=sys.stderr, flush=True)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message (one line) names it and why."""


class DamagedCheckpoint(CheckpointError):
    """A finished checkpoint whose files do not read (``step``, ``path``, ``reason``)."""

    def __init__(self, step: int, path: str, reason: str):
        self.step, self.path, self.reason = int(step), path, reason
        super().__init__(f"checkpoint {self.step} at {path} is damaged: {reason}")


class NoReadableCheckpoint(CheckpointError):
    """Every finished checkpoint of a run is damaged (``damaged``: newest first)."""

    def __init__(self, run_dir: str | os.PathLike, damaged: Sequence[DamagedCheckpoint]):
        self.damaged = list(damaged)
        steps_ = ", ".join(str(d.step) for d in self.damaged)
        super().__init__(f"no checkpoint of run {os.fspath(run_dir)!r} reads: all {len(self.damaged)} are damaged "
                         f"(steps {steps_}; newest: {self.damaged[0].reason})")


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
    """Writes checkpoint ``step`` (blocking until it is complete); returns its directory.

    Raises FileExistsError when the step's directory exists: a checkpoint is never replaced."""
    path = step_dir(run_dir, step)
    if os.path.exists(path):
        raise FileExistsError(f"checkpoint {int(step)} exists at {path}; not overwriting it")
    with manager(run_dir, max_to_keep) as mgr:
        mgr.save(int(step), args=ocp.args.Composite(state=ocp.args.StandardSave(_flat(state)),
                                                    meta=ocp.args.JsonSave(meta)))
        mgr.wait_until_finished()
    return path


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


# ---------------------------------------------------------------------------- reading, damage
class _Held(io.StringIO):
    """A stand-in for sys.stderr during a read: holds what is written, to be passed on or dropped."""

    failed = False


def _echo_of_failed_read(u) -> bool:
    """An unraisable exception that only repeats a failed read: a dropped coroutine of it, or a
    tensorstore callback of it meeting the closed event loop of its restore."""
    return isinstance(u.object, types.CoroutineType) or (
        isinstance(u.exc_value, RuntimeError) and str(u.exc_value) == "Event loop is closed")


_LATE_ECHOES_DROPPED = False


def _drop_late_echoes() -> None:
    """From now on, drops the echoes of failed reads that arrive after their read returned (the
    callbacks of tensorstore reads still in flight); other unraisable exceptions are reported
    as before."""
    global _LATE_ECHOES_DROPPED
    if _LATE_ECHOES_DROPPED:
        return
    _LATE_ECHOES_DROPPED = True
    previous = sys.unraisablehook

    def hook(u):
        if not _echo_of_failed_read(u):
            previous(u)

    sys.unraisablehook = hook


@contextlib.contextmanager
def _quiet_failed_reads():
    """Orbax reads the arrays of a checkpoint in concurrent coroutines and tensorstore threads;
    when one read fails, the others are dropped and report themselves as unraisable exceptions
    (tracebacks on stderr: "Exception ignored in <coroutine ...>", "Event loop is closed"),
    during the read and after it. They repeat the failure the caller reports in one line.
    While reading, stderr is held (yields the holder: a caller that saw the read fail sets
    ``failed`` on it to drop what was held, else it is passed on) and those echoes are
    dropped, also after a failed read (:func:`_drop_late_echoes`)."""
    hook, stderr = sys.unraisablehook, sys.stderr

    def quiet(u):
        if not _echo_of_failed_read(u):
            hook(u)

    held = _Held()
    sys.unraisablehook, sys.stderr = quiet, held
    try:
        yield held
    finally:
        gc.collect()
        sys.unraisablehook, sys.stderr = hook, stderr
        if held.failed:
            _drop_late_echoes()
        elif held.getvalue():
            stderr.write(held.getvalue())


def _reason(exc: BaseException) -> str:
    """One line: the innermost cause's first line (tensorstore's own message), file paths dropped
    (the step directory is named beside it), at most 300 characters."""
    e = exc
    while e.__cause__ is not None or (e.__context__ is not None and not e.__suppress_context__):
        e = e.__cause__ if e.__cause__ is not None else e.__context__
    lines = str(e).strip().splitlines()
    text = re.sub(r' (?:at|of) local file "[^"]*"', "", lines[0] if lines else "")
    if not re.match(r"[A-Z_]+: ", text):  # tensorstore messages start with their status code
        text = f"{type(e).__name__}: {text}" if text else type(e).__name__
    return text if len(text) <= 300 else text[:297] + "..."


SETTLE_S = 0.5
"""Seconds a failed read waits for the reads still in flight (tensorstore completes them in
its own threads; callbacks still pending when the interpreter exits print "Event loop is
closed" tracebacks)."""


def _restore(run_dir, step: int, args: Callable[[], Any]) -> tuple[Any, str | None]:
    """(orbax restore of the restore args ``args()``, None) or (None, why building the args or
    reading failed: :func:`_reason`)."""
    with _quiet_failed_reads() as held:
        try:
            with manager(run_dir, create=False) as mgr:
                return mgr.restore(int(step), args=args()), None
        except Exception as e:  # noqa: BLE001 - any failure of the read is the checkpoint's
            reason = _reason(e)
        held.failed = True
        time.sleep(SETTLE_S)
    return None, reason


def _numpy_restore_args(run_dir, step: int):
    """Restore args reading every stored leaf of checkpoint ``step`` as a numpy array, whatever
    devices wrote it (the target's structure comes from the stored array metadata)."""
    from etils import epath

    tree = ocp.StandardCheckpointHandler().metadata(epath.Path(step_dir(run_dir, step)) / "state").tree
    target = jax.tree.map(lambda m: np.zeros(m.shape, m.dtype), tree)
    return ocp.args.Composite(state=ocp.args.StandardRestore(target), meta=ocp.args.JsonRestore())


def read_all(run_dir: str | os.PathLike, step: int) -> tuple[dict[str, np.ndarray], dict]:
    """({flat key: numpy array} of every stored leaf, meta) of checkpoint ``step``, read as stored
    (no expected structure, no device); raises :class:`DamagedCheckpoint` when any of its files
    does not read."""
    def args():
        return _numpy_restore_args(run_dir, step)

    out, reason = _restore(run_dir, step, args)
    if out is None:
        raise DamagedCheckpoint(step, step_dir(run_dir, step), reason)
    return out["state"], out["meta"]


def newest_readable(run_dir: str | os.PathLike, read: Callable[[int], T], step: int | None = None,
                    warn: Callable[[str], None] | None = warn_stderr) -> tuple[T, int, list[DamagedCheckpoint]]:
    """(``read(s)``, s, damaged checkpoints newer than s (newest first)).

    ``step`` given: s = step, checked against the finished ones (FileNotFoundError), and a
    :class:`DamagedCheckpoint` from ``read`` propagates. ``step=None``: the newest s whose
    ``read`` raises no DamagedCheckpoint; each damaged one and the fallback are reported
    through ``warn`` (one line each; None: silent); :class:`NoReadableCheckpoint` if none reads.
    Other errors of ``read`` (e.g. a structure mismatch) propagate without falling back.
    """
    if step is not None:
        s = resolve_step(run_dir, step)
        return read(s), s, []
    resolve_step(run_dir, None)  # FileNotFoundError when there is none
    available = steps(run_dir)
    damaged: list[DamagedCheckpoint] = []
    for s in reversed(available):
        try:
            value = read(s)
        except DamagedCheckpoint as d:
            damaged.append(d)
            continue
        if damaged and warn is not None:
            for d in damaged:
                warn(str(d))
            warn(f"using checkpoint {s} of {os.fspath(run_dir)}, the newest that reads")
        return value, s, damaged
    raise NoReadableCheckpoint(run_dir, damaged)


def set_aside(run_dir: str | os.PathLike, damaged: Sequence[DamagedCheckpoint],
              warn: Callable[[str], None] | None = warn_stderr) -> list[str]:
    """Moves the damaged checkpoints' directories to ``RUN_DIR/checkpoints_damaged/<step>`` (or
    ``<step>.1``, ... if taken), out of the checkpoint manager's sight; nothing is deleted.
    Reports each move through ``warn``; returns the new paths."""
    out = []
    for d in damaged:
        dest_dir = os.path.join(os.path.dirname(_dir(run_dir)), DAMAGED_DIR)
        os.makedirs(dest_dir, exist_ok=True)
        dest, n = os.path.join(dest_dir, str(d.step)), 0
        while os.path.exists(dest):
            n += 1
            dest = os.path.join(dest_dir, f"{d.step}.{n}")
        os.rename(d.path, dest)
        out.append(dest)
        if warn is not None:
            warn(f"moved damaged checkpoint {d.step} to {dest} (kept; this run will save step {d.step} afresh)")
    return out


# ---------------------------------------------------------------------------- restoring
def restore_meta(run_dir: str | os.PathLike, step: int | None = None,
                 warn: Callable[[str], None] | None = warn_stderr) -> dict:
    """The JSON ``meta`` of checkpoint ``step`` (default: the newest whose meta reads; the arrays
    are not read)."""
    def read(s):
        out, reason = _restore(run_dir, s, lambda: ocp.args.Composite(meta=ocp.args.JsonRestore()))
        if out is None:
            raise DamagedCheckpoint(s, step_dir(run_dir, s), reason)
        return out["meta"]

    return newest_readable(run_dir, read, step, warn)[0]


def _restore_like(run_dir, step: int, abstract: dict) -> dict:
    """Orbax restore of checkpoint ``step`` into ``abstract`` ({key: ShapeDtypeStruct}, whose
    shardings place the arrays). :class:`DamagedCheckpoint` when its files do not read (checked
    first, by :func:`read_all`: a failing read into device arrays leaves orbax's concurrent
    reads to report themselves at exit); a ValueError naming the mismatch when they read but not
    into the expected structure."""
    read_all(run_dir, step)
    out, reason = _restore(run_dir, step, lambda: ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                                                     meta=ocp.args.JsonRestore()))
    if out is None:
        raise ValueError(f"checkpoint {step} of {os.fspath(run_dir)!r} does not match the expected state "
                         f"structure (different config or code version?): {reason}")
    return out


def restore(run_dir: str | os.PathLike, like: Any, step: int | None = None,
            warn: Callable[[str], None] | None = warn_stderr, set_aside_damaged: bool = False) -> tuple[Any, dict]:
    """(state, meta) of checkpoint ``step`` (default: the newest that reads, module docstring);
    ``like`` is a pytree with the state's structure, shapes and dtypes (e.g. a freshly
    initialised state, or its eval_shape, whose shardings place the arrays). With
    ``set_aside_damaged`` (a resume), damaged checkpoints newer than the one read are moved
    aside (:func:`set_aside`)."""
    flat_like = _flat(like)
    abstract = {k: ocp.utils.to_shape_dtype_struct(v) for k, v in flat_like.items()}
    out, _, damaged = newest_readable(run_dir, lambda s: _restore_like(run_dir, s, abstract), step, warn)
    if set_aside_damaged:
        set_aside(run_dir, damaged, warn)
    values = out["state"]
    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    rebuilt = []
    for path, leaf in leaves:
        if np.size(leaf) == 0:
            rebuilt.append(leaf)
            continue
        rebuilt.append(values[leaf_key(path)])
    return jax.tree_util.tree_unflatten(treedef, rebuilt), out["meta"]


def subtrees(values: Mapping[str, Any], like: Any, fields: Sequence[str], where: str = "checkpoint") -> dict:
    """{field: subtree} rebuilt from stored leaves (:func:`read_all`) for the named top-level
    fields of ``like``: a dataclass state (fields read as attributes, e.g. ``("actor_params",
    "obs_stats")`` of a TrainState) or a dict (fields read as keys). ``like`` gives the
    structure, shapes and dtypes (arrays or ShapeDtypeStructs); zero-size leaves (never stored)
    come back as zeros. A missing or differently shaped leaf raises ValueError naming it
    (``where`` names the checkpoint)."""
    result = {}
    for field in fields:
        if isinstance(like, Mapping):
            sub, root = like[field], jax.tree_util.DictKey(field)
        else:
            sub, root = getattr(like, field), jax.tree_util.GetAttrKey(field)
        leaves, treedef = jax.tree_util.tree_flatten_with_path(sub)
        rebuilt = []
        for path, leaf in leaves:
            shape = tuple(leaf.shape)
            if 0 in shape:
                rebuilt.append(jnp.zeros(shape, leaf.dtype))
                continue
            key = leaf_key((root,) + tuple(path))
            if key not in values:
                raise ValueError(f"{where} has no entry {key!r} (field {field!r} of a different network or code "
                                 f"version?)")
            if tuple(np.shape(values[key])) != shape:
                raise ValueError(f"{where}: {key!r} has shape {tuple(np.shape(values[key]))}, expected {shape} "
                                 f"(different config?)")
            rebuilt.append(jnp.asarray(values[key], leaf.dtype))
        result[field] = jax.tree_util.tree_unflatten(treedef, rebuilt)
    return result


def restore_fields(run_dir: str | os.PathLike, like: Any, fields: Sequence[str], step: int | None = None,
                   warn: Callable[[str], None] | None = warn_stderr,
                   set_aside_damaged: bool = False) -> tuple[dict[str, Any], dict]:
    """({field: subtree}, meta) for the named top-level fields of a dataclass or dict state
    (:func:`subtrees`), ignoring the rest of checkpoint ``step`` (default: the newest that reads).

    Evaluation and export need only the policy and its normalizer, so a checkpoint stays
    readable after code changes that alter other parts of the state (env metrics, optimizer).
    ``set_aside_damaged``: as for :func:`restore`.
    """
    (values, meta), s, damaged = newest_readable(run_dir, lambda s: read_all(run_dir, s), step, warn)
    if set_aside_damaged:
        set_aside(run_dir, damaged, warn)
    return subtrees(values, like, fields, f"checkpoint {s} of {os.fspath(run_dir)!r}"), meta
