"""Offscreen videos of evaluation episodes (``python evaluate.py RUN_DIR --video out.mp4``).

Pipeline:

1. :func:`jaxemg.posture.video_recording.record`: the exact episodes of the evaluation (:func:`jaxemg.posture.evaluation.episode_batch`
   with the same :class:`~jaxemg.posture.evaluation.EvalConfig`; by default episode 0 of every
   height-shift setting) are rolled out again with a jitted, vmapped ``lax.scan`` over
   ``env.step``: the trained policy acts as in the evaluation (``policy(obs)``), the baselines
   through ``evaluation.baseline_action``. Every control step records the robot's ``qpos``
   (``env.physics.readout``), the target position and platform height of the env's target plan
   and the commanded mode, plus the records ``evaluation.make_rollout`` keeps (tests/test_video.py
   checks they are equal); the evaluation's own host functions (``step_ok``,
   ``episode_outcomes``) judge them, so the overlay's conditions and verdict are the evaluation's.
2. :func:`render_video`: C MuJoCo renders the recorded states on the host
   (``mujoco.Renderer``, ``mj_forward`` after writing ``qpos`` and the target mocap position;
   each episode's randomized leg encoder offsets go into the render model's ``qpos0``, since
   MuJoCo's hinge kinematics uses ``qpos - qpos0``). The env's model has no platform geom (the
   platform is notional: only the target moves, nothing collides with it), so each frame draws
   it into the scene (``mjv_initGeom``) as a box centred under the target, its top at the
   platform height of that step. The camera is a free ``mjvCamera`` that tracks the base (look-at
   0.4 of the way from the base to the target, high enough to keep the highest target in view)
   at ``distance`` m, from a bearing fixed per episode: ``azimuth`` degrees off the robot's start
   heading, on the side away from the target (so the platform does not hide the robot).
   A text overlay (Pillow) names the method, setting and episode and shows the time, mode,
   target and which success conditions hold; the last frame of each episode (the verdict) is
   held ``hold`` s. Episodes follow each other in ONE file written by imageio (``.mp4`` through
   imageio-ffmpeg's bundled ffmpeg, H.264; ``.gif`` through Pillow).

OpenGL: :func:`prepare_gl` is :func:`jaxemg.gl.ensure_gl` (sets ``MUJOCO_GL=egl`` where it is
unset, validates it, proves it with a tiny render) raising :class:`VideoError` with the system
packages to install. Nothing in this module imports ``mujoco`` at import time, so
``evaluate.py`` calls :func:`prepare_gl` before anything else imports it (an invalid or missing
backend makes ``import mujoco`` itself fail) and before the evaluation starts; a renderer that
still fails later raises :class:`VideoError` after the evaluation's files are written.
"""
from __future__ import annotations

import importlib
import math
import sys
import time
import warnings
from typing import Callable, Sequence

import numpy as np

from jaxemg import gl
from jaxemg.sim.render import OffscreenRenderer

from jaxemg.posture import video_recording as VR
from jaxemg.posture.video_config import WRITER_HELP, VideoConfig, VideoError, parse_methods, parse_size
from jaxemg.posture.video_recording import Recording

__all__ = ("VideoConfig", "VideoError", "parse_methods", "parse_size", "prepare_gl", "check_writer", "SceneRenderer",
           "draw_text", "overlay_lines", "frame_plan", "render_video", "make_video")


# ---------------------------------------------------------------------------- OpenGL + writer
def prepare_gl(probe: bool = True) -> str:
    """:func:`jaxemg.gl.ensure_gl` (with a 16x16 probe render by default) for a video; returns the
    backend's name. Raises :class:`VideoError` naming MUJOCO_GL and the system packages on failure."""
    try:
        return gl.ensure_gl(probe)
    except gl.RenderError as e:
        raise VideoError(f"--video: {e}") from None


def check_writer(path: str) -> None:
    """Raises :class:`VideoError` if imageio (and for .mp4 imageio-ffmpeg's ffmpeg) is missing."""
    try:
        importlib.import_module("imageio.v2")
        if path.lower().endswith(".mp4"):
            import imageio_ffmpeg
            imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as e:
        raise VideoError(f"{WRITER_HELP} ({type(e).__name__}: {e})") from None


def _open_writer(path: str, fps: float):
    import imageio.v2 as iio

    if path.lower().endswith(".gif"):
        return iio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    with warnings.catch_warnings():  # JAX warns on any fork; imageio-ffmpeg's fork execs ffmpeg at once
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        return iio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                              quality=7, macro_block_size=2, ffmpeg_log_level="error")


