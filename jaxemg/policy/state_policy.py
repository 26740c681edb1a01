"""Privileged-state diffusion policy: the VLA's ScaleDP action expert (:class:`jaxemg.policy.dit.ActionExpert`)
conditioned on proprioception and the task objects' poses instead of images (the first rung of
issue 31: if this policy cannot do the task, the fault is not in what the images show).

Inputs per step (raw; min-max normalised inside, :mod:`jaxemg.policy.normalizer`):
  proprio (B, 7)   6 arm joint positions (rad) + gripper opening in [0, 1]
  state   (B, S)   the task objects' world poses, flattened: ``sim.expert.object_poses`` (K, 7)
                   (position m + quaternion wxyz, the scene's objects then the container), S = 7K;
                   with ``StatePolicyConfig.state`` "gripper" also the finger pads' midpoint and
                   the objects' positions relative to it (:func:`state_vector`)
Output: an action chunk (B, chunk, 7) of absolute arm joint targets (rad) + gripper command, as
the VLA's. Training: epsilon-MSE of the DDIM schedule (:mod:`jaxemg.policy.diffusion`), chunks of
the demo's actions from step t (the last action repeated past the episode's end).
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from jaxemg.policy import diffusion as D
from jaxemg.policy import normalizer as N
from jaxemg.policy.config import EXPERT_PRESETS, DiffusionConfig, ExpertConfig
from jaxemg.policy.dit import ActionExpert
from jaxemg.policy.train_state import advance


@dataclasses.dataclass(frozen=True)
class StatePolicyConfig:
    """The privileged-state policy (module docstring)."""

    expert: ExpertConfig = EXPERT_PRESETS["test"]
    """Action expert (chunk length and action size included)."""
    diffusion: DiffusionConfig = DiffusionConfig()
    """DDIM recipe."""
    hidden: int = 128
    """Width of the state encoder's hidden layer."""
    cond_dim: int = 64
    """Condition vector size fed to the expert."""
    actions: str = "absolute"
    """Arm targets the expert models: "absolute" (joint targets, rad, as the VLA) or "relative"
    (targets minus the joint positions at the chunk's first step; the gripper command stays
    absolute). The sampler returns absolute targets either way."""

    state: str = "world"
    """What the state encoder sees (:func:`state_vector`): "world" (the objects' world poses) or
    "gripper" (those plus the finger pads' midpoint and every object's position relative to it,
    the frame the wrist camera sees the scene in)."""

    def validate(self) -> "StatePolicyConfig":
        if self.state not in STATE_MODES:
            raise ValueError(f"state: expected one of {STATE_MODES}, got {self.state!r}")
        if self.actions not in ACTION_MODES:
            raise ValueError(f"actions: expected one of {ACTION_MODES}, got {self.actions!r}")
        self.expert.validate()
        return self


ACTION_MODES = ("absolute", "relative")
STATE_MODES = ("world", "gripper")


def state_vector(object_poses: np.ndarray, pad_pos: np.ndarray | None = None, mode: str = "world") -> np.ndarray:
    """(..., S) float32 state of (..., K, 7) object poses (m, wxyz; world) and the (..., 3) pad
    midpoint (m, world; needed only for "gripper"): "world" S = 7K (the poses flattened); "gripper" S = 7K + 3 + 3K (then the
    pad midpoint and each object's position minus it)."""
    poses = np.asarray(object_poses, np.float32)
    flat = poses.reshape(poses.shape[:-2] + (-1,))
    if mode == "world":
        return flat
    pad = np.asarray(pad_pos, np.float32)
    rel = (poses[..., :3] - pad[..., None, :]).reshape(flat.shape[:-1] + (-1,))
    return np.concatenate([flat, pad, rel], -1)


@struct.dataclass
class StateStats:
    """Min-max statistics of the policy's inputs and actions."""

    proprio: N.MinMaxStats
    state: N.MinMaxStats
    action: N.MinMaxStats


