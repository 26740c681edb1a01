"""ground(): instruction + first view -> target and stance, on a tiny rendered scene."""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jaxemg.features.oracle import OracleFeatures, text_embedding  # noqa: E402
from jaxemg.grounding import pipeline as P  # noqa: E402
from jaxemg.precision import record_matmuls  # noqa: E402
from jaxemg.sim.object_classes import CLASS_NAMES, TARGET_CLASSES  # noqa: E402

W, H = 64, 48


def test_target_phrase():
    voc = CLASS_NAMES[1:]
    assert P.target_phrase("Put the banana in the bowl", voc) == "banana"
    assert P.target_phrase("put the bowl next to the banana", voc) == "bowl"
    assert P.target_phrase("grasp the plush toy", ("plush toy", "toy")) == "plush toy"
    assert P.target_phrase("pick up the red cup on the table") == "red cup"
    with pytest.raises(ValueError, match="empty"):
        P.target_phrase("  ")


@pytest.fixture(scope="module")
def setup(gl):
    from studies import grounding as B
    from jaxemg.sim import render as R
    from jaxemg.sim import scenes as S
    scene = S.make_tabletop_scene(0, B.scene_config("single", 0))
    bp, bq, q0, T1 = B.robot_setup(scene)
    r = R.ViewRenderer(scene, W, H)
    first = r.render(T1[None])
    yield scene, bp, bq, q0, first, r, OracleFeatures(B.oracle_config(W, None, 0.0))
    r.close()


def _cfg(mode):
    return P.pipeline_for_size(W, H, iterations=40, view_mode=mode)


def test_pipeline_for_size_scales_the_fit_and_names_bad_factors():
    c = P.pipeline_for_size(640, 480, 5, iterations=60)
    # 4 views of 128 x 96 px: 0.08 Gaussians per pixel -> 3932 -> 4000; small-image raster settings
    assert c.fit_downsample == 5 and c.fit.capacity == 4000 and c.fit.iterations == 60
    assert c.fit.raster.tile_size == 8 and c.fit.raster.kernel == "auto"
    full = P.pipeline_for_size(640, 480)
    assert full.fit.capacity == 50_000 and full.fit.raster.tile_size == 16
    assert full.fit.iterations == P.PipelineConfig().fit.iterations
    assert P.pipeline_for_size(128, 96, capacity=1234, view_mode="single").fit.capacity == 1234
    for bad in (0, 100):
        with pytest.raises(ValueError, match=f"fit_downsample={bad}"):
            P.pipeline_for_size(640, 480, bad)


@pytest.mark.slow
def test_ground_active_finds_the_target_and_plans_feasible_views(setup, tmp_path):
    scene, bp, bq, q0, first, r, orc = setup
    captured = []

    def capture(T, q):
        captured.append((np.asarray(T), np.asarray(q)))
        return r.render(np.asarray(T, np.float64))

    with record_matmuls() as dots:  # plan, camera IK, fit, localization, cues: full float32 precision
        out = P.ground(f"please pick up the {scene.target.class_name}", first, capture, _cfg("active"),
                       feature_source=orc, encode_text=text_embedding, q_current=q0, base_pos=bp, base_quat=bq,
                       vocabulary=CLASS_NAMES[1:])
    assert dots and not [d for d, full in dots if not full], sorted({d.where for d, full in dots if not full})
    assert out.phrase == scene.target.class_name and out.found, out.summary()
    err = np.linalg.norm(out.position_world - scene.target_pos)
    assert err < 0.05, (err, out.summary())
    T, q = captured[0]
    assert T.shape == (3, 4, 4) and q.shape == (3, 6) and out.plan.ok.all()
    assert out.views.num_views == 4                     # the first view + 3 planned ones
    assert {"phrase", "features_first", "plan", "capture", "features", "fit", "localize", "stance",
            "total"} <= set(out.timings)
    # the stance stands behind the object along the base's x, crouching iff the object is low
    assert abs(float(out.stance.x) - (out.position_world[0] - 0.35)) < 1e-4
    assert int(out.stance.mode) == int(out.position_world[2] < 0.30)
    # footprint frame: x, y from the base (yaw 0 here), z = height above the floor
    np.testing.assert_allclose(out.position_base, out.position_world - bp * [1, 1, 0], atol=1e-5)
    # studies/grounding.py --save-fits + studies/grounding_offline.py: the saved fit localizes again
    # to the same result (CLIP vectors stored as float16)
    from studies import grounding as B
    from studies import grounding_offline as BO
    path = str(tmp_path / "single_000_active.npz")
    B.save_fit(path, out, "single", 0, "active")
    rec = BO.relocalize(BO.load_fit(path), _cfg("active"))
    assert rec["status"] == out.status and rec["success"]
    np.testing.assert_allclose(rec["position"], out.position_world, atol=2e-3)
    # a fit saved for another scene config than scene_config now builds is refused, naming both
    d = BO.load_fit(path)
    d["scene"] = d["scene"].replace("num_distractors=3", "num_distractors=5")
    with pytest.raises(ValueError, match="saved for another scene"):
        BO.relocalize(d, _cfg("active"))


