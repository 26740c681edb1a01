"""Float32 matmul precision: the decorator every geometric JAX function uses, and its audit.

On Hopper (and Ampere) GPUs JAX's default float32 matmul precision is TF32: products keep a
10-bit mantissa, about 1e-3 relative error, which is visible in geometry (measurements:
docs/decisions.md, "Full float32 precision for geometry"). On the CPU every float32 matmul is full precision already, so the
difference only shows on a GPU.

``highest_precision`` traces a function with ``jax.default_matmul_precision("highest")``: every
``dot_general`` it emits (``@``, ``einsum``, ``dot``, their gradients, ``vmap``/``scan``
bodies, nested calls) records ``precision=HIGHEST`` in the jaxpr, so the setting survives an
outer ``jax.jit`` and the backward pass. Neural networks (the VLA, CLIP / DINOv2, the PPO
MLPs) keep JAX's default on purpose (their own modules say so); geometry never does.

``default_precision_dots(fn, *args)`` lists the float32 matmuls of ``fn``'s jaxpr that run at
the default precision, with the line of jaxemg code that emitted each: the CPU tests use it
on every geometric entry point, so a regression fails without a GPU. ``record_matmuls()``
records every matmul bound while it is active (any code path, e.g. a whole test run:
``JAXEMG_PRECISION_AUDIT=FILE python -m pytest ...`` writes the list to FILE, tests/conftest.py).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import traceback

import jax
from jax.extend import core as jex_core
from jax.extend.core import primitives as jex_prims

HIGHEST = jax.lax.Precision.HIGHEST
_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def highest_precision(fn):
    """Decorator: traces ``fn`` with float32 matmuls at full precision (see the module doc)."""
    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)
    return wrapped


@dataclasses.dataclass(frozen=True)
class DotSite:
    """One matmul of a jaxpr: its primitive, recorded precision, operand dtypes and the
    innermost jaxemg source line that emitted it ("file.py:123 (function)" or "?")."""
    primitive: str
    precision: str
    dtypes: tuple
    where: str


def _is_highest(precision) -> bool:
    if precision is None:
        return False
    if isinstance(precision, (tuple, list)):
        return all(_is_highest(p) for p in precision)
    if isinstance(precision, jax.lax.Precision):
        return precision == HIGHEST
    # A DotAlgorithmPreset: full float32 only where it names F32 x F32 -> F32 without TF32/bf16.
    name = str(precision).upper()
    return "F32_F32_F32" in name and "TF32" not in name and "BF16" not in name


def _jaxemg_line(frames) -> str:
    """The innermost jaxemg frame of ``frames`` ((file, line, function), innermost first), this
    module skipped: "jaxemg/x.py:123 (function)", or "?" where none is jaxemg's."""
    for file, line, func in frames:
        path = os.path.abspath(file)
        if path.startswith(_PACKAGE_DIR) and not path.endswith("precision.py"):
            return f"{os.path.relpath(path, os.path.dirname(_PACKAGE_DIR))}:{line} ({func})"
    return "?"


def _site(primitive: str, precision, dtypes: tuple, where: str) -> tuple[DotSite, bool]:
    """(DotSite, full): full = a non-float32 matmul or one at HIGHEST."""
    full = "float32" not in dtypes or _is_highest(precision)
    return DotSite(primitive, str(precision), dtypes, where), full


def _where(eqn) -> str:
    try:
        frames = eqn.source_info.traceback.frames
    except AttributeError:
        return "?"
    return _jaxemg_line((fr.file_name, fr.line_num, fr.function_name) for fr in frames)


def _walk(jaxpr, out: list) -> None:
    for eqn in jaxpr.eqns:
        if eqn.primitive.name in ("dot_general", "conv_general_dilated"):
            dtypes = tuple(str(v.aval.dtype) for v in eqn.invars)
            out.append(_site(eqn.primitive.name, eqn.params.get("precision"), dtypes, _where(eqn)))
        for sub in jex_core.jaxprs_in_params(eqn.params):
            _walk(sub.jaxpr if isinstance(sub, jex_core.ClosedJaxpr) else sub, out)


def dot_sites(fn, *args, **kwargs) -> list[tuple[DotSite, bool]]:
    """Every matmul (dot_general, convolution) in the jaxpr of ``fn(*args, **kwargs)``,
    sub-jaxprs (jit, scan, cond, while, custom_vjp, Pallas kernels) included.

    Returns:
      list of (DotSite, full) with full = True where the matmul runs at full float32
      precision (HIGHEST, or a non-float32 matmul, whose precision is not ours to check).
    """
    closed = jax.make_jaxpr(fn)(*args, **kwargs)
    found: list = []
    _walk(closed.jaxpr, found)
    return found


def default_precision_dots(fn, *args, **kwargs) -> list[DotSite]:
    """The float32 matmuls of ``fn(*args, **kwargs)`` that do not run at HIGHEST precision
    (empty list = the function is safe on TF32 hardware). See ``dot_sites``."""
    return [s for s, ok in dot_sites(fn, *args, **kwargs) if not ok]


def _where_stack() -> str:
    return _jaxemg_line((fr.filename, fr.lineno, fr.name) for fr in reversed(traceback.extract_stack()))


@contextlib.contextmanager
def record_matmuls():
    """Records every dot_general / convolution bound while active (traced or eager).

    Yields:
      a list that fills with (DotSite, full) pairs as in ``dot_sites`` (one per bind: a traced
      function records its matmuls once per trace, its gradient's transposes included).
    """
    found: list = []
    patched = []
    for prim in (jex_prims.dot_general_p, jex_prims.conv_general_dilated_p):
        orig = prim.bind

        def bind(*args, _orig=orig, _name=prim.name, **params):
            dtypes = tuple(str(getattr(a, "dtype", "?")) for a in args)
            found.append(_site(_name, params.get("precision"), dtypes, _where_stack()))
            return _orig(*args, **params)
        prim.bind = bind
        patched.append((prim, orig))
    try:
        yield found
    finally:
        for prim, orig in patched:
            prim.bind = orig
