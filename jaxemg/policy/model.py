"""The whole VLA policy: observation encoder -> cond, semantic injector, ScaleDP expert, DDIM.

Two stages (paper; vla.md section 0):

* stage 1 (:func:`init_stage1`): observation encoder (VLM stand-in) + expert, no injector;
  trained on demonstrations (all parameters) to play the "pretrained" policy.
* stage 2 (:func:`init_stage2`): the same modules plus the semantic encoder (E_img, E_pose),
  ``Proj`` (zero-initialised) and one adapter per injected block; every stage-1 parameter is
  copied unchanged, so the stage-2 policy's outputs equal the stage-1 policy's exactly until
  Proj moves. :func:`stage2_optimizer` freezes everything but the semantic encoder, Proj, the
  adapters and the action head (the expert's ``final_layer``) through ``optax.multi_transform``.

Parameter tree (the ``params`` collection): ``obs_encoder/...``, ``expert/{x_embed, pos_embed,
t_embed, cond_embed, blocks_<l>, final_layer}``, and in stage 2 ``semantic_encoder/...``,
``expert/sem_proj``, ``expert/adapters_<l>`` (l = index of the block it follows).

Everything the caller holds is raw (proprio in rad, actions in rad / gripper units, r_t in
metres); the policy normalises with :class:`PolicyStats` (min-max, stored in the checkpoint).
:func:`sample_actions` is the jitted chunk inference: observation encoding + injector +
``cfg.diffusion.sample_steps`` DDIM steps in one ``lax.scan`` -> (B, 15, 7) raw actions.

Precision: the networks keep JAX's default matmul precision on purpose (dit.py says why).
"""
from __future__ import annotations

import dataclasses
import fnmatch
import functools
from typing import Any

import flax.core
import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxemg.grounding.cues import Cues
from jaxemg.policy import diffusion as D
from jaxemg.policy import normalizer as N
from jaxemg.policy.config import ExpertConfig, InjectorConfig, ObsEncoderConfig, PolicyConfig
from jaxemg.policy.dit import ActionExpert, DiTBlock
from jaxemg.policy.injector import Adapter, SemanticEncoder
from jaxemg.policy.obs_encoder import ObsEncoder


@flax.struct.dataclass
class Observation:
    """``images`` (B, F, H, W, 3) in [0, 1], oldest frame first; ``proprio`` (B, P) raw (rad);
    ``instruction`` (B, E) offline text embedding (jaxemg.policy.obs_encoder)."""

    images: jax.Array
    proprio: jax.Array
    instruction: jax.Array


@flax.struct.dataclass
class PolicyStats:
    """Min-max statistics of the actions (A,), the proprioception (P,) and the semantic pose
    cue r_t (pose_dim,).

    ``pose`` is None where r_t goes into E_pose raw (metres): stage-1 runs (no token) and the
    stage-2 runs saved before the pose normaliser existed. Stage 2 fits it on its own demos'
    r_t (``PolicyTrainConfig.normalize_pose``), so E_pose sees [-1, 1] inputs like the
    proprioception MLP does instead of a ~0.5 m offset with few-cm variations on top.
    """

    action: N.MinMaxStats
    proprio: N.MinMaxStats
    pose: Any = None


def identity_stats(cfg: PolicyConfig, pose: bool = False) -> PolicyStats:
    """Identity statistics; ``pose=True`` adds identity r_t statistics (else ``pose`` is None)."""
    return PolicyStats(action=N.identity(cfg.expert.action_dim), proprio=N.identity(cfg.obs.proprio_dim),
                       pose=N.identity(cfg.injector.pose_dim) if pose else None)


