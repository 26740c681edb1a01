"""jaxemg/views.py: Views validation (errors name the field), npz round trip, the VGGT .npz
loader (VGGT's layout: channels-first images, (S,H,W,1) depth, (S,3,4) extrinsics, optional
batch axis) and the camera geometry (unproject/project with pixel centres at + 0.5, look_at in
OpenCV axes). No rendering here (tests/test_sim_scenes.py renders)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg import views as V

S, H, W = 2, 6, 8


def _cameras():
    K = np.stack([V.intrinsics_from_fov(50.0, W, H, fovx_deg=62.0), V.intrinsics_from_fov(45.0, W, H)])
    T = np.stack([V.look_at((-1.0, 0.2, 0.8), (0.1, 0.0, 0.1)), V.look_at((0.3, -0.9, 0.6), (0.0, 0.05, 0.0))])
    return K.astype(np.float32), T.astype(np.float32)


def _views(masks=True) -> V.Views:
    rng = np.random.default_rng(0)
    K, T = _cameras()
    depth = rng.uniform(0.5, 2.0, (S, H, W)).astype(np.float32)
    depth[0, 0, 0] = 0.0
    conf = np.where(depth > 0, V.SYNTHETIC_CONF, 0.0).astype(np.float32)
    m = rng.integers(-1, 3, (S, H, W)).astype(np.int32) if masks else None
    return V.Views(images=rng.uniform(0, 1, (S, H, W, 3)).astype(np.float32), K=K, T_cw=T, depth=depth,
                   points=V.unproject(depth, K, T), conf=conf, masks=m,
                   class_ids=np.array([0, 2, 1], np.int32) if masks else None,
                   class_names=("background", "banana", "bowl") if masks else None)


def test_valid_views_pass_and_are_a_pytree():
    v = _views().validate()
    assert (v.num_views, v.height, v.width) == (S, H, W)
    assert v.valid.sum() == S * H * W - 1
    total = jax.jit(lambda x: jnp.sum(x.depth) + jnp.sum(x.points))(v.jax())
    assert np.isclose(float(total), v.depth.sum() + v.points.sum(), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(v.T_wc) @ np.asarray(v.T_cw), np.broadcast_to(np.eye(4), (S, 4, 4)),
                               atol=1e-5)


def _bad_T():
    T = _views().T_cw.copy()
    T[1, :3, :3] *= 1.01  # a scaled rotation is not rigid
    return T


def _mirror_T():
    T = _views().T_cw.copy()
    T[0, :3, 0] *= -1  # det -1
    return T


BAD = [
    ("images", lambda v: v.replace(images=v.images[..., :2]), "shape"),
    ("images", lambda v: v.replace(images=v.images.astype(np.float64)), "dtype"),
    ("images", lambda v: v.replace(images=v.images * 2.0), "[0, 1]"),
    ("K", lambda v: v.replace(K=v.K[:, :2]), "shape"),
    ("K", lambda v: v.replace(K=v.K * np.float32(-1)), "[0, 0, 1]"),
    ("T_cw", lambda v: v.replace(T_cw=_bad_T()), "orthonormal"),
    ("T_cw", lambda v: v.replace(T_cw=_mirror_T()), "det"),
    ("depth", lambda v: v.replace(depth=np.where(v.depth > 1.9, np.nan, v.depth).astype(np.float32)), "non-finite"),
    ("depth", lambda v: v.replace(depth=-v.depth), ">= 0"),
    ("points", lambda v: v.replace(points=v.points[:, :-1]), "shape"),
    ("conf", lambda v: v.replace(conf=v.conf.astype(np.float16)), "dtype"),
    ("masks", lambda v: v.replace(masks=v.masks.astype(np.int64)), "dtype"),
    ("masks", lambda v: v.replace(masks=v.masks - 3), ">= -1"),
    ("class_ids", lambda v: v.replace(class_ids=np.array([0, 5, 1], np.int32)), "index class_names"),
    ("class_ids", lambda v: v.replace(class_ids=np.array([0, 1], np.int32)), "instance id"),
    ("class_ids", lambda v: v.replace(class_names=None), "without class_names"),
]


@pytest.mark.parametrize("field,edit,why", BAD, ids=[f"{f}-{w}" for f, _, w in BAD])
def test_validation_errors_name_the_field(field, edit, why):
    with pytest.raises(ValueError) as e:
        edit(_views()).validate()
    msg = str(e.value)
    assert msg.startswith(field + ":"), msg
    assert why in msg, msg


@pytest.mark.parametrize("masks", [True, False])
def test_npz_round_trip(tmp_path, masks):
    v = _views(masks)
    path = tmp_path / "views.npz"
    v.save_npz(path)
    w = V.load_npz(path)
    for k in ("images", "K", "T_cw", "depth", "points", "conf", "masks", "class_ids"):
        a, b = getattr(v, k), getattr(w, k)
        assert (a is None) == (b is None), k
        if a is not None:
            assert b.dtype == a.dtype and np.array_equal(a, b), k
    assert w.class_names == v.class_names


def _vggt_npz(path, batch=False, drop=(), dtype=np.float32):
    """A VGGT prediction dict (key names and layout of VGGT's demo output) for known cameras."""
    rng = np.random.default_rng(1)
    K, T = _cameras()
    depth = rng.uniform(0.5, 2.0, (S, H, W, 1)).astype(dtype)
    depth_conf = (1.0 + np.exp(rng.normal(1.5, 1.0, (S, H, W)))).astype(dtype)
    wp = (V.unproject(depth[..., 0], K, T) + 0.01).astype(dtype)  # differs from depth's points
    d = dict(images=rng.uniform(0, 1, (S, 3, H, W)).astype(dtype), extrinsic=T[:, :3, :].astype(dtype),
             intrinsic=K.astype(dtype), depth=depth, depth_conf=depth_conf, world_points=wp,
             world_points_conf=(depth_conf * 0.5).astype(dtype), pose_enc=np.zeros((S, 9), dtype))
    if batch:
        d = {k: x[None] for k, x in d.items()}
    np.savez(path, **{k: x for k, x in d.items() if k not in drop})
    return {k: (x[0] if batch else x) for k, x in d.items()}


@pytest.mark.parametrize("batch", [False, True])
def test_vggt_loader_reads_vggt_layout(tmp_path, batch):
    raw = _vggt_npz(tmp_path / "pred.npz", batch=batch)
    v = V.load_vggt_npz(tmp_path / "pred.npz")
    K, T = _cameras()
    np.testing.assert_array_equal(v.images, np.transpose(raw["images"], (0, 2, 3, 1)))
    np.testing.assert_array_equal(v.T_cw[:, :3, :], raw["extrinsic"])
    np.testing.assert_array_equal(v.T_cw[:, 3], np.broadcast_to([0, 0, 0, 1], (S, 4)))
    keep = raw["depth_conf"] >= V.VGGT_CONF_THRESHOLD
    assert 0 < keep.sum() < keep.size  # the threshold matters in this sample
    np.testing.assert_array_equal(v.valid, keep)
    np.testing.assert_array_equal(v.depth, np.where(keep, raw["depth"][..., 0], 0))
    np.testing.assert_array_equal(v.conf, np.where(keep, raw["depth_conf"], 0))
    # points from depth + cameras (VGGT README's recommendation), not the point-map branch
    np.testing.assert_allclose(v.points[keep], V.unproject(raw["depth"][..., 0], K, T)[keep], atol=1e-5)
    assert np.abs(v.points[keep] - raw["world_points"][keep]).max() > 0.005
    # invalid pixels: depth 0 -> the camera centre
    centres = np.broadcast_to(v.camera_centers[:, None, None], v.points.shape)
    np.testing.assert_allclose(v.points[~keep], centres[~keep], atol=1e-5)

    w = V.load_vggt_npz(tmp_path / "pred.npz", conf_threshold=0.0, points_from="world_points")
    assert w.valid.all()
    np.testing.assert_allclose(w.points, raw["world_points"], atol=1e-6)
    np.testing.assert_array_equal(w.conf, raw["world_points_conf"])


def test_vggt_loader_channels_last_uint8_and_float16(tmp_path):
    raw = _vggt_npz(tmp_path / "a.npz", dtype=np.float16)
    d = dict(np.load(tmp_path / "a.npz"))
    d["images"] = (np.transpose(raw["images"], (0, 2, 3, 1)).astype(np.float32) * 255).round().astype(np.uint8)
    d["depth"] = d["depth"][..., 0]
    np.savez(tmp_path / "b.npz", **d)
    v = V.load_vggt_npz(tmp_path / "b.npz", conf_threshold=0.0)
    assert v.images.dtype == np.float32 and v.images.shape == (S, H, W, 3)
    np.testing.assert_allclose(v.images, np.transpose(raw["images"], (0, 2, 3, 1)).astype(np.float32), atol=0.5 / 255 + 1e-3)


def test_vggt_loader_lists_missing_and_present_keys(tmp_path):
    _vggt_npz(tmp_path / "p.npz", drop=("depth_conf", "intrinsic"))
    with pytest.raises(ValueError) as e:
        V.load_vggt_npz(tmp_path / "p.npz")
    msg = str(e.value)
    assert "missing VGGT keys ['intrinsic', 'depth_conf']" in msg
    assert "present: ['depth', 'extrinsic', 'images', 'pose_enc', 'world_points', 'world_points_conf']" in msg
    _vggt_npz(tmp_path / "q.npz", drop=("world_points",))
    V.load_vggt_npz(tmp_path / "q.npz")  # fine from depth
    with pytest.raises(ValueError, match=r"missing VGGT keys \['world_points'\]"):
        V.load_vggt_npz(tmp_path / "q.npz", points_from="world_points")
    with pytest.raises(ValueError, match="use load_vggt_npz"):
        V.load_npz(tmp_path / "q.npz")


def test_unproject_project_pixel_centres():
    K, T = _cameras()
    depth = np.random.default_rng(2).uniform(0.3, 3.0, (S, H, W)).astype(np.float32)
    P = V.unproject(depth, K, T)
    uv, z = V.project(P.reshape(S, -1, 3), K, T)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    np.testing.assert_allclose(uv.reshape(S, H, W, 2), np.broadcast_to(np.stack([jj, ii], -1), (S, H, W, 2)),
                               atol=2e-3)
    np.testing.assert_allclose(z.reshape(S, H, W), depth, rtol=1e-5)
    # camera frame: pixel (0, 0) at depth 1 is ((0.5 - cx) / fx, (0.5 - cy) / fy, 1)
    Pc = V.unproject(np.ones((H, W), np.float32), K[0], np.eye(4, dtype=np.float32))
    np.testing.assert_allclose(Pc[0, 0], [(0.5 - W / 2) / K[0, 0, 0], (0.5 - H / 2) / K[0, 1, 1], 1.0], rtol=1e-6)
    # a point on the optical axis lands on the image centre (W/2, H/2)
    on_axis = np.asarray(V.invert_rigid(T.astype(np.float64))[:, :3, :3] @ [0, 0, 2.0] + V.invert_rigid(
        T.astype(np.float64))[:, :3, 3])
    uv0, _ = V.project(on_axis[:, None], K, T)
    np.testing.assert_allclose(uv0[:, 0], np.broadcast_to([W / 2, H / 2], (S, 2)), atol=1e-4)
    # the jax path (jit) gives the same numbers
    Pj = jax.jit(V.unproject)(jnp.asarray(depth), jnp.asarray(K), jnp.asarray(T))
    assert isinstance(Pj, jax.Array)
    np.testing.assert_allclose(np.asarray(Pj), P, atol=1e-5)


def test_look_at_is_opencv():
    K = V.intrinsics_from_fov(60.0, W, H)
    T = V.look_at((-1.0, 0.0, 0.5), (0.0, 0.0, 0.5))  # looking along +x, level
    uv, z = V.project(np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.7], [0.0, 0.2, 0.5]]), K, T)
    assert np.allclose(uv[0], [W / 2, H / 2]) and z[0] > 0
    assert uv[1, 1] < H / 2          # above the target -> up in the image (smaller v)
    assert uv[2, 0] < W / 2          # world +y is to the left when looking along +x
    Td = V.look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))  # straight down along -up
    V.check_rigid(Td)
    assert np.allclose(Td[:3, :3] @ [0, 0, -1.0], [0, 0, 1.0])


