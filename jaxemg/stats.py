"""Binomial rate statistics without JAX (numpy + math only).

Used by the sim-to-sim check (:mod:`jaxemg.export.sim2sim`, which must not import JAX) and
meant to be the one home of the Wilson interval: :mod:`jaxemg.posture.evaluation` defines the
same two functions (identical results, checked in tests/test_sim2sim.py) and can import them
from here. :func:`jsonable` makes the result dicts built from these rates strict JSON (the one
copy for evaluate.py's reports, sim2sim and the variant tables).
"""
from __future__ import annotations

import math

import numpy as np


def wilson(k: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial rate k / n (95% for z = 1.96); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends (rounding leaves 1 - 1e-16)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def format_rate(r: dict, digits: int = 0) -> str:
    """A :func:`rate` dict as "R % [LO, HI]" (percent, ``digits`` decimals; 1 or more drop the
    "%" sign, as the posture tables print them)."""
    if digits:
        return f"{100 * r['rate']:.{digits}f} [{100 * r['lo']:.{digits}f}, {100 * r['hi']:.{digits}f}]"
    return f"{100 * r['rate']:.0f} % [{100 * r['lo']:.0f}, {100 * r['hi']:.0f}]"


def rate(flags: np.ndarray, z: float = 1.96) -> dict:
    """{k, n, rate, lo, hi} of a boolean array (rate NaN when empty)."""
    flags = np.asarray(flags, bool)
    k, n = int(flags.sum()), int(flags.size)
    lo, hi = wilson(k, n, z)
    return {"k": k, "n": n, "rate": k / n if n else float("nan"), "lo": lo, "hi": hi}


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact binomial p-value of ``wins`` vs ``losses`` under p = 1/2 (1.0 if both 0):
    the exact McNemar test of two methods on shared trials (discordant pairs only)."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    p = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * p)


def jsonable(x):
    """``x`` with numpy scalars as Python numbers and non-finite floats as None (strict JSON, as
    the result files of evaluate.py, sim2sim and the variant tables are written)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
