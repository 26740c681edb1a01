"""Closed-loop trials of manipulation policies in the simulated tasks, and their cue sources.

Modules:
  rollout.py        ``TrialConfig`` and ``run_trial``: a policy (a VLA run directory, or
                    ``hold``) acts in a :mod:`jaxemg.sim.tasks` scene at the control rate,
                    chunk by chunk; per-trial outcome (success, collisions, false grasps,
                    placement order, time). Cue sources: "oracle" (simulator ground truth,
                    :mod:`jaxemg.sim.oracle_cues`), "gaussians" / "gaussians_single"
                    (grounding on a Gaussian field fitted from the robot's views).
  gaussian_cues.py  the Gaussian cue source: views -> fit -> localize -> the policy's cues.
  ensemble.py       temporal ensembling of chunks (ACT): an actor wrapper, one action per step.
  summary.py        success rates with Wilson intervals per method and task, resumable JSONL.

Above :mod:`jaxemg.policy` (the model) and :mod:`jaxemg.grounding` in the layer order
(docs/architecture.md); nothing is imported here.
"""