# ---------------------------------------------------------------------------- rendering
class SceneRenderer:
    """Renders robot states of a posture-env model offscreen (:class:`jaxemg.sim.render.OffscreenRenderer`)."""

    def __init__(self, mj_model, width: int = 640, height: int = 480, distance: float = 1.5,
                 elevation: float = -15.0, platform_half: float = 0.06, shadows: bool = True):
        import copy

        import mujoco

        self._mj = mujoco
        self.model = copy.deepcopy(mj_model)  # qpos0 and the framebuffer size are edited
        q = self.model.vis.quality  # a 2048 shadow map looks the same here and renders ~2x faster on Mesa
        q.shadowsize = min(q.shadowsize, 2048)
        self.data = mujoco.MjData(self.model)
        self.qpos0 = self.model.qpos0.copy()
        tid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "target")
        self.mocap = int(self.model.body_mocapid[tid]) if tid >= 0 else -1
        self.platform_half = platform_half
        try:
            self.offscreen = OffscreenRenderer(self.model, width, height, shadows)
        except gl.RenderError as e:
            raise VideoError(f"--video: {e}") from None
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.elevation = distance, elevation
        self._last_qpos = self.data.qpos.copy()

    def render(self, qpos, target, platform: float = 0.0, joint_offset=None, azimuth: float = 0.0,
               lookat=None) -> np.ndarray:
        """(height, width, 3) uint8 image of the robot at ``qpos`` with the target at ``target``
        and a platform of height ``platform`` under it. ``azimuth``: camera azimuth, degrees
        (MuJoCo's: the camera looks along (cos, sin) of it); ``lookat`` defaults to the base."""
        mj, m, d = self._mj, self.model, self.data
        qpos = np.asarray(qpos, np.float64)
        if np.all(np.isfinite(qpos)):
            self._last_qpos = qpos
        m.qpos0[:] = self.qpos0
        if joint_offset is not None:
            m.qpos0[7:19] += np.asarray(joint_offset, np.float64)
        d.qpos[:] = self._last_qpos
        target = np.asarray(target, np.float64)
        if self.mocap >= 0:
            d.mocap_pos[self.mocap] = target
        mj.mj_forward(m, d)
        cam = self.camera
        cam.azimuth = azimuth
        cam.lookat[:] = d.qpos[0:3] if lookat is None else lookat
        return self.offscreen.render(d, cam, decorate=lambda scn: self._draw_platform(scn, target, platform))

    def _draw_platform(self, scn, target: np.ndarray, platform: float) -> None:
        """Adds the notional platform (a box of height ``platform`` under ``target``) to ``scn``."""
        mj = self._mj
        if platform > 1e-4:
            if scn.ngeom < scn.maxgeom:
                h = float(platform) / 2
                mj.mjv_initGeom(scn.geoms[scn.ngeom], mj.mjtGeom.mjGEOM_BOX,
                                np.array([self.platform_half, self.platform_half, h]),
                                np.array([target[0], target[1], h]), np.eye(3).reshape(9),
                                np.array([0.6, 0.45, 0.3, 1.0], np.float32))
                scn.ngeom += 1

    def close(self) -> None:
        self.offscreen.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _font(height: int):
    from PIL import ImageFont

    size = max(10, int(round(height / 34)))
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: fixed bitmap font
        return ImageFont.load_default()


