"""DDPM schedule and DDIM sampler: betas vs the formula, timestep spacing, one step vs a naive
float64 reference, determinism, and exact recovery of a point mass with its exact epsilon."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.config import ConfigError
from jaxemg.policy import diffusion as D
from jaxemg.policy.config import DiffusionConfig


def _slow_betas(n, max_beta=0.999):
    def abar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    return [min(1 - abar((i + 1) / n) / abar(i / n), max_beta) for i in range(n)]


def test_betas_match_the_formula_in_float32():
    betas = D.betas_squaredcos_cap_v2(100)
    assert betas.dtype == np.float32 and betas.shape == (100,)
    np.testing.assert_array_equal(betas, np.asarray(_slow_betas(100), np.float32))
    assert betas[-1] == np.float32(0.999) and np.all(betas > 0) and np.all(np.diff(betas) > 0)
    acp = D.alphas_cumprod(betas)
    ref = np.float32(1.0)
    for i, b in enumerate(betas):                       # float32 running product, like torch.cumprod
        ref = np.float32(ref * (np.float32(1.0) - b))
        assert acp[i] == ref
    assert acp.dtype == np.float32 and np.all(np.diff(acp) < 0) and acp[-1] > 0


def test_ddim_timesteps_leading_and_trailing():
    ts, prev = D.ddim_timesteps(DiffusionConfig())
    assert ts.tolist() == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    assert prev.tolist() == [80, 70, 60, 50, 40, 30, 20, 10, 0, -1]
    sched = D.make_schedule(DiffusionConfig())
    np.testing.assert_array_equal(sched.abar_t, sched.alphas_cumprod[ts])
    np.testing.assert_array_equal(sched.abar_prev[:-1], sched.alphas_cumprod[prev[:-1]])
    assert float(sched.abar_prev[-1]) == 1.0                      # set_alpha_to_one
    ts, prev = D.ddim_timesteps(DiffusionConfig(spacing="trailing"))
    assert ts.tolist() == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    assert prev.tolist() == [89, 79, 69, 59, 49, 39, 29, 19, 9, -1]
    s0 = D.make_schedule(DiffusionConfig(set_alpha_to_one=False))
    assert float(s0.abar_prev[-1]) == float(s0.alphas_cumprod[0])


def _naive_ddim(x, eps, t, prev, acp, clip):
    a_t = float(acp[t])
    a_p = 1.0 if prev < 0 else float(acp[prev])
    x0 = (x - math.sqrt(1 - a_t) * eps) / math.sqrt(a_t)
    if clip:
        x0 = np.clip(x0, -1.0, 1.0)
    return math.sqrt(a_p) * x0 + math.sqrt(1 - a_p) * eps


@pytest.mark.parametrize("clip", [True, False])
def test_ddim_step_matches_naive_reference(clip):
    acp = D.alphas_cumprod(D.betas_squaredcos_cap_v2(100))
    rng = np.random.default_rng(0)
    for t, prev in [(90, 80), (50, 40), (10, 0), (0, -1)]:
        x = rng.standard_normal((3, 15, 7))
        eps = rng.standard_normal((3, 15, 7))
        a_prev = 1.0 if prev < 0 else acp[prev]
        got = D.ddim_step(jnp.asarray(x, jnp.float32), jnp.asarray(eps, jnp.float32), acp[t], a_prev,
                          1.0 if clip else None)
        np.testing.assert_allclose(np.asarray(got), _naive_ddim(x, eps, t, prev, acp, clip), rtol=2e-5, atol=2e-5)


def test_add_noise():
    acp = D.alphas_cumprod(D.betas_squaredcos_cap_v2(100))
    x0 = jnp.ones((2, 3, 4))
    noise = jnp.full((2, 3, 4), 2.0)
    xt = D.add_noise(acp, x0, noise, jnp.array([0, 99]))
    for i, t in enumerate([0, 99]):
        np.testing.assert_allclose(np.asarray(xt[i]), math.sqrt(acp[t]) + 2 * math.sqrt(1 - acp[t]), rtol=1e-6)


def _linear_eps(x, t, w):
    return 0.3 * x + w * (t.astype(jnp.float32) / 100.0)[:, None, None]


def test_sampling_deterministic_per_key():
    cfg = DiffusionConfig()
    w = jnp.float32(0.5)
    a = D.sample_jit(_linear_eps, jax.random.PRNGKey(0), (2, 15, 7), cfg, w)
    b = D.sample_jit(_linear_eps, jax.random.PRNGKey(0), (2, 15, 7), cfg, w)
    c = D.sample_jit(_linear_eps, jax.random.PRNGKey(1), (2, 15, 7), cfg, w)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.allclose(np.asarray(a), np.asarray(c))
    assert a.dtype == jnp.float32 and np.all(np.abs(np.asarray(a)) <= 1.0)       # clip_sample


@pytest.mark.parametrize("spacing", ["leading", "trailing"])
def test_exact_eps_of_a_point_mass_recovers_the_point(spacing):
    """Data = the single point c: the exact epsilon of x_t is (x_t - sqrt(abar_t) c) / sqrt(1 - abar_t),
    so every DDIM step predicts x0 = c and the sample is c (up to float32 rounding)."""
    cfg = DiffusionConfig(spacing=spacing, clip_sample=False)
    acp = jnp.asarray(D.make_schedule(cfg).alphas_cumprod)
    c = jnp.asarray(np.linspace(-0.9, 0.8, 7), jnp.float32)

    def exact_eps(x, t, c):
        a = acp[t][:, None]
        return (x - jnp.sqrt(a) * c) / jnp.sqrt(1 - a)

    out = D.sample_jit(exact_eps, jax.random.PRNGKey(3), (4, 7), cfg, c)
    np.testing.assert_allclose(np.asarray(out), np.broadcast_to(np.asarray(c), (4, 7)), atol=2e-5)


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="sample_steps"):
        DiffusionConfig(sample_steps=200).validate()
    with pytest.raises(ConfigError, match="beta_schedule"):
        DiffusionConfig(beta_schedule="linear").validate()
    with pytest.raises(ConfigError, match="spacing"):
        dataclasses.replace(DiffusionConfig(), spacing="linspace").validate()
