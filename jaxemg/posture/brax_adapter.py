"""Thin adapter exposing PostureEnv as a ``brax.envs.Env`` (for brax's PPO as a baseline).

brax's State keeps the physics under ``pipeline_state`` and needs a dict ``info`` (its
wrappers add ``steps``, ``truncation``, ``first_obs``...). The adapter keeps our
:class:`~jaxemg.posture.env.EnvInfo` under ``info["env"]`` and returns the observation
as ``{"state": actor obs, "privileged_state": critic obs}`` so brax's PPO can train an
asymmetric actor-critic with ``policy_obs_key="state", value_obs_key="privileged_state"``.
brax's tanh-normal policy outputs the switch channel as a continuous value in [-1, 1];
the env thresholds it at ``action.switch_threshold``.

brax's own wrappers do the episode counting and auto-reset, so use ``env.step`` (not
``step_autoreset``) underneath: ``brax.envs.training.wrap(BraxPostureEnv(env), episode_length=...)``.
brax's AutoResetWrapper restores only the physics and the observation of the cached first
state; the adapter keeps that first state's EnvInfo under ``info["first_env"]`` and restores
it when brax's episode counter ``info["steps"]`` is 0, so a reset episode replays its env's
first episode (same randomization and target), as brax and Playground auto-reset do.
"""
from __future__ import annotations

import jax
import numpy as np

from jaxemg.posture.mjx_import import mjx  # noqa: F401 (first: brax imports mjx, which prints at import)
from brax.envs import base as brax_base  # noqa: E402  (isort: skip)

from jaxemg.posture.env import EnvState, PostureEnv


def install_device_put_replicated_shim() -> None:
    """brax 0.14.2's trainers call ``jax.device_put_replicated``, which jax >= 0.10 removed.
    Installs an equivalent (stack one copy per device, shard over a 1-D mesh) if missing."""
    try:
        jax.device_put_replicated  # noqa: B018
        return
    except AttributeError:
        pass
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    def device_put_replicated(x, devices):
        mesh = Mesh(np.array(devices), ("d",))
        sharding = NamedSharding(mesh, PartitionSpec("d"))
        return jax.tree.map(lambda y: jax.device_put(jax.numpy.stack([y] * len(devices)), sharding), x)

    jax.device_put_replicated = device_put_replicated


class BraxPostureEnv(brax_base.Env):
    """``brax.envs.Env`` view of a :class:`PostureEnv` (pure; vmap/jit like any brax env)."""

    def __init__(self, env: PostureEnv):
        self.env = env

    def _wrap(self, s: EnvState, info: dict, metrics: dict) -> brax_base.State:
        info = dict(info)
        info["env"] = s.info
        metrics = {**metrics, **s.metrics}  # brax wrappers add their own keys (e.g. "reward"): keep them
        return brax_base.State(pipeline_state=s.physics, obs={"state": s.obs, "privileged_state": s.privileged_obs},
                               reward=s.reward, done=s.done, metrics=metrics, info=info)

    def _unwrap(self, state: brax_base.State) -> EnvState:
        names = self.env.metric_names()
        info = state.info["env"]
        if "steps" in state.info and "first_env" in state.info:  # episode start after brax's auto-reset
            start = state.info["steps"] == 0
            info = jax.tree.map(lambda a, b: jax.numpy.where(start, a, b), state.info["first_env"], info)
        return EnvState(physics=state.pipeline_state, obs=state.obs["state"],
                        privileged_obs=state.obs["privileged_state"], reward=state.reward, done=state.done,
                        metrics={k: state.metrics[k] for k in names}, info=info)

    def reset(self, rng: jax.Array) -> brax_base.State:
        s = self.env.reset(rng)
        return self._wrap(s, {"first_env": s.info}, {})

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        nxt = self.env.step(self._unwrap(state), action)
        info = {k: v for k, v in state.info.items() if k != "env"}
        return self._wrap(nxt, info, {k: v for k, v in state.metrics.items() if k not in nxt.metrics})

    @property
    def observation_size(self):
        return {"state": (self.env.observation_size,), "privileged_state": (self.env.privileged_observation_size,)}

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return self.env.physics.name
