"""High-level planners: the interface the walk controller queries, and the scripted planner.

A planner turns the robot's (predicted) state and the terrain height map into one
`BgAction` (gait.py): gait, desired forward speed, and the x of the next left and right
footholds in the stance (right) foot's heading frame H. The walk controller asks for an
action whenever the queued contact sequences no longer cover the MPC horizon, from the
MPC's prediction at the queue's end (seed paper, "maintain constant prediction horizon");
`PlannerObs` is that prediction. The BG-policy (ONNX) will be a second `Planner`.

`ScriptedPlanner` (`--planner scripted`): walking, leaping over gaps and jumping onto / off
platforms, by simple rules on the height map.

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
   more than `gap_depth` (or NaN) is a gap; a one-sample patch between two levels (a height
   step's edge sample) is split between them. A foot occupies [x - heel, x + toe]; it must
   lie on one solid patch with `edge_margin` to spare on both sides.
3. Stairs: a solid patch shorter than `tread_max` (bounded by height steps) is a tread: the foot steps onto its middle,
   and the right foot joins the left on the same tread (one action = one stair, both feet
   on each tread; v_des = tread / 0.6 s, capped by the commanded speed's `stair_speed_max`).
   Leaving the last tread onto a long level (landing, floor), both feet land just past its
   edge (heel margin + `landing_extra`). Options (off by default):
   - `stair_spread`: going up, the left foot lands that far behind the tread's middle and the
     right that far ahead (each where it fits). Each tread carries the CoM for one action,
     left stance then right stance; with both feet at the middle the stance foot is up to half
     a tread (15 cm) from the CoM, with the spread 0.045 m 10.5 cm.
   - `stair_com_target`: v_des = (x_feet - x_c) / 0.6 s (x_feet: the new feet's mean x, x_c:
     the predicted CoM at the action's start), so that a CoM that lags behind
     the feet (climbing slows it) catches up instead of falling further behind each stair.
   - `merge_tol`: neighbouring solid patches within that height of each other are one patch
     (height noise cuts flat ground into pieces that would read as treads).
   - `stair_first_step_max`: from a level onto the first tread, a step longer than this goes to
     the level's edge instead (both feet); the next action steps onto the tread from there.
4. Otherwise a foothold that breaks rule 2 is moved to the nearest position that keeps it
   (shorter or longer step), searched within the kinematic reach `max_step` of the stance
   foot; never into a gap. If nothing fits, the foot steps in place (x = its stance x).

5. Leap (`_choose_gait`): the patch after the stance patch is a gap that no walking step
   crosses (the shortest stride over it, from the last fit before it to the first fit after
   it, exceeds `max_step`, or `leap_stride_max` where that is set: a narrower gap is then leapt
   too). The left foot lands beyond the gap at x_L = far edge + heel +
   `edge_margin` + `leap_extra` (with `leap_span_min` > 0 the far edge is read at least that
   far past the near one: a narrower gap is leapt like one that wide); the leap is taken once
   x_L is within `leap_reach` of the stance foot (else the walk rules above step on, and a
   step into the gap is moved back to the edge; the right step that ends within
   `leap_approach_window` of the edge is moved to the edge, the take-off spot, and with
   `leap_gather` > 0 the left foot of that step lands at most `leap_gather` behind it: the
   trailing leg then starts the leap less stretched). The
   right foot lands `leap_right_ahead` further at 0.6 s; v_des carries the CoM to
   `leap_land_behind` before x_L at the left touch-down (0.4 s): v = (x_L - behind - x_c)
   / `leap_time_over`, capped by `leap_speed_max` (the rate limit then brings the speed back
   down over the next actions); the shortened approach step before it runs at
   `leap_approach_speed` (the kinematic reach needs the CoM well ahead at take-off).
   With `leap_run_up` > 0 the right foot's steps to the take-off spot split the way evenly
   before a last step of that length, and with `leap_run_up_com` those split steps run at
   least at v = (x_R - leap_run_up_com - x_c) / 0.6 s: a CoM that the nominal speed would leave
   further behind the new right foot is brought up to that offset, so the take-off starts from
   about the state a run-up from a standstill gives (after a step up, one 0.40 m split step at
   0.5 m/s left the CoM 0.17 m behind the take-off spot's foot).
6. Jump (`_choose_gait`): the patch after the stance patch is solid, long (not a tread) and
   higher or lower by at least `jump_height_min` (a platform edge): both feet land together on
   the new level at x = edge + heel + `edge_margin` + `jump_extra`, once that is within
   `jump_reach` of the stance foot; v = x / 0.6 s. While it is out of reach, walking footholds
   are kept on the stance patch (no walking step onto or off the platform) and the step
   speed is lowered to what the shortened steps cover (v = x_R / 0.6 s, at least
   `approach_speed_min`); before a jump up they end `jump_up_clearance` further from the edge
   (the crouched knee leans the shank out over the toe). Jump down options (off by default):
   `jump_down_reach` takes the jump only from that near the landing (from the edge);
   `jump_down_gather` brings the left foot of the step before it to at most that far behind the
   right one; `jump_down_time_over` T sets v = (x - x_c) / T, the CoM over the new feet at the
   touch-down (the legs then barely swing forward relative to the body in the flight).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.ma  # noqa: F401  (np.median imports it on its first call: 40 ms inside a tick)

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
    pitch, pitch_rate: predicted body pitch (rad, nose down positive) and its rate (rad/s) about
        the heading frame's y axis (the BG-policy's observation has them).
    """

    t: float
    p_WC: np.ndarray
    v_WC: np.ndarray
    yaw: float
    stance_left: Foothold
    stance_right: Foothold
    v_nominal: float
    pitch: float = 0.0
    pitch_rate: float = 0.0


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
    stair_spread: float = 0.0    # going up, the left foot lands this far behind a tread's middle and the
                                 # right this far ahead (each kept where it fits), m
    stair_com_target: bool = False  # stairs: v_des brings the predicted CoM over the new feet by the
                                 # action's end, v = (x_feet - x_c) / 0.6 s (else x_feet / 0.6 s)
    merge_tol: float = 0.0       # neighbouring solid patches whose heights differ by no more than this
                                 # are one patch (a noise spike is no height step; 0: off), m
    landing_extra: float = 0.05  # leaving stairs: land this far past the heel margin on the new level, m
    stair_first_step_max: float = 0.0  # from a level onto the first tread: a step longer than this goes
                                 # to the level's edge instead (both feet; the next action steps onto the
                                 # tread from there, the shortest step; 0: off), m
    search_step: float = 0.01    # foothold search resolution, m
    leap_reach: float = 0.60     # leap: farthest left landing from the stance (right) foot, m
    leap_extra: float = 0.04     # leap: land this far past the heel margin beyond the gap, m
    leap_right_ahead: float = 0.10  # leap: the right foot lands this far ahead of the left, m
    leap_time_over: float = 0.4  # leap: v_des brings the CoM to `leap_land_behind` before the left landing in this time, s
    leap_land_behind: float = 0.2  # leap: the CoM this far behind the left foot at its touch-down, m
    leap_approach_speed: float = 0.8  # before a leap: v_des of the (shortened) approach steps, m/s
    leap_approach_window: float = 0.25  # a right step ending this close before the gap's edge goes to the edge, m
    leap_speed_max: float = 1.2  # leap: cap of v_des, m/s
    leap_gather: float = 0.0     # take-off step: the left foot lands at most this far behind the right, m (0: off)
    jump_height_min: float = 0.12  # a level change this high onto / off a long patch is jumped, m
    jump_reach: float = 0.34     # jump: farthest landing (both feet) from the stance foot, m
    jump_extra: float = 0.03     # jump: land this far past the heel margin on the new level, m
    jump_down_reach: float | None = None  # jump down: farthest landing from the stance foot (None: jump_reach), m
    jump_down_time_over: float | None = None  # jump down: v_des brings the CoM over the landing feet in this
                                 # time from the action's start (None: v = x / 0.6 s), s
    jump_down_gather: float | None = None  # the walking step after which a jump down is in reach of its
                                 # right foothold: the left foot lands at most this far behind it, m (None: off)
    jump_up_clearance: float = 0.0  # before a jump up: the approach steps end this much further before the
                                 # edge (the bent knee leans the shank out over the toe: it hit the
                                 # platform's face), m
    leap_takeoff_margin: float | None = None  # before a leap: free ground kept ahead of the right toe at
                                 # the take-off spot (None: edge_margin), m
    leap_run_up: float = 0.0     # before a leap: the last step to the take-off spot this long, and the steps
                                 # before it evenly spaced (0: off; a nominal step then could leave a last
                                 # step of 10-15 cm, run at `leap_approach_speed`: the CoM far ahead), m
    leap_span_min: float = 0.0   # leap: the left foot lands as if the gap were at least this wide (its far
                                 # edge read this far past the near edge at the least), so a narrow gap gets
                                 # the leap that a gap this wide gets (0: off), m
    leap_stride_max: float | None = None  # a gap whose shortest walking stride over it is longer than this is
                                 # leapt (None: max_step, the gaps no walking step crosses), m
    leap_run_up_com: float | None = None  # the run-up's split steps: v_des at least brings the predicted CoM
                                 # to this far behind the right foot by the action's end (None: off), m
    approach_speed_min: float = 0.2  # before a leap / jump: lowest v_des of the shortened steps, m/s
    lookahead: float = 1.0       # gaps / platform edges this far ahead of the stance foot matter, m

    def __post_init__(self):
        for name, low in (("jump_down_reach", 0.0), ("jump_down_time_over", 0.0), ("jump_down_gather", None)):
            v = getattr(self, name)
            if v is None:
                continue
            if not math.isfinite(v) or (v < 0.0 if low is None else v <= low):
                rule = ">= 0" if low is None else "> 0"
                raise ValueError(f"scripted planner: {name} = {v!r} must be {rule} (leave it out for the default)")
        if not (math.isfinite(self.leap_run_up) and 0.0 <= self.leap_run_up <= self.max_step):
            raise ValueError(f"scripted planner: leap_run_up = {self.leap_run_up!r} must be 0 (off) or a step "
                             f"length up to max_step ({self.max_step} m)")
        if not (math.isfinite(self.leap_span_min) and 0.0 <= self.leap_span_min <= self.leap_reach):
            raise ValueError(f"scripted planner: leap_span_min = {self.leap_span_min!r} must be 0 (off) or a gap "
                             f"width up to leap_reach ({self.leap_reach} m)")
        if self.leap_stride_max is not None and not (math.isfinite(self.leap_stride_max) and self.leap_stride_max > 0):
            raise ValueError(f"scripted planner: leap_stride_max = {self.leap_stride_max!r} must be a stride > 0 in m "
                             "(leave it out for max_step)")
        if self.leap_run_up_com is not None and not math.isfinite(self.leap_run_up_com):
            raise ValueError(f"scripted planner: leap_run_up_com = {self.leap_run_up_com!r} must be a finite "
                             "distance in m (leave it out for off)")
        if self.leap_takeoff_margin is not None and not math.isfinite(self.leap_takeoff_margin):
            raise ValueError(f"scripted planner: leap_takeoff_margin = {self.leap_takeoff_margin!r} must be a "
                             "finite margin in m (leave it out for edge_margin)")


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


