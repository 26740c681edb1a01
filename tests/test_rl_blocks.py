"""PPO building blocks (jaxemg.rl): GAE, hybrid action distribution, running normalizer, networks.
Every check is against an independent numpy / scipy reference written here."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

from jaxemg.rl import distributions as D
from jaxemg.rl import normalizer as N
from jaxemg.rl.gae import gae
from jaxemg.rl.networks import Actor, init_networks


# ----------------------------------------------------------------------------------------- GAE

def _naive_gae(r, v, nv, done, trunc, gamma, lam):
    """A_t = sum_{k=t}^{end(t)} (gamma lam)^(k-t) delta_k, end(t) = first episode end at or after t."""
    T, B = r.shape
    adv = np.zeros((T, B))
    for b in range(B):
        for t in range(T):
            total, weight = 0.0, 1.0
            for k in range(t, T):
                ended = bool(done[k, b]) or bool(trunc[k, b])
                terminated = bool(done[k, b]) and not bool(trunc[k, b])
                boot = 0.0 if terminated else gamma * nv[k, b]
                total += weight * (r[k, b] + boot - v[k, b])
                if ended:
                    break
                weight *= gamma * lam
            adv[t, b] = total
    return adv, adv + v


@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (0.9, 1.0), (0.97, 0.0), (0.5, 0.7)])
def test_gae_matches_naive_loop(gamma, lam):
    rng = np.random.default_rng(int(gamma * 100 + lam * 10))
    T, B = 17, 6
    r = rng.normal(size=(T, B))
    v = rng.normal(size=(T, B))
    nv = rng.normal(size=(T, B))
    trunc = rng.random((T, B)) < 0.1
    done = (rng.random((T, B)) < 0.15) | trunc          # brax convention: truncation implies done
    adv, ret = gae(jnp.float32(r), jnp.float32(v), jnp.float32(nv), jnp.float32(done), jnp.float32(trunc),
                   gamma, lam)
    adv_ref, ret_ref = _naive_gae(r, v, nv, done, trunc, gamma, lam)
    assert adv.shape == ret.shape == (T, B)
    np.testing.assert_allclose(np.asarray(adv), adv_ref, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), ret_ref, atol=1e-5, rtol=1e-5)


def test_gae_semantics():
    rng = np.random.default_rng(0)
    T, B = 9, 3
    r, v, nv = (rng.normal(size=(T, B)).astype(np.float32) for _ in range(3))
    trunc = np.zeros((T, B), bool)
    trunc[4, 1] = True                                   # truncation without the done flag
    done = np.zeros((T, B), bool)
    done[2, 0] = True                                    # termination
    f = jax.jit(gae, static_argnums=(5, 6))
    adv, _ = f(r, v, nv, done, trunc, 0.99, 0.95)
    adv_ref, _ = _naive_gae(r, v, nv, done, trunc, 0.99, 0.95)   # treats truncation as an end too
    np.testing.assert_allclose(np.asarray(adv), adv_ref, atol=1e-5)
    # a terminated step ignores its next value entirely (even NaN) ...
    nv_bad = nv.copy()
    nv_bad[2, 0] = np.nan
    np.testing.assert_allclose(np.asarray(f(r, v, nv_bad, done, trunc, 0.99, 0.95)[0]), np.asarray(adv), atol=0)
    # ... a truncated step bootstraps from it: A = r + gamma V' - V exactly (recursion cut).
    np.testing.assert_allclose(float(adv[4, 1]), r[4, 1] + 0.99 * nv[4, 1] - v[4, 1], atol=1e-6)
    np.testing.assert_allclose(float(adv[2, 0]), r[2, 0] - v[2, 0], atol=1e-6)
    # lam = 1, gamma = 1, no ends, consistent values (next_values[t] = values[t+1]):
    # the return telescopes to the sum of future rewards + the final bootstrap.
    z = np.zeros((T, B), np.float32)
    nv_c = np.concatenate([v[1:], nv[-1:]])
    _, ret = gae(r, v, nv_c, z, z, 1.0, 1.0)
    np.testing.assert_allclose(np.asarray(ret)[0], r.sum(0) + nv[-1], atol=1e-5)


# ------------------------------------------------------------------------------ distribution

def _params(rng, shape=(), logit_scale=2.0):
    loc = rng.normal(scale=0.7, size=shape + (12,)).astype(np.float32)
    log_std = rng.uniform(-1.5, 0.5, size=shape + (12,)).astype(np.float32)
    logit = (rng.normal(size=shape) * logit_scale).astype(np.float32)
    return D.HybridParams(loc=jnp.asarray(loc), log_std=jnp.asarray(log_std), switch_logit=jnp.asarray(logit))


def _np_log_sigmoid(x):
    return -np.logaddexp(0.0, -np.asarray(x, np.float64))


def test_log_prob_matches_scipy():
    rng = np.random.default_rng(1)
    p = _params(rng, (5, 4))
    logit = np.asarray(p.switch_logit).copy()
    logit[0, :2] = [30.0, -30.0]                                    # saturated switch
    p = p.replace(switch_logit=jnp.asarray(logit))
    res = rng.normal(scale=1.5, size=(5, 4, 12))
    bit = rng.random((5, 4)) < 0.5
    raw = np.concatenate([res, (2.0 * bit - 1.0)[..., None]], -1).astype(np.float32)
    got = np.asarray(jax.jit(D.log_prob)(p, jnp.asarray(raw)))
    loc, std = np.asarray(p.loc, np.float64), np.exp(np.asarray(p.log_std, np.float64))
    ref = sps.norm.logpdf(raw[..., :12].astype(np.float64), loc, std).sum(-1)
    ref += np.where(bit, _np_log_sigmoid(logit), _np_log_sigmoid(-logit))
    assert got.shape == (5, 4)
    np.testing.assert_allclose(got, ref, atol=1e-5, rtol=1e-6)
    # the saturated switch: log P(crouch | logit 30) ~ -9e-14, log P(stand | logit 30) = -30
    assert np.all(np.isfinite(got))


def test_from_std_and_switch_prob():
    p = D.from_std(jnp.zeros(12), jnp.full(12, 0.5), jnp.asarray(0.3))
    np.testing.assert_allclose(np.asarray(p.log_std), np.log(0.5), rtol=1e-6)
    np.testing.assert_allclose(float(D.switch_prob(p)), 1 / (1 + math.exp(-0.3)), rtol=1e-6)


@pytest.mark.slow
def test_sample_moments_and_switch_frequency():
    rng = np.random.default_rng(2)
    p = _params(rng, (2,), logit_scale=1.0)
    n = 100_000
    bp = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), p)
    action, raw = jax.jit(D.sample)(bp, jax.random.key(0))
    action, raw = np.asarray(action), np.asarray(raw)
    assert action.shape == raw.shape == (n, 2, 13)
    # the executed action is the stored raw sample with the residuals clipped
    np.testing.assert_array_equal(action[..., :12], np.clip(raw[..., :12], -1, 1))
    np.testing.assert_array_equal(action[..., 12], raw[..., 12])
    assert set(np.unique(raw[..., 12])) <= {-1.0, 1.0}
    prob = np.asarray(D.switch_prob(p))
    freq = (raw[..., 12] > 0).mean(0)
    np.testing.assert_array_less(np.abs(freq - prob), 5 * np.sqrt(prob * (1 - prob) / n))
    loc, std = np.asarray(p.loc), np.asarray(p.std)
    res = raw[..., :12].astype(np.float64)
    np.testing.assert_array_less(np.abs(res.mean(0) - loc), 5 * std / np.sqrt(n))
    np.testing.assert_array_less(np.abs(res.std(0) - std), 5 * std / np.sqrt(2 * n))
    # standardized residuals are uncorrelated across dims (diagonal Gaussian)
    z = (res[:, 0] - loc[0]) / std[0]
    off = np.corrcoef(z.T)[~np.eye(12, dtype=bool)]
    assert np.abs(off).max() < 5 / np.sqrt(n)
    # log-probs of samples are finite; their negative mean is a Monte-Carlo entropy
    lp = np.asarray(D.log_prob(bp, jnp.asarray(raw)))
    assert np.all(np.isfinite(lp))
    mc = -lp.mean(0)
    np.testing.assert_allclose(mc, np.asarray(D.entropy(p)), atol=5 * lp.std(0).max() / np.sqrt(n))


def test_sample_is_deterministic_given_key():
    p = _params(np.random.default_rng(3), (7,))
    a1, r1 = D.sample(p, jax.random.key(5))
    a2, r2 = D.sample(p, jax.random.key(5))
    a3, _ = D.sample(p, jax.random.key(6))
    np.testing.assert_array_equal(np.asarray(r1), np.asarray(r2))
    assert not np.allclose(np.asarray(a1), np.asarray(a3))


def test_entropy_matches_formula():
    rng = np.random.default_rng(4)
    p = _params(rng, (3, 5), logit_scale=5.0)
    logit = np.asarray(p.switch_logit, np.float64).copy()
    logit[0, 0], logit[0, 1] = 40.0, -40.0
    p = p.replace(switch_logit=jnp.asarray(logit, jnp.float32))
    got = np.asarray(D.entropy(p))
    ls = np.asarray(p.log_std, np.float64)
    ref = (0.5 * np.log(2 * np.pi * np.e) + ls).sum(-1)
    q = 1 / (1 + np.exp(-logit))
    with np.errstate(divide="ignore", invalid="ignore"):
        hb = -(np.where(q > 0, q * np.log(q), 0) + np.where(q < 1, (1 - q) * np.log(1 - q), 0))
    ref += np.nan_to_num(hb)
    ref_scipy = sps.norm(0, np.exp(ls)).entropy().sum(-1) + sps.bernoulli(q).entropy()
    np.testing.assert_allclose(got, ref, atol=1e-5)
    np.testing.assert_allclose(got, ref_scipy, atol=1e-5)


def test_kl_divergence():
    rng = np.random.default_rng(5)
    p, q = _params(rng, (4,)), _params(rng, (4,))
    got = np.asarray(D.kl_divergence(p, q))
    mp, sp = np.asarray(p.loc, np.float64), np.exp(np.asarray(p.log_std, np.float64))
    mq, sq = np.asarray(q.loc, np.float64), np.exp(np.asarray(q.log_std, np.float64))
    ref = (np.log(sq / sp) + (sp ** 2 + (mp - mq) ** 2) / (2 * sq ** 2) - 0.5).sum(-1)
    a, b = (1 / (1 + np.exp(-np.asarray(x.switch_logit, np.float64))) for x in (p, q))
    ref += a * np.log(a / b) + (1 - a) * np.log((1 - a) / (1 - b))
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(D.kl_divergence(p, p)), 0.0, atol=1e-6)


def test_mode():
    p = D.HybridParams(loc=jnp.asarray([[0.3] * 6 + [1.7] * 6, [-2.0] * 12]), log_std=jnp.zeros((2, 12)),
                       switch_logit=jnp.asarray([0.2, -0.1]))
    m = np.asarray(D.mode(p))
    assert m.shape == (2, 13)
    np.testing.assert_allclose(m[0], [0.3] * 6 + [1.0] * 6 + [1.0], rtol=1e-6)
    np.testing.assert_allclose(m[1], [-1.0] * 12 + [-1.0])


# -------------------------------------------------------------------------------- normalizer

def test_normalizer_matches_numpy_over_batches():
    rng = np.random.default_rng(6)
    size = 5
    mean, scale = rng.normal(scale=3.0, size=size), rng.uniform(0.1, 4.0, size=size)
    shapes = [(1, size), (7, size), (100, size), (3, 50, size), (2, size), (1000, size)]
    batches = [(mean + scale * rng.normal(size=s)).astype(np.float32) for s in shapes]
    stats = N.init(size)
    upd = jax.jit(N.update)
    for b in batches:
        stats = upd(stats, jnp.asarray(b))
    allx = np.concatenate([b.reshape(-1, size) for b in batches]).astype(np.float64)
    assert stats.count.dtype == stats.mean.dtype == stats.var.dtype == jnp.float32
    assert float(stats.count) == allx.shape[0]
    np.testing.assert_allclose(np.asarray(stats.mean), allx.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(stats.var), allx.var(0), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(stats.std), allx.std(0), rtol=1e-4)


def test_normalizer_large_count_stays_accurate():
    rng = np.random.default_rng(7)
    nb, bs, size = 1000, 1024, 3                    # ~1M samples, float32 count and stats
    data = (np.array([10.0, -2.0, 0.0]) + np.array([0.5, 3.0, 1e-2]) * rng.normal(size=(nb, bs, size)))
    data = data.astype(np.float32)
    stats, _ = jax.jit(lambda s, xs: jax.lax.scan(lambda c, x: (N.update(c, x), None), s, xs))(
        N.init(size), jnp.asarray(data))
    flat = data.reshape(-1, size).astype(np.float64)
    assert float(stats.count) == nb * bs
    np.testing.assert_allclose(np.asarray(stats.mean), flat.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(stats.var), flat.var(0), rtol=1e-4)


def test_normalize_round_trip_and_clip():
    rng = np.random.default_rng(8)
    x = (rng.normal(size=(64, 4)) * [1.0, 2.0, 0.5, 3.0] + [0.0, 1.0, -1.0, 5.0]).astype(np.float32)
    stats = N.update(N.init(4), jnp.asarray(x))
    norm = jax.jit(N.normalize, static_argnames="clip")
    z = np.asarray(norm(stats, jnp.asarray(x), clip=None))
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(z.std(0), 1.0, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(N.denormalize(stats, jnp.asarray(z))), x, rtol=1e-5, atol=1e-5)
    far = np.asarray(stats.mean) + 100.0 * np.asarray(stats.std) * np.array([1, -1, 1, -1])
    zc = np.asarray(norm(stats, jnp.asarray(far[None]), clip=5.0))
    np.testing.assert_allclose(zc[0], [5.0, -5.0, 5.0, -5.0])
    assert np.abs(np.asarray(N.normalize(stats, jnp.asarray(x)))).max() <= 5.0   # default clip 5
    # empty stats: identity
    np.testing.assert_allclose(np.asarray(N.normalize(N.init(4), jnp.asarray(x), clip=None)), x, rtol=1e-6)


# ---------------------------------------------------------------------------------- networks

OBS, PRIV = 56, 86


@pytest.fixture(scope="module")
def nets():
    return init_networks(jax.random.key(0), OBS, PRIV, actor_hidden=(64, 32), critic_hidden=(64, 32))


@pytest.mark.slow
def test_network_shapes(nets):
    actor, critic, ap, cp = nets

    @jax.jit
    def run(obs, priv):
        d = actor.apply(ap, obs)
        a, raw = D.sample(d, jax.random.key(3))
        return d, critic.apply(cp, priv), a, raw, D.log_prob(d, raw), D.entropy(d)

    for lead in [(5,), (2, 3), ()]:
        obs = np.zeros(lead + (OBS,), np.float32)
        priv = np.zeros(lead + (PRIV,), np.float32)
        d, v, a, raw, lp, ent = run(obs, priv)
        assert d.loc.shape == d.log_std.shape == lead + (12,)
        assert d.switch_logit.shape == lead
        assert v.shape == lp.shape == ent.shape == lead
        assert a.shape == raw.shape == lead + (13,)


def test_network_init(nets):
    actor, critic, ap, cp = nets
    obs = jax.random.normal(jax.random.key(4), (256, OBS))
    d = actor.apply(ap, obs)
    # policy head gain 0.01: near-zero residual means, P(crouch) ~ 1/2, log_std = init
    assert np.abs(np.asarray(d.loc)).max() < 0.1
    assert np.abs(np.asarray(D.switch_prob(d)) - 0.5).max() < 0.03
    np.testing.assert_allclose(np.asarray(d.log_std), -0.5)
    p = ap["params"]
    for head in ("loc", "switch"):
        np.testing.assert_allclose(np.linalg.svd(np.asarray(p[head]["kernel"]), compute_uv=False), 0.01, rtol=1e-4)
        assert not np.any(np.asarray(p[head]["bias"]))
    k0 = np.asarray(p["torso"]["hidden_0"]["kernel"])                  # (56, 64): orthonormal rows x sqrt 2
    np.testing.assert_allclose(k0 @ k0.T, 2.0 * np.eye(OBS), atol=1e-4)
    assert not np.any(np.asarray(p["torso"]["hidden_0"]["bias"]))
    vk = np.asarray(cp["params"]["value"]["kernel"])
    np.testing.assert_allclose(np.linalg.norm(vk), 1.0, rtol=1e-4)       # value head gain 1.0
    v = np.asarray(critic.apply(cp, jax.random.normal(jax.random.key(5), (256, PRIV))))
    assert np.all(np.isfinite(v)) and v.std() > 1e-3                       # not a dead head


def test_networks_deterministic_given_key(nets):
    _, _, ap, cp = nets
    _, _, ap2, cp2 = init_networks(jax.random.key(0), OBS, PRIV, actor_hidden=(64, 32), critic_hidden=(64, 32))
    _, _, ap3, _ = init_networks(jax.random.key(1), OBS, PRIV, actor_hidden=(64, 32), critic_hidden=(64, 32))
    for a, b in zip(jax.tree.leaves((ap, cp)), jax.tree.leaves((ap2, cp2))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    k = ("params", "torso", "hidden_0", "kernel")
    assert not np.allclose(np.asarray(ap[k[0]][k[1]][k[2]][k[3]]), np.asarray(ap3[k[0]][k[1]][k[2]][k[3]]))


@pytest.mark.parametrize("activation", ["elu", "swish", "tanh"])
@pytest.mark.slow
def test_state_dependent_std_and_activations(activation):
    actor = Actor(hidden=(32,), activation=activation, init_log_std=-1.0, state_dependent_std=True)
    obs = jax.random.normal(jax.random.key(0), (16, OBS))
    params = jax.jit(actor.init)(jax.random.key(1), obs)
    d = jax.jit(actor.apply)(params, obs)
    assert d.log_std.shape == (16, 12)
    np.testing.assert_allclose(np.asarray(d.log_std), -1.0, atol=0.1)
    assert np.asarray(d.log_std).std() > 0                                 # it depends on the state


@pytest.mark.slow
def test_default_actor_and_bad_activation():
    actor, critic, ap, cp = init_networks(jax.random.key(0), OBS, PRIV)
    sizes = [ap["params"]["torso"][f"hidden_{i}"]["kernel"].shape[1] for i in range(3)]
    assert sizes == [256, 128, 64]
    with pytest.raises(ValueError, match="activation"):
        Actor(activation="gelu?").init(jax.random.key(0), jnp.zeros((1, OBS)))


def test_log_prob_gradient_is_analytic():
    rng = np.random.default_rng(9)
    p = _params(rng, (3,))
    _, raw = D.sample(p, jax.random.key(2))
    g = jax.grad(lambda q: D.log_prob(q, raw).sum())(p)
    z = (np.asarray(raw[..., :12]) - np.asarray(p.loc)) / np.asarray(p.std)
    np.testing.assert_allclose(np.asarray(g.loc), z / np.asarray(p.std), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(g.log_std), z ** 2 - 1, rtol=1e-4, atol=1e-5)
    s = np.asarray(raw[..., 12])
    sig = 1 / (1 + np.exp(-np.asarray(p.switch_logit)))
    np.testing.assert_allclose(np.asarray(g.switch_logit), np.where(s > 0, 1 - sig, -sig), rtol=1e-5, atol=1e-6)
