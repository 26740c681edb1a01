"""Typed configuration: frozen dataclasses, strict overrides, JSON round trip.

Every config in ``configs/`` is a tree of frozen dataclasses whose fields carry a
docstring on the line after them (cleanrl/tyro style); :func:`field_docs` reads those
for ``--help``. Overrides come as ``"a.b.c=value"`` strings (``train.py --set``);
unknown keys are rejected with the closest valid names, values are parsed by the
field's declared type, and each dataclass's ``validate()`` (if any) runs after.
"""
from __future__ import annotations

import ast
import dataclasses
import difflib
import importlib.util
import inspect
import json
import os
import textwrap
import types
import typing
from typing import Any


class ConfigError(ValueError):
    """A bad config key or value; the message names it."""


def _is_dc(x: Any) -> bool:
    return dataclasses.is_dataclass(x) and not isinstance(x, type)


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass: {field name: text}."""
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    tree = ast.parse(src)
    docs: dict[str, str] = {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    for prev, node in zip(body, body[1:]):
        if (isinstance(prev, ast.AnnAssign) and isinstance(prev.target, ast.Name)
                and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)):
            docs[prev.target.id] = inspect.cleandoc(node.value.value)
    return docs


def to_dict(cfg: Any) -> Any:
    """Nested plain-Python view of a config (tuples become lists)."""
    if _is_dc(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (tuple, list)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Converts a parsed JSON-ish ``value`` to type ``tp`` or raises ConfigError."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(f"{where}: {value!r} does not match {tp}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {list(args)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list/tuple for {tp}, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}: {value!r}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        if _is_dc(value):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping for {tp.__name__}, got {value!r}")
        return from_dict(tp, value, where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def _unknown(key: str, valid: list[str], where: str) -> ConfigError:
    close = difflib.get_close_matches(key, valid, n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else f"; valid keys: {', '.join(valid)}"
    return ConfigError(f"unknown config key {where + key!r}{hint}")


def from_dict(cls: type, data: dict, where: str = "") -> Any:
    """Builds dataclass ``cls`` from a nested dict, rejecting unknown keys."""
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            raise _unknown(key, names, where)
        kwargs[key] = _coerce(value, hints[key], f"{where}{key}")
    cfg = cls(**kwargs)
    validate(cfg)
    return cfg


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        low = text.strip().lower()
        if low in ("true", "false"):
            return low == "true"
        if low in ("none", "null"):
            return None
        if text.startswith("(") and text.endswith(")"):
            try:
                return json.loads("[" + text[1:-1] + "]")
            except json.JSONDecodeError:      # bare words inside: (banana_to_bowl, bottle_to_basket)
                return [_parse_value(t.strip()) for t in text[1:-1].split(",") if t.strip()]
        return text


def override(cfg: Any, assignment: str) -> Any:
    """Returns ``cfg`` with one ``"a.b.c=value"`` override applied (value parsed as JSON,
    bare words as strings, ``(1, 2)`` as a tuple)."""
    if "=" not in assignment:
        raise ConfigError(f"override {assignment!r} must look like key=value")
    path, text = assignment.split("=", 1)
    keys = path.strip().split(".")
    return _set_path(cfg, keys, _parse_value(text.strip()), "", text.strip())


def _admits(tp: Any, kind: type) -> bool:
    """Whether type ``tp`` (possibly a union) admits values of ``kind``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return any(_admits(a, kind) for a in typing.get_args(tp))
    return tp is kind or tp is Any


def _set_path(cfg: Any, keys: list[str], value: Any, where: str, raw: str | None = None) -> Any:
    if not _is_dc(cfg):
        raise ConfigError(f"{where.rstrip('.')} is not a config section; cannot set {'.'.join(keys)}")
    names = [f.name for f in dataclasses.fields(cfg)]
    key = keys[0]
    if key not in names:
        raise _unknown(key, names, where)
    if len(keys) == 1:
        tp = _hints(type(cfg))[key]
        if value is None and raw is not None and not _admits(tp, type(None)) and _admits(tp, str):
            value = raw          # a bare "none" for a string field (e.g. injector.injected=none)
        new = _coerce(value, tp, where + key)
    else:
        new = _set_path(getattr(cfg, key), keys[1:], value, where + key + ".", raw)
    out = dataclasses.replace(cfg, **{key: new})
    validate(out)
    return out


def apply_overrides(cfg: Any, assignments: list[str] | tuple[str, ...]) -> Any:
    """Applies each ``key=value`` in order (see :func:`override`)."""
    for a in assignments:
        cfg = override(cfg, a)
    return cfg


def validate(cfg: Any) -> None:
    """Runs ``validate()`` of every dataclass in the tree (raising ConfigError)."""
    if not _is_dc(cfg):
        return
    for f in dataclasses.fields(cfg):
        validate(getattr(cfg, f.name))
    check = getattr(cfg, "validate", None)
    if callable(check):
        check()


def require(cond: bool, message: str) -> None:
    """Raises ConfigError(message) unless ``cond``; for use inside ``validate()``."""
    if not cond:
        raise ConfigError(message)


def check_range(name: str, lo_hi: tuple[float, float], lo: float | None = None, hi: float | None = None) -> None:
    """Checks that a (low, high) pair is ordered and inside [lo, hi]."""
    a, b = lo_hi
    require(a <= b, f"{name}: low {a} > high {b}")
    if lo is not None:
        require(a >= lo, f"{name}: low {a} below {lo}")
    if hi is not None:
        require(b <= hi, f"{name}: high {b} above {hi}")


def save_json(cfg: Any, path: str | os.PathLike, extra: dict | None = None) -> None:
    """Writes the resolved config as JSON (atomically: temp file + rename); ``extra`` adds
    top-level keys beside ``type`` and ``config`` (e.g. the launch's device count)."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump({"type": f"{type(cfg).__module__}.{type(cfg).__qualname__}", "config": to_dict(cfg),
                   **(extra or {})}, f, indent=2, sort_keys=False)
    os.replace(tmp, path)


def load_json(cls: type, path: str | os.PathLike) -> Any:
    """Reads a config written by :func:`save_json` into dataclass ``cls`` (strict)."""
    with open(path) as f:
        blob = json.load(f)
    return from_dict(cls, blob["config"] if "config" in blob else blob)


def load_config_file(path: str | os.PathLike) -> Any:
    """Imports a config module (e.g. ``configs/posture_cpu.py``) and returns its ``CONFIG``."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"config file {path!r} does not exist")
    spec = importlib.util.spec_from_file_location(f"_jaxemg_cfg_{abs(hash(path))}", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    if not hasattr(module, "CONFIG"):
        raise ConfigError(f"config file {path!r} defines no CONFIG")
    validate(module.CONFIG)
    return module.CONFIG


def describe(cfg: Any, prefix: str = "") -> list[str]:
    """Lines ``key = value  # doc`` for every leaf, for ``--help-config``."""
    lines = []
    docs = field_docs(type(cfg))
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if _is_dc(v):
            lines.extend(describe(v, prefix + f.name + "."))
        else:
            doc = docs.get(f.name, "").split("\n")[0]
            lines.append(f"{prefix}{f.name} = {v!r}" + (f"  # {doc}" if doc else ""))
    return lines
