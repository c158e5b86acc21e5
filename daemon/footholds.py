"""Footholds from a BgAction: x from the policy, y by velocity reversal, z from terrain.

Heading frame H: origin at the stance (right) foothold of the action, x along
the robot's heading (yaw about world z), z up. The BG-policy gives the x of
both new footholds in H (gait.BgAction); the lateral y comes from the seed
paper's "Lateral Directional Step Location Selection":

    p_f,y = p_y + p_f,y0 + k_d v_y
    k_d   = sqrt(h/g) coth(t_swing/2 sqrt(g/h))        (velocity-reversal planner)

with p_y, v_y the CoM's lateral position and velocity in H, p_f,y0 the
nominal lateral offset of that foot, and the paper's nominal gait parameters
t_swing = 0.3 s, h = 0.6 m. The height z is the terrain's under (x, y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Union

import numpy as np

from bgloco.daemon.gait import BgAction
from bgloco.daemon.schedule import Foothold

GRAVITY = 9.81


def velocity_reversal_gain(h_com: float, t_swing: float, g: float = GRAVITY) -> float:
    """Paper's k_d = sqrt(h/g) coth(t_swing/2 sqrt(g/h)), s.

    h_com: CoM height, m; t_swing: swing time, s; g: gravity, m/s^2.
    """
    if h_com <= 0 or t_swing <= 0:
        raise ValueError(f"need h_com > 0 and t_swing > 0, got {h_com}, {t_swing}")
    x = 0.5 * t_swing * math.sqrt(g / h_com)
    return math.sqrt(h_com / g) / math.tanh(x)


def lateral_foothold(p_y: float, v_y: float, y0: float, k_d: float) -> float:
    """Paper's p_f,y = p_y + p_f,y0 + k_d v_y (all in the heading frame), m."""
    return p_y + y0 + k_d * v_y


@dataclass(frozen=True)
class HeightMapLine:
    """Terrain heights sampled along a line (the BG_HEIGHTMAP sagittal line).

    origin_W: (2,) or (3,) world x, y of the first sample, m (z ignored).
    yaw: direction of the line about world z, rad.
    resolution: spacing of the samples along the line, m.
    heights: (M,) terrain height, world z, m; NaN marks no ground.
    gap_below: heights below this (or NaN) are a gap (pit), m.
    edges: ((b, x_along), ...): where a gap's edge between samples b - 1 and b lies, placed
        finer than the samples (`TerrainMemory.line_for`, from the scans' own sample positions);
        `bgloco.daemon.planner.patches` cuts there instead of at (b - 1/2) res. Empty: none known.

    Sample i covers x_along in [(i - 1/2) res, (i + 1/2) res): heights are read
    nearest-sample (the terrain is made of flat patches with sharp edges;
    interpolating would invent slopes). Outside the line the end samples hold.
    """

    origin_W: np.ndarray
    yaw: float
    resolution: float
    heights: np.ndarray
    gap_below: float = -0.3
    edges: tuple = ()

    def __post_init__(self):
        o = np.asarray(self.origin_W, dtype=float).ravel()[:2].copy()
        h = np.array(self.heights, dtype=float).ravel()
        if h.size == 0 or self.resolution <= 0:
            raise ValueError("HeightMapLine needs heights and a positive resolution")
        o.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "origin_W", o)
        object.__setattr__(self, "heights", h)

    def _index(self, x_along: float) -> int:
        i = int(math.floor(x_along / self.resolution + 0.5))
        return min(max(i, 0), self.heights.size - 1)

    def along(self, x_W: float, y_W: float) -> float:
        """Distance of world (x, y) along the line from its origin (projection), m."""
        return (x_W - self.origin_W[0]) * math.cos(self.yaw) + (y_W - self.origin_W[1]) * math.sin(self.yaw)

    def height_at(self, x_along: float) -> float:
        """Terrain height at distance x_along along the line, m (NaN: no ground)."""
        return float(self.heights[self._index(x_along)])

    def is_gap(self, x_along: float) -> bool:
        """True when x_along is over a gap (NaN or below gap_below)."""
        h = self.height_at(x_along)
        return not (h >= self.gap_below)

    def height_at_xy(self, x_W: float, y_W: float) -> float:
        """Terrain height under world (x, y), m (projected onto the line)."""
        return self.height_at(self.along(x_W, y_W))

    def is_gap_xy(self, x_W: float, y_W: float) -> bool:
        return self.is_gap(self.along(x_W, y_W))

    def max_height_between(self, x0_along: float, x1_along: float) -> float:
        """Highest ground between two distances along the line, m (gaps ignored)."""
        i0, i1 = sorted((self._index(x0_along), self._index(x1_along)))
        seg = self.heights[i0:i1 + 1]
        seg = seg[seg >= self.gap_below]
        return float(seg.max()) if seg.size else -math.inf


