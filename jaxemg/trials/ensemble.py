"""Temporal ensembling of action chunks (ACT, Zhao et al. 2023, section 3.3): the wrapped actor
is asked for a chunk at every control step, and the action executed at step t is the weighted
mean of every stored chunk's prediction for t, the oldest weighted most:
``w_i = exp(-decay * i)``, i = 0 for the oldest prediction (ACT: decay = 0.01).

Use it with :attr:`jaxemg.trials.rollout.RolloutConfig.execute` = 1 (the wrapper returns
one-step chunks, so the rollout asks again every step). The gripper command is averaged like
the joints (a continuous command in [0, 1]; the rollout clips it).
"""
from __future__ import annotations

import numpy as np


class TemporalEnsemble:
    """Actor wrapper (``reset(scene)``, ``act(obs) -> (1, 7)``); other attributes
    (``needs_cues``, ``image_size``, ``frames``, ``cues``) are the wrapped actor's."""

    def __init__(self, actor, decay: float = 0.01, label: str | None = None):
        if not (decay >= 0 and np.isfinite(decay)):
            raise ValueError(f"decay must be a finite number >= 0, got {decay}")
        self.actor, self.decay = actor, float(decay)
        self.label = label or f"{getattr(actor, 'label', 'actor')}+ensemble"
        self.chunks: list[tuple[int, np.ndarray]] = []
        self.t = 0

    def __getattr__(self, name):
        if name == "actor":           # not yet set (copy / unpickle): no recursion
            raise AttributeError(name)
        return getattr(self.actor, name)

    def reset(self, scene) -> None:
        self.actor.reset(scene)
        self.chunks, self.t = [], 0

    def act(self, obs: dict) -> np.ndarray:
        """(1, A): the ensembled action of this step (module docstring)."""
        chunk = np.asarray(self.actor.act(obs), np.float64)
        self.chunks.append((self.t, chunk))
        self.chunks = [(s, c) for s, c in self.chunks if self.t - s < len(c)]   # oldest first
        preds = np.stack([c[self.t - s] for s, c in self.chunks])
        w = np.exp(-self.decay * np.arange(len(preds)))
        self.t += 1
        return (w[:, None] * preds).sum(0, keepdims=True) / w.sum()
