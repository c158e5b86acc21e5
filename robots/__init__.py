"""bgloco.robots: one folder per robot (MJCF + typed config) and the loader.

    robot = bgloco.robots.load("tello")   # MuJoCo + pinocchio models, name maps, nominal pose, SRBD
    bgloco.robots.names()                 # ("digit", "mit_humanoid", "tello")

`render_standing` (offscreen PNG) lives in bgloco.robots.render so that importing this package
does not touch OpenGL.
"""

from bgloco.robots.config import (
    Feet,
    FootSites,
    Hands,
    JointConfig,
    KinematicBox,
    PolicyObs,
    RobotConfig,
    Segment,
    load_config,
)
from bgloco.robots.model import Limits, Robot, RobotModelError, SrbdParams, load, names, quat_wxyz_to_R

__all__ = [
    "Feet", "FootSites", "Hands", "JointConfig", "KinematicBox", "Limits", "PolicyObs", "Robot",
    "RobotConfig", "RobotModelError", "Segment", "SrbdParams", "load", "load_config", "names",
    "quat_wxyz_to_R",
]
