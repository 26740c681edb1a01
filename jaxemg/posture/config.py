"""Typed configuration of the posture environment (PostureEnv).

Every field is documented on the line below it; ``python train.py --help-config``
prints them. Units: metres, radians, seconds, kilograms unless a field says otherwise.
Ranges are (low, high) pairs sampled uniformly per env at every reset.
"""
from __future__ import annotations

import dataclasses
from typing import Literal

from jaxemg.config import check_range, require


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Simulation and servo settings."""

    ctrl_dt: float = 0.02
    """Control period, s (50 Hz). Must be a whole multiple of ``timestep``."""
    timestep: float = 0.004
    """Physics step, s (5 substeps per control step at the defaults)."""
    solver_iterations: int = 1
    """Constraint solver iterations (MJX cost grows linearly)."""
    ls_iterations: int = 5
    """Newton line-search iterations."""
    leg_kp: float = 40.0
    """Leg servo stiffness, Nm/rad."""
    leg_kd: float = 1.0
    """Leg servo damping, Nm s/rad."""
    backend: Literal["mjx", "mujoco"] = "mjx"
    """Physics engine: "mjx" (MuJoCo-MJX, JAX; the GPU engine) or "mujoco" (C MuJoCo behind
    jax.pure_callback; about 5x faster than MJX on small CPUs, host-bound on GPUs)."""

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.timestep))

    def validate(self) -> None:
        require(self.timestep > 0 and self.ctrl_dt > 0, "physics: timestep and ctrl_dt must be > 0")
        ratio = self.ctrl_dt / self.timestep
        require(abs(ratio - round(ratio)) < 1e-6, f"physics.ctrl_dt={self.ctrl_dt} is not a multiple of timestep={self.timestep}")
        require(self.solver_iterations >= 1 and self.ls_iterations >= 1, "physics: solver iterations must be >= 1")
        require(self.leg_kp > 0 and self.leg_kd >= 0, "physics: leg_kp must be > 0 and leg_kd >= 0")


@dataclasses.dataclass(frozen=True)
class ActionConfig:
    """How the 13 action channels become servo targets."""

    residual_scale: float = 0.3
    """Leg joint residual per unit action, rad: target = nominal(mode) + scale * a[:12] (a clipped to [-1, 1])."""
    switch_threshold: float = 0.0
    """Channel 12 > threshold selects crouch, otherwise stand (a PPO Bernoulli sample is passed as +-1)."""
    mode_transition_time: float = 0.6
    """Seconds to blend the nominal pose from one mode to the other after a switch."""

    def validate(self) -> None:
        require(self.residual_scale > 0, "action.residual_scale must be > 0")
        require(self.mode_transition_time > 0, "action.mode_transition_time must be > 0")


@dataclasses.dataclass(frozen=True)
class TargetConfig:
    """Where the target object appears (footprint frame of the initial base pose)."""

    platform_levels: tuple[float, ...] = (0.0, 0.30, 0.60, 0.75)
    """Platform heights of the paper's height-shift settings (0 -> 30, 60, 75 cm), m."""
    level_prob: float = 0.7
    """Probability that a platform height is one of ``platform_levels`` (else uniform in ``height_range``)."""
    height_range: tuple[float, float] = (0.0, 0.85)
    """Uniform platform-height range for the remaining episodes, m."""
    boundary_prob: float = 0.3
    """Probability that a platform height is instead drawn uniformly within ``boundary_band`` of
    ``crouch_below`` (targets near the rule's stand/crouch boundary, reached from both modes)."""
    boundary_band: tuple[float, float] = (-0.15, 0.10)
    """Platform-height offsets from ``crouch_below`` for boundary samples, m (the object then sits
    ``object_height`` above the platform)."""
    object_height: tuple[float, float] = (0.03, 0.10)
    """Object centre above the platform top, m."""
    ahead: tuple[float, float] = (0.30, 0.40)
    """Posture task: object x ahead of the base (footprint frame), m (the stance offset d_x is 0.35)."""
    lateral: tuple[float, float] = (0.15, 0.25)
    """Posture task: |object y| (side random), m (the stance offset d_y is 0.20)."""
    stance_distance: tuple[float, float] = (0.4, 1.3)
    """Stance task: object distance from the initial base, m (the stance is then up to ~1 m away)."""
    stance_bearing: tuple[float, float] = (-1.2, 1.2)
    """Stance task: object bearing from the initial heading, rad."""
    shift_prob: float = 0.9
    """Probability that the target moves to a new platform height during the episode."""
    shift_time: tuple[float, float] = (1.5, 4.0)
    """When the height shift happens, s after reset."""

    def validate(self) -> None:
        require(0 <= self.level_prob <= 1 and 0 <= self.shift_prob <= 1 and 0 <= self.boundary_prob <= 1,
                "target: probabilities must be in [0, 1]")
        require(len(self.platform_levels) >= 1, "target.platform_levels must not be empty")
        for name in ("height_range", "boundary_band", "object_height", "ahead", "lateral", "stance_distance", "stance_bearing", "shift_time"):
            check_range(f"target.{name}", getattr(self, name))


