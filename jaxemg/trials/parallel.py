"""Closed-loop trials in worker processes: the parallel twin of
:func:`jaxemg.trials.summary.evaluate_methods`.

A trained actor holds jitted functions and device arrays, which do not cross process
boundaries, so each job gets an :class:`ActorSpec` (what to load) and builds its actor in the
worker: a :class:`~jaxemg.trials.rollout.CheckpointActor` from a run directory, or the
do-nothing :class:`~jaxemg.trials.rollout.HoldActor`. :func:`evaluate_specs` splits every
(method, task)'s scene seeds into ``parts`` contiguous chunks, runs them in ``executor``
(:func:`jaxemg.parallel.cpu_pool`), appends each finished chunk's trials to ``jsonl`` (a rerun
with the same file skips what it holds) and returns the trials in the order
``evaluate_methods`` gives: method, task, seed. A trial depends only on its actor, task, seed
and RolloutConfig, so the results equal those of ``evaluate_methods`` with the same actors.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import sys
import time

import numpy as np

from jaxemg.trials import rollout as R
from jaxemg.trials.summary import load_jsonl, trial_key


@dataclasses.dataclass(frozen=True)
class ActorSpec:
    """A method for worker processes: ``label`` in the results; ``run_dir`` a training run
    (empty: the hold baseline); ``step`` its checkpoint (None = latest); ``cues`` the actor's
    cue source (None = the RolloutConfig's; :data:`jaxemg.trials.rollout.CUE_SOURCES`); ``drop_cues``
    the cue fields zeroed before the policy sees them (:class:`~jaxemg.trials.rollout.CheckpointActor`)."""

    label: str
    run_dir: str = ""
    step: int | None = None
    cues: str | None = None
    drop_cues: tuple[str, ...] = ()

    def build(self):
        actor = R.CheckpointActor(self.run_dir, self.step, label=self.label, cues=self.cues,
                                  drop_cues=self.drop_cues) if self.run_dir \
            else R.HoldActor()
        actor.label = self.label
        return actor


def run_seeds(spec: ActorSpec, task: str, seeds: list[int], cfg: R.RolloutConfig) -> list[dict]:
    """Trial dicts (``TrialResult.to_dict``) of ``spec``'s actor on ``task`` for ``seeds``, in order."""
    actor = spec.build()
    return [R.run_trial(actor, task, int(s), cfg)[0].to_dict() for s in seeds]


def evaluate_specs(specs: list, tasks, trials: int, seed0: int, cfg, executor,
                   parts: int, jsonl: str | None = None, progress: bool = True, runner=run_seeds) -> list[dict]:
    """Runs ``trials`` trials per (spec, task) on seeds ``seed0..`` in ``executor`` (module
    docstring; None: in this process, chunk by chunk); returns the trial dicts ordered by spec,
    task, seed. ``runner(spec, task, seeds,
    cfg) -> trial dicts`` (a module-level function, so it pickles) runs one chunk in a worker
    (default :func:`run_seeds`: ActorSpecs and a RolloutConfig; the whole system passes its own,
    :func:`jaxemg.system.trials.run_system_seeds`); its dicts carry ``method`` = the spec's
    ``label``, ``task`` and ``seed``."""
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"method labels must differ, got {labels}")
    done = {trial_key(d): d for d in load_jsonl(jsonl)}
    jobs = []
    for spec in specs:
        for task in tasks:
            todo = [seed0 + i for i in range(trials) if (spec.label, task, seed0 + i) not in done]
            for chunk in np.array_split(np.asarray(todo, int), max(1, min(parts, len(todo)))):
                if len(chunk):
                    jobs.append((spec, task, [int(s) for s in chunk], cfg))
    if executor is None:        # here, in order (the jitted functions stay warm between chunks)
        results = (runner(*job) for job in jobs)
    else:
        results = (f.result() for f in cf.as_completed([executor.submit(runner, *job) for job in jobs]))
    total, t0, n = len(specs) * len(tasks) * trials, time.time(), len(done)
    for new in results:
        for d in new:
            done[trial_key(d)] = d
        if jsonl:
            with open(jsonl, "a") as f:
                f.writelines(json.dumps(d) + "\n" for d in new)
        n += len(new)
        if progress:
            print(f"\r[{'#' * int(30 * n / total):30s}] {n}/{total} trials, {time.time() - t0:6.0f} s   ", end="",
                  file=sys.stderr, flush=True)
    if progress and jobs:
        print(file=sys.stderr)
    return [done[(s.label, t, seed0 + i)] for s in specs for t in tasks for i in range(trials)]
