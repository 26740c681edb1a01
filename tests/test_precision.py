"""Float32 geometry at full precision (issue 29).

On Hopper GPUs a float32 matmul at JAX's default precision runs in TF32 (~1e-3 relative
error); on this CPU every float32 matmul is exact, so a numerical test alone cannot see the
fault here. Two checks instead:
  * the projection at default precision against a float64 numpy transcription of its rules
    (catches any loss of precision the CPU can show, e.g. a float16/bfloat16 cast);
  * the jaxprs of the geometric entry points (splat projection and rasterizer with their
    gradients, the fit's render, localization, PCA / ICP, view planning and camera IK, arm
    kinematics, the posture env's reset and step) hold no float32 matmul at default precision,
    which is what TF32 hardware would run in TF32. The GPU parity with gsplat is
    studies/splat_parity.py (docs/benchmarks.md).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxemg.precision import default_precision_dots, dot_sites, highest_precision
from jaxemg.splat.camera import intrinsics, make_camera
from jaxemg.splat.gaussians import covariance, make_gaussians
from jaxemg.splat.projection import ALPHA_MIN, EXTENT_MAX, project
from jaxemg.splat.rasterize import RasterConfig, rasterize
from jaxemg.views import look_at

W, H = 96, 72


def _scene(n=400, seed=0):
    rng = np.random.default_rng(seed)
    means = np.stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.45, 0.45, n), rng.uniform(0.5, 2.0, n)], -1)
    quats = rng.normal(size=(n, 4))
    return make_gaussians(means + np.array([0.1, -0.05, 0.3]), np.log(rng.uniform(0.004, 0.05, (n, 3))), quats,
                          rng.uniform(-3, 3, n), rng.uniform(0, 1, (n, 3)), rng.uniform(-1, 1, (n, 4)))


def _camera():
    K = intrinsics(80.0, 75.0, W / 2 + 3.7, H / 2 - 2.1)
    T = look_at(np.array([0.35, -0.2, -0.1]), np.array([0.1, 0.0, 1.4]), up=(0.0, -1.0, 0.0))
    return make_camera(K, T, W, H), np.asarray(K, np.float64), T


def _project_f64(g, K, T, near=0.01, eps2d=0.3):
    """projection.py's rules in float64 numpy (visible rows only matter)."""
    f = lambda a: np.asarray(a, np.float64)  # noqa: E731
    R, t = T[:3, :3], T[:3, 3]
    p = f(g.means) @ R.T + t
    q = f(g.quats)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q.T
    Rq = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                   np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                   np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
    M = Rq * np.exp(f(g.log_scales))[:, None, :]
    cov_c = R @ (M @ np.swapaxes(M, -1, -2)) @ R.T
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    zc = p[:, 2]
    lim = lambda c, size, fl: ((size - c) / fl + 0.3 * 0.5 * size / fl, c / fl + 0.3 * 0.5 * size / fl)  # noqa: E731
    (xp, xn), (yp, yn) = lim(cx, W, fx), lim(cy, H, fy)
    tx = zc * np.clip(p[:, 0] / zc, -xn, xp)
    ty = zc * np.clip(p[:, 1] / zc, -yn, yp)
    J = np.zeros((len(p), 2, 3))
    J[:, 0, 0], J[:, 0, 2] = fx / zc, -fx * tx / zc ** 2
    J[:, 1, 1], J[:, 1, 2] = fy / zc, -fy * ty / zc ** 2
    s = J @ cov_c @ np.swapaxes(J, -1, -2)
    a, b, c = s[:, 0, 0] + eps2d, s[:, 0, 1], s[:, 1, 1] + eps2d
    det = a * c - b * b
    o = 1 / (1 + np.exp(-f(g.opacity_logits)))
    ext = np.minimum(EXTENT_MAX, np.sqrt(2 * np.log(np.maximum(o, ALPHA_MIN) / ALPHA_MIN)))
    return {"means2d": np.stack([fx * p[:, 0] / zc + cx, fy * p[:, 1] / zc + cy], -1), "depths": zc,
            "conics": np.stack([c / det, -b / det, a / det], -1),
            "radii": np.stack([ext * np.sqrt(a), ext * np.sqrt(c)], -1)}


def test_projection_matches_float64_reference():
    g = _scene()
    cam, K, T = _camera()
    out = jax.jit(lambda g: project(g, cam))(g)
    ref = _project_f64(g, K, T)
    vis = np.asarray(out.visible)
    assert vis.sum() > 200  # most of the scene is in view: the comparison covers real rows
    np.testing.assert_allclose(np.asarray(out.means2d)[vis], ref["means2d"][vis], rtol=0, atol=2e-4)  # px
    np.testing.assert_allclose(np.asarray(out.depths)[vis], ref["depths"][vis], rtol=1e-6, atol=0)
    np.testing.assert_allclose(np.asarray(out.conics)[vis], ref["conics"][vis], rtol=2e-4,
                               atol=2e-5 * np.abs(ref["conics"][vis]).max())
    # Radii are ceil(ext * sigma): equal except where ext * sigma sits within float rounding of
    # an integer.
    rad = np.asarray(out.radii)[vis]
    r64 = ref["radii"][vis]
    near_int = np.abs(r64 - np.round(r64)) < 1e-4
    assert np.all((rad == np.ceil(r64)) | near_int)


