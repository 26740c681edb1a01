"""PostureEnv behaviour: shapes, determinism, stability under full DR, falls, mode switching,
no recompilation.

Compiling on CPU is the expensive part, so the module compiles exactly two functions:
a vmapped reset and a vmapped 50-step rollout, both for 64 envs with full domain
randomization. Tests that need the nominal robot overwrite the randomization parameters
in the state (they are data, not static config) and reuse the same executables.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg.posture import randomization, tasks
from jaxemg.config import apply_overrides
from jaxemg.posture.config import PostureEnvConfig
from jaxemg.posture.env import PostureEnv
from jaxemg.posture.observations import ACTOR_SIZE, PRIVILEGED_SIZE

B, T = 64, 50


@pytest.fixture(scope="module")
def env():
    # The C MuJoCo backend (CI time: compiling MJX's step on 2 cores took ~75 s of this module's
    # ~250 s); the env logic is backend-neutral, and the MJX backend's env is checked against
    # this one step by step in tests/test_physics_c.py (test_env_matches_mjx).
    return PostureEnv(apply_overrides(PostureEnvConfig(), ["physics.backend=mujoco"]))


@pytest.fixture(scope="module")
def fns(env):
    reset = jax.jit(jax.vmap(env.reset))

    @jax.jit
    def rollout(state, actions):
        def body(s, a):
            s = jax.vmap(env.step_autoreset)(s, a)
            return s, dict(qpos=s.physics.qpos, obs=s.obs, priv=s.privileged_obs, reward=s.reward, done=s.done,
                           fell=s.metrics["fell"], mode=s.info.mode, step=s.info.step,
                           success=s.metrics["success"], success_end=s.metrics["success_end"],
                           episode_end=s.metrics["episode_end"], reachable=s.metrics["reachable"],
                           rule=s.metrics["rule_mode"], truncated=s.info.truncated,
                           passes={k: v for k, v in s.metrics.items() if k.startswith("pass_")})
        return jax.lax.scan(body, state, actions)

    return reset, rollout


def _keys(seed):
    return jax.random.split(jax.random.PRNGKey(seed), B)


def _nominal(env, state):
    """State with the nominal robot: no randomization, no pushes or latency, arm held at stow.
    (Built under jit so the arrays have the same form as rollout outputs: no recompile.)"""
    return jax.jit(_nominal_impl, static_argnums=0)(env, state)


def _nominal_impl(env, state):
    nom = randomization.nominal(env.info, env.mj_model.nbody, env.dt)
    nom = jax.tree.map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), nom)
    stow = jnp.broadcast_to(jnp.asarray(env.info.arm_stow), (B, 6))
    arm = tasks.ArmPlan(q_from=stow, q_to=stow, t0=jnp.zeros(B, jnp.int32), duration=jnp.full(B, 10**6, jnp.int32))
    return state.replace(info=state.info.replace(dr=nom, arm=arm))


def _random_actions(seed, n=T):
    return jax.random.uniform(jax.random.PRNGKey(seed), (n, B, 13), minval=-1, maxval=1)


@pytest.mark.slow
def test_shapes_and_dtypes(env, fns):
    reset, rollout = fns
    s = reset(_keys(0))
    assert s.obs.shape == (B, ACTOR_SIZE) == (B, 58) and s.obs.dtype == jnp.float32
    assert s.privileged_obs.shape == (B, PRIVILEGED_SIZE) == (B, 88)
    assert s.privileged_obs.dtype == jnp.float32
    s, out = rollout(s, _random_actions(1))
    assert out["obs"].shape == (T, B, 58) and out["reward"].shape == (T, B) and out["done"].shape == (T, B)
    assert out["reward"].dtype == jnp.float32
    assert set(s.metrics) == set(env.metric_names())
    for k, v in s.metrics.items():
        assert v.shape == (B,), k
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(jax.tree.map(lambda x: x[0], s), jnp.zeros(12))


def test_same_key_same_trajectory_and_no_recompile(env, fns):
    reset, rollout = fns
    acts = _random_actions(3)
    _, a = rollout(reset(_keys(1)), acts)
    _, b = rollout(reset(_keys(1)), acts)
    for k in a:
        for x, y in zip(jax.tree_util.tree_leaves(a[k]), jax.tree_util.tree_leaves(b[k])):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=k)
    _, c = rollout(reset(_keys(2)), acts)
    assert not np.array_equal(np.asarray(a["qpos"]), np.asarray(c["qpos"]))
    # Calls with new values reused one executable each.
    assert rollout._cache_size() == 1
    assert reset._cache_size() == 1


@pytest.mark.slow
def test_no_nan_600_steps_full_dr_64_envs(env, fns):
    """600 steps = 2 episodes of the default length, with auto-resets (CI time: MJX on 2 cores)."""
    reset, rollout = fns
    s = reset(_keys(4))
    dones = 0.0
    for chunk in range(600 // T):
        s, out = rollout(s, _random_actions(100 + chunk))
        for k in ("qpos", "obs", "priv", "reward"):
            assert np.all(np.isfinite(np.asarray(out[k]))), (k, chunk)
        dones += float(out["done"].sum())
    assert float(s.info.nan.max()) == 0.0
    assert dones > 0  # episodes ended (falls under random actions, time-outs) and restarted


def test_falls_terminate(env, fns):
    reset, rollout = fns
    s = _nominal(env, reset(_keys(6)))
    # A hard shove (3 m/s kick every 0.2 s) knocks the robot over.
    dr = s.info.dr.replace(push_velocity=jnp.full(B, 3.0, jnp.float32), push_interval=jnp.full(B, 10, jnp.int32))
    s = s.replace(info=s.info.replace(dr=dr))
    fell = np.zeros(B, bool)
    for _ in range(3):
        s, out = rollout(s, jnp.zeros((T, B, 13)))
        fell |= np.asarray(out["fell"]).max(0) > 0
        # A fall ends the episode on that step, and the env restarts at step 0.
        f = np.asarray(out["fell"]) > 0
        np.testing.assert_array_equal(np.asarray(out["done"])[f], 1.0)
        np.testing.assert_array_equal(np.asarray(out["step"])[f], 0)
    assert fell.mean() > 0.9, f"only {fell.mean():.0%} of envs fell under 3 m/s shoves"


def test_tilted_base_terminates(env, fns):
    reset, rollout = fns
    s = _nominal(env, reset(_keys(7)))
    q = s.physics.qpos.at[:, 3:7].set(jnp.array([np.cos(0.6), np.sin(0.6), 0.0, 0.0]))  # 1.2 rad roll
    s = s.replace(physics=s.physics.replace(qpos=q))
    _, out = rollout(s, jnp.zeros((T, B, 13)))
    np.testing.assert_array_equal(np.asarray(out["fell"][0]), 1.0)
    np.testing.assert_array_equal(np.asarray(out["done"][0]), 1.0)


@pytest.mark.slow
def test_switch_moves_pose_and_height_settles(env, fns):
    """Zero residuals, nominal robot: after each switch the base settles within 1 cm of the
    mode's kinematic height and the legs reach the mode's nominal pose."""
    reset, rollout = fns
    s = _nominal(env, reset(_keys(8)))
    heights = env.info.heights
    for mode, sign, chunks in ((1, 1.0, 2), (0, -1.0, 3)):  # 2 s + 3 s, inside one 6 s episode
        zs = []
        for _ in range(chunks):
            s, out = rollout(s, jnp.zeros((T, B, 13)).at[..., 12].set(sign))
            zs.append(np.asarray(out["qpos"][:, :, 2]))
            assert float(out["done"].max()) == 0.0
        assert np.all(np.asarray(s.info.mode) == mode)
        z = np.concatenate(zs)[-25:]  # last 0.5 s
        np.testing.assert_allclose(z, heights[mode], atol=0.01)
        legs = np.asarray(s.physics.qpos[:, 7:19])
        np.testing.assert_allclose(legs, np.broadcast_to(env.info.nominal[mode], legs.shape), atol=0.05)
    assert heights[0] - heights[1] > 0.12
    assert rollout._cache_size() == 1


def test_success_metrics_are_consistent(env, fns):
    """success implies reachable and the rule's mode; success_end only on time-outs that succeed;
    episode_end = done. Nominal robot, zero residuals, switch following the rule for 45 steps up
    to the time-out: the episodes whose target is reachable then end in success."""
    reset, rollout = fns
    s = _nominal(env, reset(_keys(9)))
    L, K = env.cfg.episode_length, 45
    s = s.replace(info=s.info.replace(step=jnp.full(B, L - K, jnp.int32)))
    z = np.asarray(jax.vmap(lambda st: st.info.target.position(jnp.int32(L - 1))[2])(s))
    shift = np.asarray(s.info.target.shift_step)
    crouch = z < env.cfg.crouch_below
    acts = jnp.zeros((T, B, 13)).at[:, :, 12].set(jnp.where(jnp.asarray(crouch), 1.0, -1.0)[None])
    _, out = rollout(s, acts)
    passes = {k: np.asarray(v) for k, v in out.pop("passes").items()}
    o = {k: np.asarray(v) for k, v in out.items()}
    # The per-condition end metrics: success_end is their product; each holds only on time-outs.
    assert sorted(passes) == ["pass_height_end", "pass_mode_end", "pass_reachable_end", "pass_still_end"]
    np.testing.assert_array_equal(np.prod(np.stack(list(passes.values())), axis=0), o["success_end"])
    np.testing.assert_array_equal(passes["pass_reachable_end"], o["reachable"] * o["truncated"])
    live = o["done"] == 0  # on a done step the info (mode) is already the next episode's
    assert np.all(o["success"] <= o["reachable"]) and np.all(o["success"][live & (o["mode"] != o["rule"])] == 0)
    np.testing.assert_array_equal(o["episode_end"], o["done"])
    np.testing.assert_array_equal(o["success_end"], o["success"] * o["truncated"])
    np.testing.assert_array_equal(o["truncated"][K - 1], 1.0)  # every env times out at record K - 1
    assert o["success_end"].sum() == o["success_end"][K - 1].sum()
    steady = (shift <= L - K) | (shift >= L)  # no target move inside the rollout
    ok = steady & (o["reachable"][K - 1] > 0)
    assert ok.sum() >= 10 and o["success_end"][K - 1][ok].mean() >= 0.9


def test_target_height_observation(env, fns):
    reset, _ = fns
    s = reset(_keys(10))
    z = np.asarray(jax.vmap(lambda st: st.info.target.position(st.info.step)[2])(s))
    from jaxemg.posture.observations import slices
    sl = slices()["target_height"]
    np.testing.assert_allclose(np.asarray(s.privileged_obs[:, sl])[:, 0], z, atol=1e-6)  # clean
    noisy = np.asarray(s.obs[:, sl])[:, 0]
    assert np.all(np.abs(noisy - z) <= env.cfg.randomization.obs_noise.target + 1e-6) and np.any(noisy != z)
    # h*: the rule on the observed (actor) / true (critic) height
    hs = slices()["stance_mode"]
    np.testing.assert_array_equal(np.asarray(s.obs[:, hs])[:, 0], (noisy < env.cfg.crouch_below).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(s.privileged_obs[:, hs])[:, 0], (z < env.cfg.crouch_below).astype(np.float32))


def test_boundary_platform_sampling():
    """boundary_prob=1 puts every platform in crouch_below + boundary_band (clipped at 0); by
    default a platform is one of the paper's levels with prob level_prob * (1 - boundary_prob)."""
    import dataclasses
    from jaxemg.posture.config import PostureEnvConfig
    base = PostureEnvConfig()
    cfg = dataclasses.replace(base, target=dataclasses.replace(base.target, boundary_prob=1.0))
    h = np.asarray(jax.vmap(lambda k: tasks.sample_platform(k, cfg))(jax.random.split(jax.random.PRNGKey(0), 2000)))
    lo, hi = (cfg.crouch_below + b for b in cfg.target.boundary_band)
    assert np.all(h >= max(lo, 0.0) - 1e-6) and np.all(h <= hi + 1e-6) and h.std() > 0.05
    h0 = np.asarray(jax.vmap(lambda k: tasks.sample_platform(k, base))(jax.random.split(jax.random.PRNGKey(0), 2000)))
    on_level = np.min(np.abs(h0[:, None] - np.asarray(base.target.platform_levels)[None]), 1) < 1e-6
    t = base.target
    assert abs(on_level.mean() - t.level_prob * (1 - t.boundary_prob)) < 0.04  # levels unless boundary/uniform


