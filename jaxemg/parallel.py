"""Process pools for CPU-bound simulation work (demo generation, closed-loop trials).

MuJoCo episodes and trials are single-threaded C plus small jitted JAX calls, so they scale
with processes, not threads. :func:`cpu_pool` starts ``workers`` *spawned* processes (fork
is unsafe once JAX has started its threads) that run JAX on the CPU, so that a parent holding
the GPU (training) keeps it to itself. Environment variables (``MUJOCO_GL``) are inherited.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp


def cpu_only() -> None:
    """Process initializer: JAX in this process uses the CPU backend only."""
    import jax
    jax.config.update("jax_platforms", "cpu")


def cpu_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A pool of ``workers`` (>= 1) spawned processes running JAX on the CPU; use as a context manager."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    return cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=cpu_only)
