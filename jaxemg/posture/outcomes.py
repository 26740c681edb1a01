"""Per-episode outcomes of height-shift rollouts, from per-step records (numpy only, no JAX).

One definition of "success", "settle time" and friends, shared by ``evaluate.py``
(:mod:`jaxemg.posture.evaluation`) and the sim-to-sim check (:mod:`jaxemg.export.sim2sim`,
which must not import JAX). Records are (T, B) arrays; record ``t`` describes the state after
``t + 1`` control steps:

  fallen      bool   a fall at any step so far
  reachable   bool   target inside the arm's shell
  mode_ok     bool   commanded mode = rule mode, blend finished
  height_err  float  |base z - rule mode's height|, m
  speed       float  |base linear velocity|, m/s
  mode        int    commanded mode
"""
from __future__ import annotations

import numpy as np


def trailing_mean(x: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """(T, B) mean of ``x`` over records [max(t - n + 1, s), t] at every record t, where s =
    ``start`` for t >= start and 0 before (a window never reaches back across ``start``)."""
    x = np.asarray(x, np.float64)
    out = np.empty_like(x)
    for a, b in ((0, min(start, len(x))), (min(start, len(x)), len(x))):
        if b <= a:
            continue
        c = np.cumsum(x[a:b], axis=0)
        t = np.arange(b - a)
        lo = t - n
        prev = np.where((lo >= 0)[:, None], c[np.maximum(lo, 0)], 0.0)
        out[a:b] = (c - prev) / np.minimum(t + 1, n)[:, None]
    return out


def window_steps(settle_window: float, ctrl_dt: float) -> int:
    """Records in a ``settle_window`` of seconds (at least 1)."""
    return max(1, int(round(settle_window / ctrl_dt)))


def step_ok(r: dict, height_tol: float, speed_tol: float, n_window: int, start: int = 0) -> np.ndarray:
    """(T, B) bool: every success condition holds at record t, height error and speed averaged
    over the trailing ``n_window`` records (not reaching back before record ``start``, the
    shift: the rule mode, and with it the height reference, changes there)."""
    h = trailing_mean(r["height_err"], n_window, start)
    v = trailing_mean(r["speed"], n_window, start)
    return ~r["fallen"] & r["reachable"] & r["mode_ok"] & (h < height_tol) & (v < speed_tol)


def episode_outcomes(recs: dict, shift_step: int, ctrl_dt: float, height_tol: float, speed_tol: float,
                     settle_window: float) -> dict[str, np.ndarray]:
    """Per-episode outcomes (B,): success (conditions hold at the last record), fell, settle_time
    (s after the shift from which they hold to the end; NaN if not at the end), height_error and
    speed_end (window means at the end), reachable_end, mode_ok_end, reachable_pre_shift,
    mode_pre_shift, mode_end, switch_margin_first (the switch action's margin on the rule's side
    at the first step that sees the shifted target; NaN without ``switch_margin`` records)."""
    r = {k: np.asarray(v) for k, v in recs.items()}
    first = shift_step - 1  # record index of the state at the shift step (record t = step t + 1)
    start = max(first, 0)   # shift at t = 0: the reset state itself is not judged
    n = window_steps(settle_window, ctrl_dt)
    ok = step_ok(r, height_tol, speed_tol, n, start)[start:]
    # holds_from[j]: the conditions hold at every step from window step j to the end.
    holds_from = np.flip(np.logical_and.accumulate(np.flip(ok, 0), axis=0), 0)
    success = ok[-1]
    j = np.argmax(holds_from, axis=0)
    settle = np.maximum(np.where(success, (j + (start + 1 - shift_step)) * ctrl_dt, np.nan), 0.0)
    pre = max(shift_step - 2, 0)  # last state before the shift (0-cm target)
    fell = r["fallen"][-1]
    return {
        "success": success, "fell": fell, "settle_time": settle,
        "height_error": np.where(fell, np.nan, trailing_mean(r["height_err"], n, start)[-1]),
        "speed_end": trailing_mean(r["speed"], n, start)[-1],
        "reachable_end": r["reachable"][-1] & ~fell, "mode_ok_end": r["mode_ok"][-1], "mode_end": r["mode"][-1],
        "reachable_pre_shift": r["reachable"][pre] & ~r["fallen"][pre], "mode_pre_shift": r["mode"][pre],
        "switch_margin_first": (r["switch_margin"][min(shift_step, len(r["fallen"]) - 1)] if "switch_margin" in r
                                else np.full(success.shape, np.nan)),
    }