class StatePolicy(nn.Module):
    """eps (B, chunk, 7) from noisy normalised actions x, diffusion steps t (B,) and the
    normalised proprio (B, 7) and state (B, S)."""

    cfg: StatePolicyConfig

    def setup(self):
        self.enc_hidden = nn.Dense(self.cfg.hidden)
        self.enc_out = nn.Dense(self.cfg.cond_dim)
        self.enc_norm = nn.LayerNorm()
        self.expert = ActionExpert(self.cfg.expert)

    def cond(self, proprio: jax.Array, state: jax.Array) -> jax.Array:
        h = nn.gelu(self.enc_hidden(jnp.concatenate([proprio, state], -1)))
        return self.enc_norm(self.enc_out(h))

    def __call__(self, x: jax.Array, t: jax.Array, proprio: jax.Array, state: jax.Array) -> jax.Array:
        return self.expert(x, t, self.cond(proprio, state))


def samples(episodes: list, chunk: int, actions: str = "absolute", state: str = "world") -> dict[str, np.ndarray]:
    """Training samples of demo episodes (each with ``proprio`` (T, 7), ``object_poses`` (T, K, 7),
    ``actions`` (T, 7), and ``pad_pos`` (T, 3) for ``state`` "gripper"): one per step,
    {"proprio" (N, 7), "state" (N, S) (:func:`state_vector`), "actions" (N, chunk, 7)};
    ``actions`` "relative" subtracts each sample's arm joint positions from its chunk's arm targets
    (:attr:`StatePolicyConfig.actions`)."""
    out = {"proprio": [], "state": [], "actions": []}
    for ep in episodes:
        a = np.asarray(ep["actions"], np.float32)
        T = len(a)
        idx = np.minimum(np.arange(T)[:, None] + np.arange(chunk)[None], T - 1)
        out["proprio"].append(np.asarray(ep["proprio"], np.float32))
        out["state"].append(state_vector(ep["object_poses"], ep.get("pad_pos"), state))
        chunk_a = a[idx]
        if actions == "relative":
            chunk_a[..., :6] -= np.asarray(ep["proprio"], np.float32)[:, None, :6]
        out["actions"].append(chunk_a)
    sizes = {s.shape[1] for s in out["state"]}
    if len(sizes) != 1:
        raise ValueError(f"episodes with different object counts (state sizes {sorted(sizes)}): one task at a time")
    return {k: np.concatenate(v) for k, v in out.items()}


def fit_stats(data: dict[str, np.ndarray]) -> StateStats:
    return StateStats(proprio=N.fit(jnp.asarray(data["proprio"])), state=N.fit(jnp.asarray(data["state"])),
                      action=N.fit(jnp.asarray(data["actions"]).reshape(-1, data["actions"].shape[-1])))


def init(cfg: StatePolicyConfig, state_dim: int, key: jax.Array) -> dict:
    e = cfg.expert
    return StatePolicy(cfg).init(key, jnp.zeros((1, e.chunk, e.action_dim)), jnp.zeros((1,), jnp.int32),
                                 jnp.zeros((1, 7)), jnp.zeros((1, state_dim)))


def make_loss(cfg: StatePolicyConfig):
    """``loss(params, stats, batch, key) -> ()``: the epsilon-MSE of a batch {"proprio", "state",
    "actions"} (raw) at uniformly drawn diffusion steps."""
    model = StatePolicy(cfg)
    acp = D.make_schedule(cfg.diffusion).alphas_cumprod

    def loss_fn(params, stats, batch, key):
        k_t, k_n = jax.random.split(key)
        x0 = N.normalize(stats.action, batch["actions"])
        t = jax.random.randint(k_t, (x0.shape[0],), 0, cfg.diffusion.train_steps)
        noise = jax.random.normal(k_n, x0.shape)
        eps = model.apply(params, D.add_noise(acp, x0, noise, t), t, N.normalize(stats.proprio, batch["proprio"]),
                          N.normalize(stats.state, batch["state"]))
        return jnp.mean(jnp.square(eps - noise))

    return loss_fn


