"""MuJoCo's OpenGL backend for offscreen rendering: the steps shared by ``posture/video.py``
(``evaluate.py --video``) and ``sim/render.py`` (synthetic views). Each caller validates
``MUJOCO_GL`` its own way and passes a function that turns a failure into its own error.

MuJoCo reads ``MUJOCO_GL`` when ``mujoco`` is first imported; :func:`load_backend` imports it
and re-selects the backend (reloads MuJoCo's small ``gl_context`` module) if ``mujoco`` was
imported earlier with another one.
"""
from __future__ import annotations

import importlib
from typing import Callable


def load_backend(name: str, on_error: Callable[[BaseException], Exception]) -> None:
    """Imports ``mujoco`` with backend ``name``; raises ``on_error(e)`` if it cannot load."""
    try:
        importlib.import_module("mujoco")  # reads MUJOCO_GL on first import
        gl_context = importlib.import_module("mujoco.rendering.classic.gl_context")
        if getattr(gl_context, "_MUJOCO_GL", name) != name:  # imported earlier with another backend
            importlib.reload(gl_context)
    except Exception as e:  # mujoco raises RuntimeError / ImportError / AttributeError here
        raise on_error(e) from None


def probe_renderer(on_error: Callable[[BaseException], Exception]) -> None:
    """Creates, renders and closes a 16x16 offscreen renderer; raises ``on_error(e)`` on failure."""
    import mujoco
    r = None
    try:
        m = mujoco.MjModel.from_xml_string("<mujoco/>")
        r = mujoco.Renderer(m, 16, 16)
        r.update_scene(mujoco.MjData(m))
        r.render()
    except Exception as e:
        raise on_error(e) from None
    finally:
        if r is not None:
            r.close()
