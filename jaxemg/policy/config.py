"""Typed configuration of the diffusion VLA policy (paper, "Semantic-3DGS-Conditioned VLA
Manipulation Policy"; ../shared/research/vla.md for where every default comes from).

Frozen dataclasses (hashable: the jitted functions take them as static arguments, one compile
per config and shapes). ``jaxemg.config.override`` / ``apply_overrides`` work on
:class:`PolicyConfig`, e.g. ``"injector.injected=all"`` or ``"injector.injected=(11, 12, 13)"``
for the paper's block-position ablations; a size is
``dataclasses.replace(cfg, expert=expert_preset("H"))``.
"""
from __future__ import annotations

import dataclasses

from jaxemg.config import ConfigError, require

DTYPES = ("float32", "bfloat16")
INJECTION_MODES = ("none", "last5", "all", "first5_after_early")
SPACINGS = ("leading", "trailing")
LAYER_NORMS = ("ordered", "native")

POINTVLA_EARLY_FRACTION = 11 / 32
"""PointVLA's skip-block analysis on the 32-block ScaleDP-H: skipping any of the first 11 blocks
breaks the policy (vla.md section 3). For another depth L the critical early blocks are taken as
``round(L * 11 / 32)`` unless :attr:`InjectorConfig.early_blocks` says otherwise."""


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """ScaleDP action expert (DiT blocks with AdaLN-Zero, non-causal self-attention over the chunk)."""

    width: int = 256
    """Token width d (ScaleDP ``n_emb``)."""
    depth: int = 8
    """Number of DiT blocks L."""
    heads: int = 4
    """Attention heads; width must be divisible by heads."""
    mlp_ratio: float = 4.0
    """MLP hidden width = mlp_ratio * width."""
    chunk: int = 15
    """Action chunk length T (tokens of the expert's sequence; paper: 15 steps at 30 Hz)."""
    action_dim: int = 7
    """Per-step action: 6 arm joint targets (rad) + gripper command."""
    time_freq_dim: int = 256
    """Sinusoidal timestep features fed to the timestep MLP (DiT / ScaleDP: 256, [cos, sin])."""
    layer_norm: str = "ordered"
    """LayerNorm statistics: "ordered" (fixed-order pairwise sums, rounding independent of XLA's
    fusion decisions, so stage 2 starts *bitwise* equal to stage 1) or "native" (XLA reduce;
    equal only to float32 rounding, ~1e-7; possibly faster on GPU)."""

    def validate(self) -> "ExpertConfig":
        for name in ("width", "depth", "heads", "chunk", "action_dim", "time_freq_dim"):
            require(getattr(self, name) >= 1, f"expert.{name} must be >= 1, got {getattr(self, name)}")
        require(self.width % self.heads == 0,
                f"expert.width {self.width} is not divisible by expert.heads {self.heads}")
        require(self.time_freq_dim % 2 == 0, f"expert.time_freq_dim must be even, got {self.time_freq_dim}")
        require(self.mlp_ratio > 0, f"expert.mlp_ratio must be > 0, got {self.mlp_ratio}")
        require(self.layer_norm in LAYER_NORMS,
                f"expert.layer_norm: {self.layer_norm!r} is not one of {list(LAYER_NORMS)}")
        return self


EXPERT_PRESETS: dict[str, ExpertConfig] = {
    # ScaleDP paper Table I (vla.md section 2): layers, hidden, heads.
    "Ti": ExpertConfig(width=256, depth=8, heads=4),
    "S": ExpertConfig(width=384, depth=12, heads=6),
    "B": ExpertConfig(width=768, depth=12, heads=12),
    "L": ExpertConfig(width=1024, depth=24, heads=16),
    "H": ExpertConfig(width=1280, depth=32, heads=16),
    # Tests only (6 blocks: "last5" is 1..5).
    "test": ExpertConfig(width=32, depth=6, heads=4, mlp_ratio=2.0, time_freq_dim=32),
}
"""ScaleDP sizes Ti/S/B/L/H (~10M / 33M / 131M / 458M / 952M parameters with a 1536-d
condition) and a tiny ``test`` size."""


def expert_preset(name: str) -> ExpertConfig:
    """The :data:`EXPERT_PRESETS` entry ``name`` (clear error for unknown names)."""
    try:
        return EXPERT_PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown expert size {name!r}; choose from {sorted(EXPERT_PRESETS)}") from None


POOLS = ("spatial_softmax", "mean")
"""Readouts of the policy's conv stacks (jaxemg.policy.obs_encoder.ConvStack)."""