Terrain = Union[HeightMapLine, Callable[[float, float], float]]
"""A HeightMapLine, or a callable (x_W, y_W) -> terrain z, m."""


@dataclass(frozen=True)
class FootholdParams:
    """Foothold selection (typed config).

    h_com: CoM height for k_d, m (paper 0.6). t_swing: swing time for k_d, s (paper 0.3).
    y0_left, y0_right: nominal lateral offsets of the feet from the CoM in the
        heading frame, m (robot fact: half the hip width, left > 0).
    max_lateral: clip of |p_f,y - p_y - y0| (kinematic reach), m.
    """

    h_com: float = 0.6
    t_swing: float = 0.3
    y0_left: float = 0.1
    y0_right: float = -0.1
    max_lateral: float = 0.25
    g: float = GRAVITY

    @property
    def k_d(self) -> float:
        return velocity_reversal_gain(self.h_com, self.t_swing, self.g)


@dataclass(frozen=True)
class FootholdPlan:
    """New footholds of one action (world) and whether each lies over a gap (the paper's d_violate)."""

    left: Foothold
    right: Foothold
    left_in_gap: bool
    right_in_gap: bool


def plan_footholds(action: BgAction, stance_right: Foothold, yaw: float, p_WC: np.ndarray, v_WC: np.ndarray,
                   terrain: Terrain, params: FootholdParams = FootholdParams()) -> FootholdPlan:
    """World footholds of both feet for `action`.

    stance_right: the right foot's foothold when the action starts (frame H origin).
    yaw: heading of the robot, rad (x of H). p_WC, v_WC: (3,) CoM position and
    velocity in world (the MPC's prediction at the action's start), m, m/s.
    The new feet take the heading `yaw`.
    """
    left = place_foot(action.step_x_left, params.y0_left, stance_right, yaw, p_WC, v_WC, terrain, params)
    right = place_foot(action.step_x_right, params.y0_right, stance_right, yaw, p_WC, v_WC, terrain, params)
    return FootholdPlan(left[0], right[0], left[1], right[1])


def place_foot(x_h: float, y0: float, stance_right: Foothold, yaw: float, p_WC: np.ndarray, v_WC: np.ndarray,
               terrain: Terrain, params: FootholdParams = FootholdParams()) -> tuple[Foothold, bool]:
    """One foot of `plan_footholds`: x_h from the action (frame H), y by velocity reversal about
    the nominal offset y0, z from the terrain; returns (foothold, whether it lies over a gap).
    For a callable terrain the height is read once (a gap is a non-finite height)."""
    c, s = math.cos(yaw), math.sin(yaw)
    o = stance_right.p_W
    # CoM lateral position / velocity in H
    p_y = -(p_WC[0] - o[0]) * s + (p_WC[1] - o[1]) * c
    v_y = -v_WC[0] * s + v_WC[1] * c
    y_h = lateral_foothold(p_y, v_y, y0, params.k_d)       # paper: p_y + p_f,y0 + k_d v_y
    # reach: keep the velocity term within max_lateral of the nominal offset
    lim = params.max_lateral
    y_h = p_y + y0 + float(min(max(y_h - p_y - y0, -lim), lim))
    x_W = o[0] + x_h * c - y_h * s
    y_W = o[1] + x_h * s + y_h * c
    if isinstance(terrain, HeightMapLine):
        z_W = terrain.height_at_xy(x_W, y_W)
        gap = terrain.is_gap_xy(x_W, y_W)
    else:
        z_W = float(terrain(x_W, y_W))
        gap = not math.isfinite(z_W)
    if not math.isfinite(z_W):
        z_W = o[2]
    return Foothold(np.array([x_W, y_W, z_W]), yaw), gap