def patches(line: HeightMapLine, z_ref: float, flat_tol: float, gap_depth: float,
            merge_tol: float = 0.0) -> list[Patch]:
    """Cut the line into flat patches (along-line coordinates; sample i covers
    [(i - 1/2) res, (i + 1/2) res)). The first patch extends to -inf, the last to +inf
    (the end samples hold). Gap: NaN or below z_ref - gap_depth. A cut between samples b - 1 and
    b lies at (b - 1/2) res, or where `line.edges` places it (a gap's edge read finer).

    merge_tol > 0: neighbouring solid patches whose (median) heights differ by at most
    merge_tol are joined again. Height noise (std s) cuts flat ground where two neighbouring
    samples differ by more than flat_tol (for s = 5 mm and flat_tol = 2 cm: about one pair in
    200, one scan in 7); the pieces have the same height and are not treads."""
    h = line.heights
    res = line.resolution

    def height(a: int, b: int) -> float:
        seg = h[a:b]
        good = seg[np.isfinite(seg)]
        return float(np.median(good)) if good.size else math.nan

    def is_gap(z: float) -> bool:
        return not (z >= z_ref - gap_depth)

    segs: list[tuple[int, int, float]] = []       # (first sample, end sample, height)
    start = 0
    hl = h.tolist()                               # (the same comparisons on Python floats)
    for i in range(1, h.size + 1):
        if i == h.size or not (abs(hl[i] - hl[i - 1]) <= flat_tol):
            z = height(start, i)
            if (merge_tol > 0.0 and segs and not is_gap(z) and not is_gap(segs[-1][2])
                    and abs(z - segs[-1][2]) <= merge_tol):
                a = segs.pop()[0]
                z = height(a, i)
                segs.append((a, i, z))
            else:
                segs.append((start, i, z))
            start = i
    cut = dict(line.edges)                        # refined gap edges: sample index -> x along
    out: list[Patch] = []
    for a, b, z in segs:
        x0 = -math.inf if a == 0 else cut.get(a, (a - 0.5) * res)
        x1 = math.inf if b == h.size else cut.get(b, (b - 0.5) * res)
        out.append(Patch(x0, x1, z, is_gap(z)))
    # A one-sample patch between two solid ones, its height strictly between theirs, is a height
    # step's edge (the cell saw part of each level, or the fused median mixed them), not a tread:
    # the edge goes through its middle. As a "tread" it broke the stairs rule (the next patch
    # ahead was a 5 cm sliver no foot fits on: a foot skipped a tread, stairs_5x0.1 going down).
    j = 1
    while j < len(out) - 1:
        p, prev, nxt = out[j], out[j - 1], out[j + 1]
        if (p.length <= 1.5 * res and not (p.gap or prev.gap or nxt.gap)
                and min(prev.z, nxt.z) < p.z < max(prev.z, nxt.z)):
            m = p.middle
            out[j - 1:j + 2] = [Patch(prev.x0, m, prev.z, False), Patch(m, nxt.x1, nxt.z, False)]
        else:
            j += 1
    return out


