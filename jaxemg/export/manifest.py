"""``deploy.json``: everything a robot-side controller needs besides the policy weights.

The manifest is plain JSON (lists, numbers, strings). :class:`Manifest` holds its sections,
validates them (:meth:`Manifest.validate` raises :class:`ManifestError` naming the missing or
bad key, e.g. ``deploy.json: key 'modes.targets.crouch.sdk' is missing``) and offers numpy
accessors. numpy only: no JAX, no MuJoCo, no onnx.

Sections (docs/export.md lists every field):

  format, format_version   "jaxemg-posture-deploy", 1
  source          run directory, checkpoint step, env steps, the run's resolved config
  model           index ranges of model.xml's qpos / qvel / ctrl, base and target body names
  files           policy.onnx / policy_weights.npz / model.xml names and sha256
  policy          network (hidden sizes, activation), ONNX input/output names, normalizer
  control         ctrl_dt, physics timestep, substeps
  observation     size, dtype, fields (name, size, offset, units, frame), scales
  action          residual scale/clip, switch threshold and meaning, mode transition time
  joints          MuJoCo and Unitree SDK leg order, index maps, joint ranges, arm joints
  modes           stand/crouch: base heights, nominal poses, trimmed PD targets, crouch_below
  servos          leg kp/kd, torque limits, arm servo gains
  arm             stow/ready poses, shoulder offset, reach, scripted payload motion
  termination     fall thresholds
  eval_protocol   the height-shift protocol (jaxemg.posture.evaluation.EvalConfig at export)
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from typing import Any, Callable

import numpy as np

FORMAT = "jaxemg-posture-deploy"
FORMAT_VERSION = 1
FILENAME = "deploy.json"
MODES = ("stand", "crouch")
ORDERS = ("mujoco", "sdk")
ACTIVATIONS = ("elu", "swish", "silu", "tanh", "relu")


class ManifestError(ValueError):
    """A missing or malformed manifest entry; the message names the key."""


def sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------- checks
# Each check returns None when the value is fine, else what it should be.
def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _str(x):
    return None if isinstance(x, str) and x else "a non-empty string"


def _int(lo: int | None = None):
    def check(x):
        ok = isinstance(x, int) and not isinstance(x, bool) and (lo is None or x >= lo)
        return None if ok else f"an integer{'' if lo is None else f' >= {lo}'}"
    return check


def _num(lo: float | None = None, positive: bool = False):
    def check(x):
        ok = _is_num(x) and (lo is None or x >= lo) and (not positive or x > 0)
        return None if ok else "a finite number" + (" > 0" if positive else "" if lo is None else f" >= {lo}")
    return check


def _bool(x):
    return None if isinstance(x, bool) else "true or false"


def _vec(n: int | None = None):
    def check(x):
        ok = isinstance(x, list) and (n is None or len(x) == n) and all(_is_num(v) for v in x)
        return None if ok else f"a list of {n if n is not None else 'some'} finite numbers"
    return check


def _mat(n: int, m: int):
    def check(x):
        ok = isinstance(x, list) and len(x) == n and all(_vec(m)(r) is None for r in x)
        return None if ok else f"a {n} x {m} list of lists of finite numbers"
    return check


def _names(n: int):
    def check(x):
        ok = isinstance(x, list) and len(x) == n and all(isinstance(v, str) and v for v in x)
        return None if ok else f"a list of {n} names"
    return check


def _perm(n: int):
    def check(x):
        ok = isinstance(x, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in x) \
            and sorted(x) == list(range(n))
        return None if ok else f"a permutation of 0..{n - 1}"
    return check


def _span(x):
    ok = isinstance(x, list) and len(x) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in x) \
        and 0 <= x[0] <= x[1]
    return None if ok else "an index range [start, stop]"


def _one_of(*options):
    def check(x):
        return None if x in options else f"one of {list(options)}"
    return check


def _dict(x):
    return None if isinstance(x, dict) else "an object"


def _obs_fields(x):
    if not isinstance(x, list) or not x:
        return "a non-empty list of {name, size, offset, units, frame, description}"
    offset = 0
    for i, f in enumerate(x):
        if not isinstance(f, dict):
            return f"a list of objects (entry {i} is not)"
        for k, check in (("name", _str), ("size", _int(1)), ("offset", _int(0)), ("units", _str),
                         ("frame", _str), ("description", _str)):
            if k not in f:
                return f"a list of fields with '{k}' (entry {i} has none)"
            if check(f[k]) is not None:
                return f"a list of fields whose '{k}' is {check(f[k])} (entry {i}: {f[k]!r})"
        if f["offset"] != offset:
            return f"contiguous fields (entry {i} {f['name']!r} has offset {f['offset']}, expected {offset})"
        offset += f["size"]
    return None


def _leg_pair(section: str, mode_keys: bool = True) -> list[tuple[str, Callable]]:
    keys = [f"{section}.{m}.{o}" for m in MODES for o in ORDERS] if mode_keys else \
        [f"{section}.{o}" for o in ORDERS]
    return [(k, _vec(12)) for k in keys]


SCHEMA: tuple[tuple[str, Callable[[Any], str | None]], ...] = (
    ("format", _one_of(FORMAT)),
    ("format_version", _one_of(FORMAT_VERSION)),
    ("source", _dict), ("source.run_dir", _str), ("source.checkpoint", _int(0)),
    ("files", _dict),
    ("files.policy_onnx", _str), ("files.policy_onnx_sha256", _str),
    ("files.policy_weights", _str), ("files.policy_weights_sha256", _str),
    ("files.model_xml", _str), ("files.model_xml_sha256", _str),
    ("policy", _dict), ("policy.hidden", _vec()), ("policy.activation", _one_of(*ACTIVATIONS)),
    ("policy.onnx_opset", _int(1)), ("policy.input", _str), ("policy.outputs", _names(3)),
    ("policy.normalizer", _dict), ("policy.normalizer.mean", _vec()), ("policy.normalizer.std", _vec()),
    ("policy.normalizer.clip", _num(positive=True)), ("policy.normalizer.eps", _num(lo=0.0)),
    ("model", _dict), ("model.base_body", _str), ("model.target_body", _str),
    *[(f"model.qpos.{k}", _span) for k in ("base_pos", "base_quat_wxyz", "legs", "arm")],
    *[(f"model.qvel.{k}", _span) for k in ("base_linvel_world", "base_angvel_body", "legs")],
    *[(f"model.ctrl.{k}", _span) for k in ("legs", "arm", "fingers")],
    ("control", _dict), ("control.ctrl_dt", _num(positive=True)), ("control.timestep", _num(positive=True)),
    ("control.n_substeps", _int(1)),
    ("observation", _dict), ("observation.size", _int(1)), ("observation.dtype", _one_of("float32")),
    ("observation.fields", _obs_fields), ("observation.scales", _str),
    ("action", _dict), ("action.size", _one_of(13)), ("action.residual_scale", _num(positive=True)),
    ("action.residual_clip", _num(positive=True)), ("action.switch_threshold", _num()),
    ("action.switch_meaning", _str), ("action.mode_transition_time", _num(positive=True)),
    ("joints", _dict), ("joints.mujoco_order", _names(12)), ("joints.sdk_order", _names(12)),
    ("joints.mujoco_to_sdk", _perm(12)), ("joints.sdk_to_mujoco", _perm(12)),
    ("joints.leg_range.mujoco", _mat(12, 2)), ("joints.leg_range.sdk", _mat(12, 2)),
    ("joints.arm_names", _names(6)), ("joints.arm_range", _mat(6, 2)),
    ("modes", _dict), ("modes.names", _one_of(list(MODES))), ("modes.heights", _vec(2)),
    ("modes.crouch_below", _num()),
    *_leg_pair("modes.nominal"), *_leg_pair("modes.targets"),
    ("servos", _dict), ("servos.leg_kp", _num(positive=True)), ("servos.leg_kd", _num(lo=0.0)),
    *_leg_pair("servos.torque_limit", mode_keys=False),
    ("servos.arm_kp", _vec(6)), ("servos.arm_kd", _vec(6)), ("servos.arm_torque_limit", _vec(6)),
    ("arm", _dict), ("arm.stow", _vec(6)), ("arm.ready", _vec(6)), ("arm.shoulder_offset", _vec(3)),
    ("arm.reach", _num(positive=True)), ("arm.min_reach", _num(lo=0.0)),
    ("arm.motion", _dict), ("arm.motion.enabled", _bool), ("arm.motion.move_time", _vec(2)),
    ("arm.motion.amplitude", _vec(6)),
    ("termination", _dict), ("termination.max_tilt", _num(positive=True)),
    ("termination.min_base_height", _num()),
    ("eval_protocol", _dict), ("eval_protocol.episodes", _int(1)), ("eval_protocol.seed", _int()),
    ("eval_protocol.shift_time", _num(lo=0.0)), ("eval_protocol.window", _num(positive=True)),
    ("eval_protocol.object_height", _num()), ("eval_protocol.initial_mode", _one_of(*MODES)),
    ("eval_protocol.height_tol", _num(positive=True)), ("eval_protocol.speed_tol", _num(positive=True)),
    ("eval_protocol.target_ahead", _num()), ("eval_protocol.target_lateral", _num(lo=0.0)),
    ("eval_protocol.target_jitter", _num(lo=0.0)), ("eval_protocol.settle_window", _num(lo=0.0)), ("eval_protocol.settings", lambda x: None if (
        isinstance(x, list) and x and all(isinstance(s, dict) and _str(s.get("name")) is None
                                          and _is_num(s.get("platform0")) and _is_num(s.get("platform1"))
                                          for s in x)) else "a non-empty list of {name, platform0, platform1}"),
)
"""(dotted key, check) of every required entry; extra keys are allowed (forward compatible)."""

_MISSING = object()


def _get(d: dict, dotted: str):
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return _MISSING
        cur = cur[part]
    return cur


def validate_dict(d: Any, where: str = FILENAME) -> None:
    """Raises :class:`ManifestError` for the first missing or malformed entry of ``d``."""
    if not isinstance(d, dict):
        raise ManifestError(f"{where}: expected a JSON object, got {type(d).__name__}")
    for key, check in SCHEMA:
        v = _get(d, key)
        if v is _MISSING:
            raise ManifestError(f"{where}: key {key!r} is missing")
        why = check(v)
        if why is not None:
            shown = repr(v) if len(repr(v)) < 120 else repr(v)[:117] + "..."
            raise ManifestError(f"{where}: key {key!r} must be {why}, got {shown}")
    # cross-field consistency
    size = d["observation"]["size"]
    fields = d["observation"]["fields"]
    if sum(f["size"] for f in fields) != size:
        raise ManifestError(f"{where}: key 'observation.fields' sizes sum to {sum(f['size'] for f in fields)}, "
                            f"but 'observation.size' is {size}")
    for k in ("mean", "std"):
        if len(d["policy"]["normalizer"][k]) != size:
            raise ManifestError(f"{where}: key 'policy.normalizer.{k}' must have {size} entries "
                                f"(observation.size), got {len(d['policy']['normalizer'][k])}")
    if min(d["policy"]["normalizer"]["std"]) <= 0:
        raise ManifestError(f"{where}: key 'policy.normalizer.std' must be > 0 everywhere")
    j = d["joints"]
    m2s, s2m = j["mujoco_to_sdk"], j["sdk_to_mujoco"]
    if any(s2m[m2s[i]] != i for i in range(12)):
        raise ManifestError(f"{where}: keys 'joints.mujoco_to_sdk' and 'joints.sdk_to_mujoco' are not inverse maps")
    if [j["mujoco_order"][i] for i in m2s] != j["sdk_order"]:
        raise ManifestError(f"{where}: key 'joints.mujoco_to_sdk' does not map 'joints.mujoco_order' onto "
                            "'joints.sdk_order' (sdk = mujoco[mujoco_to_sdk])")
    pairs = [f"modes.{s}.{m}" for s in ("nominal", "targets") for m in MODES] + ["servos.torque_limit",
                                                                                 "joints.leg_range"]
    for p in pairs:
        mj, sdk = np.asarray(_get(d, p + ".mujoco")), np.asarray(_get(d, p + ".sdk"))
        if not np.array_equal(mj[m2s], sdk):
            raise ManifestError(f"{where}: key '{p}.sdk' is not '{p}.mujoco' in SDK order "
                                "(mujoco[joints.mujoco_to_sdk])")
    ratio = d["control"]["ctrl_dt"] / d["control"]["timestep"]
    if abs(ratio - d["control"]["n_substeps"]) > 1e-6:
        raise ManifestError(f"{where}: key 'control.n_substeps' must be ctrl_dt / timestep = {ratio:g}")


@dataclasses.dataclass(frozen=True)
class Manifest:
    """The parsed ``deploy.json`` (sections as plain dicts; see the module docstring)."""

    format: str
    format_version: int
    source: dict
    files: dict
    policy: dict
    model: dict
    control: dict
    observation: dict
    action: dict
    joints: dict
    modes: dict
    servos: dict
    arm: dict
    termination: dict
    eval_protocol: dict

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: Any, where: str = FILENAME) -> "Manifest":
        validate_dict(d, where)
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls)})

    def validate(self, where: str = FILENAME) -> None:
        validate_dict(self.to_dict(), where)

    def save(self, path: str | os.PathLike) -> None:
        """Validates, then writes ``path`` (a directory means ``path/deploy.json``)."""
        path = os.fspath(path)
        if os.path.isdir(path):
            path = os.path.join(path, FILENAME)
        self.validate(path)
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(self.to_dict(), f, indent=1, allow_nan=False)
            f.write("\n")
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike, verify_files: bool = False) -> "Manifest":
        """Reads and validates ``path`` (a directory means ``path/deploy.json``). With
        ``verify_files`` the policy and model files next to it must exist with the recorded sha256."""
        path = os.fspath(path)
        if os.path.isdir(path):
            path = os.path.join(path, FILENAME)
        if not os.path.exists(path):
            raise ManifestError(f"no manifest at {path!r} (export a run with python -m jaxemg.export)")
        try:
            with open(path) as f:
                d = json.load(f)
        except json.JSONDecodeError as e:
            raise ManifestError(f"{path}: not valid JSON: {e}") from e
        m = cls.from_dict(d, path)
        if verify_files:
            m.verify_files(os.path.dirname(path))
        return m

    def verify_files(self, directory: str) -> None:
        """Every file of ``files`` exists in ``directory`` with the recorded sha256."""
        for key in ("policy_onnx", "policy_weights", "model_xml"):
            p = os.path.join(directory, self.files[key])
            if not os.path.exists(p):
                raise ManifestError(f"files.{key}: {p!r} does not exist")
            if sha256(p) != self.files[key + "_sha256"]:
                raise ManifestError(f"files.{key}: sha256 of {p!r} differs from 'files.{key}_sha256' "
                                    "(file changed after export)")

    # ------------------------------------------------------------------ accessors
    def leg(self, key: str, mode: str | int | None = None, order: str = "mujoco") -> np.ndarray:
        """(12,) float32 leg vector ``modes.nominal`` / ``modes.targets`` (give ``mode``) or
        ``servos.torque_limit`` (no mode), in ``order`` ("mujoco" or "sdk")."""
        if order not in ORDERS:
            raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
        d = self.to_dict()
        if mode is not None:
            key = f"{key}.{MODES[mode] if isinstance(mode, int) else mode}"
        v = _get(d, f"{key}.{order}")
        if v is _MISSING:
            raise KeyError(f"manifest has no '{key}.{order}'")
        return np.asarray(v, np.float32)

    def obs_slices(self) -> dict[str, slice]:
        """Observation field name -> slice."""
        return {f["name"]: slice(f["offset"], f["offset"] + f["size"]) for f in self.observation["fields"]}

    @property
    def mujoco_to_sdk(self) -> np.ndarray:
        return np.asarray(self.joints["mujoco_to_sdk"], np.int64)

    @property
    def sdk_to_mujoco(self) -> np.ndarray:
        return np.asarray(self.joints["sdk_to_mujoco"], np.int64)
