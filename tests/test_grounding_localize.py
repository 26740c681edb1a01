"""Gaussian-level localization (jaxemg.grounding): relevance, support centroid, not-found, PCA
pose, ICP, planar-distractor rejection, rigid-motion invariance, vmap over queries and scenes.

Scenes are synthetic Gaussians built directly (no rendering); CLIP vectors are the oracle's text
embeddings (jaxemg.features.oracle.text_embedding) of each Gaussian's class, plus noise.
Tolerances (float32): centroid 1 mm (it agrees to ~1e-6 m), rotations 1 deg, ICP 0.1 deg / 1 mm.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.features.oracle import text_embedding
from jaxemg.grounding import localize as L
from jaxemg.grounding.components import grow_connected
from jaxemg.grounding.config import DEFAULT_NEGATIVES, ExperimentalConfig, GroundingConfig, PlanarConfig
from jaxemg.grounding.pose import REF_MAJOR, REF_MINOR, canonicalize_template, icp, kabsch, pca_frame
from jaxemg.grounding.relevance import embed_phrases, relevance
from jaxemg.splat.gaussians import make_gaussians

D = 512
E_NEG = embed_phrases(lambda p: text_embedding(p, D), DEFAULT_NEGATIVES)
TABLE_Z = 0.75
PAD = 1024
"""Scenes are padded to a multiple of this many Gaussians (invalid rows), see _scene. 1024: all but
the open box's scene (~2700 rows) then have one size, so a config's localize compile serves every
test that uses it (with 512 the small tabletop scenes compiled the default and require_panel
configs a second time)."""

MEAN = GroundingConfig(experimental=ExperimentalConfig(position="mean"))
"""The paper's weighted-centroid estimator (the default is the support's box centre)."""


def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _angle(Ra, Rb):
    c = (np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def _scene(parts, rng, noise=0.3):
    """parts: list of (means (n, 3), class name, alpha (n,) or float, std (n,) or float).
    Returns Gaussians, f_clip (N, D) and the class label per row ("" for padding rows)."""
    means, alphas, stds, feats, labels = [], [], [], [], []
    for m, cls, a, s in parts:
        n = len(m)
        means.append(m)
        alphas.append(np.broadcast_to(a, (n,)))
        stds.append(np.broadcast_to(s, (n,)))
        f = text_embedding(cls, D)[None] + noise * rng.standard_normal((n, D)) / np.sqrt(D)
        feats.append(f)
        labels += [cls] * n
    means = np.concatenate(means).astype(np.float32)
    alpha = np.concatenate(alphas)
    std = np.concatenate(stds)
    log_scales = np.log(np.stack([std, 0.8 * std, 0.5 * std], 1))
    quats = rng.standard_normal((len(means), 4))
    feats, labels, n = np.concatenate(feats), np.array(labels), len(means)
    # Pad to a multiple of PAD rows with invalid copies of row 0 (the support, weights and planes
    # ignore invalid rows): scenes of different sizes then share localize's compiled programs.
    pad = -n % PAD
    take = np.r_[np.arange(n), np.zeros(pad, int)]
    means, log_scales, quats, alpha, feats = (x[take] for x in (means, log_scales, quats, alpha, feats))
    g = make_gaussians(means, log_scales, quats, np.log(alpha / (1 - alpha)),
                       np.full((n + pad, 3), 0.5), valid=np.arange(n + pad) < n)
    return g, jnp.asarray(feats, jnp.float32), np.r_[labels, np.full(pad, "")]


def _ellipsoid(rng, n, centre, half, R=np.eye(3)):
    """n points uniformly inside an ellipsoid (half-axes `half`, rotated by R)."""
    u = rng.standard_normal((n, 3))
    u *= (rng.uniform(size=(n, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
    return (u * half) @ R.T + centre


def _table(rng, n=300, x=(0.3, 0.9), y=(-0.3, 0.3)):
    return np.stack([rng.uniform(*x, n), rng.uniform(*y, n), TABLE_Z + 0.0005 * rng.standard_normal(n)], 1)


def _tabletop(rng, target_centre=(0.55, 0.1, TABLE_Z + 0.02)):
    """Banana blob (60) + bowl and cup blobs + table; returns the parts list."""
    banana = _ellipsoid(rng, 60, target_centre, (0.09, 0.02, 0.017), _rot([0, 0, 1], 0.4))
    return [
        (banana, "banana", rng.uniform(0.3, 0.95, 60), rng.uniform(0.002, 0.008, 60)),
        (_ellipsoid(rng, 80, (0.45, -0.15, TABLE_Z + 0.04), (0.06, 0.06, 0.04)), "bowl", 0.8, 0.005),
        (_ellipsoid(rng, 60, (0.7, 0.2, TABLE_Z + 0.05), (0.03, 0.03, 0.05)), "cup", 0.8, 0.005),
        (_table(rng), "table", 0.9, 0.01),
    ]


def _weighted_centroid(g, mask):
    alpha = 1 / (1 + np.exp(-np.asarray(g.opacity_logits, np.float64)))
    w = alpha / np.sum(np.exp(2 * np.asarray(g.log_scales, np.float64)), axis=1)
    w = np.where(mask, w, 0)
    return (w[:, None] * np.asarray(g.means, np.float64)).sum(0) / w.sum()


def _query(name):
    return jnp.asarray(text_embedding(name, D))


def test_relevance_matches_numpy_reference():
    rng = np.random.default_rng(0)
    N, Dd, M = 40, 16, 4
    f = rng.standard_normal((N, Dd)).astype(np.float32)
    e_pos = rng.standard_normal(Dd).astype(np.float32)
    e_neg = rng.standard_normal((M, Dd)).astype(np.float32)
    f[:10] += 3 * e_pos                           # a few clearly relevant rows
    f[12] = 0.0                                   # zero vector: cosine 0 with everything
    valid = rng.uniform(size=N) > 0.2
    tau = 7.0

    def cos(a, b):
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        return 0.0 if na == 0 or nb == 0 else float(a @ b / (na * nb))

    ref_soft, ref_pair = np.zeros(N), np.zeros(N)
    for k in range(N):
        if not valid[k]:
            continue
        c = np.array([cos(f[k], e_pos)] + [cos(f[k], e) for e in e_neg]) * tau
        ex = np.exp(c - c.max())
        ref_soft[k] = ex[0] / ex.sum()
        ref_pair[k] = min(np.exp(c[0]) / (np.exp(c[0]) + np.exp(c[j])) for j in range(1, M + 1))
    fn = jax.jit(relevance, static_argnames=("tau", "mode"))
    got_soft = fn(jnp.asarray(f), jnp.asarray(e_pos), jnp.asarray(e_neg), jnp.asarray(valid), tau=tau)
    got_pair = fn(jnp.asarray(f), jnp.asarray(e_pos), jnp.asarray(e_neg), jnp.asarray(valid), tau=tau,
                  mode="pairwise_min")
    np.testing.assert_allclose(np.asarray(got_soft), ref_soft, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got_pair), ref_pair, atol=1e-6)
    assert np.all(np.asarray(got_soft)[~valid] == 0)
    top = (np.arange(N) < 10) & valid
    assert ref_soft[top].min() > 0.5 > ref_soft[valid & ~top].max()   # the data discriminates
    assert valid[12] and abs(ref_soft[12] - 1 / (M + 1)) < 1e-9       # zero vector: chance level
    with pytest.raises(ValueError):
        relevance(jnp.asarray(f), jnp.asarray(e_pos), jnp.asarray(e_neg), mode="nope")


@pytest.mark.slow
def test_localize_blob_centroid_status_and_vmap_over_queries():
    rng = np.random.default_rng(1)
    g, f, labels = _scene(_tabletop(rng), rng)
    target = labels == "banana"
    res = L.localize(g, f, _query("banana"), jnp.asarray(E_NEG), MEAN)
    assert int(res.status) == L.FOUND and int(res.reason) == 0, L.describe(res)
    np.testing.assert_array_equal(np.asarray(res.support), target)
    p_ref = _weighted_centroid(g, target)
    assert np.linalg.norm(np.asarray(res.position) - p_ref) < 1e-3
    assert np.linalg.norm(np.asarray(res.position) - p_ref) < 1e-5   # float32 round-off only
    # default estimator: the centre of the support's box in its (weighted) PCA frame
    box = L.localize(g, f, _query("banana"), jnp.asarray(E_NEG))
    R = np.asarray(box.rotation)
    loc = (np.asarray(g.means)[target] - p_ref) @ R
    want = p_ref + R @ (0.5 * (loc.min(0) + loc.max(0)))
    np.testing.assert_allclose(np.asarray(box.position), want, atol=1e-5)
    np.testing.assert_allclose(np.asarray(box.extent), loc.max(0) - loc.min(0), atol=1e-5)
    assert 0.5 < float(res.confidence) < 1.0
    assert int(res.planar.reason) == 0                       # the blob has height: not flat
    # Extent along e1 ~ the banana's 18 cm length, rotation is proper.
    assert 0.12 < float(res.extent[0]) < 0.19 and float(res.extent[2]) < 0.05
    assert abs(np.linalg.det(np.asarray(res.rotation)) - 1) < 1e-5
    assert "found" in L.describe(res) and L.status_name(res.status) == "found"

    # Not found: a phrase absent from the scene; and a faint target (tiny opacity mass).
    queries = jnp.stack([_query("banana"), _query("mug")])
    batched = jax.vmap(L.localize, in_axes=(None, None, 0, None))(g, f, queries, jnp.asarray(E_NEG))
    np.testing.assert_array_equal(np.asarray(batched.status), [L.FOUND, L.NOT_FOUND])
    np.testing.assert_allclose(np.asarray(batched.position[0]), np.asarray(box.position), atol=1e-6)
    assert int(batched.reason[1]) == 1 and float(batched.confidence[1]) == 0
    assert int(batched.support_count[1]) == 0
    np.testing.assert_array_equal(np.asarray(batched.position[1]), 0.0)

    faint = g.replace(opacity_logits=jnp.where(jnp.asarray(target), -4.0, g.opacity_logits))  # alpha 0.018
    r2 = L.localize(faint, f, _query("banana"), jnp.asarray(E_NEG))
    assert int(r2.status) == L.NOT_FOUND and int(r2.reason) == 2, L.describe(r2)


def test_robust_step_drops_stray_gaussians():
    rng = np.random.default_rng(2)
    parts = _tabletop(rng)
    strays = np.array([[0.9, -0.4, 1.2], [0.95, -0.35, 1.25], [0.9, -0.42, 1.22]])
    parts.append((strays, "banana", 0.99, 0.001))             # tiny, opaque: huge alpha / trace
    g, f, labels = _scene(parts, rng)
    blob = np.zeros(len(labels), bool)
    blob[:60] = True
    res = L.localize(g, f, _query("banana"), jnp.asarray(E_NEG), MEAN)
    assert int(res.status) == L.FOUND
    np.testing.assert_array_equal(np.asarray(res.support), blob)
    assert np.linalg.norm(np.asarray(res.position) - _weighted_centroid(g, blob)) < 1e-3
    # Without the robust step (and without the planar check, which strays 70 cm off make a
    # flat-looking support for: they inflate std_2) the strays pull the centroid off.
    naive_cfg = GroundingConfig(outlier_radius=None, component_link=None, experimental=ExperimentalConfig(position="mean"),
                                planar=PlanarConfig(enabled=False))
    naive = L.localize(g, f, _query("banana"), jnp.asarray(E_NEG), naive_cfg)
    assert int(naive.status) == L.FOUND
    assert np.linalg.norm(np.asarray(naive.position) - _weighted_centroid(g, blob)) > 0.05


def test_pca_pose_recovers_rotation_and_sign_convention():
    rng = np.random.default_rng(3)
    n = 3000
    local = np.stack([0.05 * (rng.exponential(size=n) - 1),     # skewed: sign set by m3 > 0
                      0.02 * rng.standard_normal(n),
                      0.006 * (rng.exponential(size=n) - 1)], 1)
    t_true = np.array([0.4, -0.2, 0.9])
    R_a = _rot([0.3, -0.5, 0.8], 2.1)
    # R_a and R_a diag(-1, 1, -1) differ in the signs of e1, e3: only the skew rule gets both.
    for R_true in (R_a, R_a @ np.diag([-1.0, 1.0, -1.0])):
        pts = jnp.asarray(local @ R_true.T + t_true, jnp.float32)
        c, R, std = jax.jit(pca_frame)(pts, jnp.ones(n))
        assert _angle(R, R_true) < 1.0
        np.testing.assert_allclose(np.asarray(c), local.mean(0) @ R_true.T + t_true, atol=1e-5)
        np.testing.assert_allclose(np.asarray(std), local.std(0), rtol=0.05)
    R_true = R_a

    # Symmetric spread: axes are the true ones up to sign, fixed by the world references.
    sym = rng.standard_normal((n, 3)) * [0.05, 0.02, 0.006]
    _, Rs, _ = pca_frame(jnp.asarray(sym @ R_true.T, jnp.float32), jnp.ones(n))
    Rs = np.asarray(Rs)
    np.testing.assert_allclose(np.abs(np.sum(Rs * R_true, axis=0)), 1.0, atol=2e-3)
    assert Rs[:, 0] @ REF_MAJOR >= 0 and Rs[:, 2] @ REF_MINOR >= 0
    assert abs(np.linalg.det(Rs) - 1) < 1e-5


def test_kabsch_and_icp_recover_rigid_transform():
    rng = np.random.default_rng(4)
    # Reflection fix: the best *proper* rotation for mirrored correspondences.
    P = rng.standard_normal((20, 3))
    R, _ = kabsch(jnp.asarray(P), jnp.asarray(P * [-1, 1, 1]), jnp.ones(20))
    assert abs(np.linalg.det(np.asarray(R)) - 1) < 1e-5

    template = canonicalize_template(_ellipsoid(rng, 200, (0, 0, 0), (0.08, 0.03, 0.015))
                                     + 0.01 * rng.exponential(size=(200, 3)))
    R_true, t_true = _rot([0.2, 0.9, -0.3], np.radians(10)), np.array([0.02, -0.015, 0.01])
    obs = template[:120] @ R_true.T + t_true                   # partial view of the template
    run = jax.jit(icp, static_argnames=("iterations", "max_distance"))
    R, t, rmse = run(jnp.asarray(obs, jnp.float32), jnp.ones(120), jnp.asarray(template, jnp.float32),
                     jnp.eye(3), jnp.zeros(3), iterations=30)
    assert _angle(R, R_true) < 0.1 and np.linalg.norm(np.asarray(t) - t_true) < 1e-3
    assert float(rmse) < 1e-4
    R0, t0, _ = run(jnp.asarray(obs, jnp.float32), jnp.ones(120), jnp.asarray(template, jnp.float32),
                    jnp.eye(3), jnp.zeros(3), iterations=0)
    assert _angle(R0, R_true) > 9                              # it was ICP that moved it


def _display_scene(rng, with_panel=True, vertical=True):
    """A flat banana picture (target features) in a plane, optionally inside a coplanar panel."""
    yy, zz = np.meshgrid(np.linspace(-0.045, 0.045, 12), np.linspace(-0.03, 0.03, 8))
    pic = np.stack([0.0005 * rng.standard_normal(yy.size), yy.ravel(), zz.ravel()], 1)
    py, pz = np.meshgrid(np.linspace(-0.09, 0.09, 19), np.linspace(-0.07, 0.07, 15))
    keep = (np.abs(py) > 0.05) | (np.abs(pz) > 0.035)
    panel = np.stack([0.002 + 0.0005 * rng.standard_normal(keep.sum()), py[keep], pz[keep]], 1)
    R = _rot([0, 0, 1], 0.3) @ _rot([0, 1, 0], 0.2)          # upright-ish, slightly tilted back
    if not vertical:
        R = _rot([0, 1, 0], np.pi / 2)                        # lying flat: normal along z
    centre = np.array([0.6, 0.0, TABLE_Z + 0.09 if vertical else TABLE_Z + 0.003])
    parts = [(pic @ R.T + centre, "banana", 0.9, 0.004)]
    if with_panel:
        parts.append((panel @ R.T + centre, "photo", 0.9, 0.004))
    parts.append((_table(rng), "table", 0.9, 0.01))
    return parts


@pytest.mark.slow
def test_planar_rejects_display_and_accepts_real_object():
    rng = np.random.default_rng(5)
    q, neg = _query("banana"), jnp.asarray(E_NEG)
    g, f, _ = _scene(_display_scene(rng), rng)
    res = L.localize(g, f, q, neg)
    assert int(res.status) == L.REJECTED_PLANAR and int(res.reason) == 3, L.describe(res)
    assert int(res.planar.reason) == 3 and float(res.confidence) == 0
    assert float(res.planar.thickness) < 0.002 and float(res.planar.coplanar_fraction) > 0.5
    assert "planar" in L.describe(res)
    off = L.localize(g, f, q, neg, GroundingConfig(planar=PlanarConfig(enabled=False)))
    assert int(off.status) == L.FOUND

    # The same picture with no panel around it: flat and upright -> rejected by default; with
    # require_panel the panel is needed.
    g2, f2, _ = _scene(_display_scene(rng, with_panel=False), rng)
    r2 = L.localize(g2, f2, q, neg)
    assert int(r2.status) == L.REJECTED_PLANAR and int(r2.planar.reason) == 3, L.describe(r2)
    r2p = L.localize(g2, f2, q, neg, GroundingConfig(experimental=ExperimentalConfig(require_panel=True)))
    assert int(r2p.status) == L.FOUND and int(r2p.planar.reason) == 2, L.describe(r2p)
    rp = L.localize(g, f, q, neg, GroundingConfig(experimental=ExperimentalConfig(require_panel=True)))
    assert int(rp.status) == L.REJECTED_PLANAR
    # A picture lying on the table: coplanar with the table, but horizontal (default: accept).
    g3, f3, _ = _scene(_display_scene(rng, with_panel=False, vertical=False), rng)
    r3 = L.localize(g3, f3, q, neg)
    assert int(r3.planar.reason) == 1 and int(r3.status) == L.FOUND, L.describe(r3)

    # A real banana lying on the table (surface samples, 3.4 cm tall) among table Gaussians.
    u = rng.standard_normal((150, 3))
    surf = u / np.linalg.norm(u, axis=1, keepdims=True) * [0.09, 0.02, 0.017]
    surf = surf[surf[:, 2] > -0.005] + [0.55, 0.1, TABLE_Z + 0.017]     # the visible upper part
    g4, f4, _ = _scene([(surf, "banana", 0.9, 0.004), (_table(rng), "table", 0.9, 0.01)], rng)
    r4 = L.localize(g4, f4, q, neg)
    assert int(r4.status) == L.FOUND and int(r4.planar.reason) == 0, L.describe(r4)
    assert float(r4.planar.flatness) > 0.3


@pytest.mark.slow
def test_rigid_transform_invariance_and_vmap_over_scenes():
    rng = np.random.default_rng(6)
    g, f, _ = _scene(_tabletop(rng), rng)
    Q, t = _rot([0.1, 0.2, 1.0], 0.7), np.array([0.3, -0.4, 0.05])
    g2 = g.replace(means=jnp.asarray(np.asarray(g.means) @ Q.T + t, jnp.float32))
    scenes = jax.tree.map(lambda a, b: jnp.stack([a, b]), g, g2)
    res = jax.vmap(L.localize, in_axes=(0, None, None, None))(scenes, f, _query("banana"), jnp.asarray(E_NEG))
    a = jax.tree.map(lambda x: x[0], res)
    b = jax.tree.map(lambda x: x[1], res)
    assert int(a.status) == int(b.status) == L.FOUND
    np.testing.assert_array_equal(np.asarray(a.support), np.asarray(b.support))
    np.testing.assert_allclose(np.asarray(b.position), Q @ np.asarray(a.position) + t, atol=1e-4)
    np.testing.assert_allclose(np.asarray(b.std), np.asarray(a.std), rtol=1e-3)
    np.testing.assert_allclose(np.asarray(b.extent), np.asarray(a.extent), atol=1e-4)
    np.testing.assert_allclose(float(b.confidence), float(a.confidence), rtol=1e-5)
    # Axes move with the scene (up to the sign convention's world fallback on symmetric axes).
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(b.rotation) * (Q @ np.asarray(a.rotation)), 0)),
                               1.0, atol=1e-3)
    # vmap result == the unbatched call.
    single = L.localize(g2, f, _query("banana"), jnp.asarray(E_NEG))
    np.testing.assert_allclose(np.asarray(single.position), np.asarray(b.position), atol=1e-6)


def test_refine_pose_with_template_from_localized_support():
    rng = np.random.default_rng(7)
    obj = canonicalize_template(_ellipsoid(rng, 120, (0, 0, 0), (0.08, 0.025, 0.015))
                                + 0.01 * rng.exponential(size=(120, 3)))
    R_true, t_true = _rot([0.0, 0.3, 1.0], 1.0), np.array([0.55, 0.1, TABLE_Z + 0.03])
    g, f, _ = _scene([(obj @ R_true.T + t_true, "banana", 0.9, 0.004),
                      (_table(rng), "table", 0.9, 0.01)], rng)
    res = L.localize(g, f, _query("banana"), jnp.asarray(E_NEG))
    R, t, rmse = L.refine_pose(g, res, jnp.asarray(obj, jnp.float32), GroundingConfig(icp_capacity=128))
    assert _angle(R, R_true) < 0.5 and np.linalg.norm(np.asarray(t) - t_true) < 1e-3
    assert float(rmse) < 1e-3


def test_config_validation_and_file():
    from jaxemg.config import ConfigError, apply_overrides, load_config_file
    cfg = load_config_file("configs/grounding.py")
    assert cfg == GroundingConfig() and cfg.negatives == ("object", "things", "stuff", "texture")
    assert apply_overrides(cfg, ["planar.band=0.004"]).planar.band == 0.004
    with pytest.raises(ConfigError):
        GroundingConfig(relevance_mode="max").validate()
    with pytest.raises(ConfigError):
        GroundingConfig(delta=1.5).validate()


@pytest.mark.slow
def test_candidates_find_the_real_object_beside_its_photo():
    rng = np.random.default_rng(8)
    q, neg = _query("banana"), jnp.asarray(E_NEG)
    u = rng.standard_normal((150, 3))
    surf = u / np.linalg.norm(u, axis=1, keepdims=True) * [0.09, 0.02, 0.017]
    surf = surf[surf[:, 2] > -0.005] + [0.30, -0.25, TABLE_Z + 0.017]     # real banana, 0.39 m from the photo
    parts = _display_scene(rng)
    parts.insert(1, (surf, "banana", 0.9, 0.004))
    g, f, _ = _scene(parts, rng)
    chosen, cands = L.localize_candidates(g, f, q, neg)
    assert int(chosen.status) == L.FOUND, L.describe(chosen)
    np.testing.assert_allclose(np.asarray(chosen.position)[:2], surf[:, :2].mean(0), atol=0.01)
    st = np.asarray(cands.status)
    assert (st == L.REJECTED_PLANAR).sum() == 1 and (st == L.FOUND).sum() == 1, st
    # without the banana only the rejected display remains -> the result says "rejected: planar"
    g2, f2, _ = _scene(_display_scene(np.random.default_rng(8)), np.random.default_rng(8))
    c2, _ = L.localize_candidates(g2, f2, q, neg)
    assert int(c2.status) == L.REJECTED_PLANAR
    # nothing matching at all -> not found
    c3, _ = L.localize_candidates(g2, f2, _query("mug"), neg)
    assert int(c3.status) == L.NOT_FOUND


def _surface(rng, n, centre, radius, facing, below=None):
    """n points on the sphere's surface whose normals face ``facing`` (dot > 0), optionally
    only above height ``below``."""
    u = rng.standard_normal((4 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    keep = u @ np.asarray(facing, float) > 0.0
    return (centre + radius * u[keep])[:n]


@pytest.mark.slow
def test_symmetric_completion_recovers_the_centre_of_a_one_sided_support():
    rng = np.random.default_rng(5)
    centre = np.array([0.6, 0.0, TABLE_Z + 0.06])
    cams = np.array([[0.2, -0.15, 1.05], [0.2, 0.15, 1.05], [0.25, 0.0, 1.1]])   # all on the -x side
    front = _surface(rng, 400, centre, 0.05, [-1.0, 0.0, 0.0])               # the visible half
    parts = [(front, "plush toy", 0.9, 0.004), (_table(rng), "table", 0.9, 0.004)]
    g, f, labels = _scene(parts, rng)
    q = _query("plush toy")
    plain = L.localize(g, f, q, jnp.asarray(E_NEG))                  # no cameras: no completion
    done = L.localize(g, f, q, jnp.asarray(E_NEG), GroundingConfig(), jnp.asarray(cams))
    err_plain = np.linalg.norm(np.asarray(plain.position) - centre)
    err_done = np.linalg.norm(np.asarray(done.position) - centre)
    assert 0.02 < err_plain < 0.03          # half the radius short, towards the cameras
    assert err_done < 0.005, (err_plain, err_done)
    # reference: the shift along the horizontal camera-to-object direction, from the extents
    pts = np.asarray(g.means)[np.asarray(done.support)]
    p0 = np.asarray(plain.position)
    d = p0 - cams.mean(0)
    u = np.array([d[0], d[1], 0.0]) / np.hypot(d[0], d[1])
    v = np.array([-u[1], u[0], 0.0])
    ext = lambda x: x.max() - x.min()  # noqa: E731
    want = p0 + 0.5 * max(0.0, min(ext(pts @ v), ext(pts[:, 2])) - ext(pts @ u)) * u
    np.testing.assert_allclose(np.asarray(done.position), want, atol=1e-5)
    # a support seen from all around does not move; neither does a flat lying object
    full = _surface(rng, 400, centre, 0.05, [0.0, 0.0, 1.0])  # upper half: full depth visible
    g2, f2, _ = _scene([(full, "plush toy", 0.9, 0.004), (_table(rng), "table", 0.9, 0.004)], rng)
    a = L.localize(g2, f2, q, jnp.asarray(E_NEG))
    b = L.localize(g2, f2, q, jnp.asarray(E_NEG), GroundingConfig(), jnp.asarray(cams))
    np.testing.assert_allclose(np.asarray(b.position), np.asarray(a.position), atol=1e-6)
    flat = np.stack([rng.uniform(0.58, 0.62, 300), rng.uniform(-0.1, 0.1, 300), TABLE_Z + rng.uniform(0, 0.01, 300)], 1)
    g3, f3, _ = _scene([(flat, "book", 0.9, 0.004), (_table(rng), "table", 0.9, 0.004)], rng)
    a = L.localize(g3, f3, _query("book"), jnp.asarray(E_NEG))
    b = L.localize(g3, f3, _query("book"), jnp.asarray(E_NEG), GroundingConfig(), jnp.asarray(cams))
    assert np.linalg.norm(np.asarray(b.position) - np.asarray(a.position)) < 0.006   # <= half its 1 cm height


@pytest.mark.slow
def test_support_components_match_bfs_reference_and_drop_a_light_stray_part():
    from jaxemg.grounding.components import component_keep, component_keep_reference
    rng = np.random.default_rng(7)
    big = _ellipsoid(rng, 300, (0.6, 0.0, 0.8), (0.05, 0.05, 0.08))
    half2 = _ellipsoid(rng, 200, (0.6, 0.2, 0.8), (0.05, 0.04, 0.05))      # a second large part, 10 cm away
    stray = _ellipsoid(rng, 20, (0.5, 0.0, 0.85), (0.01, 0.01, 0.005))     # 3 cm in front, light
    other = _ellipsoid(rng, 100, (0.3, -0.2, 0.8), (0.04, 0.04, 0.04))     # not in the support
    means = np.concatenate([big, half2, stray, other]).astype(np.float32)
    alpha = np.concatenate([rng.uniform(0.5, 1, 500), rng.uniform(0.1, 0.4, 20), rng.uniform(0.5, 1, 100)]).astype(np.float32)
    support = np.arange(len(means)) < 520
    for cap in (1024, 128):   # all support Gaussians are nodes / most join through their nearest node
        c = component_keep(jnp.asarray(means), jnp.asarray(alpha), jnp.asarray(support), 0.03, 0.2, capacity=cap)
        ref = component_keep_reference(means, alpha, support, 0.03, 0.2, capacity=cap)
        np.testing.assert_array_equal(np.asarray(c.keep), ref)
        assert bool(c.converged) and bool(c.overflow) == (cap < 520)
    c = component_keep(jnp.asarray(means), jnp.asarray(alpha), jnp.asarray(support), 0.03, 0.2)
    keep = np.asarray(c.keep)
    assert keep[:500].all() and not keep[500:].any()       # both large parts kept, the stray and non-support not
    assert int(c.num_components) == 3
    np.testing.assert_allclose(float(c.dropped_mass), alpha[500:520].sum(), rtol=1e-5)


@pytest.mark.slow
def test_component_nodes_cover_every_voxel_of_a_large_support():
    """Two opaque blobs joined by a faint bridge (alpha 0.1, 1 cm steps), with fewer nodes than
    the blobs hold: the most opaque Gaussians alone would all sit in the blobs and the bridge
    would have no node (two components, the lighter blob dropped at min_fraction 0.9); with
    one node per occupied voxel first the whole support is one component. The JAX path
    equals the BFS reference, and a capacity below the number of voxels is reported."""
    from jaxemg.grounding.components import component_keep, component_keep_reference, voxel_first
    rng = np.random.default_rng(11)
    a = _ellipsoid(rng, 300, (0.5, 0.0, 0.8), (0.02, 0.02, 0.02))
    b = _ellipsoid(rng, 250, (0.8, 0.0, 0.8), (0.02, 0.02, 0.02))
    bridge = np.stack([np.arange(0.52, 0.781, 0.01), np.zeros(27), np.full(27, 0.8)], 1)
    means = np.concatenate([a, b, bridge]).astype(np.float32)
    alpha = np.concatenate([rng.uniform(0.6, 1.0, 550), np.full(27, 0.1)]).astype(np.float32)
    support = np.ones(len(means), bool)
    first = np.asarray(voxel_first(jnp.asarray(means), jnp.asarray(alpha), jnp.asarray(support), 0.015))
    assert first[550:].sum() >= 15                     # the bridge's voxels have their own node
    for cap in (200, 577):
        c = component_keep(jnp.asarray(means), jnp.asarray(alpha), jnp.asarray(support), 0.02, 0.9, capacity=cap)
        ref = component_keep_reference(means, alpha, support, 0.02, 0.9, capacity=cap)
        np.testing.assert_array_equal(np.asarray(c.keep), ref)
        assert np.asarray(c.keep).all() and int(c.num_components) == 1
        assert not bool(c.voxel_overflow)
    small = component_keep(jnp.asarray(means), jnp.asarray(alpha), jnp.asarray(support), 0.02, 0.9, capacity=20)
    assert bool(small.voxel_overflow) and bool(small.overflow)


def _open_box(rng, centre, hx, hy, h, spacing=0.01):
    """Surface points of an open box (bottom + 4 walls), half sizes hx, hy, height h, m."""
    def grid(a, b):
        return np.meshgrid(np.arange(-a, a + 1e-9, spacing), np.arange(-b, b + 1e-9, spacing))
    pts = []
    x, y = grid(hx, hy)
    pts.append(np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1))
    for sx in (-hx, hx):
        yy, zz = np.meshgrid(np.arange(-hy, hy + 1e-9, spacing), np.arange(0, h + 1e-9, spacing))
        pts.append(np.stack([np.full(yy.size, sx), yy.ravel(), zz.ravel()], 1))
    for sy in (-hy, hy):
        xx, zz = np.meshgrid(np.arange(-hx, hx + 1e-9, spacing), np.arange(0, h + 1e-9, spacing))
        pts.append(np.stack([xx.ravel(), np.full(xx.size, sy), zz.ravel()], 1))
    p = np.concatenate(pts) + 0.0005 * rng.standard_normal((sum(len(q) for q in pts), 3))
    return p + centre


@pytest.mark.slow
def test_candidates_keep_an_object_larger_than_the_cluster_ball_whole():
    """A 34 x 24 x 12 cm open box (a basket) is wider than the cluster ball (8 cm radius): the ball
    alone cuts it into parts, and its near wall alone is flat and upright (rejected as a photo
    display, or the found part is off-centre). Grown by connectivity (cluster_link 3 cm, no
    outlier radius: the box's corners are 23 cm from its median) it is one candidate, found at
    the box centre; a photo display 15 cm away stays a separate, rejected candidate."""
    rng = np.random.default_rng(3)
    q, neg = _query("basket"), jnp.asarray(E_NEG)
    grow = GroundingConfig(cluster_link=0.03, outlier_radius=None)
    centre = np.array([0.55, 0.0, TABLE_Z])
    box = _open_box(rng, centre, 0.17, 0.12, 0.12)
    box_centre = centre + [0, 0, 0.06]
    parts = [(box, "basket", 0.9, 0.004), (_table(rng), "table", 0.9, 0.004)]
    g, f, _ = _scene(parts, rng)
    grown, _ = L.localize_candidates(g, f, q, neg, grow)
    assert int(grown.status) == L.FOUND, L.describe(grown)
    assert np.linalg.norm(np.asarray(grown.position) - box_centre) < 0.02   # [1.6 cm, of a 34 cm box]
    ball, cands = L.localize_candidates(g, f, q, neg, GroundingConfig(outlier_radius=None, cluster_link=None))
    assert (int(ball.status) != L.FOUND) or np.linalg.norm(np.asarray(ball.position) - box_centre) > 0.05
    # with a banana display beside it (the display pictures a "basket" here: same phrase)
    disp = _display_scene(rng)[0][0] - [0.6, 0.0, 0.0] + [centre[0] + 0.17 + 0.15, 0.0, 0.0]
    g2, f2, _ = _scene([(box, "basket", 0.9, 0.004), (disp, "basket", 0.9, 0.004), (_table(rng), "table", 0.9, 0.004)], rng)
    chosen, cands = L.localize_candidates(g2, f2, q, neg, grow)
    assert int(chosen.status) == L.FOUND, L.describe(chosen)
    assert np.linalg.norm(np.asarray(chosen.position) - box_centre) < 0.02
    assert (np.asarray(cands.status) == L.REJECTED_PLANAR).sum() == 1


@pytest.mark.slow
def test_grow_connected_adds_only_linked_support():
    rng = np.random.default_rng(4)
    a = _ellipsoid(rng, 400, (0.5, 0.0, 0.8), (0.05, 0.05, 0.05))                      # ~1 cm spacing
    chain = np.stack([np.linspace(0.51, 0.70, 20), np.zeros(20), np.full(20, 0.8)], 1)   # 1 cm steps
    far = _ellipsoid(rng, 50, (0.5, 0.4, 0.8), (0.03, 0.03, 0.03))                     # not linked
    g, _, _ = _scene([(a, "x", 0.9, 0.004), (chain, "x", 0.9, 0.004), (far, "x", 0.9, 0.004)], rng)
    n = g.means.shape[0]  # padded: the padding rows are not ``remaining``
    remaining = g.valid
    members = jnp.arange(n) < 10
    out = np.asarray(grow_connected(g, remaining, members, 0.02, 1024)[0])
    assert out[:len(a) + len(chain)].all() and not out[len(a) + len(chain):].any()
    # a Gaussian outside ``remaining`` is never added
    cut = len(a) + 10
    out2 = np.asarray(grow_connected(g, remaining.at[cut].set(False), members, 0.02, 1024)[0])
    assert not out2[cut] and out2[:cut].all()


@pytest.mark.slow
def test_planar_weights_option():
    """The display is rejected with opacity-weighted PCA (the default "alpha") and with
    alpha / trace weights; a bad value is named."""
    rng = np.random.default_rng(5)
    g, f, _ = _scene(_display_scene(rng), rng)
    cfg = GroundingConfig(planar=PlanarConfig(weights="alpha_trace"))
    res = L.localize(g, f, _query("banana"), jnp.asarray(E_NEG), cfg)
    assert int(res.status) == L.REJECTED_PLANAR, L.describe(res)
    ref = L.localize(g, f, _query("banana"), jnp.asarray(E_NEG))     # default "alpha"
    assert int(ref.status) == L.REJECTED_PLANAR, L.describe(ref)
    assert float(res.planar.thickness) != float(ref.planar.thickness)   # the weights are used
    with pytest.raises(ValueError, match="planar.weights"):
        GroundingConfig(planar=PlanarConfig(weights="uniform")).validate()


@pytest.mark.slow
def test_completion_leaves_a_rejected_display_on_its_plane():
    """Symmetric completion moves a one-sided support away from the cameras; a support rejected
    as a flat display has no hidden depth and keeps its box centre (the picture's plane)."""
    rng = np.random.default_rng(5)
    g, f, _ = _scene(_display_scene(rng), rng)
    cams = jnp.asarray([[0.2, -0.15, 1.05], [0.2, 0.15, 1.05], [0.25, 0.0, 1.1]])   # in front (-x)
    q, neg = _query("banana"), jnp.asarray(E_NEG)
    res = L.localize(g, f, q, neg, GroundingConfig(), cams)
    plain = L.localize(g, f, q, neg)                                  # no cameras: no completion
    assert int(res.status) == L.REJECTED_PLANAR
    np.testing.assert_allclose(np.asarray(res.position), np.asarray(plain.position), atol=1e-6)
    # the same support not rejected (planar check off) is completed: it moves away from the cameras
    off = GroundingConfig(planar=PlanarConfig(enabled=False))
    moved = L.localize(g, f, q, neg, off, cams)
    assert int(moved.status) == L.FOUND
    assert float(moved.position[0]) - float(plain.position[0]) > 0.01


@pytest.mark.slow
def test_planar_depth_guard():
    """max_depth: an upright flat face is rejected as a display, but not when a rim reaches 15 cm
    behind it (a basket seen from its side); without the depth guard it is."""
    from jaxemg.grounding.planar import planar_check
    rng = np.random.default_rng(12)
    yy, zz = np.meshgrid(np.linspace(-0.09, 0.09, 19), np.linspace(-0.07, 0.07, 15))
    face = np.stack([0.0005 * rng.standard_normal(yy.size), yy.ravel(), zz.ravel()], 1)
    wall_rim = np.stack([np.linspace(0.01, 0.15, 16), np.zeros(16), np.full(16, 0.07)], 1)

    def check(parts, cfg):
        m = jnp.asarray(np.concatenate(parts) + [0.6, 0.0, 0.85], jnp.float32)
        a = jnp.full((m.shape[0],), 0.9)
        return planar_check(m, a, jnp.ones(m.shape[0], bool), jnp.ones(m.shape[0], bool), a, cfg)

    assert bool(check([face], PlanarConfig()).reject)
    wall = check([face, wall_rim], PlanarConfig())
    assert not bool(wall.reject) and float(wall.depth) > 0.08, wall
    assert bool(check([face, wall_rim], PlanarConfig(max_depth=1.0)).reject)


def _trimmed_plane_reference(x, w, keep, iterations):
    """numpy: weighted PCA, then refit on the rows within the weighted keep-quantile of |distance|."""
    def pca(m):
        ww = w * m
        c = (ww[:, None] * x).sum(0) / ww.sum()
        d = x - c
        ev, v = np.linalg.eigh((ww[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / ww.sum())
        return c, v[:, 0], np.sqrt(np.maximum(ev[::-1], 0))
    m = w > 0
    c, n, std = pca(m)
    for _ in range(iterations):
        dist = np.abs((x - c) @ n)
        order = np.argsort(dist)
        cw = np.cumsum(w[order])
        thr = dist[order][min(np.searchsorted(cw, keep * cw[-1]), len(x) - 1)]
        c, n, std = pca((dist <= thr) & (w > 0))
    return c, n, std


@pytest.mark.slow
def test_trimmed_plane_ignores_strays_and_matches_reference():
    """PlanarConfig.trim_keep: a display face with a few support Gaussians on the table 3-10 cm
    in front of it (the table's fitted features blend into the picture's) is thick in the
    plain PCA and not rejected; the trimmed plane drops the strays, rejects it and reports it
    at the picture. A curved upright surface (a bottle's near half) stays not flat. The trimmed
    fit equals a numpy reference."""
    from jaxemg.grounding.planar import planar_check, trimmed_plane
    rng = np.random.default_rng(21)
    yy, zz = np.meshgrid(np.linspace(-0.08, 0.08, 17), np.linspace(-0.07, 0.07, 15))
    face = np.stack([0.0005 * rng.standard_normal(yy.size), yy.ravel(), zz.ravel()], 1)
    strays = np.stack([-rng.uniform(0.03, 0.10, 12), rng.uniform(-0.08, 0.08, 12), np.full(12, -0.078)], 1)
    th, zc = np.meshgrid(np.linspace(-1.4, 1.4, 15), np.linspace(-0.1, 0.1, 15))
    bottle = np.stack([-0.035 * np.cos(th.ravel()), 0.035 * np.sin(th.ravel()), zc.ravel()], 1)
    off = np.array([0.9, 0.0, 0.85])

    def check(pts, cfg):
        m = jnp.asarray(pts + off, jnp.float32)
        a = jnp.full((m.shape[0],), 0.9)
        one = jnp.ones(m.shape[0], bool)
        return planar_check(m, a, one, one, a, cfg)

    disp = np.concatenate([face, strays])
    plain = check(disp, PlanarConfig(trim_keep=1.0))
    assert not bool(plain.reject) and float(plain.thickness) > 0.008, plain
    trimmed = check(disp, PlanarConfig())
    assert bool(trimmed.reject) and float(trimmed.thickness) < 0.002 and float(trimmed.depth) < PlanarConfig().max_depth
    assert abs(float(trimmed.centre[0]) - off[0]) < 0.002            # on the picture, not in front
    upright = check(bottle, PlanarConfig())
    assert not bool(upright.reject) and float(upright.flatness) > 0.25

    x = disp + off
    w = rng.uniform(0.2, 1.0, len(x))
    w[:5] = 0.0                                                       # rows outside the set
    c, R, std = trimmed_plane(jnp.asarray(x), jnp.asarray(w), 0.9, 3)
    c_ref, n_ref, std_ref = _trimmed_plane_reference(x, w, 0.9, 3)
    np.testing.assert_allclose(np.asarray(c), c_ref, atol=1e-6)
    np.testing.assert_allclose(abs(float(np.asarray(R[:, 2]) @ n_ref)), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(std), std_ref, atol=1e-6)


@pytest.mark.slow
def test_rejected_candidate_is_split_into_its_connected_parts():
    """A real object 3.5 cm beside an upright picture of it, in the picture's plane (a bottle
    beside its photo display): one 8 cm ball takes both, and together they are flat (the
    picture's mass dominates the PCA) and upright, so the candidate is rejected with the object
    in it. Split into its connected parts (link 3 cm), the picture is rejected alone and the
    object, back in the rest, is found at its centre."""
    rng = np.random.default_rng(11)
    q, neg = _query("banana"), jnp.asarray(E_NEG)
    yy, zz = np.meshgrid(np.linspace(-0.045, 0.045, 16), np.linspace(-0.05, 0.05, 12))
    pic = np.stack([0.6 + 0.0005 * rng.standard_normal(yy.size), yy.ravel(), TABLE_Z + 0.09 + zz.ravel()], 1)
    u = rng.standard_normal((80, 3))
    centre = np.array([0.6, 0.105, TABLE_Z + 0.09])
    obj = u / np.linalg.norm(u, axis=1, keepdims=True) * [0.015, 0.025, 0.04] + centre   # 3.5 cm gap
    g, f, _ = _scene([(pic, "banana", 0.9, 0.004), (obj, "banana", 0.9, 0.004), (_table(rng), "table", 0.9, 0.01)], rng)
    chosen, cands = L.localize_candidates(g, f, q, neg, GroundingConfig(split_rejected=False))
    assert int(chosen.status) != L.FOUND or np.linalg.norm(np.asarray(chosen.position) - centre) > 0.03
    assert np.asarray(cands.support)[np.asarray(cands.status) == L.REJECTED_PLANAR].any(0)[len(pic):len(pic) + len(obj)].all()
    chosen, cands = L.localize_candidates(g, f, q, neg)
    assert int(chosen.status) == L.FOUND, L.describe(chosen)
    assert np.linalg.norm(np.asarray(chosen.position) - centre) < 0.01
    st, sup = np.asarray(cands.status), np.asarray(cands.support)
    rej = np.flatnonzero(st == L.REJECTED_PLANAR)
    assert len(rej) == 1 and sup[rej[0]][:len(pic)].sum() >= 0.95 * len(pic) and not sup[rej[0]][len(pic):].any()


def _basket_walls(rng):
    """An open basket seen from a low camera at -x: its near wall (upright grid, 24 x 13 cm, at
    x = 0.60) and, 22 cm behind it, the top 2 cm band of its far wall (seen over the rim)."""
    yy, zz = np.meshgrid(np.linspace(-0.12, 0.12, 25), np.linspace(0.005, 0.13, 14))
    near = np.stack([0.60 + 0.0005 * rng.standard_normal(yy.size), yy.ravel(), TABLE_Z + zz.ravel()], 1)
    yb, xb = np.meshgrid(np.linspace(-0.11, 0.11, 23), np.linspace(0.80, 0.83, 3))
    far = np.stack([xb.ravel(), yb.ravel(), TABLE_Z + 0.12 + 0.01 * rng.uniform(size=yb.size)], 1)
    return near, far


@pytest.mark.slow
def test_merge_behind_joins_a_container_near_wall_with_its_far_wall():
    """The near wall alone is flat and upright (rejected as a display); the far wall's top band is
    another candidate. merge_behind localizes the two together (found, between the walls, planar
    reason 5) and marks the far candidate absorbed; without it the result is off the basket."""
    rng = np.random.default_rng(21)
    q, neg = _query("basket"), jnp.asarray(E_NEG)
    near, far = _basket_walls(rng)
    g, f, _ = _scene([(near, "basket", 0.9, 0.004), (far, "basket", 0.9, 0.004), (_table(rng), "table", 0.9, 0.01)], rng)
    cams = jnp.asarray([[0.25, -0.1, TABLE_Z + 0.2], [0.25, 0.1, TABLE_Z + 0.2]])
    box_x = 0.5 * (0.60 + 0.83)
    off, cands_off = L.localize_candidates(g, f, q, neg, GroundingConfig(merge_behind=False), cams)
    st = np.asarray(cands_off.status)
    assert (st == L.REJECTED_PLANAR).sum() >= 1, st
    assert int(off.status) != L.FOUND or abs(float(off.position[0]) - box_x) > 0.05, L.describe(off)
    on, cands = L.localize_candidates(g, f, q, neg, GroundingConfig(merge_behind=True), cams)
    assert int(on.status) == L.FOUND, L.describe(on)
    assert int(on.planar.reason) == 5 and not bool(on.planar.reject)
    assert abs(float(on.position[0]) - box_x) < 0.02 and abs(float(on.position[1])) < 0.02, np.asarray(on.position)
    sup = np.asarray(on.support)
    assert sup[:len(near)].mean() > 0.95 and sup[len(near):len(near) + len(far)].mean() > 0.95
    # without cameras there is no "behind": merge_behind does nothing
    no_cam, _ = L.localize_candidates(g, f, q, neg, GroundingConfig(merge_behind=True))
    assert int(no_cam.status) == int(off.status)
    np.testing.assert_allclose(np.asarray(no_cam.position), np.asarray(off.position), atol=1e-6)


@pytest.mark.slow
def test_merge_behind_leaves_a_display_with_a_table_scrap_behind_it_rejected():
    """A scrap of the phrase on the table 20 cm behind a display, far below the display's top
    edge, is no far wall: with merge_behind the display stays rejected (merge_top_band 4 cm).
    With a 0.5 m band the scrap qualifies and the display is merged (found, planar reason 5):
    the band is what keeps it rejected."""
    rng = np.random.default_rng(22)
    q, neg = _query("banana"), jnp.asarray(E_NEG)
    parts = _display_scene(rng)
    scrap = np.stack([rng.uniform(0.79, 0.83, 40), rng.uniform(-0.03, 0.03, 40), TABLE_Z + 0.003 + 0.002 * rng.uniform(size=40)], 1)
    parts.insert(1, (scrap, "banana", 0.9, 0.004))
    g, f, _ = _scene(parts, rng)
    cams = jnp.asarray([[0.25, -0.1, TABLE_Z + 0.25], [0.25, 0.1, TABLE_Z + 0.25]])
    n_pic = len(parts[0][0])

    def display_status(cfg):
        _, cands = L.localize_candidates(g, f, q, neg, cfg, cams)
        sup, st = np.asarray(cands.support), np.asarray(cands.status)
        k = int(np.argmax(sup[:, :n_pic].sum(1)))
        return int(st[k]), int(np.asarray(cands.planar.reason)[k])

    assert display_status(GroundingConfig(merge_behind=True))[0] == L.REJECTED_PLANAR
    assert display_status(GroundingConfig(merge_behind=True, merge_top_band=0.5)) == (L.FOUND, 5)


def test_candidates_choose_the_one_of_largest_relevance_mass():
    """Two found objects of the phrase whose confidences both saturate: the chosen one is the one
    of largest sum(s_k alpha_k) over its support (numpy reference from the candidates)."""
    rng = np.random.default_rng(23)
    q, neg = _query("banana"), jnp.asarray(E_NEG)
    big = _ellipsoid(rng, 400, (0.45, -0.15, TABLE_Z + 0.04), (0.06, 0.04, 0.03))
    small = _ellipsoid(rng, 80, (0.70, 0.20, TABLE_Z + 0.03), (0.04, 0.02, 0.02))
    g, f, _ = _scene([(small, "banana", 0.6, 0.004), (big, "banana", 0.9, 0.004), (_table(rng), "table", 0.9, 0.01)], rng)
    chosen, cands = L.localize_candidates(g, f, q, neg, GroundingConfig())
    st = np.asarray(cands.status)
    assert (st == L.FOUND).sum() == 2, st
    s = np.asarray(chosen.relevance)
    alpha = 1 / (1 + np.exp(-np.asarray(g.opacity_logits, np.float64)))
    ev = np.where(st == L.FOUND, (np.asarray(cands.support) * (s * alpha)[None]).sum(1), -1)
    np.testing.assert_array_equal(np.asarray(chosen.support), np.asarray(cands.support)[int(np.argmax(ev))])
    assert np.linalg.norm(np.asarray(chosen.position)[:2] - [0.45, -0.15]) < 0.02
    with pytest.raises(ValueError, match="experimental.position"):
        GroundingConfig(experimental=ExperimentalConfig(position="median")).validate()
