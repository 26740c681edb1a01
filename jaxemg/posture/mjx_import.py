"""``mujoco.mjx``, imported without its start-up noise.

mujoco-mjx 3.17 prints "Failed to import warp: ..." and "Failed to import mujoco_warp: ..." on
stdout at import when the optional MJX-Warp backend is not installed (jaxemg uses the JAX
implementation, ``impl="jax"``). Every jaxemg module imports mjx from here, so those two lines no
longer open every CLI run; what mjx printed is kept in ``IMPORT_OUTPUT`` for whoever needs it.
"""
from __future__ import annotations

import contextlib
import io

_buf = io.StringIO()
with contextlib.redirect_stdout(_buf):  # an mjx imported before prints nothing here
    from mujoco import mjx  # noqa: E402
IMPORT_OUTPUT = _buf.getvalue()
del _buf

__all__ = ["mjx", "IMPORT_OUTPUT"]