@dataclasses.dataclass(frozen=True)
class ObsEncoderConfig:
    """Observation encoder standing in for the frozen VLM backbone (:mod:`jaxemg.policy.obs_encoder`)."""

    image_size: tuple[int, int] = (96, 128)
    """Wrist RGB (H, W) pixels; the grounding cues are rendered at the same size."""
    frames: int = 2
    """Recent wrist frames per observation (paper: two)."""
    proprio_dim: int = 7
    """Proprioception: 6 arm joint positions (rad) + gripper, min-max normalised."""
    instruction_dim: int = 512
    """Instruction embedding width (CLIP ViT-B/16 text embedding, computed offline)."""
    channels: tuple[int, ...] = (32, 64, 128)
    """Conv stages of the per-frame image encoder (3x3, stride 2, GELU each)."""
    pool: str = "spatial_softmax"
    """Readout of the conv stack: "spatial_softmax" (keypoint coordinates + mean features: keeps
    where things are) or "mean" (global average pool: loses it); jaxemg.policy.obs_encoder."""
    hidden: int = 256
    """Width of the proprio / instruction MLPs and of the fusion MLP."""
    cond_dim: int = 512
    """Output width C of the observation embedding fed to the expert (DexVLA: 1536)."""

    def validate(self) -> "ObsEncoderConfig":
        require(len(self.image_size) == 2 and min(self.image_size) >= 1,
                f"obs.image_size must be (H, W) >= 1, got {self.image_size}")
        for name in ("frames", "proprio_dim", "instruction_dim", "hidden", "cond_dim"):
            require(getattr(self, name) >= 1, f"obs.{name} must be >= 1, got {getattr(self, name)}")
        require(len(self.channels) >= 1 and min(self.channels) >= 1,
                f"obs.channels must be a non-empty tuple of positive ints, got {self.channels}")
        require(self.pool in POOLS, f"obs.pool: expected one of {POOLS}, got {self.pool!r}")
        return self


@dataclasses.dataclass(frozen=True)
class InjectorConfig:
    """Semantic injector z_sem = E_img(concat(I, H, O, P)) + E_pose(r); h_l += A_l(Proj(z_sem))."""

    injected: str | tuple[int, ...] = "last5"
    """Blocks that get an adapter: "none", "last5" (paper: {L-4..L}), "all",
    "first5_after_early" (the 5 blocks after the critical early ones, PointVLA-style), or an
    explicit tuple of 0-based block indices."""
    early_blocks: int | None = None
    """Critical early blocks skipped by "first5_after_early"; None = round(depth * 11 / 32)
    (PointVLA's 11 of 32)."""
    sem_dim: int = 128
    """Width of z_img, z_pose and z_sem (paper: 128)."""
    cue_channels: int = 8
    """Channels of concat(I_t, H_t, O_t, P_t): RGB 3 + heatmap 1 + occupancy 1 + PCA 3."""
    pose_dim: int = 4
    """r_t = [p^B_obj (3, m), h_t] (jaxemg.grounding.cues.target_pose_cue)."""
    channels: tuple[int, ...] = (32, 64, 128)
    """Conv stages of E_img (3x3, stride 2, GELU each)."""
    pool: str = "spatial_softmax"
    """Readout of E_img's conv stack ("spatial_softmax" or "mean", as ObsEncoderConfig.pool)."""
    pose_hidden: int = 64
    """Hidden width of the E_pose MLP."""
    adapter_hidden: int = 0
    """Hidden width of each adapter A_l (Dense-GELU-Dense, width -> hidden -> width);
    0 = width // 4."""

    def validate(self) -> "InjectorConfig":
        if isinstance(self.injected, str):
            require(self.injected in INJECTION_MODES,
                    f"injector.injected: {self.injected!r} is not one of {list(INJECTION_MODES)} "
                    "or a tuple of block indices")
        else:
            bad = [b for b in self.injected if not isinstance(b, int) or isinstance(b, bool) or b < 0]
            require(not bad, f"injector.injected: block indices must be ints >= 0, got {bad}")
            require(len(set(self.injected)) == len(self.injected),
                    f"injector.injected: repeated block indices in {self.injected}")
        require(self.early_blocks is None or self.early_blocks >= 0,
                f"injector.early_blocks must be >= 0 or None, got {self.early_blocks}")
        for name in ("sem_dim", "cue_channels", "pose_dim", "pose_hidden"):
            require(getattr(self, name) >= 1, f"injector.{name} must be >= 1, got {getattr(self, name)}")
        require(self.adapter_hidden >= 0, f"injector.adapter_hidden must be >= 0, got {self.adapter_hidden}")
        require(len(self.channels) >= 1 and min(self.channels) >= 1,
                f"injector.channels must be a non-empty tuple of positive ints, got {self.channels}")
        require(self.pool in POOLS, f"injector.pool: expected one of {POOLS}, got {self.pool!r}")
        return self

    def blocks(self, depth: int) -> tuple[int, ...]:
        """Sorted 0-based indices of the injected blocks of a ``depth``-block expert."""
        mode = self.injected
        if not isinstance(mode, str):
            bad = [b for b in mode if b >= depth]
            require(not bad, f"injector.injected: block indices {bad} out of range for depth {depth} "
                             f"(valid 0..{depth - 1})")
            return tuple(sorted(mode))
        if mode == "none":
            return ()
        if mode == "all":
            return tuple(range(depth))
        if mode == "last5":
            require(depth >= 5, f"injector.injected='last5' needs depth >= 5, got {depth}")
            return tuple(range(depth - 5, depth))
        early = self.early_blocks if self.early_blocks is not None else round(depth * POINTVLA_EARLY_FRACTION)
        require(early + 5 <= depth, f"injector.injected='first5_after_early' needs depth >= early_blocks + 5 "
                                    f"= {early + 5}, got depth {depth}")
        return tuple(range(early, early + 5))


