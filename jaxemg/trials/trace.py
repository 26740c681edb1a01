"""A text trace of a trial's grasp for debugging missed grasps: per step around the first close
command, the gripper command and measured opening, the finger pads' height above and horizontal
distance from the current pick object's centre, and what each pad touches (the record of
:func:`jaxemg.trials.rollout.run_trial` with ``record=True``)."""
from __future__ import annotations

import numpy as np


def grasp_trace(rec: dict, names: list[str] | None = None, before: int = 16, after: int = 60,
                every: int = 4) -> list[str]:
    """Lines ``t, cmd, open, dz cm, dxy cm, left / right pad contact`` every ``every`` steps from
    ``before`` steps before the gripper command first drops below 0.9 to ``after`` steps after it;
    ``names``: object names by index (contacts print as indices otherwise). [] when the gripper
    never closes."""
    a, p, pad, tgt, touch = (np.asarray(rec[k]) for k in ("actions", "proprio", "pad_mid", "target", "pad_touch"))
    closing = np.nonzero(a[:, 6] < 0.9)[0]
    if not len(closing):
        return []
    t0 = int(closing[0])
    name = (lambda k: "-" if k < 0 else (names[k] if names else str(k)))     # noqa: E731
    out = [f"close starts at step {t0}"]
    for t in range(max(0, t0 - before), min(len(a), t0 + after), every):
        dz, dxy = 100 * (pad[t, 2] - tgt[t, 2]), 100 * float(np.linalg.norm(pad[t, :2] - tgt[t, :2]))
        out.append(f"  t {t:4d}  cmd {a[t, 6]:.2f}  open {p[t, 6]:.2f}  dz {dz:5.1f} cm  dxy {dxy:4.1f} cm  "
                   f"pads {name(int(touch[t, 0]))} / {name(int(touch[t, 1]))}")
    return out