class Policy(nn.Module):
    """``semantic=False``: the stage-1 policy; ``True``: stage 2 with the injector of
    ``cfg.injector`` (no extra modules when it injects no block)."""

    cfg: PolicyConfig
    semantic: bool = False

    def setup(self):
        cfg = self.cfg
        blocks = self.blocks
        self.obs_encoder = ObsEncoder(cfg.obs, cfg.dtype)
        self.semantic_encoder = SemanticEncoder(cfg.injector, cfg.dtype) if blocks else None
        self.expert = ActionExpert(cfg.expert, blocks, cfg.injector.adapter_hidden, cfg.dtype)

    @property
    def blocks(self) -> tuple[int, ...]:
        return self.cfg.injected_blocks if self.semantic else ()

    def encode(self, obs: Observation, cues=None):
        """(cond (B, C), z_sem (B, S) or None) from a normalised observation and batched cues."""
        cond = self.obs_encoder(obs.images, obs.proprio, obs.instruction)
        if self.semantic_encoder is None:
            return cond, None
        if cues is None:
            raise ValueError(f"stage-2 policy injecting blocks {self.blocks} needs the grounding cues")
        return cond, self.semantic_encoder(obs.images[:, -1], cues)

    def denoise(self, x: jax.Array, t: jax.Array, cond: jax.Array, sem=None) -> jax.Array:
        """eps (B, T, A) float32 for noisy normalised actions x (B, T, A) at timesteps t (B,)."""
        return self.expert(x, t, cond, sem)

    def modulations(self, t: jax.Array, cond: jax.Array):
        """Every block's AdaLN vectors for timesteps t (N,) and conditions cond (N, C)."""
        return self.expert.modulations(self.expert.condition(t, cond))

    def injections(self, sem):
        return self.expert.injections(sem)

    def trunk(self, x: jax.Array, mods, inj) -> jax.Array:
        return self.expert.trunk(x, mods, inj)

    def __call__(self, x: jax.Array, t: jax.Array, obs: Observation, cues=None) -> jax.Array:
        cond, sem = self.encode(obs, cues)
        return self.denoise(x, t, cond, sem)


def dummy_inputs(cfg: PolicyConfig, batch: int = 1):
    """Zero (x, t, obs, cues) of the right shapes (for init and eval_shape)."""
    h, w = cfg.obs.image_size
    x = jnp.zeros((batch, cfg.expert.chunk, cfg.expert.action_dim), jnp.float32)
    t = jnp.zeros((batch,), jnp.int32)
    obs = Observation(images=jnp.zeros((batch, cfg.obs.frames, h, w, 3), jnp.float32),
                      proprio=jnp.zeros((batch, cfg.obs.proprio_dim), jnp.float32),
                      instruction=jnp.zeros((batch, cfg.obs.instruction_dim), jnp.float32))
    cues = Cues(heatmap=jnp.zeros((batch, h, w)), occupancy=jnp.zeros((batch, h, w)),
                pca=jnp.zeros((batch, h, w, 3)), alpha=jnp.zeros((batch, h, w)),
                pose=jnp.zeros((batch, cfg.injector.pose_dim)))
    return x, t, obs, cues


def flat_draw(draw, key: jax.Array, shape: tuple[int, ...], **kw) -> jax.Array:
    """``draw(key, shape, **kw)`` made as one rank-1 draw of prod(shape) values, reshaped: the
    same values (threefry's bits depend only on the flat index of an element, with or without
    ``jax_threefry_partitionable``, and uniform / normal map bits elementwise), but XLA compiles
    a rank-1 draw several times faster than a rank-4 / rank-5 one on CPU (as
    :func:`jaxemg.policy.layers.flat2d` for the initialisers)."""
    return draw(key, (int(np.prod(shape)),), **kw).reshape(shape)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _random_inputs(cfg: PolicyConfig, batch: int, key: jax.Array) -> tuple[Observation, Cues]:
    k = jax.random.split(key, 8)
    h, w = cfg.obs.image_size
    u = functools.partial(flat_draw, jax.random.uniform)
    n = functools.partial(flat_draw, jax.random.normal)
    obs = Observation(images=u(k[0], (batch, cfg.obs.frames, h, w, 3)),
                      proprio=u(k[1], (batch, cfg.obs.proprio_dim), minval=-1.0, maxval=1.0),
                      instruction=n(k[2], (batch, cfg.obs.instruction_dim)))
    cues = Cues(heatmap=u(k[3], (batch, h, w)), occupancy=u(k[4], (batch, h, w)),
                pca=u(k[5], (batch, h, w, 3)), alpha=jnp.ones((batch, h, w)),
                pose=n(k[6], (batch, cfg.injector.pose_dim)))
    return obs, cues


