"""Options of ``evaluate.py --video`` (:class:`VideoConfig`), their parsing and the video error."""
from __future__ import annotations

import dataclasses
import math
import os

WRITER_HELP = "--video needs imageio and imageio-ffmpeg, part of jaxemg's install: pip install -e ."


class VideoError(RuntimeError):
    """A problem with the video options, the OpenGL backend or the writer; the message names it."""


# ---------------------------------------------------------------------------- options
@dataclasses.dataclass(frozen=True)
class VideoConfig:
    """What to film and how."""

    path: str
    """Output file, .mp4 (H.264 via imageio-ffmpeg) or .gif (Pillow merges identical consecutive
    frames of a GIF into one longer frame)."""
    episodes: int = 1
    """The first ``episodes`` evaluation episodes of every setting are filmed."""
    methods: tuple[str, ...] = ("policy",)
    """Methods filmed (names of ``evaluation.METHODS``), one after the other."""
    fps: float = 25.0
    """Frames per second of the video (the env runs at 1 / ctrl_dt = 50 Hz; a frame shows the
    nearest control step)."""
    width: int = 640
    height: int = 480
    distance: float = 1.5
    """Camera distance from its look-at point, m."""
    elevation: float = -15.0
    """Camera elevation, degrees (negative looks down)."""
    azimuth: float = 60.0
    """Camera bearing from the robot's start heading, degrees, toward the side away from the target
    (0 = in front of the robot, 90 = beside it); fixed for an episode."""
    hold: float = 0.5
    """The last frame of each episode is shown this long, s."""
    overlay: bool = True
    """Text overlay (method, setting, time, mode, target, success conditions)."""
    platform_half: float = 0.06
    """Half-extent of the drawn platform box around the target, m."""
    shadows: bool = True
    """Shadows (about 3x the render time with Mesa's software EGL on a CPU)."""

    def validate(self, eval_episodes: int | None = None) -> None:
        """Raises :class:`VideoError` for a bad option (cheap: run it before a long evaluation)."""
        ext = os.path.splitext(self.path)[1].lower()
        if ext not in (".mp4", ".gif"):
            raise VideoError(f"--video {self.path!r}: the file must end in .mp4 or .gif")
        folder = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(folder):
            raise VideoError(f"--video {self.path!r}: directory {folder!r} does not exist")
        if os.path.isdir(self.path):
            raise VideoError(f"--video {self.path!r} is a directory")
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise VideoError(f"--video-episodes must be >= 1, got {self.episodes}")
        if eval_episodes is not None and self.episodes > eval_episodes:
            raise VideoError(f"--video-episodes {self.episodes} > --episodes {eval_episodes} "
                             "(the video films evaluation episodes)")
        from jaxemg.posture.evaluation import METHODS
        if not self.methods:
            raise VideoError("--video-methods is empty")
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise VideoError(f"--video-methods: unknown methods {bad}; known: {','.join(METHODS)}")
        if not (0 < self.fps <= 120) or not math.isfinite(self.fps):
            raise VideoError(f"--fps must be in (0, 120], got {self.fps}")
        for name, v in (("width", self.width), ("height", self.height)):
            if not 16 <= v <= 4096 or v % 2:
                raise VideoError(f"--size: {name} must be an even number of pixels in [16, 4096], got {v}")
        if self.distance <= 0 or self.hold < 0 or self.platform_half <= 0:
            raise VideoError("distance and platform_half must be > 0 and hold >= 0")


def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise VideoError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    return w, h


def parse_methods(text: str) -> tuple[str, ...]:
    """'policy, rule_switch' -> ('policy', 'rule_switch')."""
    return tuple(m.strip() for m in text.split(",") if m.strip())