def test_covariance_matches_float64():
    g = _scene(64, seed=3)
    got = np.asarray(jax.jit(covariance)(g.quats, g.log_scales), np.float64)
    q = np.asarray(g.quats, np.float64)
    Rm = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy: xyzw, normalises, float64
    S = np.exp(np.asarray(g.log_scales, np.float64))
    ref = Rm @ (S[:, :, None] ** 2 * np.swapaxes(Rm, -1, -2))
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6 * np.abs(ref).max())  # TF32: ~1e-3


def test_audit_sees_default_and_highest_matmuls():
    """The audit can fail: a plain @ is reported (with its line), the decorator fixes it under
    jit and in the gradient, and non-float32 matmuls are not ours to judge."""
    def f(a, b):
        return jnp.sum(jnp.tanh(a @ b))
    a = jnp.ones((4, 3))
    b = jnp.ones((3, 2))
    bad = default_precision_dots(jax.grad(f), a, b)
    assert len(bad) >= 2  # the product and its gradient's transpose
    assert default_precision_dots(jax.jit(jax.grad(highest_precision(f))), a, b) == []
    assert len(dot_sites(jax.grad(highest_precision(f)), a, b)) >= 2
    assert default_precision_dots(f, a.astype(jnp.bfloat16), b.astype(jnp.bfloat16)) == []


def _splat_cases():
    g = _scene(200, seed=1)
    cam, _, _ = _camera()
    small = dict(max_tiles_per_gaussian=64, max_per_tile=128, tile_batch=8)
    cfgs = {"xla": RasterConfig(**small), "xla_chunked": RasterConfig(**small, slot_chunk=32),
            "pallas_interpret": RasterConfig(kernel="pallas_interpret", max_tiles_per_gaussian=64)}

    def render_loss(cfg):
        def loss(p, T_cw):
            out = rasterize(g.replace(**p), cam.replace(T_cw=T_cw), cfg)
            return jnp.sum(out.rgb) + jnp.sum(out.depth) + jnp.sum(out.alpha) + jnp.sum(out.features)
        return lambda: jax.grad(loss, argnums=(0, 1))(g.params(), cam.T_cw)

    def proj_loss(p):
        pr = project(g.replace(**p), cam)
        return jnp.sum(pr.means2d) + jnp.sum(pr.conics) + jnp.sum(pr.depths)

    cases = {f"rasterize[{k}] fwd+bwd": render_loss(c) for k, c in cfgs.items()}
    cases["project fwd+bwd"] = lambda: jax.grad(proj_loss)(g.params())
    cases["covariance fwd+bwd"] = lambda: jax.grad(lambda q, s: jnp.sum(covariance(q, s) ** 2), (0, 1))(
        g.quats, g.log_scales)
    return cases


def _fit_and_camera_cases():
    from jaxemg.splat import decoder as D
    from jaxemg.splat import fit as F
    from jaxemg.splat import multiview
    from jaxemg.splat import losses
    from jaxemg.splat.camera import se3_perturb
    g = _scene(200, seed=2)
    _, K, T = _camera()
    raster = F.raster_for_size(W, H)
    Ks, Ts = jnp.asarray(np.stack([K, K]), jnp.float32), jnp.asarray(np.stack([T, T]), jnp.float32)
    dec = D.init_decoder(jax.random.PRNGKey(0), 4, 8, 6, 16)
    img = jnp.linspace(0, 1, 2 * H * W * 3).reshape(2, H, W, 3)
    return {
        "multiview.render_all": lambda: multiview.render_all(g, Ks, Ts, W, H, raster),
        "decoder.decode fwd+bwd": lambda: jax.grad(lambda d: sum(jnp.sum(x) for x in D.decode(d, g.features)))(dec),
        "losses.photometric_loss fwd+bwd": lambda: jax.grad(
            lambda a: jnp.sum(losses.photometric_loss(a, img[::-1], 0.2)[0]))(img),
        "camera.se3_perturb fwd+bwd": lambda: jax.grad(lambda xi: jnp.sum(se3_perturb(Ts[0], xi)))(jnp.full(6, 0.01)),
    }


def _robot_and_env_cases():
    from jaxemg.posture.config import PostureEnvConfig
    from jaxemg.posture.env import PostureEnv
    from jaxemg.robot import arm_kinematics as ak
    env = PostureEnv(PostureEnvConfig())
    key = jax.random.PRNGKey(0)
    q = jnp.full((6,), 0.2)
    fk = ak.forward_kinematics(q)
    state = jax.eval_shape(env.reset, key)
    return {
        "PostureEnv.reset": lambda: env.reset(key),
        "PostureEnv.step": (env.step, state, jax.ShapeDtypeStruct((env.action_size,), jnp.float32)),
        "arm forward_kinematics + solve_ik": lambda: ak.solve_ik(fk.tcp_pos, jnp.zeros(6)),
    }


@pytest.mark.parametrize("group", ["splat", "fit_camera", "robot_env"])
@pytest.mark.slow
def test_geometry_has_no_default_precision_matmul(group):
    cases = {"splat": _splat_cases, "fit_camera": _fit_and_camera_cases, "robot_env": _robot_and_env_cases}[group]()
    for name, case in cases.items():
        fn, *args = case if isinstance(case, tuple) else (case,)
        sites = dot_sites(fn, *args)
        assert sites, f"{name}: no matmul traced (the audit would pass vacuously)"
        bad = [s for s, ok in sites if not ok]
        assert not bad, f"{name}: float32 matmuls at default precision (TF32 on Hopper): " + "; ".join(
            sorted({s.where for s in bad}))