def random_inputs(cfg: PolicyConfig, batch: int, key: jax.Array) -> tuple[Observation, Cues]:
    """Random (obs, cues) of the right shapes (tests, benchmarks): images, cue maps in [0, 1),
    proprio in [-1, 1), instruction and r_t standard normal, cue alpha 1. Field i is drawn with
    ``jax.random.split(key, 8)[i]`` (the values of ``jax.random.uniform / normal`` of the
    field's shape with that key), all in one compiled program per (cfg, batch)."""
    return _random_inputs(cfg, int(batch), key)


# Initialisation is per module: one compiled init per distinct module (the observation
# encoder, the expert without blocks, one DiT block reused with a key per block, the semantic
# encoder, one adapter reused per injected block), assembled into the model's tree and checked
# leaf by leaf against the model's own parameter structure (jax.eval_shape of Policy.init).
# Each module's values come from its own initialisers; initialising the whole model in one
# program gives the same distributions but compiles a random-number kernel per parameter
# (~8 s for the 8-block test model on 2 CPU cores, 2-3x what this costs).


@functools.partial(jax.jit, static_argnums=(0, 1))
def _init_obs_encoder(cfg: ObsEncoderConfig, dtype: str, key: jax.Array):
    h, w = cfg.image_size
    return ObsEncoder(cfg, dtype).init(key, jnp.zeros((1, cfg.frames, h, w, 3)), jnp.zeros((1, cfg.proprio_dim)),
                                       jnp.zeros((1, cfg.instruction_dim)))["params"]


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _init_expert_shell(cfg: ExpertConfig, cond_dim: int, dtype: str, key: jax.Array):
    """The expert's parameters other than its blocks (embeddings, final layer)."""
    shell = ActionExpert(dataclasses.replace(cfg, depth=0), (), 0, dtype)
    x = jnp.zeros((1, cfg.chunk, cfg.action_dim))
    return shell.init(key, x, jnp.zeros((1,), jnp.int32), jnp.zeros((1, cond_dim)))["params"]


@functools.partial(jax.jit, static_argnums=(0, 1))
def _init_block(cfg: ExpertConfig, dtype: str, key: jax.Array):
    block = DiTBlock(cfg.width, cfg.heads, cfg.mlp_ratio, dtype)
    x, c = jnp.zeros((1, cfg.chunk, cfg.width)), jnp.zeros((1, cfg.width))
    return block.init(key, x, c, method=lambda m, x, c: m(x, m.modulation(c)))["params"]


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _init_semantic(cfg: InjectorConfig, image_size: tuple[int, int], dtype: str, key: jax.Array):
    h, w = image_size
    cues = Cues(heatmap=jnp.zeros((1, h, w)), occupancy=jnp.zeros((1, h, w)), pca=jnp.zeros((1, h, w, 3)),
                alpha=jnp.zeros((1, h, w)), pose=jnp.zeros((1, cfg.pose_dim)))
    return SemanticEncoder(cfg, dtype).init(key, jnp.zeros((1, h, w, 3)), cues)["params"]


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _init_adapter(width: int, hidden: int, dtype: str, key: jax.Array):
    return Adapter(width, hidden, dtype).init(key, jnp.zeros((1, width), jnp.float32))["params"]


def _trace_param_shapes(cfg: PolicyConfig, semantic: bool) -> dict:
    x, t, obs, cues = dummy_inputs(cfg)
    return jax.eval_shape(lambda k: Policy(cfg, semantic).init(k, x, t, obs, cues)["params"], jax.random.PRNGKey(0))


_param_shapes = functools.lru_cache(maxsize=32)(_trace_param_shapes)


def param_shapes(cfg: PolicyConfig, semantic: bool) -> dict:
    """The model's parameter structure (ShapeDtypeStructs), without computing anything.

    Memoized per (cfg, semantic) (tracing the model's init costs ~0.5 s on CPU, and every
    :func:`init_stage1` / :func:`init_stage2` and checkpoint restore needs it); each call returns
    new containers (the same immutable leaves), so a caller may modify its tree."""
    try:
        shapes = _param_shapes(cfg, bool(semantic))
    except TypeError:          # an unhashable config (a list where a tuple belongs): not memoized
        shapes = _trace_param_shapes(cfg, bool(semantic))
    return jax.tree_util.tree_map(lambda s: s, shapes)