@dataclasses.dataclass(frozen=True)
class ArmMotionConfig:
    """Scripted arm motion that moves the payload while the base must hold still."""

    enabled: bool = True
    """Move the arm during episodes (False keeps it at the stow pose)."""
    move_time: tuple[float, float] = (0.8, 2.0)
    """Duration of one arm move (smoothstep between joint configurations), s."""
    amplitude: tuple[float, float, float, float, float, float] = (1.2, 0.8, 0.9, 1.0, 0.8, 1.0)
    """Per-joint half-range of random arm goals around the ready pose, rad."""

    def validate(self) -> None:
        check_range("arm_motion.move_time", self.move_time, lo=1e-3)


@dataclasses.dataclass(frozen=True)
class RewardScales:
    """Weight of each reward term (reward = dt * sum(weight * term)); 0 disables a term."""

    reach: float = 3.0
    """Arm reachability of the target from the current base pose: clip(0.5 + margin / (2 reach_softness), 0, 1)."""
    mode_height: float = 1.5
    """exp(-(z_base - h_mode)^2 / height_sigma^2): base at the active mode's height."""
    mode_rule: float = 8.0
    """1 when the active mode equals the paper's rule h* (crouch if z_obj < 0.30 m). Heavier than the
    transition costs of a switch (mode_height lags while the base moves) over the critic's horizon."""
    stance: float = 0.0
    """exp(-|p_xy - p*_xy|^2 / stance_sigma^2) * exp(-dpsi^2 / yaw_sigma^2): the wide stance kernel
    (0 here; the stance task's config, posture/task_configs.py, sets 2.0)."""
    stance_fine: float = 0.0
    """exp(-|p_xy - p*_xy|^2 / stance_fine_sigma^2) * exp(-dpsi^2 / yaw_fine_sigma^2): the narrow
    stance kernel (0 here; the stance task: 2.0)."""
    settle: float = 0.0
    """stance_fine's kernel x exp(-|v|^2 / settle_sigma^2): standing still at the stance (0 here;
    the stance task: 3.0)."""
    drift: float = -2.0
    """|p_xy - p_xy(start)|^2 (posture task: the base stays in place)."""
    upright: float = -5.0
    """|projected gravity_xy|^2."""
    lin_vel: float = -1.0
    """|base linear velocity|^2 (world frame)."""
    ang_vel: float = -0.05
    """|base angular velocity_xy|^2 (base frame)."""
    torque: float = -2e-4
    """sum tau^2 over the 12 leg actuators."""
    energy: float = -1e-3
    """sum |tau * qdot| over the leg joints."""
    residual: float = 0.0
    """|a_t[:12]|^2: residuals away from the nominal pose of the active mode."""
    action_rate: float = -0.01
    """|a_t - a_{t-1}|^2 over the 12 residual channels."""
    joint_limit: float = -2.0
    """sum of leg-joint excursions beyond the soft limits, rad."""
    foot_slip: float = -0.1
    """sum over feet in contact of |foot velocity_xy|^2."""
    switch_margin: float = 0.0
    """clip(+-switch logit / switch_margin, -1, 1) on the rule's side for targets farther than
    switch_margin_band from the threshold: a switch decision with margin from the first step."""
    switch: float = -0.2
    """1 on a control step where the mode switches (discourages chattering)."""
    termination: float = -100.0
    """1 on the step the robot falls (not on time-outs)."""
    alive: float = 0.5
    """1 every step (keeps the return positive while learning)."""


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Reward terms and their shape parameters (terms: :mod:`jaxemg.posture.rewards`)."""

    scales: RewardScales = RewardScales()
    """Weights of the terms."""
    height_sigma: float = 0.04
    """Width of the mode-height kernel, m."""
    switch_margin: float = 2.0
    """Switch-action margin (logit units, around ``action.switch_threshold``) at which the
    ``switch_margin`` term saturates."""
    switch_margin_band: float = 0.03
    """Targets within this height of the rule's threshold (``crouch_below``) get no switch_margin
    term, m."""
    reach_softness: float = 0.03
    """Half-width of the reach ramp, m (reward saturates at this margin inside the shell); also the
    sigmoid softness of the logged ``reach_score``."""
    stance_sigma: float = 0.25
    """Width of the stance position kernel, m."""
    yaw_sigma: float = 0.4
    """Width of the stance heading kernel, rad."""
    stance_fine_sigma: float = 0.05
    """Width of the narrow stance position kernel (``scales.stance_fine``), m."""
    yaw_fine_sigma: float = 0.1
    """Width of the narrow stance heading kernel, rad."""
    settle_sigma: float = 0.1
    """Width of the settle term's speed kernel, m/s (success needs < 0.15 m/s)."""
    soft_limit_factor: float = 0.95
    """Soft joint limits as a fraction of the joint range around its centre."""
    contact_height: float = 0.01
    """A foot is in contact when its sphere bottom is below this height, m."""