def make_update(cfg: StatePolicyConfig, tx: optax.GradientTransformation):
    """``update(params, opt_state, stats, batch, key) -> (params, opt_state, loss)`` (not jitted):
    one optimizer step on the epsilon-MSE (:func:`make_loss`) of a raw batch."""
    loss_fn = make_loss(cfg)

    def update(params, opt_state, stats, batch, key):
        loss, grads = jax.value_and_grad(loss_fn)(params, stats, batch, key)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return update


def make_train_step(cfg: StatePolicyConfig, tx: optax.GradientTransformation):
    """``step(params, opt_state, stats, batch, key) -> (params, opt_state, loss)``, jitted: one
    Adam step on the epsilon-MSE of a batch {"proprio", "state", "actions"} (raw)."""
    return jax.jit(make_update(cfg, tx))


def make_train_loop(cfg: StatePolicyConfig, tx: optax.GradientTransformation, batch: int, steps: int,
                    ema_decay: float = 0.0):
    """``loop(ts, stats, data, key) -> (ts, losses (steps,))``, jitted: ``steps`` Adam steps in one
    ``lax.scan``, each on ``batch`` samples drawn uniformly (with replacement) from ``data`` (the
    dict of :func:`samples`, as device arrays), so the whole loop stays on the device. The EMA
    follows ``ema = d * ema + (1 - d) * params`` with ``d = min(ema_decay, (1 + k) / (10 + k))``
    at step k (:func:`jaxemg.policy.train_state.advance`)."""
    update = make_update(cfg, tx)

    def one(ts, key, stats, data):
        k_i, k_l = jax.random.split(key)
        idx = jax.random.randint(k_i, (batch,), 0, data["proprio"].shape[0])
        b = jax.tree.map(lambda v: v[idx], data)
        params, opt_state, loss = update(ts.params, ts.opt_state, stats, b, k_l)
        return advance(ts, params, opt_state, ema_decay), loss

    @jax.jit
    def loop(ts, stats, data, key):
        return jax.lax.scan(lambda c, k: one(c, k, stats, data), ts, jax.random.split(key, steps))

    return loop


def make_sampler(cfg: StatePolicyConfig):
    """``sample(params, stats, proprio (B, 7), state (B, S), key) -> (B, chunk, 7)`` raw actions
    (DDIM, jitted)."""
    model = StatePolicy(cfg)
    e = cfg.expert

    @jax.jit
    def sample(params, stats, proprio, state, key):
        p, s = N.normalize(stats.proprio, proprio), N.normalize(stats.state, state)

        def eps_fn(x, t):
            return model.apply(params, x, t, p, s)

        x = D.sample(eps_fn, key, (proprio.shape[0], e.chunk, e.action_dim), cfg.diffusion)
        a = N.denormalize(stats.action, x)
        if cfg.actions == "relative":
            a = a.at[..., :6].add(proprio[:, None, :6])
        return a

    return sample


class StateActor:
    """A trial actor (:func:`jaxemg.trials.rollout.run_trial`) of a trained state policy: acts on
    the observation's ``proprio`` and ``object_poses``; renders no images."""

    needs_cues = False
    image_size = (0, 0)
    frames = 1

    def __init__(self, cfg: StatePolicyConfig, params, stats: StateStats, seed: int = 0, label: str = "state"):
        self.cfg, self.params, self.stats, self.seed, self.label = cfg, params, stats, seed, label
        self.sample = make_sampler(cfg)

    def reset(self, scene) -> None:
        self.key, self.k = jax.random.PRNGKey(self.seed), 0

    def act(self, obs: dict) -> np.ndarray:
        out = self.sample(self.params, self.stats, jnp.asarray(obs["proprio"][None], jnp.float32),
                          jnp.asarray(state_vector(obs["object_poses"], obs.get("pad_pos"), self.cfg.state)[None]),
                          jax.random.fold_in(self.key, self.k))
        self.k += 1
        return np.asarray(out[0])
