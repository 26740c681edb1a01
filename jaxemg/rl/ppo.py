"""PPO for the posture policy: asymmetric actor-critic, hybrid Gaussian x Bernoulli action.

Everything below is pure JAX (jit-, vmap- and scan-able); the training loop is ``lax.scan``
over :func:`Trainer.update`, so a whole run can be vmapped over seeds.

Env interface (duck-typed; :class:`jaxemg.posture.env.PostureEnv` satisfies it, and so does any
small test env with the same shape of API). One env per call; the trainer vmaps.

- ``env.reset(key) -> state`` and ``env.step(state, action) -> state``, pure; ``state`` is any
  pytree whose leaves are arrays (a ``flax.struct`` dataclass in practice).
- ``state.obs`` (N,) actor observation, ``state.privileged_obs`` (M,) critic observation.
- ``state.reward`` (), ``state.done`` () (1 when the episode ended at this step: terminated or
  truncated), ``state.info.truncated`` () (1 when it ended by the time limit),
  ``state.metrics`` a flat ``{name: () array}`` dict (averaged over the rollout into the
  ``env/<name>`` metrics).
- ``action``: (13,) = 12 residuals + the switch channel (:mod:`jaxemg.rl.distributions`);
  the env clips the residuals itself. The trainer passes the sampled action with the residuals
  already clipped (identical after the env's clip).
- Optional ``env.observation_size``, ``env.privileged_observation_size``, ``env.action_size``;
  without them the sizes are read from ``jax.eval_shape(env.reset, key)``.

The env does not auto-reset: the rollout steps all envs, then replaces the state of every env
that is done by a fresh ``env.reset`` (keys from the trainer's rng), *after* recording the
pre-reset ``privileged_obs``. That final observation bootstraps the value of truncated episodes
in GAE (:mod:`jaxemg.rl.gae`); terminated ones bootstrap 0. The carried state of a reset env is
the reset state as a whole (its reward/done/metrics are the reset's); the transition's reward,
done, truncation and metrics are the pre-reset step's.

One PPO iteration (:func:`Trainer.update`):

1. rollout: ``unroll_length`` steps of ``num_envs`` envs with the current policy; the actor sees
   ``normalize(obs_stats, obs)``; stored: raw obs and privileged obs, the ``raw`` action sample
   and its log-prob (the behaviour policy), reward, done, truncation, the pre-reset privileged
   obs and the env metrics;
2. the running normalizers (actor and critic inputs) absorb the rollout's observations; from
   here on this iteration uses the updated statistics (the behaviour log-prob is kept as
   recorded, so the PPO ratio is the importance ratio against the policy that acted);
3. values V(s_t) and V(s_{t+1}) (pre-reset) from the current critic, then GAE;
4. ``update_epochs`` passes over the ``num_envs * unroll_length`` samples, each shuffled into
   ``num_minibatches`` minibatches; per minibatch one Adam step on
   ``policy_loss + vf_coef * value_loss - ent_coef * entropy`` (gradient clipped to
   ``max_grad_norm``), with the clipped surrogate
   ``-mean(min(r A, clip(r, 1 - eps, 1 + eps) A))``, ``r = exp(logp - logp_behaviour)``,
   advantages normalized per minibatch (``normalize_advantage``), and the value loss
   ``0.5 * mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))`` (the max is
   dropped with ``clip_value_loss=False``).

Data parallelism (:mod:`jaxemg.rl.sharding`): ``update(state, axis_name="data")`` is the program
of one shard inside ``shard_map`` (or ``vmap(..., axis_name=...)``): ``state.env_state`` and the
episode accumulators hold this shard's envs (the batch size is read from them), parameters,
optimizer state, normalizers and rng are replicated. The shard's rollout and minibatch keys are
the iteration's keys folded with ``lax.axis_index``; the normalizers absorb the global batch
(:func:`jaxemg.rl.normalizer.update`); each shard shuffles its own samples and minibatch ``j``
is slice ``j`` of every shard, so a minibatch holds the same number of samples of every shard;
per minibatch the advantages are normalized with the global minibatch mean/std and the gradient
is the ``pmean`` of the shards' gradients, i.e. the gradient of the loss over the global
minibatch; metrics are global. With ``axis_name=None`` (one device) it is the plain algorithm.

Metrics of one iteration (scalars): ``reward`` (mean step reward), ``episode_return`` /
``episode_length`` (mean over the episodes that finished during the rollout; NaN when none did),
``episodes`` (their count), ``policy_loss``, ``value_loss``, ``entropy``, ``total_loss``,
``approx_kl`` (mean of (r - 1) - log r), ``clip_fraction``, ``grad_norm`` (before clipping),
``switch_prob`` (mean P(crouch) in the rollout), ``action_std``, ``value_mean``,
``explained_variance``, ``learning_rate`` (at the iteration's first minibatch), ``env/<name>``
for every env metric, and ``nonfinite``: True when any loss, gradient norm, parameter or
normalizer statistic is not finite. Nothing raises inside jit; the caller stops on ``nonfinite``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Literal

import flax.struct
import jax
import jax.numpy as jnp
import optax

from jaxemg.config import require
from jaxemg.rl import distributions as D
from jaxemg.rl import normalizer as N
from jaxemg.rl.ppo_loss import make_sgd_step
from jaxemg.rl.ppo_update import make_update
from jaxemg.rl.rollout import Transition, make_rollout
from jaxemg.rl.networks import ACTIVATIONS, LOG_STD_MAX, LOG_STD_MIN, Actor, Critic
from jaxemg.rl.tree_util import strong


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (one batch = ``num_envs * unroll_length`` env steps per iteration)."""

    num_envs: int = 4096
    """Parallel environments (vmapped)."""
    unroll_length: int = 24
    """Env steps per environment in one rollout (one PPO iteration)."""
    num_minibatches: int = 4
    """Minibatches per epoch; must divide ``num_envs * unroll_length``."""
    update_epochs: int = 5
    """Passes over the rollout batch per iteration (reshuffled each pass)."""
    learning_rate: float = 3e-4
    """Adam step size (the initial one with ``lr_schedule="linear"``)."""
    lr_schedule: Literal["constant", "linear"] = "constant"
    """Learning-rate schedule: constant, or linear decay to 0 over ``num_iterations`` iterations (then 0)."""
    max_grad_norm: float = 1.0
    """Clip the global gradient norm (actor and critic together) to this value."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda (0: one-step TD advantage, 1: Monte Carlo)."""
    clip_eps: float = 0.2
    """PPO ratio clip epsilon (also the value clip range with ``clip_value_loss``)."""
    clip_value_loss: bool = True
    """Clip the value update around the rollout's values (PPO2 style)."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    ent_coef: float = 0.01
    """Weight of the entropy bonus (Gaussian + Bernoulli entropy)."""
    normalize_advantage: bool = True
    """Standardize advantages within each minibatch."""
    obs_clip: float = 5.0
    """Normalized observations (actor and critic) are clipped to [-obs_clip, obs_clip]."""
    actor_hidden: tuple[int, ...] = (256, 128, 64)
    """Actor MLP hidden layer sizes."""
    critic_hidden: tuple[int, ...] = (256, 128, 64)
    """Critic MLP hidden layer sizes."""
    activation: str = "elu"
    """Hidden activation of both networks: elu, swish/silu, tanh, relu."""
    init_log_std: float = -0.5
    """Initial log standard deviation of the 12 residual Gaussians (state-independent)."""
    num_iterations: int = 1000
    """PPO iterations of one ``train()`` call (also the horizon of the linear lr decay)."""

    @property
    def batch_size(self) -> int:
        """Env steps (samples) per iteration."""
        return self.num_envs * self.unroll_length

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    def validate(self) -> None:
        for name in ("num_envs", "unroll_length", "num_minibatches", "update_epochs", "num_iterations"):
            v = getattr(self, name)
            require(isinstance(v, int) and v >= 1, f"ppo.{name}={v!r} must be an integer >= 1")
        require(self.batch_size % self.num_minibatches == 0,
                f"ppo.num_minibatches={self.num_minibatches} must divide num_envs * unroll_length = "
                f"{self.num_envs} * {self.unroll_length} = {self.batch_size}")
        require(math.isfinite(self.learning_rate) and self.learning_rate > 0,
                f"ppo.learning_rate={self.learning_rate} must be > 0")
        require(self.lr_schedule in ("constant", "linear"),
                f"ppo.lr_schedule={self.lr_schedule!r} must be 'constant' or 'linear'")
        require(self.max_grad_norm > 0, f"ppo.max_grad_norm={self.max_grad_norm} must be > 0")
        require(0 < self.gamma <= 1, f"ppo.gamma={self.gamma} must be in (0, 1]")
        require(0 <= self.gae_lambda <= 1, f"ppo.gae_lambda={self.gae_lambda} must be in [0, 1]")
        require(self.clip_eps > 0, f"ppo.clip_eps={self.clip_eps} must be > 0")
        require(self.vf_coef >= 0, f"ppo.vf_coef={self.vf_coef} must be >= 0")
        require(self.ent_coef >= 0, f"ppo.ent_coef={self.ent_coef} must be >= 0")
        require(self.obs_clip > 0, f"ppo.obs_clip={self.obs_clip} must be > 0")
        for name in ("actor_hidden", "critic_hidden"):
            h = tuple(getattr(self, name))
            require(all(isinstance(x, int) and x >= 1 for x in h),
                    f"ppo.{name}={h!r}: every layer size must be an integer >= 1")
        require(self.activation in ACTIVATIONS,
                f"ppo.activation={self.activation!r} is not one of {sorted(ACTIVATIONS)}")
        require(LOG_STD_MIN <= self.init_log_std <= LOG_STD_MAX,
                f"ppo.init_log_std={self.init_log_std} must be in [{LOG_STD_MIN}, {LOG_STD_MAX}]")


@flax.struct.dataclass
class TrainState:
    """Everything one training run carries between iterations (a pytree; vmap it over seeds).

    ``opt_state`` is the optax state over ``{"actor": actor_params, "critic": critic_params}``.
    ``env_state`` is the batched (num_envs, ...) env state. ``episode_return`` /
    ``episode_length`` (num_envs,) accumulate the running episode of each env.
    ``env_steps`` = iteration * num_envs * unroll_length (int32: wraps past 2**31 steps; use
    ``iteration`` for longer runs).
    """

    actor_params: Any
    critic_params: Any
    opt_state: Any
    obs_stats: N.RunningStats
    priv_stats: N.RunningStats
    env_state: Any
    rng: jax.Array
    iteration: jax.Array
    env_steps: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pure functions of one PPO setup (see :func:`make_train`). None of them is jitted here.

    - ``init(rng) -> TrainState``
    - ``update(state) -> (state, metrics)``: one PPO iteration (module docstring)
    - ``run(state, num_iterations) -> (state, metrics stacked (num_iterations,))``
    - ``train(rng, num_iterations=None) -> (state, metrics stacked)`` = ``run(init(rng), n)``,
      ``n`` defaulting to ``config.num_iterations``; static ``num_iterations`` under jit
      (``jax.jit(trainer.train, static_argnums=1)``); vmap over seeds with
      ``jax.vmap(lambda k: trainer.train(k, n))(keys)``
    - ``rollout(state) -> (state, Transition)``: step 1 of an iteration alone, the very rollout
      ``update(state)`` would collect (for inspection and tests; parameters are not updated)
    - ``sgd_step((params, opt_state), minibatch, axis_name=None) -> ((params, opt_state), aux)``:
      one Adam step on one minibatch (dict of (M, ...) arrays: ``obs`` and ``priv`` normalized,
      ``raw``, ``logp``, ``adv``, ``ret``, ``value``); ``params = {"actor": ..., "critic": ...}``.
      With ``axis_name`` the minibatch is this shard's slice of the global one
    - ``policy_fn(state, deterministic=True) -> fn(obs, key=None) -> action`` (see there)
    """

    config: PPOConfig
    env: Any
    actor: Actor
    critic: Critic
    optimizer: optax.GradientTransformation
    schedule: Callable[[jax.Array], jax.Array]
    obs_size: int
    privileged_obs_size: int
    action_size: int
    init: Callable[[jax.Array], TrainState]
    update: Callable[[TrainState], tuple[TrainState, dict]]
    run: Callable[[TrainState, int], tuple[TrainState, dict]]
    train: Callable[..., tuple[TrainState, dict]]
    rollout: Callable[[TrainState], tuple[TrainState, Transition]]
    sgd_step: Callable[..., tuple[tuple[Any, Any], dict]]
    policy_fn: Callable[..., Callable]