@dataclasses.dataclass(frozen=True)
class TerminationConfig:
    """When an episode ends early (a fall)."""

    max_tilt: float = 0.8
    """Fall when the base tilts more than this from upright, rad."""
    min_base_height: float = 0.10
    """Fall when the base origin drops below this height, m."""


@dataclasses.dataclass(frozen=True)
class SuccessConfig:
    """Per-step success conditions logged as the training metric ``env/success`` (evaluate.py
    applies its own protocol, jaxemg/posture/evaluation.py, with the same tolerances)."""

    height_tol: float = 0.02
    """Base height within this of the active mode's height, m."""
    speed_tol: float = 0.15
    """Base linear speed below this, m/s."""
    stance_pos_tol: float = 0.10
    """Stance task: base within this of (x*, y*), m."""
    stance_yaw_tol: float = 0.2
    """Stance task: heading within this of psi*, rad."""


@dataclasses.dataclass(frozen=True)
class ObsNoiseConfig:
    """Uniform observation noise half-widths (actor observation only; 0 = clean)."""

    gravity: float = 0.05
    """Projected gravity, unitless."""
    gyro: float = 0.2
    """Base angular velocity, rad/s."""
    joint_pos: float = 0.02
    """Leg and arm joint positions, rad."""
    joint_vel: float = 1.0
    """Leg joint velocities, rad/s."""
    target: float = 0.02
    """Target position in the base frame, m."""


LOG_UNIFORM_FIELDS = ("floor_friction", "kp_scale", "kd_scale", "motor_strength", "damping_scale", "armature_scale",
                      "contact_time_scale", "contact_dmin_scale", "contact_width_scale")
"""Scale ranges that ``RandomizationConfig.log_uniform`` may name."""


