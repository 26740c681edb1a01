"""MuJoCo's OpenGL backend for offscreen rendering: the one setup check of jaxemg.

Every renderer (:class:`jaxemg.sim.render.OffscreenRenderer`: grounding views, demos, trials,
evaluation videos) calls :func:`ensure_gl` first. MuJoCo picks its backend from the
``MUJOCO_GL`` environment variable when ``mujoco`` is first imported; :func:`ensure_gl` sets
``MUJOCO_GL=egl`` where it is unset (headless; Mesa's software EGL on CPUs, the driver's on
NVIDIA GPUs), rejects values MuJoCo does not know or that turn rendering off, imports ``mujoco``
with that backend (re-selecting it, by reloading MuJoCo's small ``gl_context`` module, if
``mujoco`` was imported earlier with another one) and, with ``probe``, renders a 16x16 image.
Failures raise :class:`RenderError` with the system packages to install.
"""
from __future__ import annotations

import importlib
import os

GL_BACKENDS = ("egl", "osmesa", "glfw", "glx")
DEFAULT_GL = "egl"
GL_ALIASES = ("enable", "enabled", "on", "true", "1")  # MuJoCo's names for its default (glfw)
GL_OFF = ("disable", "disabled", "off", "false", "0")
GL_HELP = ("MuJoCo's offscreen renderer needs an OpenGL backend, chosen by the MUJOCO_GL environment variable: "
           "MUJOCO_GL=egl (the default here; Debian/Ubuntu packages libegl1 and libgl1, with Mesa (libegl-mesa0 "
           "libgl1-mesa-dri) for rendering on the CPU or the NVIDIA driver on a GPU) or MUJOCO_GL=osmesa "
           "(package libosmesa6); MUJOCO_GL=glfw needs a display")


class RenderError(RuntimeError):
    """No usable OpenGL backend for MuJoCo's offscreen renderer (the message says what to install)."""


def backend_name() -> str:
    """``MUJOCO_GL`` as MuJoCo reads it (lower case, stripped; "" when unset)."""
    return os.environ.get("MUJOCO_GL", "").strip().lower()


def renderer_error(e: BaseException) -> RenderError:
    """The :class:`RenderError` for a renderer that could not be created or could not render."""
    return RenderError(f"cannot create MuJoCo's offscreen renderer with MUJOCO_GL={backend_name()!r}: "
                       f"{type(e).__name__}: {e}. {GL_HELP}")


def ensure_gl(probe: bool = False) -> str:
    """Selects and checks MuJoCo's OpenGL backend (module docstring); returns its name.

    Raises :class:`RenderError` naming ``MUJOCO_GL`` and the packages to install."""
    name = backend_name()
    if not name:
        os.environ["MUJOCO_GL"] = name = DEFAULT_GL
    if name in GL_OFF:
        raise RenderError(f"MUJOCO_GL={name!r} turns MuJoCo's rendering off. {GL_HELP}")
    if name not in GL_BACKENDS + GL_ALIASES:
        raise RenderError(f"invalid MUJOCO_GL={name!r} (known: {', '.join(GL_BACKENDS)}). {GL_HELP}")
    try:
        importlib.import_module("mujoco")  # reads MUJOCO_GL on first import
        gl_context = importlib.import_module("mujoco.rendering.classic.gl_context")
        if getattr(gl_context, "_MUJOCO_GL", name) != name:  # imported earlier with another backend
            importlib.reload(gl_context)
    except Exception as e:  # mujoco raises RuntimeError / ImportError / AttributeError here
        raise RenderError(f"MuJoCo cannot load the OpenGL backend MUJOCO_GL={name!r}: "
                          f"{type(e).__name__}: {e}. {GL_HELP}") from None
    if probe:
        _probe()
    return name


def _probe() -> None:
    """Creates, renders and closes a 16x16 offscreen renderer (RenderError on failure)."""
    import mujoco
    r = None
    try:
        m = mujoco.MjModel.from_xml_string("<mujoco/>")
        r = mujoco.Renderer(m, 16, 16)
        r.update_scene(mujoco.MjData(m))
        r.render()
    except Exception as e:
        raise renderer_error(e) from None
    finally:
        if r is not None:
            r.close()
