"""Scripted-expert demonstrations of the four VLA tasks (:mod:`jaxemg.sim.demos`).

Writes ``OUT/<task>/ep<k>_seed<s>.npz`` (successful episodes only: 30 Hz joint targets +
gripper, wrist RGB, proprioception, instruction embedding) and ``OUT/summary.json`` (expert
success rate per task, failed seeds, mean episode length). CPU only (C MuJoCo, EGL rendering).

  MUJOCO_GL=egl PYTHONPATH=. python studies/vla_demos.py --num 50 --out demos           # all tasks
  MUJOCO_GL=egl PYTHONPATH=. python studies/vla_demos.py --tasks banana_to_bowl --num 5 --height 0
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jaxemg.sim.demos import main  # noqa: E402

if __name__ == "__main__":
    main()
