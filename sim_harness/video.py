"""Offscreen video of a harness run (`bgloco harness --video PATH`).

Frames are rendered with MuJoCo's offscreen renderer (EGL by default:
MUJOCO_GL must be set before mujoco is first imported; `bgloco harness` sets
MUJOCO_GL=egl unless it is set) at `fps` frames per second of *sim* time,
from a camera that follows the torso from the side. Written as:

- `.gif`: an animated GIF (Pillow, always available);
- `.mp4` (or any other suffix): piped to `ffmpeg` (H.264), which must be on
  PATH; `check_video_path` refuses such a path up front when it is not.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np


@dataclass(frozen=True)
class VideoConfig:
    """Offscreen video."""

    fps: float = 30.0  # frames per second of sim time
    width: int = 640  # pixels
    height: int = 480  # pixels
    distance: float = 2.5  # m, camera distance from the torso
    azimuth: float = 90.0  # deg, 90: looking along +y (from the robot's right side)
    elevation: float = -15.0  # deg


def check_video_path(path: str | Path) -> Path:
    """The output path, or ValueError when it cannot be written (no ffmpeg for non-GIF)."""
    path = Path(path)
    if path.suffix.lower() != ".gif" and shutil.which("ffmpeg") is None:
        raise ValueError(f"--video {path}: writing {path.suffix or 'video'} needs ffmpeg on PATH; "
                         "use a .gif path instead")
    return path


class VideoRecorder:
    """Renders frames of `model`/`data` when `maybe_record(t)` passes the next frame time."""

    def __init__(self, model: mujoco.MjModel, path: str | Path, torso_body: int, config: VideoConfig = VideoConfig()):
        self.path = check_video_path(path)
        self.config = config
        self.model = model
        self.torso_body = torso_body
        w = min(config.width, int(model.vis.global_.offwidth))
        h = min(config.height, int(model.vis.global_.offheight))
        try:
            self.renderer = mujoco.Renderer(model, height=h, width=w)
        except Exception as exc:  # no usable OpenGL backend in this process
            raise RuntimeError(f"offscreen rendering failed ({exc}); set MUJOCO_GL=egl (or osmesa) "
                               "before mujoco is first imported") from exc
        self.size = (w, h)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.azimuth, self.cam.elevation = config.distance, config.azimuth, config.elevation
        self.opt = mujoco.MjvOption()
        self.opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]  # visual geoms; robots put collision geoms in group 3
        self.frames: list[np.ndarray] = []
        self._next_t = 0.0
        self._ffmpeg = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() != ".gif":
            self._ffmpeg = subprocess.Popen(
                ["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                 "-s", f"{w}x{h}", "-r", f"{config.fps:g}", "-i", "-", "-pix_fmt", "yuv420p",
                 "-vcodec", "libx264", str(self.path)], stdin=subprocess.PIPE)
        self.num_frames = 0

    def set_model(self, model: mujoco.MjModel, torso_body: int) -> None:
        """Continue the same video with another model (the harness reset to a new course)."""
        self.renderer.close()
        self.model, self.torso_body = model, torso_body
        self.renderer = mujoco.Renderer(model, height=self.size[1], width=self.size[0])

    def maybe_record(self, t: float, data: mujoco.MjData) -> None:
        """Render a frame if sim time t reached the next frame time."""
        if t + 1e-9 < self._next_t:
            return
        self._next_t += 1.0 / self.config.fps
        self.cam.lookat[:] = [data.xpos[self.torso_body][0], 0.0, max(0.4, data.xpos[self.torso_body][2] * 0.7)]
        self.renderer.update_scene(data, camera=self.cam, scene_option=self.opt)
        img = self.renderer.render()
        self.num_frames += 1
        if self._ffmpeg is not None:
            self._ffmpeg.stdin.write(img.tobytes())
        else:
            self.frames.append(img.copy())

    def close(self) -> Path:
        """Finish the file; returns its path."""
        self.renderer.close()
        if self._ffmpeg is not None:
            self._ffmpeg.stdin.close()
            self._ffmpeg.wait()
        elif self.frames:
            from PIL import Image

            images = [Image.fromarray(f) for f in self.frames]
            images[0].save(self.path, save_all=True, append_images=images[1:],
                           duration=int(round(1000 / self.config.fps)), loop=0)
            self.frames.clear()
        return self.path


__all__ = ["VideoConfig", "VideoRecorder", "check_video_path"]