def init_stage1(cfg: PolicyConfig, key: jax.Array) -> dict:
    """Stage-1 parameters (the ``params`` collection) from ``key`` (deterministic)."""
    cfg.validate()
    k_obs, k_exp, k_blk = jax.random.split(key, 3)
    expert = dict(_init_expert_shell(cfg.expert, cfg.obs.cond_dim, cfg.dtype, k_exp))
    for l in range(cfg.expert.depth):
        expert[f"blocks_{l}"] = _init_block(cfg.expert, cfg.dtype, jax.random.fold_in(k_blk, l))
    params = {"obs_encoder": _init_obs_encoder(cfg.obs, cfg.dtype, k_obs), "expert": expert}
    _check_like(params, param_shapes(cfg, False), "stage-1")
    return params


def init_stage2(cfg: PolicyConfig, key: jax.Array, stage1_params: dict) -> dict:
    """Stage-2 parameters: every stage-1 parameter copied unchanged, plus the injector's: the
    semantic encoder's and each adapter's own initialisers (keys from ``key``), Proj zero."""
    cfg.validate()
    like = param_shapes(cfg, True)
    params = flax.core.unfreeze(stage1_params)       # new containers, the same leaves
    blocks = cfg.injected_blocks
    if blocks:
        k_sem, k_ad = jax.random.split(key)
        inj = dataclasses.replace(cfg.injector, injected="none", early_blocks=None)   # one compile for all modes
        params["semantic_encoder"] = _init_semantic(inj, cfg.obs.image_size, cfg.dtype, k_sem)
        params["expert"]["sem_proj"] = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                                              like["expert"]["sem_proj"])
        width = cfg.expert.width
        hidden = cfg.injector.adapter_hidden or max(1, width // 4)
        for l in blocks:
            params["expert"][f"adapters_{l}"] = _init_adapter(width, hidden, cfg.dtype, jax.random.fold_in(k_ad, l))
    _check_like(params, like, "stage-2")
    return params


def _path(path) -> str:
    return "/".join(str(getattr(k, "key", getattr(k, "name", k))) for k in path)


def _check_like(params: dict, like: dict, what: str) -> None:
    """ValueError unless ``params`` has exactly ``like``'s leaves (paths, shapes, dtypes)."""
    got = {_path(p): v for p, v in jax.tree_util.tree_flatten_with_path(params)[0]}
    want = {_path(p): v for p, v in jax.tree_util.tree_flatten_with_path(like)[0]}
    extra, missing = sorted(set(got) - set(want)), sorted(set(want) - set(got))
    if extra or missing:
        raise ValueError(f"{what} parameters do not match the {what} model: unexpected {extra[:3]}, "
                         f"missing {missing[:3]} (stage-1 parameters of a different config?)")
    for k, v in want.items():
        if jnp.shape(got[k]) != v.shape or jnp.result_type(got[k]) != v.dtype:
            raise ValueError(f"parameter {k!r} has shape {jnp.shape(got[k])} {jnp.result_type(got[k])}, "
                             f"the {what} model expects {v.shape} {v.dtype} (stage-1 parameters of a "
                             "different config?)")


STAGE2_TRAINABLE = ("semantic_encoder/*", "expert/sem_proj/*", "expert/adapters_*", "expert/final_layer/*")
"""Path patterns (fnmatch, "/"-joined) of the parameters stage 2 trains: semantic encoder, Proj,
adapters and the action head; everything else (observation encoder, expert blocks,
embeddings) is frozen."""


def stage2_labels(params: dict, trainable: tuple[str, ...] = STAGE2_TRAINABLE) -> dict:
    """Pytree like ``params`` of "train" / "freeze" labels."""
    def label(path, _):
        k = _path(path)
        return "train" if any(fnmatch.fnmatchcase(k, pat) for pat in trainable) else "freeze"
    return jax.tree_util.tree_map_with_path(label, params)


def stage2_optimizer(tx: optax.GradientTransformation, params: dict,
                     trainable: tuple[str, ...] = STAGE2_TRAINABLE) -> optax.GradientTransformation:
    """``tx`` on the trainable leaves, ``optax.set_to_zero`` on the frozen ones (their updates
    are exactly 0, so they stay bitwise unchanged and keep no optimizer state)."""
    return optax.multi_transform({"train": tx, "freeze": optax.set_to_zero()},
                                 stage2_labels(params, trainable))


def normalize_observation(stats: PolicyStats, obs: Observation) -> Observation:
    return obs.replace(proprio=N.normalize(stats.proprio, obs.proprio))


def normalize_cues(stats: PolicyStats, cues):
    """``cues`` with r_t min-max normalised by ``stats.pose``; unchanged where either is None."""
    if cues is None or stats.pose is None:
        return cues
    return cues.replace(pose=N.normalize(stats.pose, cues.pose))


def canonical(cfg: PolicyConfig, semantic: bool) -> tuple[PolicyConfig, bool]:
    """(cfg, semantic) with the injector settings dropped where no block is injected: a stage-2
    policy injecting nothing *is* the stage-1 network, so both share one compiled program."""
    if semantic and cfg.injected_blocks:
        return cfg, True
    return dataclasses.replace(cfg, injector=InjectorConfig(injected="none")), False


@functools.partial(jax.jit, static_argnums=(0, 1))
def _predict_eps(cfg, semantic, params, x, t, obs, cues):
    return Policy(cfg, semantic).apply({"params": params}, x, t, obs, cues)


def predict_eps(cfg: PolicyConfig, semantic: bool, params: dict, x: jax.Array, t: jax.Array,
                obs: Observation, cues=None) -> jax.Array:
    """eps (B, T, A) for normalised noisy actions and a *normalised* observation (jitted)."""
    cfg, semantic = canonical(cfg, semantic)
    return _predict_eps(cfg, semantic, params, x, t, obs, cues if semantic else None)


def _sample(cfg: PolicyConfig, semantic: bool, params: dict, stats: PolicyStats, obs: Observation,
            cues, key: jax.Array) -> jax.Array:
    model = Policy(cfg, semantic)
    variables = {"params": params}
    obs = normalize_observation(stats, obs)
    cond, sem = model.apply(variables, obs, normalize_cues(stats, cues), method=Policy.encode)
    b = obs.images.shape[0]
    # Hoisted out of the DDIM loop: the conditioning c depends only on (t, obs), so every
    # block's AdaLN vectors for all S sampling timesteps come from one (S B, d) matmul per block
    # (the modulation weights, a third of each block's, are read once per chunk, not S times),
    # and the adapters' outputs A_l(Proj(z_sem)) are computed once.
    ts = jnp.asarray(D.make_schedule(cfg.diffusion).timesteps)
    s = ts.shape[0]
    mods = model.apply(variables, jnp.repeat(ts, b), jnp.tile(cond, (s, 1)), method=Policy.modulations)
    mods = tuple(m.reshape(s, b, m.shape[-1]) for m in mods)
    inj = model.apply(variables, sem, method=Policy.injections)

    def eps_fn(x, t, mods_t, inj):
        return model.apply(variables, x, mods_t, inj, method=Policy.trunk)

    z = D.sample(eps_fn, key, (b, cfg.expert.chunk, cfg.expert.action_dim), cfg.diffusion, inj, per_step=mods)
    return N.denormalize(stats.action, z)


_sample_jit = jax.jit(_sample, static_argnums=(0, 1))


def sample_actions(cfg: PolicyConfig, semantic: bool, params: dict, stats: PolicyStats, obs: Observation,
                   cues, key: jax.Array) -> jax.Array:
    """(B, T, A) raw action chunk from a raw observation: observation encoding + injector + DDIM,
    one jitted program per (canonical) config; ``cues`` may be None for stage 1. Same key, same
    chunk."""
    cfg, semantic = canonical(cfg, semantic)
    return _sample_jit(cfg, semantic, params, stats, obs, cues if semantic else None, key)


def count_params(params) -> int:
    return int(sum(np.size(x) for x in jax.tree_util.tree_leaves(params)))
