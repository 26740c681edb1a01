"""Temporal ensembling (jaxemg.trials.ensemble) against a direct computation of ACT's weights."""
import numpy as np
import pytest

from jaxemg.trials.ensemble import TemporalEnsemble


class _Counting:
    """Chunk at call k: row j = 100 k + j in every column (T = 4, A = 7)."""

    needs_cues, image_size, frames, label = False, (0, 0), 1, "count"

    def reset(self, scene):
        self.k = 0

    def act(self, obs):
        c = 100.0 * self.k + np.arange(4)[:, None] + np.zeros((4, 7))
        self.k += 1
        return c


def test_ensemble_averages_every_live_prediction_oldest_weighted_most():
    m = 0.5
    ens = TemporalEnsemble(_Counting(), decay=m)
    ens.reset(None)
    outs = [ens.act({})[0, 0] for _ in range(7)]
    for t, got in enumerate(outs):
        starts = [s for s in range(t + 1) if t - s < 4]              # chunks still covering step t
        preds = np.array([100.0 * s + (t - s) for s in starts])       # oldest first
        w = np.exp(-m * np.arange(len(preds)))
        assert got == pytest.approx(float((w * preds).sum() / w.sum()))
    assert ens.act({}).shape == (1, 7)
    assert ens.needs_cues is False and ens.image_size == (0, 0) and ens.label == "count+ensemble"
    ens.reset(None)
    assert ens.act({})[0, 0] == 0.0                                    # reset forgets the old chunks


def test_ensemble_rejects_a_bad_decay():
    with pytest.raises(ValueError, match="decay"):
        TemporalEnsemble(_Counting(), decay=-1.0)
