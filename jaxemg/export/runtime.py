"""Robot-side runtime of an exported posture policy: numpy only (no JAX, no MuJoCo).

An export directory (``python -m jaxemg.export RUN_DIR --out DIR``) holds ``deploy.json``
(:mod:`jaxemg.export.manifest`), ``policy.onnx``, ``policy_weights.npz`` and ``model.xml``.
This module runs the policy from it and turns observations into leg joint targets:

- :class:`PolicyWeights` -- the actor MLP with the observation normalizer, as numpy arrays
  (``policy_weights.npz``); calling it computes exactly what ``policy.onnx`` computes.
- :class:`OnnxPolicy` -- the same through onnxruntime (part of jaxemg's install; not needed by the numpy runtime).
- :class:`PostureController` -- keeps the stand/crouch blend and the previous action, builds
  the actor observation from measured quantities and turns the policy output into 12 leg
  servo targets in MuJoCo and Unitree SDK order, exactly as ``PostureEnv.step`` does on the
  nominal robot (no latency).

Both policies map the raw observation ``obs`` (..., N = 58) float32 to :class:`PolicyOutput`:
``residuals`` (..., 12) = clip(mean residual, -1, 1), ``switch_prob`` (..., 1) = P(crouch)
and ``switch_logit`` (..., 1); the deterministic switch is crouch iff ``switch_logit > 0``
(``switch_prob > 0.5``).

Per control step (``control.ctrl_dt``, 50 Hz), robot side::

    ctrl = PostureController.from_dir(DIR)              # onnxruntime, or runtime="numpy"
    ctrl.reset(mode="stand")                            # the mode the robot is in
    while running:
        obs = ctrl.observation(gravity=gravity_in_base(imu_quat), gyro=imu_gyro,
                               leg_pos=q_legs, leg_vel=dq_legs, arm_pos=q_arm,
                               target=target_in_base, stance_err=(0, 0, 0), order="sdk",
                               target_height=target_z_above_floor)
        out = ctrl.act(obs)
        send(out.targets_sdk, kp=ctrl.kp, kd=ctrl.kd)   # LowCmd motor_cmd[0..11].q
"""
from __future__ import annotations

import dataclasses
import os
from typing import Callable, NamedTuple, Sequence

import numpy as np

from jaxemg.export.manifest import FILENAME, MODES, Manifest

F32 = np.float32
HIDDEN_KEY = "hidden_{}_{}"


class PolicyOutput(NamedTuple):
    """Outputs of the exported policy (the ONNX graph's outputs, same names and shapes)."""

    residuals: np.ndarray
    """(..., 12) clip(mean leg residual, -1, 1), MuJoCo order."""
    switch_prob: np.ndarray
    """(..., 1) P(crouch) = sigmoid(switch_logit)."""
    switch_logit: np.ndarray
    """(..., 1) the switch logit; deterministic crouch iff > 0."""


def _sigmoid(x: np.ndarray) -> np.ndarray:
    e = np.exp(-np.abs(x))
    return np.where(x >= 0, 1 / (1 + e), e / (1 + e)).astype(x.dtype)


ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0))),
    "swish": lambda x: x * _sigmoid(x),
    "silu": lambda x: x * _sigmoid(x),
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0),
}