@dataclasses.dataclass(frozen=True)
class RandomizationConfig:
    """Domain randomization ranges, sampled per env at every reset (see :mod:`jaxemg.posture.randomization`)."""

    enabled: bool = True
    """Master switch; False gives the nominal robot and no pushes, noise or latency."""
    floor_friction: tuple[float, float] = (0.4, 1.2)
    """Floor sliding friction (the floor has contact priority)."""
    mass_scale: tuple[float, float] = (0.9, 1.1)
    """Per-body mass (and inertia) scale of robot links."""
    payload_mass: tuple[float, float] = (0.0, 0.6)
    """Extra mass held in the gripper, kg."""
    payload_com: tuple[float, float] = (-0.03, 0.03)
    """Payload centre-of-mass offset per axis in the gripper frame, m."""
    kp_scale: tuple[float, float] = (0.85, 1.15)
    """Leg servo stiffness scale (one per env)."""
    kd_scale: tuple[float, float] = (0.7, 1.3)
    """Leg servo damping scale (one per env)."""
    motor_strength: tuple[float, float] = (0.9, 1.1)
    """Per-joint leg torque scale: multiplies kp, kd and the torque limit of each leg servo."""
    damping_scale: tuple[float, float] = (0.5, 2.0)
    """Leg joint passive damping scale."""
    armature_scale: tuple[float, float] = (0.9, 1.2)
    """Leg joint armature scale."""
    contact_time_scale: tuple[float, float] = (1.0, 1.0)
    """Scale of the floor's contact solref time constant (0.02 s in the model); > 1 softer, slower.
    The floor has contact priority 1, so its solref / solimp decide the foot contacts."""
    contact_dmin_scale: tuple[float, float] = (1.0, 1.0)
    """Scale of the floor's solimp dmin (0.9: the impedance at zero penetration); < 1 softer."""
    contact_width_scale: tuple[float, float] = (1.0, 1.0)
    """Scale of the floor's solimp width (0.001 m: the penetration over which the impedance reaches
    dmax); > 1 softer, the feet sink deeper."""
    log_uniform: tuple[str, ...] = ()
    """Range fields drawn log-uniformly (uniform in log space; both bounds > 0), e.g.
    ("damping_scale",): scale ranges spanning a decade or more."""
    joint_offset: tuple[float, float] = (-0.03, 0.03)
    """Leg joint zero (encoder) offset, rad, through qpos0."""
    init_joint_noise: float = 0.08
    """Initial leg joint noise half-width, rad."""
    init_xy: float = 0.05
    """Initial base xy noise half-width, m."""
    init_yaw: float = 3.14159
    """Initial base yaw half-width, rad."""
    push_interval: tuple[float, float] = (2.0, 5.0)
    """Seconds between random base pushes."""
    push_velocity: tuple[float, float] = (0.0, 0.4)
    """Horizontal velocity kick of a push, m/s."""
    push_quiet_end: float = 0.0
    """No pushes in an episode's last this many seconds, so that the success judged at the
    time-out sees the policy's own settled state rather than the first instants of a push's
    recovery (with pushes every 2-5 s, the last push falls in the final 0.5 s of a 10-s
    episode for 17 % of the push periods). 0 = pushes until the end."""
    max_latency: int = 2
    """Action latency drawn from {0, ..., max_latency} control steps."""
    obs_noise: ObsNoiseConfig = ObsNoiseConfig()
    """Observation noise."""
    obs_noise_scale: tuple[float, float] = (0.0, 1.0)
    """Per-env multiplier of the ``obs_noise`` half-widths, drawn at reset: clean and noisy sensors
    are both in the training distribution (a policy trained only on full noise acted differently on
    clean observations, e.g. the nominal robot of the sim-to-sim check)."""

    def validate(self) -> None:
        for name in ("floor_friction", "mass_scale", "payload_mass", "kp_scale", "kd_scale", "motor_strength",
                     "damping_scale", "armature_scale", "push_interval", "push_velocity", "obs_noise_scale",
                     *LOG_UNIFORM_FIELDS):
            check_range(f"randomization.{name}", getattr(self, name), lo=0.0)
        for name in self.log_uniform:
            require(name in LOG_UNIFORM_FIELDS,
                    f"randomization.log_uniform: {name!r} is not one of {', '.join(LOG_UNIFORM_FIELDS)}")
            require(min(getattr(self, name)) > 0, f"randomization.{name}: a log-uniform range needs bounds > 0")
        check_range("randomization.payload_com", self.payload_com)
        check_range("randomization.joint_offset", self.joint_offset)
        require(self.push_interval[0] > 0, "randomization.push_interval must be > 0 s")
        require(self.push_quiet_end >= 0, f"randomization.push_quiet_end must be >= 0 s, got {self.push_quiet_end}")
        require(0 <= self.max_latency <= 4, "randomization.max_latency must be in 0..4 control steps")


@dataclasses.dataclass(frozen=True)
class PostureEnvConfig:
    """The posture environment."""

    task: Literal["posture", "stance"] = "posture"
    """"posture": base stays in place, choose stand/crouch and hold still under arm motion;
    "stance": additionally walk to the paper's stance (x*, y*, psi*) up to ~1 m away."""
    episode_length: int = 300
    """Control steps per episode (6 s at 50 Hz)."""
    physics: PhysicsConfig = PhysicsConfig()
    """Simulation and servos."""
    action: ActionConfig = ActionConfig()
    """Action interpretation."""
    target: TargetConfig = TargetConfig()
    """Target sampling."""
    arm_motion: ArmMotionConfig = ArmMotionConfig()
    """Scripted payload motion."""
    reward: RewardConfig = RewardConfig()
    """Reward terms."""
    termination: TerminationConfig = TerminationConfig()
    """Fall detection."""
    success: SuccessConfig = SuccessConfig()
    """What the ``env/success`` training metric counts."""
    randomization: RandomizationConfig = RandomizationConfig()
    """Domain randomization."""
    stance_dx: float = 0.35
    """Paper's stance offset d_x, m."""
    stance_dy: float = 0.20
    """Paper's stance offset d_y, m."""
    crouch_below: float = 0.30
    """Paper's rule: crouch when the object is below this height (footprint frame), m."""

    def validate(self) -> None:
        require(self.episode_length >= 1, "episode_length must be >= 1")
