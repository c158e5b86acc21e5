"""The BG-policy as a daemon planner: the ONNX policy trained in the 2D world, fed
from the 3D robot's predicted state and its BG_HEIGHTMAP line.

    planner = BgPolicyPlanner()                  # policies/bg_policy.onnx
    action = planner.plan(obs, heightmap)        # Planner protocol (planner.py)

The observation is built by the ONE function the 2D world uses
(`bgloco.policies.observation.build_observation`), so the daemon and the training
env give the policy the same bytes for the same state (tests/test_bg_policy.py).
The 3D quantities are projected onto the sagittal plane of the heading (frame H:
x along the heading `yaw`, z up), the plane the 2D world lives in:

    p_com = (along(p_WC), z_WC)      v_com = (v_WC · heading, vz_WC)
    p_stance = (along(right foot), z of its sole)
    pitch, pitch rate: about the heading frame's y axis (nose down positive)
    heights: the height-map line read at x_stance + 0.05 k, k = 1..20

`along` is the distance along the height-map line (HeightMapLine.along): both the
CoM and the stance foot are measured along that line, so only differences enter,
exactly as in the 2D world. Only numpy and onnxruntime are needed (no torch).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from bgloco.policies.action import decode_action
from bgloco.policies.observation import build_observation

from .footholds import HeightMapLine
from .gait import BgAction
from .planner import PlannerObs

SHIPPED_POLICY = Path(__file__).resolve().parents[1] / "policies" / "bg_policy.onnx"
"""The shipped policy file (its metadata is the .json beside it)."""


def policy_file() -> Path:
    """The policy the daemon runs: $BGLOCO_POLICY, else the shipped one."""
    return Path(os.environ.get("BGLOCO_POLICY") or SHIPPED_POLICY)


def policy_box_half(path: str | Path) -> float:
    """Half-width (m) of the kinematic box in x that the policy at `path` was trained with, from its
    metadata: `training.kin_x_half` (a run with `bgloco train --kin-x-half`), else the training
    robot's box `srbd.kin_x_lo / kin_x_hi`, which must be symmetric. ValueError naming the file and
    the field when the metadata does not say."""
    from bgloco.policies.runtime import read_metadata

    meta = Path(path).with_suffix(".json")
    try:
        data = read_metadata(path)
    except (OSError, ValueError) as exc:
        data, why = {}, f" ({exc})"
    else:
        why = "" if data else " (no such file)"
    if not data:
        raise ValueError(f"BG-policy: no readable metadata {meta}{why}: the kinematic box "
                         f"(robots/<name>/config.toml [policy] mpc_kinematic_box) comes from it")
    half = (data.get("training") or {}).get("kin_x_half")
    if half is None:
        srbd = data.get("srbd") or {}
        lo, hi = srbd.get("kin_x_lo"), srbd.get("kin_x_hi")
        if lo is None or hi is None or abs(lo + hi) > 1e-9:
            raise ValueError(f"BG-policy: {meta}: srbd.kin_x_lo / kin_x_hi = {lo} / {hi}: need a symmetric box "
                             f"(or set mpc_kinematic_box = false in the robot config's [policy])")
        half = hi
    if not (isinstance(half, (int, float)) and math.isfinite(half) and half > 0):
        raise ValueError(f"BG-policy: {meta}: kinematic box half-width {half!r} must be a number > 0")
    return float(half)


def policy_observation(p_WC: np.ndarray, v_WC: np.ndarray, pitch: float, pitch_rate: float,
                       stance_right_W: np.ndarray, heightmap: HeightMapLine) -> np.ndarray:
    """The policy's (26,) float32 observation from 3D world quantities (module docstring).

    p_WC, v_WC: (3,) CoM position and velocity, world frame. pitch, pitch_rate: about the
    heading frame's y axis, rad and rad/s (nose down positive). stance_right_W: (3,) the
    right (stance) foot's foothold, world. heightmap: the BG_HEIGHTMAP line along the heading.
    """
    p_WC = np.asarray(p_WC, dtype=float)
    v_WC = np.asarray(v_WC, dtype=float)
    s = np.asarray(stance_right_W, dtype=float)
    c, sn = math.cos(heightmap.yaw), math.sin(heightmap.yaw)
    p_com = (heightmap.along(p_WC[0], p_WC[1]), p_WC[2])
    v_com = (v_WC[0] * c + v_WC[1] * sn, v_WC[2])
    p_stance = (heightmap.along(s[0], s[1]), s[2])
    return build_observation(p_com, v_com, pitch, pitch_rate, p_stance, lambda xs: _read_line(heightmap, xs))


def _read_line(line: HeightMapLine, x_along: np.ndarray) -> np.ndarray:
    """Heights at distances x_along along the line: HeightMapLine.height_at for an array
    (nearest sample, the end samples hold beyond the line)."""
    i = np.floor(np.asarray(x_along, dtype=float) / line.resolution + 0.5).astype(int)
    return line.heights[np.clip(i, 0, line.heights.size - 1)]


class BgPolicyPlanner:
    """`Planner` (planner.py) that asks the ONNX BG-policy for each action.

    pitch and pitch rate come from the PlannerObs (the walk controller fills them from the
    MPC's prediction at the action's start). `height_shift` (m) is added to the observed CoM height
    above the stance foot: the robot config's [policy] obs_height_shift (the seed paper runs the
    Tello-trained policy on Digit with -0.25 m), the only per-robot change of the observation.
    """

    name = "bg_policy"

    def __init__(self, path: str | Path | None = None, height_shift: float = 0.0):
        from bgloco.policies.runtime import OnnxPolicy

        if not math.isfinite(height_shift) or abs(height_shift) > 1.0:
            raise ValueError(f"BG-policy: obs_height_shift = {height_shift!r} m; give a finite shift within "
                             f"+-1 m (robots/<name>/config.toml [policy])")
        self.height_shift = float(height_shift)
        self.path = Path(path or SHIPPED_POLICY)
        if not self.path.exists():
            raise FileNotFoundError(
                f"BG-policy: no policy file at {self.path} (train one with `bgloco train`, "
                f"export it with `bgloco export`, or pass the path of an .onnx file)")
        self.policy = OnnxPolicy(str(self.path))
        self.last_observation: np.ndarray | None = None

    def plan(self, obs: PlannerObs, heightmap: HeightMapLine | None) -> BgAction:
        if heightmap is None:
            raise ValueError("BG-policy: no BG_HEIGHTMAP received yet (the policy needs the terrain)")
        o = policy_observation(obs.p_WC, obs.v_WC, float(obs.pitch), float(obs.pitch_rate),
                               obs.stance_right.p_W, heightmap)
        if self.height_shift:
            o[1] += np.float32(self.height_shift)      # CoM z above the stance foot (observation layout)
        self.last_observation = o
        return decode_action(self.policy.act(o))