@dataclasses.dataclass(frozen=True, eq=False)
class PolicyWeights:
    """Actor MLP + observation normalizer as float32 numpy arrays.

    ``policy(obs) = heads(act(... act(clip((obs - obs_mean) / obs_std, -obs_clip, obs_clip) @ W0 + b0) ...))``
    with ``obs_std = sqrt(var + eps)`` of the training normalizer (:mod:`jaxemg.rl.normalizer`).

    Attributes:
      hidden: ((kernel (in, out), bias (out,)), ...) hidden Dense layers.
      loc, switch: (kernel, bias) of the residual-mean head (.., 12) and the switch head (.., 1).
      activation: hidden activation (elu, swish/silu, tanh, relu).
      obs_mean, obs_std: (N,) normalizer; obs_clip: clip of the normalized observation.
      log_std: (12,) the policy's residual log-std (not used by the deterministic policy).
    """

    hidden: tuple[tuple[np.ndarray, np.ndarray], ...]
    loc: tuple[np.ndarray, np.ndarray]
    switch: tuple[np.ndarray, np.ndarray]
    activation: str
    obs_mean: np.ndarray
    obs_std: np.ndarray
    obs_clip: float
    log_std: np.ndarray

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}; known: {sorted(ACTIVATIONS)}")
        n = self.obs_mean.shape[0]
        if self.obs_std.shape != (n,) or (self.hidden and self.hidden[0][0].shape[0] != n):
            raise ValueError("normalizer and first layer sizes disagree")

    @property
    def obs_size(self) -> int:
        return int(self.obs_mean.shape[0])

    @property
    def hidden_sizes(self) -> list[int]:
        return [int(b.shape[0]) for _, b in self.hidden]

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | os.PathLike) -> None:
        arrays = {"obs_mean": self.obs_mean, "obs_std": self.obs_std, "obs_clip": np.asarray(self.obs_clip, F32),
                  "activation": np.asarray(self.activation), "log_std": self.log_std,
                  "loc_kernel": self.loc[0], "loc_bias": self.loc[1],
                  "switch_kernel": self.switch[0], "switch_bias": self.switch[1]}
        for i, (k, b) in enumerate(self.hidden):
            arrays[HIDDEN_KEY.format(i, "kernel")] = k
            arrays[HIDDEN_KEY.format(i, "bias")] = b
        with open(path, "wb") as f:
            np.savez(f, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PolicyWeights":
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        hidden, i = [], 0
        while HIDDEN_KEY.format(i, "kernel") in a:
            hidden.append((a[HIDDEN_KEY.format(i, "kernel")].astype(F32), a[HIDDEN_KEY.format(i, "bias")].astype(F32)))
            i += 1
        try:
            return cls(hidden=tuple(hidden), loc=(a["loc_kernel"].astype(F32), a["loc_bias"].astype(F32)),
                       switch=(a["switch_kernel"].astype(F32), a["switch_bias"].astype(F32)),
                       activation=str(a["activation"]), obs_mean=a["obs_mean"].astype(F32),
                       obs_std=a["obs_std"].astype(F32), obs_clip=float(a["obs_clip"]),
                       log_std=a["log_std"].astype(F32))
        except KeyError as e:
            raise ValueError(f"{os.fspath(path)!r} is not a policy weights file (no array {e})") from None

    # ------------------------------------------------------------------ forward
    def normalize(self, obs) -> np.ndarray:
        x = np.asarray(obs, F32)
        return np.clip((x - self.obs_mean) / self.obs_std, F32(-self.obs_clip), F32(self.obs_clip))

    def __call__(self, obs) -> PolicyOutput:
        x = np.asarray(obs, F32)
        if x.shape[-1] != self.obs_size:
            raise ValueError(f"observation must have {self.obs_size} entries on the last axis, got {x.shape}")
        h = self.normalize(x)
        act = ACTIVATIONS[self.activation]
        for k, b in self.hidden:
            h = act(h @ k + b).astype(F32)
        loc = h @ self.loc[0] + self.loc[1]
        logit = h @ self.switch[0] + self.switch[1]
        return PolicyOutput(residuals=np.clip(loc, F32(-1), F32(1)), switch_prob=_sigmoid(logit), switch_logit=logit)


class OnnxPolicy:
    """``policy.onnx`` through onnxruntime (CPU); same call signature as :class:`PolicyWeights`."""

    def __init__(self, path: str | os.PathLike, threads: int = 1):
        try:
            import onnxruntime as ort
        except ImportError as e:
            raise ImportError("onnxruntime is not installed: pip install onnxruntime "
                              "(or use the numpy runtime)") from e
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(os.fspath(path), sess_options=opts, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.output_names = [o.name for o in self.session.get_outputs()]
        if self.output_names[:3] != list(PolicyOutput._fields):
            raise ValueError(f"{os.fspath(path)!r}: outputs {self.output_names}, expected {list(PolicyOutput._fields)}")

    def __call__(self, obs) -> PolicyOutput:
        x = np.asarray(obs, F32)
        single = x.ndim == 1
        out = self.session.run(list(PolicyOutput._fields), {self.input_name: x[None] if single else x})
        return PolicyOutput(*(o[0] if single else o for o in out))


def load_policy(export_dir: str | os.PathLike, runtime: str = "onnx", manifest: Manifest | None = None):
    """The exported policy of ``export_dir``: ``runtime="onnx"`` (onnxruntime) or ``"numpy"``."""
    m = manifest or Manifest.load(export_dir)
    if runtime == "onnx":
        return OnnxPolicy(os.path.join(export_dir, m.files["policy_onnx"]))
    if runtime == "numpy":
        return PolicyWeights.load(os.path.join(export_dir, m.files["policy_weights"]))
    raise ValueError(f"runtime must be 'onnx' or 'numpy', got {runtime!r}")


# ---------------------------------------------------------------------------- frames
def quat_to_rot(quat) -> np.ndarray:
    """(..., 4) wxyz (normalized here) -> (..., 3, 3) body-to-world rotation (float64)."""
    q = np.asarray(quat, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def gravity_in_base(quat) -> np.ndarray:
    """(..., 3) gravity direction in the base frame (upright: (0, 0, -1)) from the base quaternion wxyz."""
    R = quat_to_rot(quat)
    return -R[..., 2, :]


def world_to_base(quat, base_pos, p_world) -> np.ndarray:
    """(..., 3) world point ``p_world`` in the base frame: R^T (p - base_pos)."""
    R = quat_to_rot(quat)
    d = np.asarray(p_world, np.float64) - np.asarray(base_pos, np.float64)
    return np.einsum("...ji,...j->...i", R, d)


def yaw_of_quat(quat) -> np.ndarray:
    q = np.asarray(quat, np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)


def stance_error(goal_xy_yaw, base_pos, quat) -> np.ndarray:
    """(..., 3) stance goal (x, y world, yaw) minus the base: dx, dy in the base heading frame
    (m) and the wrapped heading error (rad), as the env's ``stance_err``. For the posture task
    the goal is the base pose at the start of the episode (so this is minus the drift)."""
    g = np.asarray(goal_xy_yaw, np.float64)
    p = np.asarray(base_pos, np.float64)
    yaw = yaw_of_quat(quat)
    c, s = np.cos(yaw), np.sin(yaw)
    d = g[..., :2] - p[..., :2]
    dx = c * d[..., 0] + s * d[..., 1]
    dy = -s * d[..., 0] + c * d[..., 1]
    dpsi = np.mod(g[..., 2] - yaw + np.pi, 2 * np.pi) - np.pi
    return np.stack([dx, dy, dpsi], -1)


# ---------------------------------------------------------------------------- controller
class ControlOutput(NamedTuple):
    """One control step of :class:`PostureController` (unbatched shapes for a single robot)."""

    targets_mujoco: np.ndarray
    """(..., 12) leg position targets, rad, MuJoCo order (FL, FR, RL, RR)."""
    targets_sdk: np.ndarray
    """(..., 12) the same in Unitree SDK order (FR, FL, RR, RL)."""
    mode: np.ndarray
    """(...,) commanded mode, 0 stand / 1 crouch."""
    blend: np.ndarray
    """(...,) stand/crouch blend after this step."""
    action: np.ndarray
    """(..., 13) executed action: clipped residuals, switch channel +-1."""
    switch_prob: np.ndarray | None
    """(...,) P(crouch) of the policy (None for :meth:`PostureController.apply`)."""


class PostureController:
    """Mode blend + observation + leg targets of the exported policy (``PostureEnv.step``'s rules).

    Args:
      manifest: the export's :class:`Manifest`.
      policy: ``obs -> PolicyOutput`` (:class:`OnnxPolicy`, :class:`PolicyWeights`), or None for
        :meth:`apply` only.
      batch: None for one robot (unbatched arrays), or the number of robots stepped together.

    Per step: :meth:`observation` (uses the current blend and previous action), then
    :meth:`act` (policy) or :meth:`apply` (a given action), which update the blend:
    ``blend += clip(mode - blend, -ctrl_dt / T, ctrl_dt / T)``, ``T = action.mode_transition_time``,
    and return ``targets = clip((1 - blend) targets_stand + blend targets_crouch
    + residual_scale * clip(residual, -1, 1), joint range)``.
    """

    def __init__(self, manifest: Manifest, policy: Callable | None = None, batch: int | None = None):
        m = manifest
        self.manifest, self.policy = m, policy
        self.single = batch is None
        self.batch = 1 if batch is None else int(batch)
        a = m.action
        self.residual_scale = F32(a["residual_scale"])
        self.residual_clip = F32(a["residual_clip"])
        self.switch_threshold = F32(a["switch_threshold"])
        self.rate = F32(m.control["ctrl_dt"] / a["mode_transition_time"])
        self.crouch_below = F32(m.modes["crouch_below"])
        self.nominal = np.stack([m.leg("modes.nominal", k) for k in MODES])
        self.targets = np.stack([m.leg("modes.targets", k) for k in MODES])
        rng = np.asarray(m.joints["leg_range"]["mujoco"], F32)
        self.lo, self.hi = rng[:, 0], rng[:, 1]
        self.kp, self.kd = float(m.servos["leg_kp"]), float(m.servos["leg_kd"])
        self.mujoco_to_sdk, self.sdk_to_mujoco = m.mujoco_to_sdk, m.sdk_to_mujoco
        self.slices = m.obs_slices()
        self.obs_size = int(m.observation["size"])
        self.reset(0)

    @classmethod
    def from_dir(cls, export_dir: str | os.PathLike, runtime: str = "onnx", batch: int | None = None,
                 verify_files: bool = True) -> "PostureController":
        m = Manifest.load(os.path.join(export_dir, FILENAME), verify_files=verify_files)
        return cls(m, load_policy(export_dir, runtime, m), batch)

    # ------------------------------------------------------------------ state
    def _rows(self, x, n: int) -> np.ndarray:
        x = np.asarray(x, F32)
        if self.single:
            if x.shape != (n,):
                raise ValueError(f"expected shape ({n},) for one robot, got {x.shape}")
            return x[None]
        x = np.broadcast_to(x, (self.batch, n)) if x.ndim == 1 else x
        if x.shape != (self.batch, n):
            raise ValueError(f"expected shape ({self.batch}, {n}), got {x.shape}")
        return x

    def _column(self, x, name: str) -> np.ndarray:
        """A per-robot scalar (one robot: () or (1,); batched: (batch,) or (batch, 1)) as (batch, 1)."""
        x = np.asarray(x, F32)
        if x.size == 1:
            return np.full((self.batch, 1), x.reshape(()), F32)
        if x.shape not in ((self.batch,), (self.batch, 1)) or self.single:
            raise ValueError(f"{name}: expected one value per robot ({self.batch}), got shape {x.shape}")
        return x.reshape(self.batch, 1)

    def _out(self, x):
        return x[0] if self.single else x

    def reset(self, mode: int | str | Sequence = 0) -> None:
        """Starts in ``mode`` (0/"stand" or 1/"crouch"; per robot when batched), blend finished,
        previous action = zero residuals with that mode's switch channel (as the env's reset)."""
        if isinstance(mode, str):
            mode = MODES.index(mode)
        mode = np.broadcast_to(np.asarray(mode, np.int64), (self.batch,)).copy()
        if not np.all((mode == 0) | (mode == 1)):
            raise ValueError(f"mode must be 0 (stand) or 1 (crouch), got {mode}")
        self._mode = mode
        self._blend = mode.astype(F32)
        self._last = np.zeros((self.batch, 13), F32)
        self._last[:, 12] = np.where(mode == 1, 1.0, -1.0)

    @property
    def mode(self) -> np.ndarray:
        return self._out(self._mode)

    @property
    def blend(self) -> np.ndarray:
        return self._out(self._blend)

    @property
    def last_action(self) -> np.ndarray:
        return self._out(self._last)

    def set_state(self, blend, last_action, mode=None) -> None:
        """Overwrites the blend, previous action (and mode) (e.g. to resume from a known state)."""
        self._blend = np.broadcast_to(np.asarray(blend, F32), (self.batch,)).copy()
        self._last = self._rows(last_action, 13).copy()
        if mode is not None:
            self._mode = np.broadcast_to(np.asarray(mode, np.int64), (self.batch,)).copy()

    def nominal_pose(self) -> np.ndarray:
        """(..., 12) blended nominal leg pose (the observation's reference), MuJoCo order."""
        b = self._blend[:, None]
        return self._out(self.nominal[0] * (1 - b) + self.nominal[1] * b)

    def blended_targets(self) -> np.ndarray:
        """(..., 12) blended trimmed PD targets (the servo targets at zero residual), MuJoCo order."""
        b = self._blend[:, None]
        return self._out(self.targets[0] * (1 - b) + self.targets[1] * b)

    # ------------------------------------------------------------------ observation
    def observation(self, gravity, gyro, leg_pos, leg_vel, arm_pos, target, stance_err=(0.0, 0.0, 0.0),
                    order: str = "mujoco", target_height=None, stance_mode=None) -> np.ndarray:
        """The actor observation (..., N) float32 from measured quantities (SI units, base frame).

        Args:
          gravity: (3,) gravity direction in the base frame (:func:`gravity_in_base`).
          gyro: (3,) base angular velocity, base frame, rad/s.
          leg_pos, leg_vel: (12,) absolute leg joint angles (rad) and velocities (rad/s), in
            ``order`` ("mujoco" or "sdk"); the nominal pose of the current blend is subtracted here.
          arm_pos: (6,) arm joint angles J1..J6, rad.
          target: (3,) target object position in the base frame, m.
          stance_err: (3,) stance goal minus base (:func:`stance_error`).
          target_height: () or (1,) target object height above the floor, m (world z; required
            when the manifest's layout has ``target_height``).
          stance_mode: () h* of the stance planner, 1 crouch / 0 stand; default: the paper's rule
            on ``target_height`` (crouch iff < ``modes.crouch_below``).
        Batched controllers take a leading (batch,) axis on every argument.
        """
        if order not in ("mujoco", "sdk"):
            raise ValueError(f"order must be 'mujoco' or 'sdk', got {order!r}")
        q, dq = self._rows(leg_pos, 12), self._rows(leg_vel, 12)
        if order == "sdk":
            q, dq = q[:, self.sdk_to_mujoco], dq[:, self.sdk_to_mujoco]
        b = self._blend[:, None]
        parts = {
            "gravity": self._rows(gravity, 3), "gyro": self._rows(gyro, 3),
            "leg_pos": q - (self.nominal[0] * (1 - b) + self.nominal[1] * b), "leg_vel": dq,
            "arm_pos": self._rows(arm_pos, 6), "last_action": self._last, "mode": b,
            "target": self._rows(target, 3), "stance_err": self._rows(stance_err, 3),
        }
        if target_height is not None:
            parts["target_height"] = self._column(target_height, "target_height")
            if stance_mode is None:
                stance_mode = (parts["target_height"][:, 0] < self.crouch_below).astype(F32)
        elif "target_height" in self.slices:
            raise ValueError("this policy observes target_height (target object height above the floor, m): "
                             "pass target_height=...")
        if stance_mode is not None:
            parts["stance_mode"] = self._column(stance_mode, "stance_mode")
        obs = np.zeros((self.batch, self.obs_size), F32)
        for name, sl in self.slices.items():
            if name not in parts:
                raise KeyError(f"observation field {name!r} of the manifest is not known to this runtime")
            obs[:, sl] = parts[name]
        return self._out(obs)

    # ------------------------------------------------------------------ control
    def act(self, obs) -> ControlOutput:
        """Runs the policy on ``obs`` (deterministic) and applies its action (:meth:`apply`)."""
        if self.policy is None:
            raise RuntimeError("this controller has no policy; pass one or use apply(action)")
        out = self.policy(self._rows(obs, self.obs_size))
        action = np.concatenate([out.residuals, np.where(out.switch_logit > 0, F32(1), F32(-1))], -1).astype(F32)
        res = self.apply(self._out(action))
        return res._replace(switch_prob=self._out(np.asarray(out.switch_prob, F32)[:, 0]))

    def apply(self, action) -> ControlOutput:
        """Executes ``action`` (..., 13) = 12 residuals (clipped here) + switch channel
        (crouch iff > switch_threshold): updates the blend and returns the leg targets."""
        a = self._rows(action, 13)
        res = np.clip(a[:, :12], -self.residual_clip, self.residual_clip)
        mode = (a[:, 12] > self.switch_threshold).astype(np.int64)
        blend = self._blend + np.clip(mode.astype(F32) - self._blend, -self.rate, self.rate)
        b = blend[:, None]
        t_nom = self.targets[0] * (1 - b) + self.targets[1] * b
        legs = np.clip(t_nom + self.residual_scale * res, self.lo, self.hi).astype(F32)
        executed = np.concatenate([res, a[:, 12:13]], -1).astype(F32)
        self._mode, self._blend, self._last = mode, blend.astype(F32), executed
        return ControlOutput(targets_mujoco=self._out(legs), targets_sdk=self._out(legs[:, self.mujoco_to_sdk]),
                             mode=self._out(mode), blend=self._out(self._blend), action=self._out(executed),
                             switch_prob=None)

    def to_sdk(self, x) -> np.ndarray:
        """(..., 12) MuJoCo order -> Unitree SDK order."""
        return np.asarray(x)[..., self.mujoco_to_sdk]

    def to_mujoco(self, x) -> np.ndarray:
        """(..., 12) Unitree SDK order -> MuJoCo order."""
        return np.asarray(x)[..., self.sdk_to_mujoco]