def patch_at(ps: list[Patch], x: float) -> Patch:
    for p in ps:
        if p.x0 <= x < p.x1:
            return p
    return ps[-1]


class ScriptedPlanner:
    """Rule-based planner: walk, leap, jump (module docstring)."""

    name = "scripted"

    def __init__(self, toe: float, heel: float, config: ScriptedPlannerConfig = ScriptedPlannerConfig()):
        """toe, heel: extent of the foot ahead of / behind its foothold point, m (robot fact)."""
        self.toe = float(toe)
        self.heel = float(heel)
        self.config = config
        self.last_reason = ""      # which rule fixed the last action (for logs and tests)
        self._patches_of: tuple | None = None   # (line, z_ref, patches) of the last query

    def _patches(self, line: HeightMapLine, z_ref: float) -> list[Patch]:
        """`patches` of the line, kept for the next query with the same line and reference height
        (the walk controller re-plans from each new MPC prediction on the same terrain line, which
        it keeps until the next scan)."""
        c = self.config
        memo = self._patches_of
        if memo is None or memo[0] is not line or memo[1] != z_ref or memo[2] is not c:
            memo = self._patches_of = (line, z_ref, c, patches(line, z_ref, c.flat_tol, c.gap_depth, c.merge_tol))
        return list(memo[3])

    def _obstacle(self, ps: list[Patch]) -> tuple[Gait, Patch, Patch] | None:
        """The next leap or jump obstacle ahead of the stance patch (rules 5, 6): (gait, the
        stance patch, the patch to land on), else None."""
        c = self.config
        stance = patch_at(ps, 0.0)
        if not math.isfinite(stance.x1) or stance.x1 > c.lookahead:
            return None
        i = ps.index(stance)
        if i + 1 >= len(ps):
            return None
        nxt = ps[i + 1]
        if nxt.gap:
            far = ps[i + 2] if i + 2 < len(ps) else None
            if far is None or far.gap:
                return None
            # shortest walking stride over the gap: last fit before it -> first fit after it
            stride = (far.x0 + self.heel + c.edge_margin) - (nxt.x0 - self.toe - c.edge_margin)
            return (Gait.LEAP, stance, far) if stride > (c.leap_stride_max or c.max_step) else None
        long = not (nxt.length < c.tread_max and math.isfinite(nxt.x1))
        if long and abs(nxt.z - stance.z) >= c.jump_height_min:
            return Gait.JUMP, stance, nxt
        return None

    def _choose_gait(self, obs: PlannerObs, ps: list[Patch] | None, x_c: float
                     ) -> tuple[Gait, float, float, float] | None:
        """Leap / jump (module docstring, rules 5 and 6): (gait, x_L, x_R, v_des) when the
        obstacle ahead is within reach of the stance foot now, else None (walk)."""
        if ps is None:
            return None
        c = self.config
        obstacle = self._obstacle(ps)
        if obstacle is None:
            return None
        gait, stance, land = obstacle
        if gait == Gait.LEAP:
            x_l = land.x0 + self.heel + c.edge_margin + c.leap_extra
            if c.leap_span_min > 0.0:
                # a narrow gap gets the leap of a gap leap_span_min wide (its far edge read there)
                x_span = stance.x1 + c.leap_span_min + self.heel + c.edge_margin + c.leap_extra
                if x_span > x_l and self._fits(ps, x_span):
                    x_l = x_span
            if x_l > c.leap_reach or not self._fits(ps, x_l):
                return None
            x_r = x_l + c.leap_right_ahead
            if not self._fits(ps, x_r):
                x_r = x_l
            v_x = obs.v_WC[0] * math.cos(obs.yaw) + obs.v_WC[1] * math.sin(obs.yaw)
            v = min(max((x_l - c.leap_land_behind - x_c) / c.leap_time_over, v_x, 0.0), c.leap_speed_max)
            return Gait.LEAP, x_l, x_r, v
        x = self._jump_landing(land)
        down = land.z < obstacle[1].z
        if x > self._jump_reach(down) or not self._fits(ps, x):
            return None
        if down and c.jump_down_time_over is not None:
            # the CoM over the new feet at the touch-down: the legs then barely swing relative to
            # the body in the flight (a forward swing pitches the torso nose-down)
            return Gait.JUMP, x, x, min(max((x - x_c) / c.jump_down_time_over, 0.0), c.leap_speed_max)
        return Gait.JUMP, x, x, x / GAIT_DURATION

    def _jump_landing(self, land: Patch) -> float:
        """x (H, m) where both feet land on the new level of a jump (rule 6)."""
        return land.x0 + self.heel + self.config.edge_margin + self.config.jump_extra

    def _jump_reach(self, down: bool) -> float:
        """Farthest jump landing from the stance foot, m: `jump_down_reach` for a jump down when set."""
        c = self.config
        return c.jump_down_reach if down and c.jump_down_reach is not None else c.jump_reach

    def _stair_speed(self, v: float, x_l: float, x_r: float, x_c: float) -> float:
        """v_des of a stair action (module docstring, rule 3) with new feet at x_l, x_r (H, m),
        commanded speed v and predicted CoM x_c (H, m) at the action's start."""
        c = self.config
        x_feet = 0.5 * (x_l + x_r)
        if c.stair_com_target:
            # the CoM over the new feet at the action's end: a CoM that lags (climbing slows it)
            # is caught up, not left to fall further behind the feet (one stair = one action)
            return min(max((x_feet - x_c) / GAIT_DURATION, c.approach_speed_min), c.stair_speed_max)
        return min(max(v, x_feet / GAIT_DURATION), c.stair_speed_max)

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
            ps = self._patches(heightmap, float(o[2]))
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
                if c.stair_spread > 0.0 and tread.z > stance.z:
                    # up: left behind the middle, right ahead (the stance foot stays nearer the CoM;
                    # down, the middle: landing behind it the heel came down on the edge above)
                    lo = tread.x0 + self.heel + c.edge_margin
                    hi = tread.x1 - self.toe - c.edge_margin
                    x_l = min(max(tread.middle - c.stair_spread, lo), tread.middle)
                    x_r = max(min(tread.middle + c.stair_spread, hi), tread.middle)
                self.last_reason = "stair"
                if c.stair_first_step_max > 0.0 and not is_tread(stance) and x_l > c.stair_first_step_max:
                    # onto the first tread from a level: a long step (Tello from 0.23 m before the
                    # edge: 0.37 m down onto the tread, the CoM fell behind) becomes a step to the
                    # edge; the next action steps onto the tread from there
                    edge = stance.x1 - self.toe - c.edge_margin
                    if edge > 0.0 and self._fits(ps, edge):
                        x_l = x_r = edge
                        self.last_reason = "stair_approach"
                v = self._stair_speed(v, x_l, x_r, x_c)
            elif landing is not None:
                x_l = x_r = landing
                v = self._stair_speed(v, x_l, x_r, x_c)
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
        if ps is not None:
            choice = self._choose_gait(obs, ps, x_c)
            if choice is not None:
                gait, x_l, x_r, v = choice
                self.last_reason = gait.name.lower()
                return BgAction(v_des=float(v), step_x_left=float(x_l), step_x_right=float(x_r), gait=gait)
            obstacle = self._obstacle(ps)
            if obstacle is not None:
                # approach: walking steps stay on the stance patch (the nearest-fit rule already
                # keeps them out of a gap; a platform edge needs the clamp), as short as needed
                stance = obstacle[1]
                margin = c.edge_margin
                if obstacle[0] == Gait.LEAP and c.leap_takeoff_margin is not None:
                    margin = c.leap_takeoff_margin
                edge = stance.x1 - self.toe - margin
                run_up = False
                if obstacle[0] == Gait.JUMP and obstacle[2].z > stance.z:
                    edge -= c.jump_up_clearance
                if obstacle[0] == Gait.LEAP and c.leap_run_up > 0.0 and edge > c.max_step:
                    # the run-up: the steps before the last one split what lies before it evenly
                    rest = edge - c.leap_run_up
                    x = rest / max(1, math.ceil(rest / c.max_step - 1e-9))
                    if x > 0.0 and self._fits(ps, x):
                        x_r = x
                        x_l = min(x_l, x_r)
                        self.last_reason = "approach"
                        run_up = True
                if obstacle[0] == Gait.LEAP and edge <= c.max_step and x_r >= edge - c.leap_approach_window:
                    # the last step before a leap ends at the edge (take off from there)
                    x_r = edge
                    x_l = min(x_l, edge)
                    if c.leap_gather > 0.0:
                        x_l = max(x_l, edge - c.leap_gather)
                    self.last_reason = "moved"
                if x_l > edge or x_r > edge:
                    x_l, x_r = min(x_l, edge), min(x_r, edge)
                    self.last_reason = "approach"
                if obstacle[0] == Gait.JUMP and obstacle[2].z < stance.z and c.jump_down_gather is not None:
                    # the jump down will start from this step's right foot: the left lands beside it
                    if (self._jump_landing(obstacle[2]) - x_r <= self._jump_reach(True)
                            and x_l < x_r - c.jump_down_gather):
                        x_l = x_r - c.jump_down_gather
                        self.last_reason = "approach"
                if obstacle[0] == Gait.LEAP and self.last_reason == "moved":
                    v = max(v, c.leap_approach_speed)    # a leap needs speed: run up
                elif self.last_reason in ("approach", "moved"):
                    v = min(v, max(x_r / GAIT_DURATION, c.approach_speed_min))
                    if run_up and self.last_reason == "approach" and c.leap_run_up_com is not None:
                        v = min(max(v, (x_r - c.leap_run_up_com - x_c) / GAIT_DURATION), c.leap_speed_max)
        return BgAction(v_des=v, step_x_left=float(x_l), step_x_right=float(x_r), gait=Gait.WALK)


PLANNERS = {"scripted": ScriptedPlanner}
"""Planner name -> class (the walk controller's `planner` config field)."""
