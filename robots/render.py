"""Offscreen picture of a robot standing at its keyframe (MuJoCo Renderer, EGL by default)."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; only read when the GL context is first made

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from bgloco.robots.model import Robot  # noqa: E402


def render_standing(robot: Robot, out: str | Path, *, width: int = 900, height: int = 1200,
                    azimuth: float = 125.0, elevation: float = -10.0) -> Path:
    """Write a PNG of `robot` at its standing keyframe on the floor; returns the path.

    The free camera looks at the middle of the robot from a distance that frames its whole
    height (visual geoms only; collision geoms and sites hidden).
    """
    import matplotlib.image

    m = robot.mj_model
    d = robot.mj_data_standing()
    h = robot.height()
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = [d.subtree_com[robot.mj_torso_id][0], 0.0, 0.5 * h]
    fovy = float(m.vis.global_.fovy)
    cam.distance = 0.62 * h / np.tan(np.radians(fovy) / 2) + 0.3
    cam.azimuth, cam.elevation = azimuth, elevation
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]
    opt.sitegroup[:] = [0] * 6
    width = min(width, int(m.vis.global_.offwidth))
    height = min(height, int(m.vis.global_.offheight))
    try:
        renderer = mujoco.Renderer(m, height=height, width=width)
    except Exception as exc:  # no usable OpenGL backend in this process
        raise RuntimeError(
            f"offscreen rendering failed ({exc}); set MUJOCO_GL=egl (or osmesa) in the environment "
            f"before mujoco is first imported (now MUJOCO_GL={os.environ.get('MUJOCO_GL')!r})") from exc
    with renderer:
        renderer.update_scene(d, camera=cam, scene_option=opt)
        img = renderer.render()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(out, img)
    return out