@dataclasses.dataclass(frozen=True)
class DiffusionConfig:
    """DDPM training / DDIM sampling (DexVLA's diffusers DDIMScheduler settings)."""

    train_steps: int = 100
    """Diffusion timesteps N of training (t ~ U{0..N-1})."""
    sample_steps: int = 10
    """DDIM steps at inference (eta = 0)."""
    beta_schedule: str = "squaredcos_cap_v2"
    """Only "squaredcos_cap_v2" (Nichol & Dhariwal cosine, beta <= 0.999), float32."""
    prediction: str = "epsilon"
    """Only "epsilon": the expert predicts the added noise."""
    clip_sample: bool = True
    """Clip the predicted x_0 to [-clip_range, clip_range] in every DDIM step."""
    clip_range: float = 1.0
    """Clip bound of x_0 (actions are min-max normalised to [-1, 1])."""
    spacing: str = "leading"
    """DDIM timestep spacing: "leading" (diffusers' default, DexVLA: 90, 80, ..., 0 for 100/10)
    or "trailing" (99, 89, ..., 9)."""
    set_alpha_to_one: bool = True
    """The last DDIM step's alpha_bar_prev = 1 (else alpha_bar_0)."""

    def validate(self) -> "DiffusionConfig":
        require(self.train_steps >= 1, f"diffusion.train_steps must be >= 1, got {self.train_steps}")
        require(1 <= self.sample_steps <= self.train_steps,
                f"diffusion.sample_steps must be in [1, train_steps={self.train_steps}], got {self.sample_steps}")
        require(self.beta_schedule == "squaredcos_cap_v2",
                f"diffusion.beta_schedule: only 'squaredcos_cap_v2' is implemented, got {self.beta_schedule!r}")
        require(self.prediction == "epsilon",
                f"diffusion.prediction: only 'epsilon' is implemented, got {self.prediction!r}")
        require(self.spacing in SPACINGS, f"diffusion.spacing: {self.spacing!r} is not one of {list(SPACINGS)}")
        require(self.clip_range > 0, f"diffusion.clip_range must be > 0, got {self.clip_range}")
        return self


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The whole policy: observation encoder -> cond, semantic injector, expert, diffusion."""

    expert: ExpertConfig = ExpertConfig()
    """Action expert size (default ScaleDP-Ti; see :data:`EXPERT_PRESETS`)."""
    obs: ObsEncoderConfig = ObsEncoderConfig()
    """Observation encoder (VLM stand-in)."""
    injector: InjectorConfig = InjectorConfig()
    """Semantic injector and the injected blocks (used by stage 2 only)."""
    diffusion: DiffusionConfig = DiffusionConfig()
    """Noise schedule and sampler."""
    dtype: str = "float32"
    """Compute dtype of every module ("float32" or "bfloat16"); parameters stay float32 unless
    the caller casts them (bench/vla_latency.py does for its bf16 rows)."""

    def validate(self) -> "PolicyConfig":
        require(self.dtype in DTYPES, f"dtype: {self.dtype!r} is not one of {list(DTYPES)}")
        self.injector.blocks(self.expert.depth)   # raises for blocks the expert does not have
        return self

    @property
    def injected_blocks(self) -> tuple[int, ...]:
        return self.injector.blocks(self.expert.depth)


def tiny_config(**injector) -> PolicyConfig:
    """A tiny config for tests: ``test`` expert (6 blocks), 16x16 images, small encoders, and
    ``early_blocks=0`` so that "last5" (1..5), "first5_after_early" (0..4) and "all" (0..5)
    select different blocks (the default rule, round(6 * 11 / 32) = 2, would need 7 blocks)."""
    inj = {"sem_dim": 16, "channels": (8,), "pose_hidden": 16, "early_blocks": 0, **injector}
    return PolicyConfig(
        expert=EXPERT_PRESETS["test"],
        obs=ObsEncoderConfig(image_size=(16, 16), channels=(8,), hidden=32, cond_dim=32, instruction_dim=16),
        injector=InjectorConfig(**inj),
    ).validate()