def _env_sizes(env) -> tuple[int, int, int]:
    sizes = [getattr(env, n, None) for n in ("observation_size", "privileged_observation_size", "action_size")]
    if any(s is None for s in sizes):
        shapes = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        inferred = [shapes.obs.shape[-1], shapes.privileged_obs.shape[-1], D.ACTION_SIZE]
        sizes = [int(s) if s is not None else i for s, i in zip(sizes, inferred)]
    return int(sizes[0]), int(sizes[1]), int(sizes[2])


def make_train(env, cfg: PPOConfig = PPOConfig()) -> Trainer:
    """Builds the PPO functions for ``env`` (the interface in the module docstring) and ``cfg``."""
    cfg.validate()
    obs_size, priv_size, action_size = _env_sizes(env)
    if action_size != D.ACTION_SIZE:
        raise ValueError(f"env.action_size={action_size}, but the hybrid policy emits {D.ACTION_SIZE} channels")
    actor = Actor(hidden=tuple(cfg.actor_hidden), activation=cfg.activation, init_log_std=cfg.init_log_std)
    critic = Critic(hidden=tuple(cfg.critic_hidden), activation=cfg.activation)
    updates_per_iteration = cfg.update_epochs * cfg.num_minibatches
    if cfg.lr_schedule == "linear":
        schedule = optax.linear_schedule(cfg.learning_rate, 0.0, cfg.num_iterations * updates_per_iteration)
    else:
        schedule = optax.constant_schedule(cfg.learning_rate)
    optimizer = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(schedule, eps=1e-5))
    B, T = cfg.num_envs, cfg.unroll_length
    v_reset = jax.vmap(env.reset)
    v_step = jax.vmap(env.step)

    def norm_obs(stats, x):
        return N.normalize(stats, x, clip=cfg.obs_clip)

    # ------------------------------------------------------------------ init
    def init(rng: jax.Array) -> TrainState:
        rng, k_net, k_env = jax.random.split(rng, 3)
        # Same parameters as networks.init_networks(k_net, ...), without its inner jax.jit (which
        # would recompile on every eager call of init).
        k_actor, k_critic = jax.random.split(k_net)
        actor_params = actor.init(k_actor, jnp.zeros((1, obs_size), jnp.float32))
        critic_params = critic.init(k_critic, jnp.zeros((1, priv_size), jnp.float32))
        opt_state = optimizer.init({"actor": actor_params, "critic": critic_params})
        env_state = v_reset(jax.random.split(k_env, B))
        state = TrainState(
            actor_params=actor_params, critic_params=critic_params, opt_state=opt_state,
            obs_stats=N.init(obs_size), priv_stats=N.init(priv_size), env_state=env_state, rng=rng,
            iteration=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
            episode_return=jnp.zeros((B,), jnp.float32), episode_length=jnp.zeros((B,), jnp.float32))
        return strong(state)

    # ------------------------------------------------------------------ rollout, loss, update
    _rollout = make_rollout(v_reset, v_step, actor, norm_obs, T)
    loss_fn, sgd_step = make_sgd_step(actor, critic, optimizer, cfg)
    update = make_update(cfg, critic, _rollout, sgd_step, norm_obs, schedule)

    def rollout(state: TrainState) -> tuple[TrainState, Transition]:
        rng, k_roll, _ = jax.random.split(state.rng, 3)  # the same keys as update(state) uses (one device)
        new, traj = _rollout(state, k_roll)
        return new.replace(rng=rng), traj

    def run(state: TrainState, num_iterations: int) -> tuple[TrainState, dict]:
        return jax.lax.scan(lambda s, _: update(s), state, None, length=int(num_iterations))

    def train(rng: jax.Array, num_iterations: int | None = None) -> tuple[TrainState, dict]:
        return run(init(rng), cfg.num_iterations if num_iterations is None else num_iterations)

    def policy_fn(state: TrainState, deterministic: bool = True) -> Callable:
        """``fn(obs (..., N), key=None) -> action (..., 13)`` with the actor normalizer folded in.

        Deterministic: the distribution's mode (clipped locs, switch = +1 iff logit > 0).
        Stochastic: a sample (``key`` required), residuals clipped to [-1, 1] as the env does.
        """
        actor_params, stats = state.actor_params, state.obs_stats

        def fn(obs: jax.Array, key: jax.Array | None = None) -> jax.Array:
            dist = actor.apply(actor_params, norm_obs(stats, jnp.asarray(obs, jnp.float32)))
            if deterministic:
                return D.mode(dist)
            if key is None:
                raise ValueError("a stochastic policy needs a PRNG key: fn(obs, key)")
            return D.sample(dist, key)[0]

        return fn

    return Trainer(config=cfg, env=env, actor=actor, critic=critic, optimizer=optimizer, schedule=schedule,
                   obs_size=obs_size, privileged_obs_size=priv_size, action_size=action_size, init=init,
                   update=update, run=run, train=train, rollout=rollout, sgd_step=sgd_step, policy_fn=policy_fn)