@pytest.mark.slow
def test_ground_single_view_and_absent_object(setup):
    scene, bp, bq, q0, first, r, orc = setup
    absent = [c for c in TARGET_CLASSES if c not in {o.class_name for o in scene.objects}][0]
    out = P.ground(f"pick up the {absent}", first, None, _cfg("single"), feature_source=orc,
                   encode_text=text_embedding, q_current=q0, base_pos=bp, base_quat=bq, vocabulary=CLASS_NAMES[1:])
    assert out.status == "not found" and out.plan is None, out.summary()
    with pytest.raises(ValueError, match="view_mode"):
        P.PipelineConfig(view_mode="best").validate()


def test_bench_on_object_uses_the_object_frame():
    """studies/grounding.py's photo rule: a point counts as on the display when inside its yawed
    bounds plus the margin."""
    import types
    from studies import grounding as B
    obj = types.SimpleNamespace(center=np.array([1.0, 0.0, 0.8]), yaw=np.pi / 2, half_size=np.array([0.02, 0.08, 0.08]))
    # yaw 90 deg: the 8 cm half width lies along world x, the 2 cm thickness along world y
    assert B.on_object([1.07, 0.0, 0.8], obj, 0.0) and not B.on_object([1.0, 0.05, 0.8], obj, 0.0)
    assert B.on_object([1.0, 0.035, 0.8], obj, 0.02) and not B.on_object([1.0, 0.0, 0.9], obj, 0.01)
    # batched: the same answer per point as one call each
    pts = np.random.default_rng(0).uniform([0.9, -0.1, 0.7], [1.1, 0.1, 0.9], (200, 3)).reshape(10, 20, 3)
    one = np.array([[B.on_object(q, obj, 0.01) for q in row] for row in pts])
    np.testing.assert_array_equal(B.on_object(pts, obj, 0.01), one)
    assert 0 < one.sum() < one.size


def test_bench_view_coverage_grids_and_surface_voxels():
    """studies/view_coverage.py: --grid specs become validated ViewPlanConfigs (bad fields named);
    the surface is the set of voxels of the instance's pixels over all views, each counted once."""
    import types
    from studies import view_coverage as VC
    name, cfg = VC.parse_grid('high={"elevations_deg": [15, 30], "distances": [0.2]}')
    assert name == "high" and cfg.elevations_deg == (15, 30) and cfg.distances == (0.2,)
    assert VC.parse_grid("default=")[1] == VC.ViewPlanConfig()
    with pytest.raises(ValueError, match=r"unknown ViewPlanConfig field\(s\) \['elevations'\]"):
        VC.parse_grid('g={"elevations": [15]}')
    with pytest.raises(ValueError, match="NAME=JSON"):
        VC.parse_grid('{"distances": [0.2]}')
    with pytest.raises(ValueError, match="not JSON"):
        VC.parse_grid("g={distances: 0.2}")
    pts = np.zeros((2, 2, 3, 3), np.float32)
    pts[0, 0, :, 0] = [0.001, 0.002, 0.012]        # view 0: two points in voxel x=0, one in x=2 (5 mm)
    pts[1, 1, :, 0] = [0.003, 0.021, 0.5]          # view 1: voxel 0 again, x=4, and a background pixel
    masks = np.full((2, 2, 3), -1, np.int32)
    masks[0, 0] = 3
    masks[1, 1, :2] = 3
    masks[1, 1, 2] = 1
    views = types.SimpleNamespace(num_views=2, points=pts, masks=masks)
    assert VC.surface_voxels(views, 3, 0.005) == {(0, 0, 0), (2, 0, 0), (4, 0, 0)}
    assert VC.surface_voxels(views, 1, 0.005) == {(100, 0, 0)}
