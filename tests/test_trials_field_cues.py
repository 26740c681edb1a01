"""Gaussian-field cues of demos (jaxemg.trials.field_cues) and stage-2 batches made of them
(jaxemg.policy.dataset, cues="field"). One tiny grounding (48 x 64 views, 40 iterations)."""
import os

import numpy as np
import pytest

from jaxemg.policy.dataset import DemoDataset
from jaxemg.policy.training import cpu_policy
from jaxemg.sim import demos as DM
from jaxemg.sim import expert as E
from jaxemg.trials import field_cues as FC
from jaxemg.trials import gaussian_cues as G

FIT = G.GaussianCueConfig(fit_size=(48, 64), iterations=40, clip_dim=128, dino_dim=32)
T = 24


@pytest.fixture(scope="module")
def demo(tmp_path_factory, gl):
    ep = E.run_episode("banana_to_bowl", 0, E.ScriptedExpertConfig(image_size=(24, 32), record_cues=True),
                       max_steps=T)
    path = DM.save_episode(tmp_path_factory.mktemp("demos") / "banana_to_bowl" / "ep000_seed0.npz", ep)
    info = FC.add_field_cues(path, FIT, "single")
    return path, info


@pytest.mark.slow
def test_field_cues_are_written_beside_the_ground_truth(demo):
    path, info = demo
    ep = DM.load_episode(path)
    assert ep["meta"]["field_cues"]["view_mode"] == "single" and info["status"]
    for k, shape in (("heatmap", (T, 24, 32)), ("occupancy", (T, 24, 32)), ("alpha", (T, 24, 32)),
                     ("pca", (T, 24, 32, 3)), ("pose", (T, 4))):
        a = ep[f"field_{k}"]
        assert a.shape == shape and a.dtype == np.float32 and np.all(np.isfinite(a)), k
    assert ep["target_mask"].shape == (T, 24, 32)                           # the ground truth is kept
    assert 0.0 <= ep["field_heatmap"].min() and ep["field_heatmap"].max() <= 1.0 + 1e-6
    # one static field: r_t is the grounded position at every step, near the true one
    np.testing.assert_allclose(ep["field_pose"], np.broadcast_to(ep["field_pose"][0], (T, 4)))
    assert np.linalg.norm(ep["field_pose"][0, :3] - ep["target_pose"][0, :3]) < 0.05
    # the field's heatmap lies on the banana's ground-truth mask
    field, gt = ep["field_heatmap"][0] > 0.5, ep["target_mask"][0] > 0.5
    assert field.sum() > 0 and (field & gt).sum() / (field | gt).sum() > 0.3
    mtime = os.path.getmtime(path)
    assert FC.add_field_cues(path, FIT, "single") == ep["meta"]["field_cues"] and os.path.getmtime(path) == mtime


@pytest.mark.slow
def test_stage2_batches_read_the_field_cues(demo):
    path, _ = demo
    ep = DM.load_episode(path)
    b = DemoDataset.build(cpu_policy(), [ep], semantic=True, cues="field").samples([0, 5, T - 1])
    np.testing.assert_array_equal(np.asarray(b.cues.heatmap), ep["field_heatmap"][[0, 5, T - 1]])
    np.testing.assert_array_equal(np.asarray(b.cues.pose), ep["field_pose"][[0, 5, T - 1]])
    oracle = DemoDataset.build(cpu_policy(), [ep], semantic=True).samples([0])
    np.testing.assert_array_equal(np.asarray(oracle.cues.heatmap), ep["target_mask"][[0]].astype(np.float32))
    bare = {k: v for k, v in ep.items() if not k.startswith("field_")}
    with pytest.raises(ValueError, match="field_cues"):
        DemoDataset.build(cpu_policy(), [bare], semantic=True, cues="field")


def test_cli_rejects_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        FC.main([str(tmp_path / "missing")])
    (tmp_path / "banana_to_bowl").mkdir()
    with pytest.raises(SystemExit):
        FC.main([str(tmp_path), "--tasks", "banana_to_bowl"])
    with pytest.raises(SystemExit):
        FC.main([str(tmp_path), "--fit-size", "48by64"])
    err = capsys.readouterr().err
    assert "is not a directory" in err and "no demos of task" in err and "HxW" in err
