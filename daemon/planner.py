"""High-level planners: the interface the walk controller queries, and the scripted planner.

A planner turns the robot's (predicted) state and the terrain height map into one
`BgAction` (gait.py): gait, desired forward speed, and the x of the next left and right
footholds in the stance (right) foot's heading frame H. The walk controller asks for an
action whenever the queued contact sequences no longer cover the MPC horizon, from the
MPC's prediction at the queue's end (seed paper, "maintain constant prediction horizon");
`PlannerObs` is that prediction. The BG-policy (ONNX) will be a second `Planner`.

`ScriptedPlanner` (`--planner scripted`): walking only, by simple rules on the height map.

1. Nominal footholds: each foot lands under the CoM's predicted mid-stance position
   (neutral point), left at +0.45 s, right at +0.75 s after the action starts, at the
   speed v_n = b v + (1 - b) v_x (b = `neutral_blend`; v commanded, v_x predicted), plus
   a capture term k (v_x - v) that steps further ahead when the body runs faster than
   commanded:

       x_L = x_c + 0.45 v_n + k (v_x - v),    x_R = x_c + 0.75 v_n + k (v_x - v)

   (x_c, v_x: CoM position and velocity along the heading in H). Relative to the neutral
   point of the actual speed the feedback is (k - 0.45 b)(v_x - v); the MPC does most of
   the speed regulation through the forces (tools/bench_mpc.py's rule is b = 1,
   k = 0.15).
2. The terrain under the line (HeightMapLine along the heading) is cut into flat patches
   (|dh| <= `flat_tol` between neighbouring samples); a patch lower than the stance by
   more than `gap_depth` (or NaN) is a gap. A foot occupies [x - heel, x + toe]; it must
   lie on one solid patch with `edge_margin` to spare on both sides.
3. Stairs: a solid patch shorter than `tread_max` (bounded by height steps) is a tread: the foot steps onto its middle,
   and the right foot joins the left on the same tread (one action = one stair, both feet
   on each tread; v_des = tread / 0.6 s, capped by the commanded speed's `stair_speed_max`).
   Leaving the last tread onto a long level (landing, floor), both feet land just past its
   edge (heel margin + `landing_extra`).
4. Otherwise a foothold that breaks rule 2 is moved to the nearest position that keeps it
   (shorter or longer step), searched within the kinematic reach `max_step` of the stance
   foot; never into a gap. If nothing fits, the foot steps in place (x = its stance x).

Leap and jump rules (gaps too wide to step over, platforms) come with the leap/jump issue:
they go in `ScriptedPlanner._choose_gait`, which returns WALK for now.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .footholds import HeightMapLine
from .gait import GAIT_DURATION, BgAction, Gait
from .schedule import Foothold


@dataclass(frozen=True)
class PlannerObs:
    """What a planner sees at the start of the action it is asked for (world frame W).

    t: the action's start time, s.
    p_WC (3,), v_WC (3,): CoM position (m) and velocity (m/s), predicted by the MPC.
    yaw: heading, rad, about world z (the frame H's x axis).
    stance_left, stance_right: where the feet stand when the action starts.
    v_nominal: the operator's nominal forward speed, m/s.
    """

    t: float
    p_WC: np.ndarray
    v_WC: np.ndarray
    yaw: float
    stance_left: Foothold
    stance_right: Foothold
    v_nominal: float


@runtime_checkable
class Planner(Protocol):
    """A high-level planner: one `BgAction` per query (no blocking, no allocation of note)."""

    name: str

    def plan(self, obs: PlannerObs, heightmap: HeightMapLine | None) -> BgAction: ...


@dataclass(frozen=True)
class ScriptedPlannerConfig:
    """Scripted planner rules (typed)."""

    k_capture: float = 0.3       # step further per (m/s) of speed above the commanded, s
    neutral_blend: float = 1.0   # neutral point speed: this x commanded + (1 - this) x predicted
    flat_tol: float = 0.02       # height step between samples that breaks a flat patch, m
    gap_depth: float = 0.25      # a patch this much below the stance is a gap, m
    edge_margin: float = 0.03    # free ground kept beyond toe and heel, m
    tread_max: float = 0.5       # a raised / lowered patch shorter than this is a stair tread, m
    max_step: float = 0.45       # reach of a step from the stance foot along the heading, m
    min_step: float = -0.15      # shortest step (backwards) allowed when moving a foothold, m
    stair_speed_max: float = 0.6  # cap of v_des on stairs, m/s
    landing_extra: float = 0.05  # leaving stairs: land this far past the heel margin on the new level, m
    search_step: float = 0.01    # foothold search resolution, m


@dataclass(frozen=True)
class Patch:
    """A flat stretch of the height-map line: [x0, x1) along the line (m), height z (m), gap flag."""

    x0: float
    x1: float
    z: float
    gap: bool

    @property
    def length(self) -> float:
        return self.x1 - self.x0

    @property
    def middle(self) -> float:
        return 0.5 * (self.x0 + self.x1)


def patches(line: HeightMapLine, z_ref: float, flat_tol: float, gap_depth: float) -> list[Patch]:
    """Cut the line into flat patches (along-line coordinates; sample i covers
    [(i - 1/2) res, (i + 1/2) res)). The first patch extends to -inf, the last to +inf
    (the end samples hold). Gap: NaN or below z_ref - gap_depth."""
    h = line.heights
    res = line.resolution
    out: list[Patch] = []
    start = 0
    for i in range(1, h.size + 1):
        if i == h.size or not (abs(h[i] - h[i - 1]) <= flat_tol):
            seg = h[start:i]
            good = seg[np.isfinite(seg)]
            z = float(np.median(good)) if good.size else math.nan
            gap = not (z >= z_ref - gap_depth)
            x0 = -math.inf if start == 0 else (start - 0.5) * res
            x1 = math.inf if i == h.size else (i - 0.5) * res
            out.append(Patch(x0, x1, z, gap))
            start = i
    return out


def patch_at(ps: list[Patch], x: float) -> Patch:
    for p in ps:
        if p.x0 <= x < p.x1:
            return p
    return ps[-1]


class ScriptedPlanner:
    """Rule-based walking planner (module docstring)."""

    name = "scripted"

    def __init__(self, toe: float, heel: float, config: ScriptedPlannerConfig = ScriptedPlannerConfig()):
        """toe, heel: extent of the foot ahead of / behind its foothold point, m (robot fact)."""
        self.toe = float(toe)
        self.heel = float(heel)
        self.config = config
        self.last_reason = ""      # which rule fixed the last action (for logs and tests)

    def _choose_gait(self, obs: PlannerObs, ps: list[Patch] | None) -> Gait:
        """Walking only in this issue; leap/jump rules (gaps, platforms) belong here."""
        return Gait.WALK

    def _fits(self, ps: list[Patch], x: float) -> bool:
        m = self.config.edge_margin
        p = patch_at(ps, x)
        return (not p.gap) and p.x0 <= x - self.heel - m and x + self.toe + m <= p.x1

    def _nearest_fit(self, ps: list[Patch], x: float, lo: float, hi: float) -> float | None:
        """Nearest x' in [lo, hi] where the foot fits (search outward from x)."""
        d = self.config.search_step
        n = int(math.ceil(max(hi - lo, 0.0) / d)) + 1
        for k in range(n):
            for cand in (x - k * d, x + k * d):
                if lo <= cand <= hi and self._fits(ps, cand):
                    return cand
        return None

    def plan(self, obs: PlannerObs, heightmap: HeightMapLine | None) -> BgAction:
        c = self.config
        cy, sy = math.cos(obs.yaw), math.sin(obs.yaw)
        o = obs.stance_right.p_W
        x_c = (obs.p_WC[0] - o[0]) * cy + (obs.p_WC[1] - o[1]) * sy
        v_x = obs.v_WC[0] * cy + obs.v_WC[1] * sy
        v = float(obs.v_nominal)
        lead = c.k_capture * (v_x - v)
        v_n = c.neutral_blend * v + (1.0 - c.neutral_blend) * v_x
        x_l = x_c + 0.45 * v_n + lead
        x_r = x_c + 0.75 * v_n + lead
        # the left foot's current x in H (a foot that cannot fit anywhere steps in place)
        ol = obs.stance_left.p_W
        x_l0 = (ol[0] - o[0]) * cy + (ol[1] - o[1]) * sy
        self.last_reason = "nominal"
        ps = None
        if heightmap is not None:
            # along-line coordinate of H's origin: H x = line s - s0
            s0 = heightmap.along(o[0], o[1])
            ps = patches(heightmap, float(o[2]), c.flat_tol, c.gap_depth)
            ps = [Patch(p.x0 - s0, p.x1 - s0, p.z, p.gap) for p in ps]
            stance = patch_at(ps, 0.0)
            p_l = patch_at(ps, x_l)
            # a tread: a short solid patch with height steps at both ends (patches are cut there)
            is_tread = lambda p: (not p.gap and p.length < c.tread_max  # noqa: E731
                                  and math.isfinite(p.x0) and math.isfinite(p.x1))
            # stairs: the next tread ahead of the stance patch within reach
            nxt = next((p for p in ps if p.x0 >= stance.x1 - 1e-9), None)
            tread = None
            if nxt is not None and is_tread(nxt) and nxt.middle - 0.0 <= c.max_step:
                # step onto the next tread when the nominal left foot would reach it or
                # the stance is itself a tread (keep climbing one stair per action)
                if x_l + self.toe + c.edge_margin >= nxt.x0 or is_tread(stance):
                    tread = nxt
            if tread is None and is_tread(p_l) and p_l.x0 >= stance.x1 - 1e-9:   # a tread ahead only
                tread = p_l
            # leaving a flight of stairs: from a tread onto the next (long) level, both feet go
            # onto it just past its edge, with margin for the heel
            landing = None
            if (tread is None and is_tread(stance) and nxt is not None and not nxt.gap
                    and abs(nxt.z - stance.z) > c.flat_tol):
                x_land = nxt.x0 + self.heel + c.edge_margin + c.landing_extra
                if x_land <= c.max_step and self._fits(ps, x_land):
                    landing = x_land
            if tread is not None and self._fits(ps, tread.middle):
                x_l = x_r = tread.middle
                v = min(max(v, (tread.middle - 0.0) / GAIT_DURATION), c.stair_speed_max)
                self.last_reason = "stair"
            elif landing is not None:
                x_l = x_r = landing
                v = min(max(v, landing / GAIT_DURATION), c.stair_speed_max)
                self.last_reason = "stair"
            else:
                lo, hi = c.min_step, c.max_step
                if not self._fits(ps, x_l):
                    fx = self._nearest_fit(ps, x_l, lo, hi)
                    x_l = x_l0 if fx is None else fx
                    self.last_reason = "moved"
                # the right foot may not land behind where the left now stands by more than a step
                if not self._fits(ps, x_r):
                    fx = self._nearest_fit(ps, x_r, max(lo, x_l - c.max_step), min(hi, x_l + c.max_step))
                    x_r = 0.0 if fx is None else fx
                    self.last_reason = "moved"
        gait = self._choose_gait(obs, ps)
        return BgAction(v_des=v, step_x_left=float(x_l), step_x_right=float(x_r), gait=gait)


PLANNERS = {"scripted": ScriptedPlanner}
"""Planner name -> class (the walk controller's `planner` config field)."""