def test_obs_noise_scale_zero_gives_clean_observations(env, fns):
    """(Reuses the compiled rollout: no extra MJX compilation.)"""
    reset, rollout = fns
    s = reset(_keys(11))
    scales = np.asarray(s.info.dr.obs_noise_scale)
    assert scales.min() >= 0 and scales.max() <= 1 and scales.std() > 0.1  # drawn per env
    acts = jnp.zeros((T, B, 13))
    _, noisy = rollout(s, acts)
    clean_state = s.replace(info=s.info.replace(dr=s.info.dr.replace(obs_noise_scale=jnp.zeros(B))))
    _, clean = rollout(clean_state, acts)
    live = np.cumsum(np.asarray(clean["done"]), 0) == 0  # before any auto-reset redraws the scale
    o, p = np.asarray(clean["obs"]), np.asarray(clean["priv"])[..., :ACTOR_SIZE]
    np.testing.assert_array_equal(o[live], p[live])
    assert not np.allclose(np.asarray(noisy["obs"])[live], np.asarray(noisy["priv"])[..., :ACTOR_SIZE][live])


@pytest.mark.slow
def test_push_quiet_end_and_late_push_metric():
    """randomization.push_quiet_end: pushes every push_interval steps stop push_quiet_end before
    the time-out; the late_push_end diagnostic flags exactly the time-outs whose last push (read
    from the recorded pushes) came within LATE_PUSH_S, and success_late_push_end = success & late."""
    from jaxemg.posture.env import LATE_PUSH_S
    L, n = 120, 16
    e = PostureEnv(apply_overrides(PostureEnvConfig(), [
        "physics.backend=mujoco", f"episode_length={L}", "randomization.push_interval=[0.3,0.6]",
        "randomization.push_velocity=[0.05,0.1]", "randomization.push_quiet_end=0.7"]))
    quiet, late_steps = 35, int(round(LATE_PUSH_S / e.dt))

    @jax.jit
    def run(keys):
        def body(s, _):
            s = jax.vmap(e.step)(s, jnp.zeros((n, 13)))
            return s, (s.info.pushed, s.info.truncated, s.metrics["late_push_end"],
                       s.metrics["success_late_push_end"], s.metrics["success_end"])
        s0 = jax.vmap(e.reset)(keys)
        return s0.info.dr.push_interval, jax.lax.scan(body, s0, None, length=L)[1]

    interval, (pushed, trunc, late, s_late, s_end) = jax.device_get(run(jax.random.split(jax.random.PRNGKey(4), n)))
    pre = np.arange(L)[:, None]  # record i is the step taken at info.step == i
    expect = (pre > 0) & (pre % interval[None] == 0) & (pre < L - quiet)
    np.testing.assert_array_equal(pushed > 0, expect)
    assert expect.any(axis=0).all()
    ended = trunc[L - 1] > 0
    assert ended.sum() >= n - 1  # tiny pushes on a standing robot: (nearly) every env times out
    last = np.array([np.flatnonzero(pushed[:, j]).max() for j in range(n)])
    # the quiet end (35 steps) is longer than some periods (15-30 steps): for some envs the last
    # push lies two or more periods before the time-out's multiple of the period, so that going
    # one period back would misjudge "late" (periods 17, 22, 23 here)
    top = (L - 1) - (L - 1) % interval
    one_back = np.where(top >= L - quiet, top - interval, top)
    assert np.any(((L - 1) - one_back < late_steps) != ((L - 1) - last < late_steps)), interval
    np.testing.assert_array_equal(late[L - 1] > 0, ended & ((L - 1) - last < late_steps))
    assert 0 < (late[L - 1] > 0).sum() < n  # both cases occur (last push 58-84, late if > 69)
    np.testing.assert_array_equal(s_late[L - 1], s_end[L - 1] * late[L - 1])
    assert late[: L - 1].sum() == 0