def _down_view(x0: float, width=32, height=24, fov=60.0, depth=1.0) -> V.Views:
    """One view of the z = 0 plane from a camera ``depth`` m above (x0, 0), looking straight down."""
    K = V.intrinsics_from_fov(fov, width, height)[None].astype(np.float32)
    T = V.look_at((x0, 0.0, depth), (x0, 0.0, 0.0), up=(0.0, 1.0, 0.0))[None].astype(np.float32)
    d = np.full((1, height, width), depth, np.float32)
    return V.Views(images=np.zeros((1, height, width, 3), np.float32), K=K, T_cw=T, depth=d,
                   points=V.unproject(d, K, T), conf=np.full_like(d, V.SYNTHETIC_CONF))


def test_coverage_of_shifted_and_occluded_views():
    a, b = _down_view(0.0), _down_view(0.3)
    assert V.coverage(a, a).all()
    # b's pixel column u sees the ground point x = 0.3 + s (u + 0.5 - cx) / fx (s = +-1 by the
    # image x axis' world direction); a sees it iff its own column fx s' x + cx lies in [0, W)
    K = a.K[0]
    pts = np.asarray(b.points[0, 0, :, :])        # the ground points of b's first row
    assert np.allclose(pts[:, 2], 0.0, atol=1e-5)
    u_a = K[0, 0] * np.abs(pts[:, 0]) + K[0, 2]   # a is centred at x = 0: symmetric in |x|
    expect_cols = u_a < a.depth.shape[2]
    got = V.coverage(b, a)
    assert np.array_equal(got[0], np.broadcast_to(expect_cols, got[0].shape))
    assert 0.2 < got.mean() < 0.9                  # partly outside a's frustum
    # a nearer surface in a's depth map hides the ground there
    occl = a.replace(depth=np.where(np.arange(32)[None, None, :] < 16, 0.5, 1.0).astype(np.float32))
    got2 = V.coverage(b, occl)
    assert got2.sum() < got.sum() and not (got2 & ~got).any()
    # pixels without depth in the target are never covered
    b0 = b.replace(depth=np.zeros_like(b.depth))
    assert not V.coverage(b0, a).any()
    with pytest.raises(ValueError, match="depth"):
        V.coverage(b, a.replace(depth=None))


