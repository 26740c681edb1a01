"""Scene cues H_t, O_t, P_t, r_t (jaxemg.grounding.cues)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg import views as V
from jaxemg.grounding import cues as C
from jaxemg.robot.stance import world_to_footprint
from jaxemg.splat.camera import make_camera
from jaxemg.splat.gaussians import make_gaussians
from jaxemg.splat.rasterize import RasterConfig

W, H = 48, 32


def _scene():
    """A target blob at the origin, an obstacle blob 10 cm to +y, a far blob 1 m away (not an
    obstacle), one invalid row; camera 0.6 m above looking down."""
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0, 0.0], [0.0, 0.10, 0.0], [1.0, 0.0, 0.0]])
    means = np.concatenate([c + 0.01 * rng.standard_normal((20, 3)) for c in centres] + [np.zeros((1, 3))])
    n = len(means)
    f = np.zeros((n, 8), np.float32)
    f[:20, 0] = 1.0
    f[20:40, 1] = 1.0
    f[40:, 2] = 1.0
    f += 0.05 * rng.standard_normal(f.shape)
    valid = np.ones(n, bool)
    valid[-1] = False
    g = make_gaussians(means.astype(np.float32), np.full((n, 3), np.log(0.01), np.float32),
                       np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32), np.full(n, 3.0, np.float32),
                       np.full((n, 3), 0.5, np.float32), valid=valid)
    rel = np.zeros(n, np.float32)
    rel[:20] = 0.9
    support = np.zeros(n, bool)
    support[:20] = True
    K = V.intrinsics_from_fov(60.0, W, H)
    T = V.look_at((0.0, 0.05, 0.6), (0.0, 0.05, 0.0), up=(1.0, 0.0, 0.0))
    cam = make_camera(K, T, W, H)
    return g, jnp.asarray(f), jnp.asarray(rel), jnp.asarray(support), K, T, cam


def _pixel(K, T, p):
    uv, _ = V.project(np.asarray(p, np.float32)[None], K, T)
    return int(uv[0, 1]), int(uv[0, 0])


@pytest.mark.slow
def test_heatmap_occupancy_and_pose():
    g, f, rel, sup, K, T, cam = _scene()
    base_pos, base_quat = jnp.array([-0.5, 0.1, 0.3]), jnp.array([np.cos(0.2), 0, 0, np.sin(0.2)])
    raster = RasterConfig(tile_size=16, max_per_tile=128, max_tiles_per_gaussian=8)
    out = C.render_cues_jit(g, f, rel, sup, jnp.zeros(3), 1.0, base_pos, base_quat, cam, raster)
    it, jt = _pixel(K, T, (0, 0, 0))
    io, jo = _pixel(K, T, (0, 0.10, 0))
    a_t = float(out.alpha[it, jt])
    assert a_t > 0.9
    np.testing.assert_allclose(float(out.heatmap[it, jt]), 0.9 * a_t, atol=0.02)   # composited s_k
    assert float(out.heatmap[io, jo]) < 0.05 and float(out.occupancy[io, jo]) > 0.9
    assert float(out.occupancy[it, jt]) < 0.05
    assert float(jnp.max(out.heatmap[out.alpha < 1e-3], initial=0.0)) == 0.0
    assert out.pca.shape == (H, W, 3) and float(out.pca.min()) >= 0 and float(out.pca.max()) <= 1 + 1e-5
    np.testing.assert_allclose(np.asarray(out.pose[:3]), np.asarray(world_to_footprint(jnp.zeros(3), base_pos, base_quat)),
                               atol=1e-6)
    assert float(out.pose[3]) == 1.0
    # the far blob is no obstacle, the invalid row neither
    occ = np.asarray(C.obstacle_mask(g, sup, jnp.zeros(3), C.CueConfig()))
    assert occ[20:40].all() and not occ[:20].any() and not occ[40:].any()


@pytest.mark.slow
def test_semantic_pca_matches_numpy():
    g, f, *_ = _scene()
    w = np.asarray(g.opacity() * g.valid, np.float64)
    got = np.asarray(C.semantic_pca(f, jnp.asarray(w, jnp.float32), percentile=0.0))
    x = np.asarray(f, np.float64)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    ww = w / w.sum()
    xc = x - (ww[:, None] * x).sum(0)
    cov = (ww[:, None] * xc).T @ xc
    vals, vecs = np.linalg.eigh(cov)
    y = xc @ vecs[:, ::-1][:, :3]
    y *= np.where((ww[:, None] * y ** 3).sum(0) < 0, -1, 1)
    m = w > 0
    lo, hi = y[m].min(0), y[m].max(0)
    want = np.clip((y - lo) / (hi - lo), 0, 1) * m[:, None]
    np.testing.assert_allclose(got, want, atol=1e-4)
    # the three blobs get three distinct colours
    means = np.stack([got[a:a + 20].mean(0) for a in (0, 20, 40)])
    d = np.linalg.norm(means[:, None] - means[None], axis=-1)
    assert d[np.triu_indices(3, 1)].min() > 0.3
    assert np.all(got[-1] == 0)


def test_cue_config_validation():
    import pytest
    with pytest.raises(ValueError, match="occupancy_radius"):
        C.CueConfig(occupancy_radius=0.0).validate()
    with pytest.raises(ValueError, match="pca_percentile"):
        C.CueConfig(pca_percentile=60).validate()
    jax.tree_util.tree_leaves(C.Cues(*(jnp.zeros(1),) * 5))
