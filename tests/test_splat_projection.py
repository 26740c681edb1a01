"""Projection (jaxemg.splat.projection), Gaussians/camera containers and SE(3) helpers.

The EWA covariance is checked against J = jacobian of the pinhole map computed by autodiff (not
the closed form used in projection.py), at the clamped point where gsplat clamps. Tolerances:
float32, 1e-4 relative on Sigma_2, 1e-4 px on means; se3_exp vs a 30-term matrix-exponential
series 1e-6 (float32).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.splat.camera import (intrinsics, look_at, make_camera, se3_exp, se3_perturb)
from jaxemg.splat.gaussians import covariance, make_gaussians
from jaxemg.splat.projection import project as _project_eager

W, H = 64, 48
FX, FY, CX, CY = 50.0, 55.0, 31.0, 25.0
project = jax.jit(_project_eager)  # near/far/eps2d traced: one compile per shape


def _cam():
    return make_camera(intrinsics(FX, FY, CX, CY), np.eye(4), W, H)


def _gauss(p_c, log_scales, quats, logits):
    n = len(p_c)
    return make_gaussians(np.asarray(p_c), np.asarray(log_scales), np.asarray(quats),
                          np.asarray(logits), np.full((n, 3), 0.5))


def _pinhole(p):
    return jnp.stack([FX * p[0] / p[2] + CX, FY * p[1] / p[2] + CY])


def _pinhole_np(p):
    return np.array([FX * p[0] / p[2] + CX, FY * p[1] / p[2] + CY])


_jac = jax.jit(jax.vmap(jax.jacfwd(_pinhole)))


def _sigma2(p_clamped, cov_c):
    """(n, 3) camera points at which J is taken, (n, 3, 3) camera covariances -> (n, 2, 2)."""
    J = np.asarray(_jac(jnp.asarray(p_clamped, jnp.float32)), np.float64)
    return J @ cov_c @ np.swapaxes(J, -1, -2) + 0.3 * np.eye(2)


def _conic_matrix(c):
    return np.array([[c[0], c[1]], [c[1], c[2]]], np.float64)


def test_ewa_matches_autodiff_jacobian():
    rng = np.random.default_rng(0)
    n = 20
    z = rng.uniform(0.5, 4, n)
    p_c = np.stack([z * rng.uniform(-0.5, 0.5, n), z * rng.uniform(-0.4, 0.4, n), z], 1)
    g = _gauss(p_c, np.log(rng.uniform(0.005, 0.3, (n, 3))), rng.normal(size=(n, 4)),
               rng.normal(size=n))
    p = project(g, _cam())
    cov = np.asarray(covariance(g.quats, g.log_scales), np.float64)
    s2_all = _sigma2(p_c, cov)
    for i in range(n):
        s2 = s2_all[i]
        np.testing.assert_allclose(_conic_matrix(p.conics[i]) @ s2, np.eye(2), atol=1e-4)
        np.testing.assert_allclose(p.means2d[i], _pinhole_np(p_c[i]), atol=1e-4)
        ext = min(3.33, np.sqrt(2 * np.log(255 * float(p.opacities[i]))))
        x = ext * np.sqrt(np.diag(s2))  # radii = ceil(x) (up to float32 rounding of x)
        r = np.asarray(p.radii[i])
        assert (r >= np.ceil(x - 1e-3)).all() and (r <= np.ceil(x + 1e-3)).all()
    np.testing.assert_allclose(p.depths, p_c[:, 2], rtol=1e-6)


def test_jacobian_clamped_outside_fov():
    """x/z beyond (W - cx)/fx + 0.3 tan_fovx: J is evaluated at the clamped x; the mean is not."""
    lim_x = (W - CX) / FX + 0.3 * 0.5 * W / FX
    z = 2.0
    p_c = np.array([[2.0 * lim_x * z, 0.1, z]])
    g = _gauss(p_c, np.log([[0.2, 0.05, 0.1]]), [[0.9, 0.1, 0.3, -0.2]], [3.0])
    p = project(g, _cam())
    cov = np.asarray(covariance(g.quats, g.log_scales), np.float64)[0]  # world = camera here
    s2_clamped, s2_unclamped = _sigma2(np.array([[lim_x * z, 0.1, z], p_c[0]]), np.stack([cov] * 2))
    inv = np.linalg.inv(_conic_matrix(p.conics[0]))
    np.testing.assert_allclose(inv, s2_clamped, rtol=1e-4)
    assert np.abs(s2_unclamped - s2_clamped).max() > 1.0  # the clamp matters here
    np.testing.assert_allclose(p.means2d[0], _pinhole_np(p_c[0]), rtol=1e-5)


def test_box_bounds_alpha():
    """Outside the radii box every pixel centre has alpha < 1/255 (binning is exact)."""
    rng = np.random.default_rng(1)
    n = 30
    z = rng.uniform(1, 3, n)
    p_c = np.stack([z * rng.uniform(-0.6, 0.6, n), z * rng.uniform(-0.5, 0.5, n), z], 1)
    g = _gauss(p_c, np.log(rng.uniform(0.01, 0.3, (n, 3))), rng.normal(size=(n, 4)),
               rng.normal(size=n) * 3)
    p = project(g, _cam())
    jj, ii = np.meshgrid(np.arange(-40, W + 40) + 0.5, np.arange(-40, H + 40) + 0.5)
    tight = 0
    for i in np.flatnonzero(np.asarray(p.visible)):
        m, c, o, r = (np.asarray(a[i], np.float64) for a in (p.means2d, p.conics, p.opacities, p.radii))
        dx, dy = jj - m[0], ii - m[1]
        alpha = o * np.exp(-(0.5 * (c[0] * dx * dx + c[2] * dy * dy) + c[1] * dx * dy))
        outside = (np.abs(dx) > r[0]) | (np.abs(dy) > r[1])
        assert alpha[outside].max() < 1 / 255
        inside_near_edge = ~outside & ((np.abs(dx) > r[0] - 2) | (np.abs(dy) > r[1] - 2))
        tight += int((alpha[inside_near_edge] >= 1 / 255).any())
    assert tight > 0  # the box is not trivially huge


def test_culling():
    p_c = [[0, 0, 2.0], [0, 0, 0.005], [0, 0, -1.0], [0, 0, 20.0], [0, 0, 2.0], [30.0, 0, 1.0],
           [0, 0, 2.0]]
    logits = [0.0, 0.0, 0.0, 0.0, -6.0, 0.0, 0.0]  # row 4: opacity 0.0025 < 1/255
    g = _gauss(p_c, np.log(np.full((7, 3), 0.05)), np.tile([1.0, 0, 0, 0], (7, 1)), logits)
    g = g.replace(valid=jnp.array([True] * 6 + [False]))
    p = project(g, _cam(), near=0.01, far=10.0)
    np.testing.assert_array_equal(p.visible, [True, False, False, False, False, False, False])
    assert (np.asarray(p.radii)[1:] == 0).all() and (np.asarray(p.radii)[0] > 0).all()
    assert np.isfinite(np.asarray(p.conics)).all() and np.isfinite(np.asarray(p.means2d)).all()
    assert bool(project(g, _cam(), near=0.01, far=30.0).visible[3])


def test_degenerate_scales_finite_and_dilated():
    g = _gauss([[0.1, 0, 1.0], [0, 0.1, 2.0], [0, 0, 1.5]],
               [[-30.0] * 3, [-80.0] * 3, [-80.0, 0.0, 0.0]],
               np.tile([1.0, 0, 0, 0], (3, 1)), [1.0, 1.0, 1.0])
    p = project(g, _cam())
    conics = np.asarray(p.conics)
    assert np.isfinite(conics).all() and np.asarray(p.visible).all()
    np.testing.assert_allclose(conics[:2], [[1 / 0.3, 0, 1 / 0.3]] * 2, rtol=1e-5)

    cam = _cam()

    def f(ls):
        q = _project_eager(g.replace(log_scales=ls), cam)
        return jnp.sum(q.conics) + jnp.sum(q.means2d)
    assert np.isfinite(np.asarray(jax.jit(jax.grad(f))(g.log_scales))).all()


def test_quaternion_order_is_wxyz():
    """(cos 45deg, 0, 0, sin 45deg) rotates local x onto world y: variance moves to y."""
    c = np.cos(np.pi / 4)
    cov = np.asarray(covariance(jnp.array([[c, 0, 0, c]]), jnp.log(jnp.array([[1.0, 0.1, 0.1]]))))
    np.testing.assert_allclose(np.diag(cov[0]), [0.01, 1.0, 0.01], atol=1e-6)
    # Norm does not matter.
    cov2 = covariance(jnp.array([[3 * c, 0, 0, 3 * c]]), jnp.log(jnp.array([[1.0, 0.1, 0.1]])))
    np.testing.assert_allclose(cov2, cov, atol=1e-6)


def _expm(A, terms=30):
    out, term = np.eye(4), np.eye(4)
    for k in range(1, terms):
        term = term @ A / k
        out = out + term
    return out


@pytest.mark.parametrize("xi", [[0.1, -0.2, 0.3, 0.4, -0.5, 0.6], [1.0, 0.0, -2.0, 1e-4, 2e-4, -1e-4],
                                [0.0, 0.0, 0.0, 0.05, 0.0, 0.05], [0.2, 0.1, 0.0, 0.0, 0.0, 0.0]])
def test_se3_exp_matches_matrix_exponential(xi):
    v, w = np.array(xi[:3]), np.array(xi[3:])
    A = np.zeros((4, 4))
    A[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    A[:3, 3] = v
    np.testing.assert_allclose(jax.jit(se3_exp)(jnp.asarray(xi, jnp.float32)), _expm(A), atol=1e-6)


def test_se3_perturb_gradient_at_zero():
    """d/dxi (exp(xi) T p) at 0 = [I, -hat(T p)] (translation first, then rotation)."""
    T = np.asarray(look_at(eye=(1.0, -2.0, 1.0), target=(0, 0, 0), up=(0, 0, 1),
                           K=intrinsics(FX, FY, CX, CY), width=W, height=H).T_cw)
    p = np.array([0.3, -0.2, 0.5, 1.0])
    moved = jax.jit(jax.jacfwd(lambda xi: (se3_perturb(jnp.asarray(T), xi) @ p)[:3]))
    jac = np.asarray(moved(jnp.zeros(6)))
    q = (T @ p)[:3]
    hat = np.array([[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]])
    np.testing.assert_allclose(jac, np.concatenate([np.eye(3), -hat], 1), atol=1e-5)
    np.testing.assert_allclose(se3_perturb(jnp.asarray(T), jnp.zeros(6)), T, atol=1e-7)


def test_look_at_opencv():
    eye, target = np.array([1.0, -2.0, 1.5]), np.array([0.2, 0.1, 0.3])
    cam = look_at(eye, target, (0, 0, 1), intrinsics(FX, FY, CX, CY), W, H)
    T = np.asarray(cam.T_cw, np.float64)
    t_c = T[:3, :3] @ target + T[:3, 3]
    assert t_c[2] > 0 and np.allclose(t_c[:2], 0, atol=1e-5)  # target on the optical axis
    np.testing.assert_allclose(T[:3, :3] @ eye + T[:3, 3], 0, atol=1e-5)
    up_c = T[:3, :3] @ (target + [0, 0, 0.1]) + T[:3, 3]
    assert up_c[1] < 0  # world up is image up (OpenCV y points down)


@pytest.mark.parametrize("field, kwargs", [
    ("means", dict(means=np.zeros((4, 2)))),
    ("log_scales", dict(log_scales=np.zeros((3, 3)))),
    ("quats", dict(quats=np.zeros((4, 3)))),
    ("quats", dict(quats=np.zeros((4, 4)))),  # zero quaternion in a valid row
    ("opacity_logits", dict(opacity_logits=np.zeros((4, 1)))),
    ("colors", dict(colors=np.full((4, 3), np.nan))),
    ("features", dict(features=np.zeros((4,)))),
    ("means", dict(means=np.full((4, 3), np.inf))),
    ("valid", dict(valid=np.ones(4))),
])
def test_make_gaussians_rejects_bad_fields(field, kwargs):
    args = dict(means=np.zeros((4, 3)), log_scales=np.zeros((4, 3)),
                quats=np.tile([1.0, 0, 0, 0], (4, 1)), opacity_logits=np.zeros(4),
                colors=np.zeros((4, 3)), features=np.zeros((4, 2)))
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        make_gaussians(**args)


def test_make_gaussians_allows_zero_quats_in_invalid_rows():
    g = make_gaussians(np.zeros((2, 3)), np.zeros((2, 3)), [[1.0, 0, 0, 0], [0, 0, 0, 0]],
                       np.zeros(2), np.zeros((2, 3)), valid=np.array([True, False]))
    assert int(g.num_valid) == 1 and g.num_features == 0


@pytest.mark.parametrize("field, kwargs", [
    ("K", dict(K=np.eye(2))),
    ("K", dict(K=np.diag([-1.0, 1.0, 1.0]))),
    ("K", dict(K=np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 2]]))),
    ("T_cw", dict(T_cw=np.eye(3))),
    ("T_cw", dict(T_cw=np.diag([1.0, 1.0, 2.0, 1.0]))),
    ("T_cw", dict(T_cw=np.diag([1.0, 1.0, -1.0, 1.0]))),
    ("T_cw", dict(T_cw=np.full((4, 4), np.nan))),
    ("width", dict(width=0)),
    ("height", dict(height=4.5)),
])
def test_make_camera_rejects_bad_fields(field, kwargs):
    args = dict(K=intrinsics(FX, FY, CX, CY), T_cw=np.eye(4), width=W, height=H)
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        make_camera(**args)


@pytest.mark.slow
def test_quat_to_rot_modes_and_the_covariance():
    """One quaternion -> matrix helper (robot.transforms.quat_to_rot): both normalizations give
    scipy's rotation for non-zero quaternions; zero_safe (the Gaussians' covariance) turns a zero
    quaternion (a padded row) into the identity with a finite gradient, the plain one gives NaN;
    dtype=None keeps the input's dtype."""
    from scipy.spatial.transform import Rotation

    from jaxemg.robot.transforms import quat_to_rot
    q = np.random.default_rng(7).normal(size=(16, 4)).astype(np.float32)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]].astype(np.float64)).as_matrix()
    for safe in (False, True):
        np.testing.assert_allclose(np.asarray(quat_to_rot(q, zero_safe=safe)), ref, atol=2e-6)
    z = jnp.zeros((2, 4), jnp.float32)
    np.testing.assert_array_equal(np.asarray(quat_to_rot(z, dtype=None, zero_safe=True)), np.broadcast_to(np.eye(3), (2, 3, 3)))
    assert np.isnan(np.asarray(quat_to_rot(z))).all()
    g = jax.grad(lambda x: jnp.sum(covariance(x, jnp.zeros((2, 3))) ** 2))(z)
    assert np.isfinite(np.asarray(g)).all()
    assert quat_to_rot(z.astype(jnp.bfloat16), dtype=None, zero_safe=True).dtype == jnp.bfloat16