def test_concat_and_select_views():
    v = _views()
    both = V.concat_views(v, V.select_views(v, 1))
    assert both.num_views == 3
    np.testing.assert_array_equal(both.images[2], v.images[1])
    np.testing.assert_array_equal(both.T_cw[:2], v.T_cw)
    assert both.class_names == v.class_names
    one = V.select_views(v, 0)
    assert one.num_views == 1 and one.masks.shape == (1, H, W)
    with pytest.raises(ValueError, match="masks"):
        V.concat_views(v, _views(masks=False))
    with pytest.raises(ValueError, match="nothing"):
        V.concat_views()


@pytest.mark.parametrize("f", [2, 3])
def test_downsampled_views_keep_points_on_their_rays(f):
    """Box-averaged images, centre-sampled depth / points / conf / masks, K / f. For an odd
    factor the centre sample is the block centre, so the kept points are exactly the unprojected
    downsampled depth; for an even one they sit half an original pixel off (< 1 / f px of the
    new grid), the documented offset."""
    v = _views()
    d = v.downsampled(f)
    h, w = H // f, W // f  # 8 x 6 with f = 3 crops the last rows / columns
    assert d.images.shape == (S, h, w, 3) and d.depth.shape == (S, h, w) and d.masks.shape == (S, h, w)
    d.validate()
    box = np.asarray(v.images)[:, :h * f, :w * f].reshape(S, h, f, w, f, 3).mean(axis=(2, 4))
    np.testing.assert_allclose(d.images, box, rtol=1e-6)
    c = f // 2
    np.testing.assert_array_equal(d.depth, np.asarray(v.depth)[:, c::f, c::f][:, :h, :w])
    np.testing.assert_array_equal(d.masks, np.asarray(v.masks)[:, c::f, c::f][:, :h, :w])
    np.testing.assert_allclose(np.asarray(d.K)[:, :2], np.asarray(v.K)[:, :2] / f, rtol=1e-6)
    # The kept points project into their own new pixel: at the centre for odd f, within
    # (f // 2 + 0.5) / f - 0.5 px of it for even f.
    cam = np.einsum("sij,shwj->shwi", np.asarray(d.T_cw)[:, :3, :3], d.points) + np.asarray(d.T_cw)[:, None, None, :3, 3]
    uv = np.einsum("sij,shwj->shwi", np.asarray(d.K), cam)
    ok = np.asarray(d.depth) > 0
    uv = uv[..., :2] / np.where(ok[..., None], uv[..., 2:], 1.0)
    jj, ii = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    off = np.abs(uv - np.stack([jj, ii], -1)[None])[ok]
    expected = (c + 0.5) / f - 0.5
    np.testing.assert_allclose(off, expected, atol=1e-4)
    assert v.downsampled(1) is v
    with pytest.raises(ValueError, match="factor"):
        v.downsampled(0)
    with pytest.raises(ValueError, match="no pixels"):
        v.downsampled(7)
