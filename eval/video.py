"""``wheelleg eval ... --video FILE.mp4``: film one episode with the env's tracking camera, headless.

The env is made with ``render_mode="rgb_array"`` (MuJoCo's offscreen renderer; on a machine without a display
:mod:`wheelleg_env.headless` has chosen EGL or OSMesa before MuJoCo loaded), and every ``50 / fps``-th control
step's frame is streamed to the file by imageio's ffmpeg writer (``imageio-ffmpeg``, a declared dependency), so
no frame is kept in memory. The camera is the env's default: it tracks the robot's body from behind and to its
left (``wheelleg_env.envs.base.DEFAULT_CAMERA_CONFIG``). Software rendering costs tens of milliseconds a frame,
so a video adds about a minute per minute of film on a laptop's CPU.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: File types the writer takes.
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".mkv", ".mov", ".avi")


@dataclass
class VideoRequest:
    """Which episode to film, where, at what frame rate and size; ``frames`` counts what was written."""

    path: Path
    episode: int = 0
    fps: int = 25
    width: int = 640
    height: int = 480
    frames: int = 0
    _writer: Any = field(default=None, repr=False)

    def check(self) -> None:
        """Refuse a bad request before anything runs (ValueError naming what is wrong and what is allowed)."""
        self.path = Path(self.path)
        if self.path.suffix.lower() not in VIDEO_SUFFIXES:
            raise ValueError(f"--video {self.path}: unknown video type; allowed: {', '.join(VIDEO_SUFFIXES)}")
        if not (isinstance(self.fps, int) and 1 <= self.fps <= 50):
            raise ValueError(f"video fps must be a whole number in [1, 50] (the control rate); got {self.fps!r}")
        if int(self.episode) != self.episode or self.episode < 0:
            raise ValueError(f"--video-episode must be a whole number >= 0; got {self.episode!r}")
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:  # pragma: no cover - a declared dependency
            raise ValueError("--video needs imageio-ffmpeg: pip install imageio-ffmpeg") from exc
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def env_kwargs(self) -> dict[str, Any]:
        """The env arguments that make it render frames of this size."""
        return {"render_mode": "rgb_array", "width": self.width, "height": self.height}

    def stride(self, control_dt_s: float) -> int:
        """Control steps between frames."""
        return max(1, round(1.0 / (self.fps * control_dt_s)))

    def on_step(self, env: Any, k: int) -> None:
        """Called after the reset (k = 0) and after each step k; writes every :meth:`stride`-th frame."""
        if k % self.stride(env.unwrapped.dt):
            return
        if self._writer is None:
            import imageio.v2 as imageio

            self._writer = imageio.get_writer(self.path, fps=self.fps, codec="libx264", macro_block_size=8,
                                              ffmpeg_log_level="error")
        self._writer.append_data(env.render())
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
