"""PostureEnv through brax's training wrappers (episode counting, auto-reset, vmap), as
brax's PPO uses it. The env runs on the C MuJoCo backend: the wrappers' logic does not depend on
the engine, and MJX's CPU compile took 150 s of CI here (MJX physics is tested against C MuJoCo
in test_mjx_vs_c.py and test_physics_c.py). (A short brax ppo.train run on this adapter is recorded in
docs/benchmarks.md; it is too slow to compile for CI.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from jaxemg import config as C
from jaxemg.posture.brax_adapter import BraxPostureEnv, install_device_put_replicated_shim
from jaxemg.posture.config import PostureEnvConfig
from jaxemg.posture.env import PostureEnv
from jaxemg.posture.observations import ACTOR_SIZE, PRIVILEGED_SIZE


@pytest.mark.slow
def test_brax_wrappers_count_episodes_and_reset():
    install_device_put_replicated_shim()
    assert hasattr(jax, "device_put_replicated")
    env = PostureEnv(C.apply_overrides(PostureEnvConfig(), ["episode_length=1000", "physics.backend=mujoco"]))
    benv = BraxPostureEnv(env)
    assert benv.observation_size == {"state": (ACTOR_SIZE,), "privileged_state": (PRIVILEGED_SIZE,)} == {"state": (58,), "privileged_state": (88,)}
    assert benv.action_size == 13 and benv.backend == "mujoco"
    wrapped = brax_training.wrap(benv, episode_length=4)
    reset = jax.jit(wrapped.reset)
    step = jax.jit(wrapped.step)
    s = reset(jax.random.split(jax.random.PRNGKey(0), 3))
    assert s.obs["state"].shape == (3, ACTOR_SIZE) and s.obs["privileged_state"].shape == (3, PRIVILEGED_SIZE)
    first_obs = np.asarray(s.obs["state"])
    a = jnp.zeros((3, 13))
    dones = []
    for _ in range(5):
        s = step(s, a)
        dones.append(np.asarray(s.done))
        assert set(env.metric_names()) <= set(s.metrics)
    # brax's EpisodeWrapper ends every episode after 4 steps (truncation, not a fall) ...
    np.testing.assert_array_equal(dones[3], 1.0)
    np.testing.assert_array_equal(np.asarray(s.info["steps"]), 1)
    # ... and its AutoResetWrapper restarts from the cached first state; the adapter restores
    # the first state's EnvInfo with it (step counter, randomization, target plan).
    np.testing.assert_array_equal(np.asarray(s.info["env"].step), 1)
    first = s.info["first_env"]
    np.testing.assert_array_equal(np.asarray(s.info["env"].dr.kp_scale), np.asarray(first.dr.kp_scale))
    np.testing.assert_array_equal(np.asarray(s.info["env"].target.xy), np.asarray(first.target.xy))
    assert np.all(np.isfinite(np.asarray(s.obs["state"]))) and first_obs.shape == (3, ACTOR_SIZE)
