"""Shared helpers of the bench scripts: machine description, timing, markdown tables."""
from __future__ import annotations

import json
import statistics
import time

import jax

from jaxemg.provenance import commit, cpu_model, machine, machine_line  # noqa: F401  (re-exported)


def timed(fn, *args, repeats: int = 3) -> tuple[float, float, object]:
    """(compile+first-run seconds, best of ``repeats`` seconds, last output)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first, best, out


def time_calls(fn, args=(), warmup: int = 0, repeats: int = 10) -> tuple[float, float, float]:
    """(compile + first call s, median s, min s) of ``fn(*args)`` over ``repeats`` timed calls after
    ``warmup`` untimed ones; every call is waited for (``jax.block_until_ready``)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(max(int(repeats), 1)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times), min(times)


def table(headers: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for r in rows:
        lines.append("| " + " | ".join(str(x) for x in r) + " |")
    return "\n".join(lines)


def write_json(path: str | None, obj) -> None:
    """Write ``obj`` as indented JSON to ``path`` (nothing when ``path`` is None or empty; values
    JSON cannot hold, e.g. numpy scalars or paths, as their ``str``)."""
    if path:
        with open(path, "w") as f:
            json.dump(obj, f, indent=1, default=str)


def hw_size(text: str) -> tuple[int, int]:
    """argparse type of an image size "HxW" -> (H, W) (ArgumentTypeError naming a bad one)."""
    import argparse

    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW, got {text!r}") from None
    return h, w


def write_trials(blob: dict, rows: list[dict], json_path: str | None, plot_path: str | None, title: str) -> None:
    """A trials study's outputs: ``blob`` as JSON to ``json_path`` and the success bars of
    ``rows`` (:func:`jaxemg.trials.summary.plot`) to ``plot_path`` (each skipped when None)."""
    write_json(json_path, blob)
    if plot_path:
        from jaxemg.trials import summary as EV

        EV.plot(rows, plot_path, f"{title}, commit {blob['machine']['commit']}")
        print(f"wrote {plot_path}")