def draw_text(img: np.ndarray, lines: Sequence[str], font) -> np.ndarray:
    """Text on a translucent box in the top left corner of an RGB image."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    draw = ImageDraw.Draw(im, "RGBA")
    text = "\n".join(lines)
    x0, y0, x1, y1 = draw.multiline_textbbox((8, 6), text, font=font, spacing=3)
    draw.rectangle((x0 - 5, y0 - 4, x1 + 5, y1 + 4), fill=(0, 0, 0, 150))
    draw.multiline_text((8, 6), text, fill=(255, 255, 255, 255), font=font, spacing=3)
    return np.asarray(im)


def overlay_lines(rec: Recording, b: int, j: int) -> list[str]:
    """Overlay text for episode ``b`` at state ``j`` (after j control steps)."""
    from jaxemg.posture.evaluation import METHOD_LABELS, MODE_NAMES

    dt, T, shift = rec.dt, rec.steps, rec.shift_step
    t = j * dt
    lines = [f"{METHOD_LABELS.get(rec.method[b], rec.method[b])} | {rec.setting[b]} cm | episode {rec.episode[b]}",
             f"t = {t:5.2f} s  (shift at {shift * dt:.2f} s, judged at {T * dt:.2f} s)",
             f"mode {MODE_NAMES[int(rec.mode[b, j])]} (blend {float(rec.blend[b, j]):.2f}) | target z "
             f"{rec.target[b, j, 2]:.2f} m, platform {rec.platform[b, j]:.2f} m"]
    if j == 0:
        lines.append("success conditions: not judged at reset")
    else:
        r = {k: v[j - 1, b] for k, v in rec.records.items()}
        if r["ok"]:
            state = "all hold"
        else:
            checks = (("fallen", "fell", True), ("reachable", "target out of reach", False), ("mode_ok", "mode", False))
            fails = [label for key, label, bad in checks if bool(r[key]) == bad]
            state = "fail: " + ", ".join(fails or ["base height / speed (settling)"])
        lines.append(f"success conditions: {state} | now: base z err {100 * r['height_err']:.1f} cm, "
                     f"speed {r['speed']:.2f} m/s")
    if j == T:
        st = rec.outcomes["settle_time"][b]
        lines.append("SUCCESS (settled after %.2f s)" % st if rec.outcomes["success"][b] else "FAILURE")
    return lines


def frame_plan(rec: Recording, fps: float, hold: float) -> list[np.ndarray]:
    """Per episode, the state index shown by each video frame (nearest control step; the last
    state is repeated for ``hold`` s)."""
    T, dt = rec.steps, rec.dt
    n = int(math.floor(T * dt * fps + 1e-9)) + 1
    idx = np.minimum(np.rint(np.arange(n) / fps / dt).astype(int), T)
    if idx[-1] != T:
        idx = np.append(idx, T)
    idx = np.concatenate([idx, np.full(int(round(hold * fps)), T)])
    return [idx] * rec.qpos.shape[0]


class Progress:
    """'video: frame k/N' on stderr: one updating line on a terminal, every 10% otherwise."""

    def __init__(self, total: int, stream=None, label: str = "video"):
        self.total, self.label = total, label
        self.stream = sys.stderr if stream is None else stream
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0, self._next = time.perf_counter(), 0

    def update(self, k: int) -> None:
        if k < self._next and k != self.total:
            return
        rate = k / max(time.perf_counter() - self.t0, 1e-9)
        msg = f"{self.label}: rendered {k}/{self.total} frames ({100 * k / self.total:.0f}%, {rate:.1f} frames/s)"
        if self.tty:
            self.stream.write("\r" + msg + ("\n" if k == self.total else ""))
            self._next = k + 1
        else:
            self.stream.write(msg + "\n")
            self._next = k + max(1, self.total // 10)
        self.stream.flush()


def render_video(rec: Recording, mj_model, vcfg: VideoConfig, progress: bool | object = True) -> dict:
    """Renders every episode of ``rec`` one after the other into ``vcfg.path``; returns a summary
    {path, frames, fps, width, height, episodes: [{method, setting, episode, success, settle_time_s,
    first_frame, frames}]}."""
    check_writer(vcfg.path)
    plans = frame_plan(rec, vcfg.fps, vcfg.hold)
    total = int(sum(len(p) for p in plans))
    prog = Progress(total) if progress is True else (progress or None)
    font = _font(vcfg.height) if vcfg.overlay else None
    episodes, k = [], 0
    with SceneRenderer(mj_model, vcfg.width, vcfg.height, vcfg.distance, vcfg.elevation,
                       vcfg.platform_half, vcfg.shadows) as sr:
        writer = _open_writer(vcfg.path, vcfg.fps)
        try:
            for b, plan in enumerate(plans):
                tgt_xy = rec.target[b, 0, :2]
                base_xy = rec.qpos[b, 0, :2]
                rel = tgt_xy - base_xy
                c, s = math.cos(-rec.start_yaw[b]), math.sin(-rec.start_yaw[b])
                side = 1.0 if (s * rel[0] + c * rel[1]) >= 0 else -1.0  # target left (+) / right (-) of the robot
                bearing = rec.start_yaw[b] - side * math.radians(vcfg.azimuth)  # camera position, away from target
                azimuth = math.degrees(bearing) + 180.0  # MuJoCo azimuth: the viewing direction
                episodes.append({"method": rec.method[b], "setting": rec.setting[b], "episode": int(rec.episode[b]),
                                 "success": bool(rec.outcomes["success"][b]),
                                 "settle_time_s": (float(rec.outcomes["settle_time"][b])
                                                   if np.isfinite(rec.outcomes["settle_time"][b]) else None),
                                 "first_frame": k, "frames": len(plan)})
                look_z = 0.2 + 0.4 * float(np.max(rec.target[b, :, 2]))  # keeps the highest target in view
                for j in plan:
                    q = rec.qpos[b, j]
                    look = np.array([0.0, 0.0, look_z])
                    look[:2] = (q[:2] if np.all(np.isfinite(q[:2])) else base_xy) * 0.6 + rec.target[b, j, :2] * 0.4
                    img = sr.render(q, rec.target[b, j], rec.platform[b, j], rec.joint_offset[b], azimuth, look)
                    if font is not None:
                        img = draw_text(img, overlay_lines(rec, b, int(j)), font)
                    writer.append_data(img)
                    k += 1
                    if prog is not None:
                        prog.update(k)
        finally:
            writer.close()
    return {"path": vcfg.path, "frames": k, "fps": vcfg.fps, "width": vcfg.width, "height": vcfg.height,
            "episodes": episodes}


def make_video(env, policy: Callable | None, ecfg, vcfg: VideoConfig, progress: bool | object = True) -> dict:
    """:func:`record` the chosen evaluation episodes, then :func:`render_video` them."""
    vcfg.validate(ecfg.episodes)
    rec = VR.record(env, policy, ecfg, vcfg.episodes, vcfg.methods)
    return render_video(rec, env.mj_model, vcfg, progress)
