"""Walking controller: estimator + planner + contact schedule + convex MPC + swing + WBIC.

Per tick at time t (the joint state's time):

1. Contact of each toe/heel point: the schedule's (planned) flags, corrected by touch-down
   handling: a foot in planned swing past `early_td_phase` of its swing whose sole (from
   the leg kinematics) is within `td_height` of its target height (relative to the stance
   foot, so estimator drift does not matter) has touched down early: it is in contact from
   then on; a foot that should be down but is still more than `td_height` above its target
   keeps reaching down along -z at `late_td_speed` for at most `late_td_max` s (a late
   touch-down) before it is taken as in contact anyway. With `hold_stance_while_late` the
   other foot does not lift off while one is late (the walk gait has no flight phase); with
   `mpc_actual_contact` the MPC's first knot uses these flags (an early foot takes load at once)
   and the MPC is re-solved in the tick the flags change.
2. State estimate (StateEstimator) with those contact flags.
3. Keep the contact schedule covered (seed paper, "maintain constant prediction horizon"):
   while the queued sequences do not cover [t, t + horizon], ask the planner for a new
   `BgAction` from the MPC's predicted state at the queue's end (the estimate moved at its
   velocity when no plan reaches that far). As in the paper ("from step n+3 to n+h the
   policy outputs a new action every time the MPC produces a new prediction"), each new
   plan re-plans the queued actions that have not started yet (`replan`), and the right
   foot of the running action is re-placed until it lifts off. Footholds
   (footholds.plan_footholds): x from the action in the stance (right) foot's heading
   frame, z from the height map, y by the velocity-reversal rule p + y0 + k_d v from the
   predicted CoM state at the foot's lift-off, with v measured relative to the nominal
   periodic (H-LIP) orbit's lateral velocity v_orbit = y0 w tanh(w T/2) (with the raw
   velocity the rule has no periodic solution for y0 != 0 and the stance widens to the
   reach clip). Nothing pulls the CoM back to a lateral path: walks drift sideways.
   The commanded speed is rate-limited per action (`accel_max`).
4. MPC (ConvexMpc) re-solved every `mpc_period` s from the estimate: synchronously in
   lockstep, in a worker process in real time (mpc_worker.py; `prepare` waits for its start-up
   before the daemon's loop, and the ticks after a reset hold the stance until its first plan
   arrives: `_hold`). In real time steps 3 and 4 come after the command (step 6), one slice
   per tick (`_plan_ahead`). The reference integrates
   the action's v_des along the heading and the operator's yaw rate (omni-directional
   walking). The contact points of feet standing on their current foothold are replaced
   by the estimator's filtered contact points (where the feet really are). With
   `flight_ground_ballistic` the height reference over a flight phase is the ballistic arc
   between the two levels, with its vertical velocity (`_ballistic_flight_ref`).
5. Targets read from the newest plan BY TIME (plan.sample(t)): CoM position / velocity and
   orientation / angular velocity of the plan, CoM acceleration from the planned forces
   (a = sum f / m + g), reference forces f_W. Swing feet: Bezier swings (swing.py) from
   where the foot was at lift-off to its planned foothold, apex `swing_clearance` (+
   `swing_clearance_flight` in a leap / jump) above the
   highest terrain under the swing.
6. WBIC: contact > orientation > CoM > swing feet > hands (operator carry) > posture,
   then the joint command (Wbic.joint_command). A carried box of the operator's `carry_kg` is in
   the controller's own pinocchio model (estimator, WBIC) and in the MPC's single body (`_carry`).

Config: `WalkConfig` (typed). When the daemon builds the controller with the robot facts only:
the defaults, then the robot's tuning robots/<name>/walk.toml (per-robot gains, weights,
swing), then $BGLOCO_WALK_CONFIG (TOML); $BGLOCO_WALK_PLANNER / $BGLOCO_WALK_MPC override
`planner` (the daemon's --planner) and `mpc_worker` ("process" for real time).

No ground truth is read: only ControllerInputs (encoders, IMU, height map, operator).
The height map's origin is anchored at the estimated CoM at the scan's time (the scan is
robot-relative, like a real sensor), and recent scans are kept so that footholds behind
the newest scan's first sample are still known and each height is the median over the
newest `terrain_fuse` scans that cover it (`TerrainMemory`), for footholds and swings and for
the line the planner cuts into patches alike.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from .controller import (CommandMode, ControllerInputs, ControllerMode, JointCommand, RobotFacts)
from .estimator import EstimatorConfig, EstimatorHealth, EstimatorOutput, StateEstimator
from .footholds import FootholdParams, HeightMapLine, place_foot
from .gait import GAIT_DURATION, GAITS, KNOT_DT, BgAction, Gait
from .monitor import PlannerQuery
from .mpc import GRAVITY, MpcPlan, MpcSettings, SrbState, rotz, yaw_of
from .mpc_worker import DelayedMpc, MpcModel, MpcRequest, ProcessMpc, ReferenceSpec, SyncMpc
from .planner import PLANNERS, PlannerObs, ScriptedPlannerConfig
from .schedule import ContactSchedule, ContactWindow, FootGeometry, Foothold
from .swing import SwingTrajectory, plan_swing
from .tasks import WbcModel, wbc_model_from_robot
from .wbic import Wbic, WbicConfig, WbicOutput, WbicTargets

WALK_PLANNERS = (*PLANNERS, "bg_policy")
"""Planner names the walk controller takes: planner.PLANNERS and the ONNX BG-policy (bg_policy.py,
imported only when chosen: onnxruntime stays out of a scripted run)."""


def policy_walk_config(c: "WalkConfig", adjust) -> "WalkConfig":
    """The walk settings while the BG-policy plans: `c` with the robot config's [policy] walk
    adjustments (robots.config.PolicyObs `adjust`): its own height below standing, and the MPC's
    kinematic box set to the box the policy was trained with (bg_policy.policy_box_half). The
    policy steps and speeds as its 2D world allowed; these keep the 3D walk within that world's
    reach. Other planners keep `c`."""
    if adjust.walk_com_height_drop is not None:
        c = replace(c, com_height_drop=float(adjust.walk_com_height_drop))
    if adjust.mpc_kinematic_box:
        from .bg_policy import policy_box_half, policy_file

        c = replace(c, mpc=replace(c.mpc, kin_x_half=policy_box_half(policy_file())))
    return c


def make_planner(name: str, toe: float, heel: float, scripted: ScriptedPlannerConfig,
                 policy_height_shift: float = 0.0):
    """The planner called `name` (WALK_PLANNERS). toe, heel: the foot's extent ahead of / behind its
    foothold point, m (the scripted planner's rules need them). policy_height_shift: the BG-policy's
    observation height shift, m (the robot config's [policy] obs_height_shift)."""
    if name == "bg_policy":
        from .bg_policy import BgPolicyPlanner, policy_file

        return BgPolicyPlanner(policy_file(), policy_height_shift)
    if name not in PLANNERS:
        raise ValueError(f"walk: unknown planner {name!r}; known: {list(WALK_PLANNERS)}")
    return PLANNERS[name](toe, heel, scripted)


_FLIGHT_GAITS = frozenset(g for g, seq in GAITS.items() if seq.has_flight())
"""Gaits with a flight phase (leap, jump): asked in every tick, where has_flight() is a numpy reduction."""

G_W = np.array([0.0, 0.0, -GRAVITY])
LEVEL_STEP = 0.02
"""m: a height change larger than this between two footholds (or support levels) is a step up or down."""
MPC_SOLVERS = {"sync": SyncMpc, "process": ProcessMpc, "delayed": DelayedMpc}
"""WalkConfig.mpc_worker: the MPC solver each name builds (mpc_worker.py)."""
SLICE_COVER = 0.02
"""s: the real-time loop ends its share of a re-plan between dropping the queued actions and
queueing new ones only while the running action lasts this long (`_cover_horizon_steps`)."""


@dataclass(frozen=True)
class WalkConfig:
    """Walking controller settings (typed; robot facts come from the robot config)."""

    planner: str = "scripted"        # high-level planner (planner.PLANNERS): --planner
    mpc_worker: str = "sync"         # "sync": solve in the tick (lockstep); "process": worker (real time);
                                     # "delayed": lockstep, the plan handed out as the worker's (DelayedMpc)
    mpc_period: float = 0.03         # MPC re-solve period, s (20-50 ms)
    start_delay: float = 0.3         # double support before the first action, s
    com_height: float = 0.0          # CoM height above the soles, m (0: the robot's nominal)
    com_height_drop: float = 0.02    # walk this much lower than standing (knee margin), m
    com_height_window: float = 0.0   # the MPC's ground height under the CoM: the planned support
                                     # height averaged over this long, centred (0: not averaged;
                                     # stairs: a ramp instead of a whole rise at each touch-down), s
    com_height_drop_step: float = 0.0  # ... and lower by this where the support height in that window
                                     # rises by a step (> 5 cm; faded in from 3 cm): going up, m
    flight_ground_ballistic: str = "off"  # the MPC's height reference over a flight phase on the ballistic
                                     # arc between the two levels: "down" (onto a lower level only),
                                     # "not_up" (all but onto a higher level: leaps and jumps down), "all",
                                     # "off" (the support-height line)
    com_height_drop_flight: float = 0.0  # extra drop of the MPC's height reference during an action
                                     # with a flight phase (leap, jump) and `flight_drop_after` s
                                     # after it: a crouched take-off keeps the knee off its
                                     # extension limit, a lower landing absorbs the fall, m
    flight_drop_after: float = 0.3   # ... kept this long after the flight action ends, s
    flight_drop_ramp: float = 0.1    # ... faded in / out over this long, s
    flight_est_release: float = 0.0  # the estimator takes the feet as off the ground this long
                                     # before a planned flight phase (the push-off foot rolls and
                                     # slips; the accelerometer alone carries the velocity), s
    mpc_q_f_flight: float = 0.0      # the MPC's force weight (mpc.q_f) over each action with a flight
                                     # phase and `flight_drop_after` s after it (0: mpc.q_f there too)
    mpc_q_f_flight_before: float = 0.0  # ... and from this long before such an action (the run-up), s
    swing_clearance: float = 0.12    # swing apex above the highest terrain under the swing, m
    swing_clearance_step: float = 0.0   # extra clearance for a swing between different heights, m
    swing_clearance_flight: float = 0.08  # extra clearance for a swing of a gait with flight (leap, jump), m
    swing_clearance_flight_down: float | None = None  # a flight swing onto a lower level (a jump down): this
                                     # clearance alone, over the level it leaves (None: the sum above), m
    swing_td_depth: float = 0.015    # swing ends this far below the foothold (lands on time), m
    swing_td_depth_flight: float = 0.0  # extra depth for a swing that ends a flight phase: the foot
                                     # reaches the ground before the planned touch-down (shorter
                                     # real flight, the body lands higher), m
    swing_td_depth_flight_down: float | None = None  # ... instead, for a flight onto a lower level (a jump
                                     # down: the body falls onto the feet; None: the same), m
    landing_f_max: float = 0.0       # MPC normal-force bound per contact point over the landing of a
                                     # flight phase (leap, jump), x m g (0: off; the knee's torque limit
                                     # holds only so much: the deceleration is spread over the stance)
    landing_mu: float = 0.0          # ... and friction coefficient of the MPC's pyramid there (0: mu; a
                                     # braking force at the foot loads hip and knee through the leg)
    landing_f_max_time: float = 0.25  # ... from the flight's start to this long after its planned touch-down, s
    landing_reach: float = 0.0       # a swing that ends a flight phase keeps its sole target within this of
                                     # the hip (WbicTargets.swing_reach; 0: off): it lands on a bent knee,
                                     # not on a stretched one whose joint stop takes the impact, m
    landing_flat: bool = False       # ... and levels its sole (WbicTargets.swing_flat): toe and heel land
                                     # together (a heel strike rolled the foot while taken as standing)
    mpc_landing_lead: float = 0.0    # the MPC's window has the foot whose touch-down ends a leap's flight
                                     # down on its new foothold this long before the planned touch-down:
                                     # a shorter planned flight (0: off), s
    mpc_early_landing: bool = False  # a foot that touches down early at the end of a flight phase (see
                                     # early_td_flight) is in contact in the MPC's window from then on
                                     # (not at the planned touch-down: the body fell unsupported till then),
                                     # and the MPC re-solves at once
    flight_zoff_gain: float = 0.0    # during a leap / jump the estimate's z offset follows the feet down with
                                     # this gain per tick (0: 0.02), early landings included: the estimate
                                     # jumps 5-10 cm up at the first contact after a flight, and the slow
                                     # filter lowered the MPC's height reference by that for ~0.2 s
    early_td_phase: float = 0.6      # a swing past this phase may touch down early
    early_td_flight: bool = True     # ... also a swing that ends a flight phase (leap, jump)
    td_height: float = 0.012         # sole this close to its target height: touched down, m
    td_height_flight: float = -1.0   # ... for an early touch-down that ends a flight phase (< 0: td_height;
                                     # a flag above the ground takes a foot moving with the body as
                                     # standing: the estimate's velocity goes to ~0), m
    late_td_speed: float = 0.3       # late touch-down: keep reaching down at this speed, m/s
    late_td_max: float = 0.08        # ... for at most this long, s
    hold_stance_while_late: bool = False  # a foot late to touch down keeps the other one down
    carry_planned_force: bool = False  # the WBIC's force reference: the plan's force on points not in
                                     # contact this tick is shared by the points that are (MIT Humanoid:
                                     # 50 ms of zero reference force while a foot was late)
    mpc_actual_contact: bool = False  # the MPC's first knot uses this tick's contact flags (and
                                     # re-solves at once when they change)
    swing_xy_end_flight: float = 1.0  # a swing that ends a flight (leap / jump landing) is over its foothold after
                                      # this fraction of the swing (swing.SwingTrajectory.xy_end; 1: at its end)
    swing_xy_end_down: float = 1.0   # a walking swing onto a lower level (a stair down) is over its foothold
                                     # (x, y) after this fraction of the swing, then comes straight down: on the
                                     # full-swing curve MIT's heel caught the edge above (1: at its end)
    mpc_estimator_z: bool = False    # MPC height reference and planned points shifted by the
                                     # estimate's z offset (follow the estimator's z drift)
    max_tilt: float = 0.8            # torso tilt beyond which the walk gives up (damp), rad
    accel_max: float = 0.3           # commanded speed changes at most this fast, m/s^2
    mu: float = 0.6                  # friction coefficient for MPC and WBIC
    f_max_factor: float = 1.5        # MPC normal-force bound per point, x m g
    terrain_memory_s: float = 2.0    # height-map scans kept, s
    terrain_z_settle: float = 0.03   # [estimator] terrain_z_noise > 0: a point's terrain height is read once it
                                     # has been in contact this long (s), at its estimated position ...
    terrain_z_span: float = 0.04     # ... and at this distance before and behind it along the heading (m):
    terrain_z_flat: float = 0.01     # ... used only where the three agree within this (m; not at an edge)
    terrain_fuse: int = 10           # a terrain height is the median over this many scans (TerrainMemory;
                                     # 1: the newest scan's sample, as before)
    terrain_edge_drop: float = 0.0   # a gap's edge (no ground, or this much lower) read finer than the height
                                     # map's samples, from the scans' own sample positions (TerrainMemory;
                                     # the scripted planner's take-off spot before a gap; 0: off), m
    yaw_des_window: float = 0.3      # held heading kept within this of the measured one, rad
    foot_yaw_lead: float = 0.0      # feet turned ahead by this x yaw rate x time to touch-down
    lateral_at_liftoff: bool = True  # lateral rule from the predicted state at the foot's lift-off (else touch-down)
    replan: bool = True              # re-plan actions not started yet from each new MPC prediction
    extrapolate_max: float = 0.4     # use a plan this far past its end (constant velocity), s
    wbic: WbicConfig = field(default_factory=lambda: WbicConfig(
        kp_com=(60.0, 60.0, 100.0), kd_com=(15.0, 15.0, 20.0), kp_swing=500.0, kd_swing=45.0,
        swing_yaw=False))
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    # q_f 0.1 (MpcSettings: 0.02): smoother forces. Flat, 10 m at 0.5 m/s, device seeds 0-3: Tello walked
    # 4 of 4 (0.02: 3 of 4, seed 2 fell in a growing vertical bounce, the stance force dipping to 5-20 N),
    # Digit 2 of 2 (both), MIT Humanoid 1 of 3 (both: seeds 0 / 1 pass with 0.1 / 0.02).
    mpc: MpcSettings = field(default_factory=lambda: MpcSettings(q_v=(20.0, 20.0, 10.0), q_f=0.1))
    scripted: ScriptedPlannerConfig = field(default_factory=ScriptedPlannerConfig)


ROBOT_WALK_FILE = "walk.toml"
"""Per-robot walking tuning: robots/<name>/walk.toml, a partial WalkConfig (same keys)."""


def _merge(base: dict, over: dict) -> dict:
    """`over` on top of `base`, recursing into tables."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def walk_config_from_env(robot_dir=None) -> WalkConfig:
    """WalkConfig in layers, each overriding the one before (unknown keys rejected in each):

    1. the defaults of WalkConfig;
    2. the robot's tuning, `robot_dir`/walk.toml when there is one (per-robot gains, weights,
       swing; a partial WalkConfig);
    3. the TOML file named by $BGLOCO_WALK_CONFIG (keys it sets override the robot's);
    4. $BGLOCO_WALK_PLANNER / $BGLOCO_WALK_MPC overriding `planner` / `mpc_worker`.
    (The daemon's --planner flag is to be wired to `planner`.)"""
    import tomllib
    from pathlib import Path

    from bgloco.tools import typed_config
    # a layer's partial table ([wbic], [mpc], ...) overrides only its keys: the rest keep
    # WalkConfig's own defaults (which differ from WbicConfig's / MpcSettings')
    data: dict = typed_config.to_dict(WalkConfig())
    layers = []
    if robot_dir is not None and (Path(robot_dir) / ROBOT_WALK_FILE).is_file():
        layers.append(Path(robot_dir) / ROBOT_WALK_FILE)
    if os.environ.get("BGLOCO_WALK_CONFIG"):
        layers.append(Path(os.environ["BGLOCO_WALK_CONFIG"]))
    for path in layers:
        typed_config.load(WalkConfig, path)        # each layer on its own: unknown keys, types, file errors
        data = _merge(data, tomllib.loads(path.read_text()))
    cfg = typed_config.from_dict(WalkConfig, data) if layers else WalkConfig()
    over = {}
    if os.environ.get("BGLOCO_WALK_PLANNER"):
        over["planner"] = os.environ["BGLOCO_WALK_PLANNER"]
    if os.environ.get("BGLOCO_WALK_MPC"):
        over["mpc_worker"] = os.environ["BGLOCO_WALK_MPC"]
    return replace(cfg, **over) if over else cfg


def carry_planned_force(f_W: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """The plan's reaction forces (npts, 3) on the points in `contact` only: the force planned on
    points not down this tick (a late foot; a foot held down while the plan lifts it) is shared
    equally by the points that are, so the total (the CoM's planned acceleration) stays; the
    points not down get zero. `f_W` itself when nothing moves (no point down, or none planned off)."""
    off = ~contact
    if not contact.any() or not off.any() or not np.any(f_W[off] != 0.0):
        return f_W
    out = f_W.copy()
    out[contact] += f_W[off].sum(axis=0) / int(contact.sum())
    out[off] = 0.0
    return out


def _median(vals: list[float]) -> float:
    """np.median of a short list of finite floats, bit for bit (the middle value, or the mean of
    the two middle ones), at a tenth of its cost: it runs several times per foothold in the tick."""
    v = sorted(vals)
    n = len(v)
    return float(v[n // 2]) if n % 2 else float((v[n // 2 - 1] + v[n // 2]) / 2)


EDGE_SCANS = 20
"""Scans (newest) whose samples place a gap's edge (TerrainMemory._gap_edges): 0.5 s at 40 Hz, over
which the estimate, in whose frame each scan is anchored, moves by millimetres."""


class TerrainMemory:
    """Recent height-map lines (anchored in the estimator's frame); a query reads the lines that
    cover the point, else the nearest end of the newest line.

    `fuse`: a covered point's height is the median of its nearest sample in the `fuse` newest
    lines that cover it (1: the newest line's sample alone). The terrain is static and each scan's
    noise independent, so the median over scans is the height with that noise mostly removed
    (the harness's 5 mm per sample: a foothold 2 cm low on flat ground was taken as a late
    touch-down while its foot stood on the ground); near an edge it is the side most scans saw.
    Where one of those lines reads no ground (NaN), the newest line's sample is returned as read."""

    def __init__(self, keep_s: float, behind: float = 0.5, fuse: int = 1, edge_drop: float = 0.0):
        if fuse < 1:
            raise ValueError(f"TerrainMemory: fuse = {fuse}: need >= 1 line per query")
        if not edge_drop >= 0.0:
            raise ValueError(f"TerrainMemory: edge_drop = {edge_drop!r} (terrain_edge_drop): a height drop "
                             "in m, >= 0 (0: gap edges at the samples' cell boundaries)")
        self.keep_s = keep_s
        self.behind = behind
        self.fuse = fuse
        self.edge_drop = edge_drop      # > 0: gap edges of fused lines read finer (`_gap_edges`), m
        self._newest_as_is = fuse == 1 and edge_drop == 0.0   # a line_for of the newest scan's span: that scan
        # (t, line, the line's (ox, oy, cos, sin, res, size, heights) as Python floats: height_at_xy)
        self._lines: deque[tuple[float, HeightMapLine, tuple]] = deque()
        # the lines as rows of arrays for heights_at_xy, oldest first in rows [lo, hi): a new
        # line writes one row (rebuilding the stack of ~80 lines at each query took ~0.15 ms of
        # a planner query in the control tick)
        self._rows = (np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, int), np.zeros((0, 0)))
        self._lo = self._hi = 0
        self._version = 0           # scans added so far (keys `line_for`'s cache)
        self._line_cache: tuple | None = None

    def clear(self) -> None:
        self._lines.clear()
        self._lo = self._hi = 0
        self._version += 1

    def add(self, t: float, line: HeightMapLine) -> None:
        self._version += 1
        self._lines.append((t, line, (float(line.origin_W[0]), float(line.origin_W[1]), math.cos(line.yaw),
                                      math.sin(line.yaw), float(line.resolution), int(line.heights.size),
                                      line.heights.tolist())))
        while self._lines and self._lines[0][0] < t - self.keep_s:
            self._lines.popleft()
            self._lo += 1
        self._push(line)

    def _push(self, line: HeightMapLine) -> None:
        o, c, s, res, m, h = self._rows
        n = line.heights.size
        if self._hi == len(o) or n > h.shape[1]:     # full or too narrow: compact, grow
            count = self._hi - self._lo
            cap, width = max(16, 2 * (count + 1)), max(h.shape[1], n)
            old = [a[self._lo:self._hi] for a in self._rows]
            o, c, s, res = np.zeros((cap, 2)), np.zeros(cap), np.zeros(cap), np.zeros(cap)
            m, h = np.zeros(cap, int), np.full((cap, width), np.nan)
            for new, a in zip((o, c, s, res, m), old[:5]):
                new[:count] = a
            h[:count, :old[5].shape[1]] = old[5]
            self._rows = (o, c, s, res, m, h)
            self._lo, self._hi = 0, count
        i = self._hi
        yaw = np.array([line.yaw])
        o[i] = line.origin_W[:2]
        c[i], s[i] = np.cos(yaw)[0], np.sin(yaw)[0]
        res[i], m[i] = line.resolution, n
        h[i, :n] = line.heights
        h[i, n:] = np.nan
        self._hi = i + 1

    @property
    def newest(self) -> HeightMapLine | None:
        return self._lines[-1][1] if self._lines else None

    def height_at_xy(self, x: float, y: float) -> float:
        vals = []
        # each line's HeightMapLine.along / height_at on the Python floats kept with it: the same
        # operations, without numpy scalars (a point read ~20 lines: 31 -> ~12 us; the footholds
        # of a re-plan read a few points in the control tick)
        for _, _, (ox, oy, c, s_, res, n, h) in reversed(self._lines):
            s = (x - ox) * c + (y - oy) * s_
            if -0.5 * res <= s < (n - 0.5) * res:
                vals.append(h[min(max(int(math.floor(s / res + 0.5)), 0), n - 1)])
                if len(vals) == self.fuse or not math.isfinite(vals[0]):
                    break
        if vals:
            return _median(vals) if len(vals) > 1 and all(map(math.isfinite, vals)) else vals[0]
        line = self.newest
        return math.nan if line is None else line.height_at_xy(x, y)

    def _arrays(self):
        """The lines, newest first, as arrays (views): origins (L, 2), cos and sin of their yaws,
        their resolutions, sizes, and heights (L, width; NaN-padded)."""
        return tuple(a[self._lo:self._hi][::-1] for a in self._rows)

    def heights_at_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """`height_at_xy` at many points at once (the same rule and result per point; the test
        compares the two), in one pass over all lines (lines × points; newest first). One point
        costs ~10 µs in the scalar loop (footholds, swing clearance samples) against ~0.2 ms
        here, a whole planner line ~0.2 ms here against several ms in the loop. (Reading the
        newest `fuse` + 2 lines first and the rest only for the points they left short took
        1.5x as long: the cost is numpy's per-call overhead, not the elements.)"""
        x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
        n_pts = x.size
        if not self._lines:
            return np.full(n_pts, np.nan)
        o, c, s, res, m, h = self._arrays()
        fuse = self.fuse
        a = (x[None] - o[:, :1]) * c[:, None] + (y[None] - o[:, 1:]) * s[:, None]
        r, mm = res[:, None], m[:, None]
        cover = (a >= -0.5 * r) & (a < (mm - 0.5) * r)
        v = np.take_along_axis(h, np.clip(np.floor(a / r + 0.5).astype(np.intp), 0, mm - 1), axis=1)
        cum = np.cumsum(cover, axis=0)          # covering lines so far, newest first
        count = np.minimum(cum[-1], fuse)       # the lines a point's height is read from
        out = v[np.argmax(cover, axis=0), np.arange(n_pts)]     # the newest covering line's value
        vals = np.where(cover & (cum <= fuse), v, np.inf)       # the used values (+inf: none)
        many = (count > 1) & (np.isfinite(vals).sum(axis=0) == count)
        if many.any():
            # each point's median: its `count` values sorted (+inf for the rows not used, last)
            srt = np.sort(vals[:, many], axis=0)
            k, cols = count[many], np.arange(int(many.sum()))
            out[many] = 0.5 * (srt[(k - 1) // 2, cols] + srt[k // 2, cols])
        none = count == 0
        if none.any():
            line = self.newest
            out[none] = [line.height_at_xy(p, q) for p, q in zip(x[none], y[none])]
        return out

    def _gap_edges(self, origin: np.ndarray, c: float, s: float, res: float, h: np.ndarray):
        """(heights, ((b, x_along), ...)): where each gap edge of the fused line (heights `h`
        from `origin` along (c, s), spacing `res`) lies between its samples b - 1 and b, read from
        the scans' own samples (HeightMapLine.edges). A gap edge: one side reads no ground, or
        lies at least `edge_drop` below the other.

        Why: a line's samples place an edge only to within its spacing (5 cm: the planner's
        take-off spot before a gap moved by up to 2.5 cm with the grid, and the leap's outcome
        with it). The scanner moves with the robot, so each scan samples the ground at other
        points. The `EDGE_SCANS` newest scans' samples between the two are each given the side
        whose height they are nearer (no ground counts as lowest), and the edge is the cut between
        two of them with the fewest on the wrong side, in the middle between its neighbours (the
        cell boundary when no scan sampled in between). Consistent readings put it between the
        last near-side and the first far-side sample; scans anchored a few mm apart (the
        estimate, in whose frame each is anchored, moves) may disagree there. A fused sample
        within about a scan step of the edge is the median of both sides' readings, a level
        between the two: it is given the side the edge puts it on (returned heights: a copy where
        one changed), so the edge is one cut."""
        nan = ~np.isfinite(h)
        low = -1.0e3                                   # no ground: lower than any level
        f = np.where(nan, low, h)
        step_at = (nan[1:] != nan[:-1]) | (np.abs(np.diff(f)) >= self.edge_drop)
        cand = set((np.flatnonzero(step_at) + 1).tolist())
        if not cand:
            return h, ()
        o, cc, ss, rr, mm, hh = (a_[:EDGE_SCANS] for a_ in self._arrays())    # the newest scans
        along0 = (o[:, 0] - origin[0]) * c + (o[:, 1] - origin[1]) * s
        stp = rr * (cc * c + ss * s)
        k = np.arange(hh.shape[1])
        a = along0[:, None] + stp[:, None] * k[None, :]
        valid = k[None, :] < mm[:, None]

        def bound(i0: int, i1: int) -> float:
            """The edge between fused samples i0 (near side) and i1 (far side), along the line."""
            sa, sb = i0 * res, i1 * res
            inside = valid & (a > sa) & (a < sb)
            pos = a[inside]
            v = hh[inside]
            v = np.where(np.isfinite(v), v, low)
            near = np.abs(v - f[i0]) < np.abs(v - f[i1])
            order = np.argsort(pos, kind="stable")
            x = np.concatenate(([sa], pos[order], [sb]))          # the two fused samples at the ends
            nr = np.concatenate(([True], near[order], [False]))
            # the cut between x[j] and x[j + 1]: far-side samples up to j, near-side ones after it
            wrong = np.cumsum(~nr)[:-1] + nr[::-1].cumsum()[::-1][1:]
            best = np.flatnonzero(wrong == wrong.min())
            j = best[len(best) // 2]
            return 0.5 * (x[j] + x[j + 1])

        out, heights, done = [], h, set()
        for b in sorted(cand):
            if b in done:
                continue
            if b + 1 in cand and min(f[b - 1], f[b + 1]) < f[b] < max(f[b - 1], f[b + 1]):
                done.add(b + 1)                        # sample b is mixed: one edge, b - 1 to b + 1
                e = bound(b - 1, b + 1)
                if heights is h:
                    heights = h.copy()
                if e <= b * res:                       # sample b lies beyond the edge
                    heights[b] = h[b + 1]
                    out.append((b, e))
                else:
                    heights[b] = h[b - 1]
                    out.append((b + 1, e))
            else:
                out.append((b, bound(b - 1, b)))
        return heights, tuple(out)

    def line_ready(self, x: float, y: float) -> bool:
        """`line_for(x, y, ...)` returns without reading the lines (none, the newest scan alone,
        or the fused line in its cache)."""
        line = self.newest
        if line is None:
            return True
        n_back = self._n_back(line, x, y)
        if n_back == 0 and self._newest_as_is:
            return True
        return self._line_cache is not None and self._line_cache[0] == (self._version, n_back)

    def _n_back(self, line: HeightMapLine, x: float, y: float) -> int:
        """Samples the fused line for (x, y) has behind the newest scan `line`'s first (`line_for`)."""
        res = line.resolution
        s0 = line.along(x, y) - self.behind
        return int(math.ceil(-s0 / res)) + 1 if s0 < -0.5 * res and len(self._lines) > 1 else 0

    def line_for(self, x: float, y: float, ahead: float) -> HeightMapLine | None:
        """A line covering from `behind` m before (x, y) to the newest scan's end, along the newest
        heading, with the memory's fused heights (`height_at_xy`): the newest scan's samples fused
        with the older scans covering them, and filled in behind its first sample (unknown
        ground there reads as the scan's first sample). The scripted planner cuts this line into
        flat patches: on one raw scan the 5 mm noise per sample broke flat ground into patches
        (two samples 2 cm apart) and moved footholds (10 times in 12 s of walking, once a step
        of 1 cm; measured with Tello). One query of 51 samples over 80 scans: 0.4 ms here, where
        the per-sample loop it replaces took 1.7 ms for the 11 samples behind alone."""
        line = self.newest
        if line is None:
            return None
        res = line.resolution
        n_back = self._n_back(line, x, y)
        if n_back == 0 and self._newest_as_is:
            return line
        # the answer depends on (x, y) only through n_back: kept until the next scan, so a query
        # made when a scan arrives (WalkController._update_heightmap) serves the planner's
        # queries that follow (its read-only heights are shared)
        key = (self._version, n_back)
        if self._line_cache is not None and self._line_cache[0] == key:
            return self._line_cache[1]
        c, s = math.cos(line.yaw), math.sin(line.yaw)
        i = np.arange(-n_back, line.heights.size)
        h = self.heights_at_xy(line.origin_W[0] + i * res * c, line.origin_W[1] + i * res * s)
        h[:n_back] = np.where(np.isfinite(h[:n_back]), h[:n_back], line.heights[0])
        h.setflags(write=False)
        origin = line.origin_W - n_back * res * np.array([c, s])
        edges = ()
        if self.edge_drop > 0.0:
            h, edges = self._gap_edges(origin, c, s, res, h)
            h.setflags(write=False)
        out = HeightMapLine(origin, line.yaw, res, h, line.gap_below, edges)
        self._line_cache = (key, out)
        return out


class _OffsetTerrain:
    """A TerrainMemory's heights plus a z offset: called at one point, or `many` at many (the same
    values: `TerrainMemory.heights_at_xy`)."""

    __slots__ = ("memory", "off")

    def __init__(self, memory: TerrainMemory, off: float):
        self.memory, self.off = memory, off

    def __call__(self, x: float, y: float) -> float:
        return self.memory.height_at_xy(x, y) + self.off

    def many(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.memory.heights_at_xy(x, y) + self.off


@dataclass(frozen=True)
class WalkDebug:
    """Per-tick internals for tests and logs (no copies of large arrays)."""

    t: float
    contact: np.ndarray           # (4,) contact flags used
    early: tuple[bool, bool]      # touch-down came early (per foot)
    late: tuple[bool, bool]       # touch-down late: still reaching down (per foot)
    plan_t0: float                # newest plan's time, s (nan: none)
    action: BgAction | None       # action active at t


class WalkController:
    """Walk (module docstring). Implements the daemon's Controller protocol.

    robot: the daemon's RobotFacts; robot_model: bgloco.robots.Robot (loaded when None);
    config: WalkConfig (from $BGLOCO_WALK_CONFIG when None).
    """

    name = "walk"

    def __init__(self, robot: RobotFacts, robot_model=None, config: WalkConfig | None = None):
        if robot_model is None:
            from bgloco import robots
            robot_model = robots.load(robot.name)
        if tuple(robot_model.joint_names) != tuple(robot.joint_names):
            raise ValueError("walk: the robot model's joint order differs from the daemon's")
        self.config = c = config if config is not None else walk_config_from_env(robot_model.dir)
        if c.planner not in WALK_PLANNERS:
            raise ValueError(f"walk: unknown planner {c.planner!r}; known: {list(WALK_PLANNERS)}")
        if c.mpc_worker not in MPC_SOLVERS:
            raise ValueError(f"walk: mpc_worker = {c.mpc_worker!r} ($BGLOCO_WALK_MPC or the walk config): "
                             f"must be one of {sorted(MPC_SOLVERS)}")
        if c.flight_ground_ballistic not in ("off", "down", "not_up", "all"):
            raise ValueError(f"walk: flight_ground_ballistic must be 'off', 'down', 'not_up' or 'all', "
                             f"got {c.flight_ground_ballistic!r}")
        if not 0.0 < c.swing_xy_end_down <= 1.0:
            raise ValueError(f"walk: swing_xy_end_down must be in (0, 1] (fraction of a step-down swing), "
                             f"got {c.swing_xy_end_down!r}")
        if not 0.0 < c.swing_xy_end_flight <= 1.0:
            raise ValueError(f"walk: swing_xy_end_flight must be in (0, 1] (fraction of the landing swing), "
                             f"got {c.swing_xy_end_flight!r}")
        flight = KNOT_DT * int((~GAITS[Gait.LEAP].contact.any(axis=1)).sum())
        if not (math.isfinite(c.mpc_landing_lead) and 0.0 <= c.mpc_landing_lead < flight - 1e-9):
            raise ValueError(f"walk: mpc_landing_lead = {c.mpc_landing_lead!r} must be 0 (off) or a time shorter "
                             f"than the leap's flight ({flight:g} s), s")
        if c.planner == "bg_policy":
            self.config = c = policy_walk_config(c, robot_model.config.policy)
        self.robot = robot
        # its own copy of the pinocchio model: a carried box is added to its inertias (`_carry`),
        # and `robots.load` shares one model among all its users in a process
        self.wbc: WbcModel = replace(wbc_model_from_robot(robot_model), model=pin.Model(robot_model.pin_model))
        # the WBIC's normal-force bound is not below the MPC's (so the MPC's forces are feasible)
        wcfg = replace(c.wbic, friction_mu=c.mu,
                       fz_max=max(c.wbic.fz_max, c.f_max_factor * float(robot_model.srbd.mass) * GRAVITY))
        self.wbic = Wbic(self.wbc, wcfg)
        self.estimator = StateEstimator(self.wbc, c.estimator)
        self.mass = self.wbc.mass
        srbd = robot_model.srbd
        # nominal-pose geometry: CoM height above the soles, foot length, hands in the base frame
        model = self.wbc.model
        data = model.createData()
        q_nom = np.array(robot_model.q_pin_nominal)
        pin.framesForwardKinematics(model, data, q_nom)
        com = pin.centerOfMass(model, data, q_nom)
        pts = np.array([data.oMf[f].translation for f in self.wbc.contact_frame_ids])
        self.com_height = (c.com_height if c.com_height > 0 else float(com[2] - pts[:, 2].mean())) - c.com_height_drop
        half = 0.5 * float(np.mean([np.linalg.norm(pts[0] - pts[1]), np.linalg.norm(pts[2] - pts[3])]))
        self.geometry = FootGeometry(toe_x=half, heel_x=half)   # foothold = sole midpoint
        oMb = data.oMf[self.wbc.base_frame_id]
        self.p_B_hands = {n: oMb.actInv(data.oMf[f].translation)
                          for n, f in zip(self.wbc.hand_names, self.wbc.hand_frame_ids)}
        y0 = float(robot_model.config.foot_offset_y0)
        self.foothold_params = FootholdParams(h_com=self.com_height, t_swing=0.3, y0_left=y0, y0_right=-y0,
                                              max_lateral=0.6 * y0 + 0.05)
        w = math.sqrt(GRAVITY / self.com_height)
        self._v_orbit = y0 * w * math.tanh(0.5 * self.foothold_params.t_swing * w)
        self.planner = make_planner(c.planner, half, half, c.scripted,
                                    float(robot_model.config.policy.obs_height_shift))
        self._queries: deque[PlannerQuery] = deque(maxlen=64)   # for BG_POLICY (monitor.py)
        mpc_model = MpcModel(float(srbd.mass), tuple(np.asarray(srbd.I_C_B, float).ravel()), c.mu, 0.0,
                             c.f_max_factor * float(srbd.mass) * GRAVITY, c.mpc)
        # a carried box (operator carry_kg): none yet; the hands' bodies' own inertias to restore
        self._carry_kg = 0.0
        self._mass_props = (float(srbd.mass), tuple(np.asarray(srbd.I_C_B, float).ravel()))
        self._q_pin_nominal = q_nom
        hand_bodies = {int(model.frames[f].parentJoint) for f in self.wbc.hand_frame_ids}
        self._hand_inertias = {j: model.inertias[j].copy() for j in hand_bodies}
        self.mpc = MPC_SOLVERS[c.mpc_worker](mpc_model)
        self.horizon = c.mpc.horizon
        self.terrain = TerrainMemory(c.terrain_memory_s, fuse=c.terrain_fuse, edge_drop=c.terrain_edge_drop)
        self._com_hist: deque[tuple[float, float, float]] = deque(maxlen=200)
        self._hm_utime = None
        self._clear_terrain_under_contacts()
        self._prefetch_line = False     # a scan arrived since the planner line was read ahead
        self._pending_request: MpcRequest | None = None   # built in a tick, sent at its end (after_command)
        self._job = None                # real time: the plan work still to do, one slice per tick (_plan_ahead)
        self._replan_due = False        # real time: a plan arrived while that work was unfinished
        self._after = None              # real time: the arguments of this tick's plan work (after_command)
        self.schedule: ContactSchedule | None = None
        self.plan: MpcPlan | None = None
        self._hold_at = (np.zeros(3), np.eye(3))   # (CoM, orientation) held until the first plan (reset)
        self._next_solve = 0.0
        self._swings: dict[int, tuple[float, SwingTrajectory, float]] = {}   # lift-off, swing, yaw0
        self._early = [None, None]           # per foot: touchdown time of the swing that landed early
        self._landed = [None, None]          # per foot: t_touchdown of a late swing accepted as down
        self.last_estimate: EstimatorOutput | None = None
        self.last_wbic: WbicOutput | None = None
        self.last_debug: WalkDebug | None = None
        self.actions: list[tuple[float, BgAction]] = []     # (t_start, action) queued, for logs/tests
        self.fault: str | None = None

    @property
    def mode(self) -> ControllerMode:
        return ControllerMode.WALK

    # ------------------------------------------------------------------ helpers
    def _footholds_from_estimate(self, est: EstimatorOutput) -> tuple[Foothold, Foothold]:
        out = []
        for f in range(2):
            toe, heel = est.p_W_contacts[2 * f], est.p_W_contacts[2 * f + 1]
            d = toe - heel
            out.append(Foothold(0.5 * (toe + heel), math.atan2(d[1], d[0])))
        return out[0], out[1]

    def _update_heightmap(self, inputs: ControllerInputs, est: EstimatorOutput) -> None:
        hm = inputs.heightmap
        self._com_hist.append((inputs.t, float(est.p_WCoM[0]), float(est.p_WCoM[1])))
        if hm is None or hm.utime == self._hm_utime:
            return
        self._hm_utime = hm.utime
        # anchor: the scan's first sample is at the CoM's ground projection when it was taken
        t_scan = hm.utime * 1e-6
        ox, oy = float(hm.origin[0]), float(hm.origin[1])
        best = None
        for t_h, x, y in reversed(self._com_hist):
            if t_h <= t_scan + 1e-9:
                best = (x, y)
                break
        if best is None and self._com_hist and abs(self._com_hist[0][0] - t_scan) < 0.1:
            best = self._com_hist[0][1:]
        if best is not None:
            ox, oy = best
        z_stance = float(np.mean(est.p_W_contacts[est.contact, 2])) if est.contact.any() else 0.0
        line = HeightMapLine(np.array([ox, oy]), float(hm.yaw), float(hm.resolution), hm.heights,
                             gap_below=z_stance - self.config.scripted.gap_depth)
        self.terrain.add(inputs.t, line)
        self._prefetch_line = True

    def _prefetch_planner_line(self, t: float) -> None:
        """The planner's next terrain line, read ahead (`step`, on a tick without MPC work): on the
        tick a new MPC plan arrives the planner is re-queried (with footholds, ~1 ms of that tick).
        Its query point is the running action's right foothold (`_cover_horizon`); the line is the
        same for any point with the same samples behind it (TerrainMemory.line_for's cache, kept
        until the next scan)."""
        self._prefetch_line = False
        running = [e for e in self.schedule.entries if e.t_start <= t + 1e-9]
        if running:
            right = running[-1].target[1]
            self.terrain.line_for(right.p_W[0], right.p_W[1], 1.0)

    def _terrain_z(self, x: float, y: float) -> float:
        return self.terrain.height_at_xy(x, y)

    def _plan_state_at(self, t: float, est: EstimatorOutput):
        """Predicted CoM position, velocity and heading at t: the newest plan's (held at constant
        velocity for up to `extrapolate_max` past its end: a plan up to one MPC period old
        ends just before the new action starts), else the estimate moved at its velocity."""
        plan = self.plan
        if plan is not None and plan.t_knots[0] <= t <= plan.t_knots[-1] + self.config.extrapolate_max:
            t_end = float(plan.t_knots[-1])
            ps = plan.sample(min(t, t_end))
            dt = max(t - t_end, 0.0)
            return ps.p_WC + dt * ps.v_WC, ps.v_WC, yaw_of(ps.R_WB)
        return est.p_WCoM + max(t - est.t, 0.0) * est.v_WCoM, est.v_WCoM, yaw_of(est.R_WB)

    def _plan_pitch_at(self, t: float) -> tuple[float, float]:
        """Predicted pitch (rad, nose down positive) and pitch rate (rad/s) about the heading
        frame's y axis at t, from the newest plan (its end held past its end); 0, 0 without one."""
        plan = self.plan
        if plan is None:
            return 0.0, 0.0
        ps = plan.sample(min(max(t, float(plan.t_knots[0])), float(plan.t_knots[-1])))
        R = ps.R_WB
        yaw = math.atan2(R[1, 0], R[0, 0])
        w_W = R @ ps.w_B
        return (math.asin(max(-1.0, min(1.0, -float(R[2, 0])))),
                float(-math.sin(yaw) * w_W[0] + math.cos(yaw) * w_W[1]))

    def take_planner_queries(self) -> list[PlannerQuery]:
        """The planner queries since the last call (oldest first; at most the last 64)."""
        out = list(self._queries)
        self._queries.clear()
        return out

    def _cover_horizon(self, t: float, est: EstimatorOutput, op, replan: bool = False) -> None:
        """Queue actions until the schedule covers the horizon. replan: first drop the queued
        actions that have not started (re-planned from the newest prediction, as the seed
        paper's policy does "every time the MPC produces a new prediction")."""
        for _ in self._cover_horizon_steps(t, est, op, replan):
            pass

    def _cover_horizon_steps(self, t: float, est: EstimatorOutput, op, replan: bool = False):
        """`_cover_horizon` as a generator that yields where the real-time loop may end its tick's
        share of the work (`_plan_steps`): after the re-targeting, after reading the planner's
        terrain line (when it was not read ahead) and after each planner query, when the queue
        still covers `SLICE_COVER` s, and after each queued action. The queue read
        between two yields (by the next tick's contact flags and swings) is consistent: the
        running action stays in it."""
        sched = self.schedule
        if replan:
            n = sched.drop_after(t)
            if n:
                del self.actions[-n:]
            self._retarget_right(t, est)
            if sched.covers(t, SLICE_COVER):
                yield
        while not sched.covers(t, self.horizon):
            t_a = sched.t_end
            p_c, v_c, yaw = self._plan_state_at(t_a, est)
            left, right = sched.last_footholds()
            # commanded speed, rate-limited per action (acceleration limit from a standstill)
            v_prev = sched.entries[-1].action.v_des if sched.entries else 0.0
            dv = self.config.accel_max * GAIT_DURATION
            v_cmd = float(np.clip(op.nominal_speed, v_prev - dv, v_prev + dv))
            pitch, pitch_rate = self._plan_pitch_at(t_a)
            obs = PlannerObs(t=t_a, p_WC=np.asarray(p_c), v_WC=np.asarray(v_c), yaw=float(yaw),
                             stance_left=left, stance_right=right, v_nominal=v_cmd,
                             pitch=pitch, pitch_rate=pitch_rate)
            if not self.terrain.line_ready(right.p_W[0], right.p_W[1]) and sched.covers(t, SLICE_COVER):
                self.terrain.line_for(right.p_W[0], right.p_W[1], 1.0)      # not read ahead: read now,
                yield                                                       # the query next
            line = self.terrain.line_for(right.p_W[0], right.p_W[1], 1.0)
            tic = time.perf_counter()
            action = self.planner.plan(obs, line)
            self._queries.append(PlannerQuery(t_a, self.planner.name, getattr(self.planner, "last_observation", None),
                                              action, time.perf_counter() - tic))
            if sched.covers(t, SLICE_COVER):
                yield                  # the queue is as it was: the footholds next
            left_fh, right_fh = self._footholds(action, right, float(yaw), max(t_a, t), est)
            sched.append(action, left_fh, right_fh, t_start=max(t_a, t))
            self.actions.append((max(t_a, t), action))
            yield
        sched.drop_before(t - 1.0)

    def _retarget_right(self, t: float, est: EstimatorOutput) -> None:
        """The right foot of the running action lifts off 0.3 s after the action starts: until
        then its lateral placement is re-computed (velocity reversal) from the predicted CoM
        state at ITS lift-off, not at the action's start (the lateral velocity reverses in
        between); x stays the action's."""
        sched = self.schedule
        if not sched.entries:
            return
        e = sched.entries[-1]
        t_lo = e.liftoff_time(1)
        if not (e.t_start <= t < t_lo - 1e-9):
            return
        (right,) = self._footholds(e.action, e.start[1], e.target[1].yaw, e.t_start, est, feet=(1,))
        sched.retarget_last(1, right)

    def _footholds(self, action: BgAction, stance_right: Foothold, yaw: float, t_start: float,
                   est: EstimatorOutput, feet: tuple[int, ...] = (0, 1)) -> tuple[Foothold, ...]:
        """New footholds of `action` starting at t_start (of `feet`, default (left, right)): x
        from the action, z from the terrain, y by velocity reversal from the predicted CoM state
        at each foot's OWN touch-down (the pre-impact state of the velocity-reversal planner;
        during a swing the CoM moves over the stance foot only, so that prediction does not
        depend on the foothold being chosen)."""
        g = GAITS[action.gait]
        c = self.config
        terrain = self._terrain_z if self.terrain.newest is not None else (lambda x, y: stance_right.p_W[2])
        out = []
        n_W = np.array([-math.sin(yaw), math.cos(yaw), 0.0])       # heading frame's +y (left)
        # the knot where a flight phase ends (first contact after a knot without any), or None
        supported = g.contact.any(axis=1)
        ends = [k for k in range(1, len(supported)) if supported[k] and not supported[k - 1]]
        flight_end = ends[0] if ends else None
        for f in feet:
            flight = g.touchdown_knot[f] == flight_end     # this foot ends the flight (lands first)
            at_liftoff = c.lateral_at_liftoff and not flight
            t_ev = t_start + (g.liftoff_knot[f] if at_liftoff else g.touchdown_knot[f]) * KNOT_DT
            p_c, v_c, _ = self._plan_state_at(t_ev, est)
            # The velocity-reversal gain k_d is deadbeat on the pre-impact lateral velocity; with
            # the nominal offset y0 the periodic walking orbit (H-LIP) has a lateral velocity
            # v_orbit = y0 w tanh(w T / 2) towards the landing foot at touch-down, so the rule
            # p_f = p + y0 + k_d v is applied to the deviation from that orbit (with the raw
            # velocity no periodic orbit with y0 != 0 exists and the stance widens to the clip).
            # A foot that lands at the end of a flight phase (leap: the left, jump: both) leaves that
            # orbit: it is placed from the MPC's predicted pre-impact state with the raw velocity
            # (the prediction includes the flight, which a lift-off state does not).
            sign = (1.0 if f == 0 else -1.0) * (-1.0 if at_liftoff else 1.0)
            v_rel = np.asarray(v_c) - (0.0 if flight else sign * self._v_orbit) * n_W
            fp = self.foothold_params
            fh, _ = place_foot(action.step_x_left if f == 0 else action.step_x_right,
                               fp.y0_left if f == 0 else fp.y0_right, stance_right, yaw, np.asarray(p_c), v_rel,
                               terrain, fp)
            # turning: the foot points where the body will head at the foot's touch-down
            t_td = g.touchdown_knot[f] * KNOT_DT
            out.append(Foothold(fh.p_W, fh.yaw + self.config.foot_yaw_lead * self._yaw_rate_cmd * t_td))
        return tuple(out)

    def _window_with_measured_stance(self, window: ContactWindow, t: float, est: EstimatorOutput,
                                     contact_now: np.ndarray) -> ContactWindow:
        """Replace the planned points of feet standing on their current foothold by the
        estimator's contact points (toe, heel) for every knot where that foothold is used; with
        `mpc_actual_contact` the first knot's contact flags (and points of the feet down) are
        this tick's (an early touch-down carries load at once, a late foot none, a held foot
        its share).

        With `mpc_landing_lead` the foot that ends a leap's flight is down on its new foothold
        from that long before its planned touch-down (a shorter planned flight; the first knot
        too, while the foot may still be in the air: its planned force then reaches the WBIC's
        CoM task, not a contact).

        With `mpc_estimator_z` the other (planned, height-map frame) points and the support
        height are shifted by the estimate's z offset `_zoff` (as the swing targets are), so that
        the height reference follows the estimator's z drift; without it the robot walks lower
        by the drift (the estimate drifts up ~1-2 cm in 10 s), which Tello's tuning relies on."""
        p_now = self.schedule.contact_points_W(t)
        p = np.array(window.p_W)
        zoff = self._zoff if self.config.mpc_estimator_z else 0.0
        p[..., 2] += zoff
        contact = np.array(window.contact)
        for f in range(2):
            i = slice(2 * f, 2 * f + 2)
            if not contact_now[i].all():
                continue
            same = np.all(np.abs(window.p_W[:, i, :] - p_now[i]) < 1e-9, axis=(1, 2))
            p[same, i, :] = est.p_W_contacts[i]
            if self.config.mpc_actual_contact:
                p[0, i, :] = est.p_W_contacts[i]
        tm = 0.5 * (np.asarray(window.t_knots)[:-1] + np.asarray(window.t_knots)[1:])
        lead = self.config.mpc_landing_lead
        led = None                       # knots the landing lead puts down
        if lead > 0.0 and self._has_flight():
            for e, g in self._flight_actions():
                if e.action.gait != Gait.LEAP:
                    continue                      # a jump's landing keeps its planned time
                for f in range(2):
                    t_td = e.t_start + g.touchdown_knot[f] * KNOT_DT
                    if not self._lands_from_flight(t_td):
                        continue
                    i = slice(2 * f, 2 * f + 2)
                    sel = (tm >= t_td - lead) & (tm < t_td) & ~contact[:, 2 * f]
                    if sel.any():
                        contact[sel, i] = True
                        p[sel, i, :] = self.schedule.contact_points_W(t_td + 0.5 * KNOT_DT)[i] + [0.0, 0.0, zoff]
                        led = sel if led is None else led | sel
        if self.config.mpc_early_landing:
            for f in range(2):
                ph = self._early_landing(f, t, contact_now)
                if ph is not None:
                    i = slice(2 * f, 2 * f + 2)
                    before = tm < ph.t_touchdown
                    contact[before, i] = True
                    p[before, i, :] = est.p_W_contacts[i]
        if self.config.mpc_actual_contact:
            contact[0] = contact_now        # first knot: until the next gait-grid boundary
        p.setflags(write=False)
        contact.setflags(write=False)
        z = np.asarray(window.support_z) + zoff
        if led is not None:
            # those knots' support height: their contact points' (not the flight's interpolation)
            z = z.copy()
            for k in np.flatnonzero(led).tolist():
                z[k] = float(p[k, contact[k], 2].mean())
            if led[-1]:
                z[-1] = z[len(led) - 1]
        z.setflags(write=False)
        return replace(window, p_W=p, support_z=z, contact=contact)

    def _ends_flight(self, phase) -> bool:
        """Whether the swing `phase` lands at the end of a flight phase (no contact just before
        its touch-down: the landing of a leap or jump)."""
        return self._lands_from_flight(phase.t_touchdown)

    def _lands_from_flight(self, t_touchdown: float) -> bool:
        """Whether a touch-down at t_touchdown ends a flight phase (no contact just before it)."""
        return not self.schedule.contact_at(t_touchdown - 0.5 * KNOT_DT).any()

    def _flight_actions(self):
        """(entry, GaitSequence) of each queued action with a flight phase (leap, jump)."""
        for e in self.schedule.entries:
            g = GAITS[e.action.gait]
            if e.action.gait in _FLIGHT_GAITS:
                yield e, g

    def _has_flight(self) -> bool:
        """Whether a queued action has a flight phase (the flight settings' early way out: their
        per-knot arrays are built in the tick of each MPC request)."""
        return any(e.action.gait in _FLIGHT_GAITS for e in self.schedule.entries)

    def _flight_spans(self, before: float = 0.0) -> list[tuple[float, float]]:
        """[start - before, end + `flight_drop_after`) of each queued action with a flight phase, s:
        where the flight settings (height drop, force weight) act."""
        after = self.config.flight_drop_after
        return [(e.t_start - before, e.t_start + GAIT_DURATION + after) for e, _ in self._flight_actions()]

    def _flight_action_at(self, t: float) -> bool:
        """Whether the action running at t has a flight phase (leap, jump)."""
        act = self.schedule.action_at(t)
        return act is not None and act.gait in _FLIGHT_GAITS

    def _early_landing(self, f: int, t: float, contact_now: np.ndarray):
        """The swing phase of `foot` when it is down (contact_now) before its planned touch-down
        and that touch-down ends a flight phase (leap, jump); else None."""
        i = slice(2 * f, 2 * f + 2)
        if not contact_now[i].all() or self.schedule.contact_at(t)[i].any():
            return None
        ph = self.schedule.swing_phase(f, t)
        if ph is None or not self._ends_flight(ph):
            return None
        return ph

    def _solve_mpc(self, t: float, est: EstimatorOutput, op, contact_now: np.ndarray) -> None:
        for _ in self._solve_mpc_steps(t, est, op, contact_now):
            pass

    def _solve_mpc_steps(self, t: float, est: EstimatorOutput, op, contact_now: np.ndarray,
                         ahead: float = 0.0):
        """`_solve_mpc` as a generator: yields once, after the contact window (`_plan_steps`).
        ahead > 0 (real time): the window is for the next tick, `ahead` s later, and the request
        goes from that tick's estimate, so its plan is not a tick older for being built over two
        (an estimate at another time than that: the window again, from it)."""
        t_w = t + ahead
        tk = self.mpc.knot_times(t_w)
        window = self._window_with_measured_stance(self.schedule.window(tk), t, est, contact_now)
        yield
        if ahead > 0.0:
            est = self.last_estimate
            if abs(est.t - t_w) > 1e-6:
                tk = self.mpc.knot_times(est.t)
                window = self._window_with_measured_stance(self.schedule.window(tk), est.t, est, contact_now)
            t = est.t
        state = SrbState(est.p_WCoM, est.R_WB, est.v_WCoM, est.w_B)
        # the reference heading starts at the held heading yaw_des (integrated operator yaw rate),
        # not the measured one: otherwise nothing holds the heading and straight walks curve
        ref_from = SrbState(est.p_WCoM, rotz(self._yaw_des), est.v_WCoM, est.w_B)
        ground = self._ground_ref(tk, window) - self._flight_drop(tk)
        v_z = None
        if self.config.flight_ground_ballistic != "off" and self._has_flight():   # as the flight settings
            ground, v_z = self._ballistic_flight_ref(tk, window, ground, self.config.flight_ground_ballistic)
        # the reference is built on the solver's side (ReferenceSpec: off the tick in real time)
        ref = ReferenceSpec(tk, ref_from, window.v_des, float(op.yaw_rate), self.com_height, ground,
                            *self._landing_limits(tk), q_f=self._flight_force_weight(tk), v_z=v_z)
        req = MpcRequest(t, state, window, ref, mass_properties=self._mass_props)
        if self.mpc.asynchronous:
            # sent at the end of the tick (`after_command`): the worker's solve then runs beside the idle
            # time before the next tick, not beside this tick's WBIC (which it slowed by a third on
            # this 2-core machine); the plan arrives a fraction of a tick later
            self._pending_request = req
        else:
            self.mpc.submit(req)
        self._solve_contact = np.array(contact_now, bool)

    @staticmethod
    def _ballistic_flight_ref(tk: np.ndarray, window, ground: np.ndarray, which: str = "all"
                              ) -> tuple[np.ndarray, np.ndarray | None]:
        """`ground` (N+1,) with each flight phase inside the horizon (knots with no contact,
        supported knots on both sides) on the ballistic arc from the level before it to the one
        after it: z_a + (z_b - z_a) s + g T^2/2 s (1 - s), s = (t - t_a) / T. `which` flights:
        "all"; "down", those onto a level more than LEVEL_STEP lower; "not_up", all but those
        onto a level more than LEVEL_STEP higher (the others keep the support line). The support-height
        line between the two levels asks a jump down to descend at a constant rate from the
        take-off on, which no ballistic flight does: the MPC lowered the body before it (Tello,
        platform_0.15: by 10-12 cm, the knees at 1.7-1.9 rad and torque-bound at the push-off).
        Also the arc's vertical velocity, (N+1,) m/s (0 outside the flights; None: no flight):
        with a zero vertical-velocity reference through a flight the MPC's cheapest flight is
        symmetric about vz = 0, a take-off at +g T/2 from a crouch."""
        if which not in ("all", "down", "not_up"):
            raise ValueError(f"_ballistic_flight_ref: which = {which!r}: 'all', 'down' or 'not_up'")
        sup = np.asarray(window.contact, bool).any(axis=1)
        n = sup.size
        out = vz = None
        k = 1
        while k < n:
            if sup[k] or not sup[k - 1]:
                k += 1
                continue
            k1 = k
            while k1 < n and not sup[k1]:
                k1 += 1
            if k1 >= n:
                break
            z_a, z_b = float(ground[k - 1]), float(ground[k1])
            if (which == "down" and z_b > z_a - LEVEL_STEP) or (which == "not_up" and z_b > z_a + LEVEL_STEP):
                k = k1
                continue
            if out is None:
                out, vz = np.array(ground, float), np.zeros(len(ground))
            t_a, t_b = float(tk[k]), float(tk[k1])
            T = t_b - t_a
            s = (np.asarray(tk[k:k1 + 1], float) - t_a) / T
            out[k:k1 + 1] = z_a + (z_b - z_a) * s + 0.5 * GRAVITY * T * T * s * (1.0 - s)
            vz[k:k1 + 1] = (z_b - z_a) / T + 0.5 * GRAVITY * T * (1.0 - 2.0 * s)
            k = k1
        return (ground, None) if out is None else (out, vz)

    def _ground_ref(self, tk: np.ndarray, window) -> np.ndarray:
        """(N+1,) ground height under the CoM reference at the knot boundaries tk, m: the window's
        support height (mean z of the planned contact points), or with `com_height_window` w > 0
        its mean over [t - w/2, t + w/2] (past and queued contacts; held beyond the queue) where
        the support height in that window varies by more than 3 cm. On
        stairs the support height rises by a whole step at each touch-down on a new tread; the
        MPC then lifted the CoM early (the trailing knee straightened to its limit) and finished
        late (over a bent, torque-saturated leading knee). Averaged over one action (two steps)
        it is a ramp along the flight; level ground keeps today's reference. Where the support
        rises by a step within the window, also `com_height_drop_step` lower (see below)."""
        z = np.asarray(window.support_z, float)
        w = self.config.com_height_window
        if w <= 0.0:
            return z
        sched = self.schedule
        d = 0.5 * KNOT_DT
        ts = np.arange(tk[0] - 0.5 * w + 0.5 * d, tk[-1] + 0.5 * w, d)
        zs = sched.support_heights(ts)
        ok = np.isfinite(zs)
        if not ok.any():
            return z
        zoff = self._zoff if self.config.mpc_estimator_z else 0.0
        out = z - zoff
        # the samples within w/2 of each knot boundary, all boundaries at once (one (N+1, S) mask;
        # this runs inside the control tick); level ground (the footholds' height-map noise is
        # 5 mm) keeps the support height itself
        near_k = ok[None, :] & (np.abs(ts[None, :] - np.asarray(tk, float)[:, None]) <= 0.5 * w)
        hi = np.where(near_k, zs[None, :], -np.inf).max(axis=1)
        lo = np.where(near_k, zs[None, :], np.inf).min(axis=1)
        for k in np.flatnonzero(near_k.any(axis=1) & (hi - lo > 0.03)).tolist():
            near = zs[near_k[k]]
            # going up stairs the trailing leg spans half a tread and half a rise from the hip
            # (its knee reached full extension): lower the CoM. Not going down: the trailing
            # foot must rise off the higher tread (its swing knee reached its limit)
            step = min(max((float(near[-1] - near[0]) - 0.03) / 0.02, 0.0), 1.0)
            out[k] = float(near.mean()) - self.config.com_height_drop_step * step
        return out + zoff

    def _landing_limits(self, tk: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(N,) per-knot normal-force bound per contact point (N) and friction coefficient for the
        MPC (inf: none) over [flight start, touch-down + `landing_f_max_time`) of each queued flight
        phase (knot midpoints; the flight's knots matter only for an early touch-down with
        `mpc_early_landing`): `landing_f_max` x m g and `landing_mu`; None for one that is off or
        with no landing in the horizon."""
        c = self.config
        if c.landing_f_max <= 0.0 and c.landing_mu <= 0.0 or not self._has_flight():
            return None, None
        tm = 0.5 * (tk[:-1] + tk[1:])
        land = np.zeros(tm.size, bool)
        for e, g in self._flight_actions():
            sup = g.contact.any(axis=1)
            ends = [k for k in range(1, len(sup)) if sup[k] and not sup[k - 1]]
            if not ends:
                continue
            t_td = e.t_start + ends[0] * KNOT_DT
            t_fl = e.t_start + int(np.flatnonzero(~sup)[0]) * KNOT_DT      # the flight's start
            land |= (tm >= t_fl - 1e-9) & (tm < t_td + c.landing_f_max_time)
        if not land.any():
            return None, None
        f_max = np.where(land, c.landing_f_max * self.mass * GRAVITY, np.inf) if c.landing_f_max > 0.0 else None
        mu = np.where(land, c.landing_mu, np.inf) if c.landing_mu > 0.0 else None
        return f_max, mu

    def _flight_force_weight(self, tk: np.ndarray) -> np.ndarray | None:
        """(N,) MPC force weight per knot: `mpc_q_f_flight` at the knots (midpoints) of each queued
        action with a flight phase, `mpc_q_f_flight_before` s before it and `flight_drop_after` s
        after it, the MPC's q_f elsewhere;
        None when the option is off or no such knot is in the horizon."""
        c = self.config
        if c.mpc_q_f_flight <= 0.0 or not self._has_flight():
            return None
        tm = 0.5 * (tk[:-1] + tk[1:])
        fl = np.zeros(tm.size, bool)
        for t0, t1 in self._flight_spans(before=c.mpc_q_f_flight_before):
            fl |= (tm >= t0 - 1e-9) & (tm < t1)
        if not fl.any():
            return None
        return np.where(fl, c.mpc_q_f_flight, c.mpc.q_f)

    def _flight_drop(self, tk: np.ndarray) -> np.ndarray:
        """(N+1,) lowering of the CoM height reference at the knot boundaries tk, m:
        `com_height_drop_flight` over each queued action with a flight phase (leap, jump) and
        `flight_drop_after` s after it, faded in and out linearly over `flight_drop_ramp` s."""
        c = self.config
        out = np.zeros(len(tk))
        if c.com_height_drop_flight <= 0.0 or not self._has_flight():
            return out
        ramp = max(c.flight_drop_ramp, 1e-3)
        for t0, t1 in self._flight_spans():
            s = np.clip(np.minimum(tk - t0, t1 - tk) / ramp, 0.0, 1.0)
            out = np.maximum(out, c.com_height_drop_flight * s)
        return out

    def _carry(self, kg: float) -> None:
        """Model a box of `kg` held between the hands (the operator's carry request), 0: none.

        Half its mass as a point at each hand frame of the pinocchio model that the estimator and
        the WBIC share: their CoM, mass matrix and gravity then include it (without it, 2 kg on
        Tello's 18 made the stance legs short of 20 N and the body sank until it fell, at 1.5 m).
        The MPC's single body becomes the robot with the box at the nominal pose (mass, inertia)."""
        kg = max(float(kg), 0.0)
        if kg == self._carry_kg:
            return
        model = self.wbc.model
        for jid, inertia in self._hand_inertias.items():
            model.inertias[jid] = inertia.copy()
        if kg > 0.0:
            share = kg / len(self.wbc.hand_frame_ids)
            for f in self.wbc.hand_frame_ids:
                frame = model.frames[f]
                model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + pin.Inertia(
                    share, np.asarray(frame.placement.translation), np.zeros((3, 3)))
        from bgloco.robots.model import srbd_params
        srbd = srbd_params(model, self._q_pin_nominal, self.wbc.base_frame_id)
        self.mass = float(srbd.mass)
        self._mass_props = (self.mass, tuple(np.asarray(srbd.I_C_B, float).ravel()))
        self._carry_kg = kg

    def _swing_target(self, foot: int, t: float, est: EstimatorOutput):
        """(p, v, a) of the sole midpoint of `foot` in planned swing at t, else None."""
        phase = self.schedule.swing_phase(foot, t)
        if phase is None or not (phase.t_liftoff - 1e-9 <= t < phase.t_touchdown - 1e-9):
            return None, None
        cached = self._swings.get(foot)
        if cached is None or cached[0] != phase.t_liftoff:
            p0 = 0.5 * (est.p_W_contacts[2 * foot] + est.p_W_contacts[2 * foot + 1])
            # aim slightly below the foothold so that the foot lands on time (tracking lag)
            depth = self.config.swing_td_depth
            lands_flight = self._ends_flight(phase)
            dz = float(phase.target.p_W[2] - phase.start.p_W[2])
            down = dz < -LEVEL_STEP                                       # a step down
            if lands_flight:
                extra = self.config.swing_td_depth_flight
                if down and self.config.swing_td_depth_flight_down is not None:
                    extra = self.config.swing_td_depth_flight_down
                depth += extra
            target = phase.target.p_W + np.array([0.0, 0.0, self._z_offset(est) - depth])
            clearance = self.config.swing_clearance
            if abs(dz) > LEVEL_STEP:                                      # a step up or down
                clearance += self.config.swing_clearance_step
            if self._flight_action_at(phase.t_liftoff + 1e-6):    # leap / jump: long swings
                clearance += self.config.swing_clearance_flight
                if down and self.config.swing_clearance_flight_down is not None:
                    clearance = self.config.swing_clearance_flight_down
            xy_end = 1.0
            if lands_flight:
                xy_end = self.config.swing_xy_end_flight
            elif down:
                xy_end = self.config.swing_xy_end_down
            traj = plan_swing(p0, target, phase.t_liftoff, phase.t_touchdown, clearance,
                              terrain=self._swing_terrain(est), xy_end=xy_end)
            d = est.p_W_contacts[2 * foot] - est.p_W_contacts[2 * foot + 1]
            self._swings[foot] = cached = (phase.t_liftoff, traj, math.atan2(d[1], d[0]))
        return cached[1], phase

    def _clear_terrain_under_contacts(self) -> None:
        nc = self.wbc.num_contacts
        self._tz = np.full(nc, math.nan)              # terrain height under each contact point, m (NaN: none)
        self._tz_since = [None] * nc                  # since when the point is in contact, s
        self._tz_read = [False] * nc                  # its height read in this contact

    def _terrain_under_contacts(self, t: float, est: EstimatorOutput, contact: np.ndarray) -> np.ndarray:
        """The height map's terrain height under each point in `contact` (m, NaN where none), for the
        estimator's terrain rows (EstimatorConfig.terrain_z_noise). Read once per contact, after
        `terrain_z_settle` (the point has stopped), at the previous estimate of the point, and kept:
        the point does not move while down. NaN where the map is not level within `terrain_z_flat`
        over +-`terrain_z_span` along the heading (an edge: the 5 cm samples place it to +-2.5 cm),
        reads no ground, or has no scan yet."""
        c = self.config
        tz, since, read = self._tz, self._tz_since, self._tz_read
        step = None                                   # +-terrain_z_span along the heading, when a read is due
        for k, on in enumerate(contact.tolist()):
            if not on:
                since[k], read[k], tz[k] = None, False, math.nan
                continue
            if since[k] is None:
                since[k] = t
            if read[k] or t - since[k] < c.terrain_z_settle - 1e-9 or self.terrain.newest is None:
                continue
            read[k] = True
            if step is None:
                hd = yaw_of(est.R_WB)
                step = (c.terrain_z_span * math.cos(hd), c.terrain_z_span * math.sin(hd))
            x, y = float(est.p_W_contacts[k, 0]), float(est.p_W_contacts[k, 1])
            h = [self.terrain.height_at_xy(x + d * step[0], y + d * step[1]) for d in (-1.0, 0.0, 1.0)]
            if all(map(math.isfinite, h)) and max(h) - min(h) <= c.terrain_z_flat:
                tz[k] = h[1]
        return tz

    def _swing_terrain(self, est):
        """The terrain under a swing, in the estimate's frame: (x, y) -> z, and `many` (arrays)."""
        if self.terrain.newest is None:
            return None
        return _OffsetTerrain(self.terrain, self._z_offset(est))

    def _z_offset(self, est: EstimatorOutput) -> float:
        """Estimator z minus planned z of the feet standing now (height-map frame -> estimate)."""
        return self._zoff

    # ------------------------------------------------------------------ protocol
    def reset(self, inputs: ControllerInputs) -> None:
        if inputs.num_joints != self.wbc.nj:
            raise ValueError(f"walk: {inputs.num_joints} joints in the inputs, robot has {self.wbc.nj}")
        contact = np.ones(self.wbc.num_contacts, bool)
        op = inputs.operator
        self._carry(op.carry_kg if op.carry else 0.0)
        est = self.estimator.reset(inputs.t, inputs.q, inputs.qd, inputs.imu_quat, inputs.imu_gyro, contact)
        self.last_estimate = est
        left, right = self._footholds_from_estimate(est)
        self.schedule = ContactSchedule(left, right, inputs.t + self.config.start_delay, self.geometry)
        self.mpc.reset()
        self.plan = None
        self._next_solve = inputs.t
        self._solve_contact = np.ones(self.wbc.num_contacts, bool)
        self._swings.clear()
        self._early = [None, None]
        self._landed = [None, None]
        self._zoff = 0.0
        self._yaw_rate_cmd = float(inputs.operator.yaw_rate)
        self._yaw_des = yaw_of(est.R_WB)
        self._t_prev = inputs.t
        self.actions.clear()
        self.fault = None
        self._com_hist.clear()
        self._hm_utime = None
        self.terrain.clear()
        self._clear_terrain_under_contacts()
        self._update_heightmap(inputs, est)
        # the first plan (a cold start, a few passes): in lockstep solved here, before the first
        # tick; with the worker process (real time) only requested, as reset runs inside a tick
        # (the daemon's first, or the first after a fault): the ticks until it arrives hold the
        # stance (`_hold`), which a cold solve of 10-35 ms had stalled
        op = inputs.operator
        self._cover_horizon(inputs.t, est, op)
        self._pending_request = None
        self._job, self._replan_due = None, False
        self._solve_mpc(inputs.t, est, op, np.ones(self.wbc.num_contacts, bool))
        self._send_pending_request()
        self.plan = None if self.mpc.asynchronous else self.mpc.poll()
        self._hold_at = (est.p_WCoM.copy(), rotz(self._yaw_des))
        self._next_solve = inputs.t + self.config.mpc_period

    def prepare(self, timeout_s: float = 60.0) -> float:
        """Wait until the MPC can solve (the worker process has started: its imports take about
        a second); the daemon calls this before its loop, so that the first tick does not wait.
        Returns the seconds waited; a worker not up within `timeout_s` is a RuntimeError."""
        t0 = time.monotonic()
        if not self.mpc.wait_ready(timeout_s):
            raise RuntimeError(f"walk: the MPC worker process did not start within {timeout_s:.0f} s")
        return time.monotonic() - t0

    def _contact_flags(self, t: float, est_prev: EstimatorOutput) -> tuple[np.ndarray, list, list]:
        """Planned contact corrected by early / late touch-down (module docstring, 1)."""
        c = self.config
        planned = self.schedule.contact_at(t)
        contact = planned.copy()
        early, late = [False, False], [False, False]
        zoff = self._zoff
        for f in range(2):
            i = slice(2 * f, 2 * f + 2)
            pts = est_prev.p_W_contacts[i]
            if not planned[i].any():
                phase = self.schedule.swing_phase(f, t)
                if phase is None:
                    continue
                if self._early[f] == phase.t_touchdown:
                    contact[i] = True
                    early[f] = True
                    continue
                s = (t - phase.t_liftoff) / max(phase.t_touchdown - phase.t_liftoff, 1e-6)
                dz = float(pts[:, 2].min()) - (phase.target.p_W[2] + zoff)
                # a foot that ends a flight phase lands on time: an early flag there (from a
                # ballistic estimate) takes a still-moving foot as standing (velocity jumps)
                lands_flight = self._ends_flight(phase)
                td_h = c.td_height_flight if lands_flight and c.td_height_flight >= 0.0 else c.td_height
                if s >= c.early_td_phase and dz < td_h and not (lands_flight and not c.early_td_flight):
                    self._early[f] = phase.t_touchdown
                    contact[i] = True
                    early[f] = True
            else:
                # planned down: was this foot's last swing late (still above its foothold)?
                ph = None
                for p in self.schedule.swing_phases(f):
                    if p.t_touchdown <= t + 1e-9:
                        ph = p
                if ph is None or t - ph.t_touchdown > c.late_td_max or ph.t_touchdown in (
                        self._landed[f], self._early[f]):
                    continue
                dz = float(pts[:, 2].min()) - (ph.target.p_W[2] + zoff)
                if dz > c.td_height:
                    contact[i] = False
                    late[f] = True
                else:
                    self._landed[f] = ph.t_touchdown
        # while a foot is late, the other one does not lift off (its swing waits): no flight
        # phase that the walk gait does not have (not in a leap / jump: there the other foot may be
        # in the air, and holding it "down" put the landing's forces on a swinging foot)
        if c.hold_stance_while_late and not self._flight_action_at(t):
            for f in range(2):
                g = slice(2 * (1 - f), 2 * (1 - f) + 2)
                if late[f] and not planned[g].any():
                    contact[g] = True
        return contact, early, late

    def step(self, inputs: ControllerInputs) -> JointCommand:
        """One control tick: `step_command` then `after_command`."""
        try:
            return self.step_command(inputs)
        finally:
            self.after_command()

    def step_command(self, inputs: ControllerInputs) -> JointCommand:
        """The joint command from this tick's inputs (`_step`). In real time the tick's plan work
        waits for `after_command`, which the daemon calls once the command is published (the
        command's latency is then the command's own work)."""
        self._after = None
        return self._step(inputs)

    def after_command(self) -> None:
        """The tick's work that its command does not wait for: in real time the plan work's
        slice (`_plan_ahead`); then an MPC request built goes to the worker. Nothing else in
        lockstep (the plan work came first there)."""
        after, self._after = self._after, None
        try:
            if after is not None:
                self._plan_ahead(*after)
        finally:
            self._send_pending_request()

    def _send_pending_request(self) -> None:
        """Submit the MPC request `_solve_mpc` held back (asynchronous mode), if any."""
        if self._pending_request is not None:
            req, self._pending_request = self._pending_request, None
            self.mpc.submit(req)

    def _step(self, inputs: ControllerInputs) -> JointCommand:
        c = self.config
        t = inputs.t
        op = inputs.operator
        self._carry(op.carry_kg if op.carry else 0.0)
        contact, early, late = self._contact_flags(t, self.last_estimate)
        contact_est = contact
        if c.flight_est_release > 0.0 and contact.any() and not early[0] and not early[1] \
                and not self.schedule.contact_at(t + c.flight_est_release).any():
            contact_est = np.zeros_like(contact)      # push-off before a flight: accelerometer only
        tz = self._terrain_under_contacts(t, self.last_estimate, contact_est) \
            if c.estimator.terrain_z_noise > 0.0 else None
        est = self.estimator.step(t, inputs.q, inputs.qd, inputs.imu_quat, inputs.imu_gyro, inputs.imu_accel,
                                  contact_est, tz)
        self.last_estimate = est
        if est.health in (EstimatorHealth.DIVERGED, EstimatorHealth.NOT_INITIALIZED) or self.fault:
            return self._damp(inputs)
        # z offset of the estimate w.r.t. the planned footholds, from feet standing on theirs
        feet = self.schedule.feet_at(t)[1]
        fl = c.flight_zoff_gain > 0.0 and self._flight_action_at(t)    # leap / jump: early landings count too
        dz = [float(est.p_W_contacts[2 * f:2 * f + 2, 2].mean()) - feet[f].p_W[2]
              for f in range(2) if contact_est[2 * f:2 * f + 2].all() and (fl or not early[f])]
        if dz:
            gain = c.flight_zoff_gain if fl else 0.02
            self._zoff = (1.0 - gain) * self._zoff + gain * float(np.mean(dz))
        if est.R_WB[2, 2] < math.cos(c.max_tilt):
            self.fault = f"tilt {math.degrees(math.acos(min(1.0, est.R_WB[2, 2]))):.0f} deg: fallen"
            return self._damp(inputs)
        self._yaw_rate_cmd = float(op.yaw_rate)
        # held heading: integrate the commanded yaw rate, kept within yaw_des_window of the body's
        yaw_est = yaw_of(est.R_WB)
        self._yaw_des += self._yaw_rate_cmd * max(t - self._t_prev, 0.0)
        err = math.remainder(self._yaw_des - yaw_est, 2 * math.pi)
        err = min(max(err, -c.yaw_des_window), c.yaw_des_window)
        self._yaw_des = yaw_est + err
        self._t_prev = t
        self._update_heightmap(inputs, est)
        # --- MPC ---------------------------------------------------------------------
        new = self.mpc.poll()
        if new is not None:
            self.plan = new
        # In lockstep the plan work (planner queries, footholds, the MPC solve) comes before the
        # command, which uses the plan solved in this tick. In real time (the worker solves) it
        # comes after the command (`after_command`): the command reads the newest plan either
        # way, the work only changes actions that have not started (and the running action's
        # right foothold before that foot lifts off, while it stands), and the WBIC then runs on
        # the caches a plain tick leaves (it took 0.45-0.52 ms after that work, 0.36 ms without).
        if not self.mpc.asynchronous:
            self._plan_ahead(t, est, op, contact, new)
        if self.mpc.error is not None and self.plan is None or (
                self.mpc.error is not None and self.plan is not None and t - self.plan.t0 > 0.2):
            self.fault = f"mpc: {self.mpc.error}"
            return self._damp(inputs)
        if self.plan is None:
            if not self.mpc.asynchronous:
                return self._damp(inputs)
            cmd = self._hold(inputs, est, contact)
        else:
            cmd = self._command(t, est, op, contact, early, late, inputs)
        if self.mpc.asynchronous:
            self._after = (t, est, op, contact, new)      # after_command
        return cmd

    def _plan_ahead(self, t: float, est: EstimatorOutput, op, contact: np.ndarray, new) -> None:
        """The tick's plan work (`_plan_steps`). In lockstep all of it, in this tick. In real time
        one slice of it per tick, after the command: the re-targeting of the right foot, one
        planner query, its footholds, the MPC request's contact window, the rest of the
        request, or the planner line's read-ahead (0.2-0.6 ms each on the 2-core machine). In one
        tick the re-plan from a new plan and the request took 0.5-0.7 ms each, and made the slowest
        ticks of the loop (p99 over 2 ms). A periodic request's window is made for the next tick
        and the rest from that tick's estimate, and it goes out at that tick's end: its plan is no
        older when first read than one built in a single tick (`_solve_mpc_steps`: 18 ms median
        age when read; sent a tick late from the first tick's estimate, 22 ms). A slice runs from
        the state of the tick its work started in; a new plan that arrives meanwhile is re-planned
        from when that work is done. A change of the contact state (a touch-down early or late) does the
        unfinished work and then the re-solve at once."""
        c = self.config
        if not self.mpc.asynchronous:
            for _ in self._plan_steps(t, est, op, contact, new is not None and c.replan, new):
                pass
            return
        self._replan_due = self._replan_due or (new is not None and c.replan)
        urgent = self._contact_changed(t, contact)
        if urgent and self._job is not None:
            for _ in self._job:       # finish it: the re-solve below needs the queue it builds
                pass
            self._job = None
        if self._job is None:
            self._job = self._plan_steps(t, est, op, contact, self._replan_due, new)
            self._replan_due = False
        for _ in self._job:
            if not urgent:
                return                # the rest in the next tick
        self._job = None

    def _contact_changed(self, t: float, contact: np.ndarray) -> bool:
        """The contact state differs from the last solve's (a re-solve is due at once)."""
        c = self.config
        changed = c.mpc_actual_contact and not np.array_equal(contact, self._solve_contact)
        if c.mpc_early_landing and not changed and not np.array_equal(contact, self._solve_contact):
            changed = any(self._early_landing(f, t, contact) is not None for f in range(2))
        return changed

    def _plan_steps(self, t: float, est: EstimatorOutput, op, contact: np.ndarray, replan: bool, new):
        """Generator of the plan work (`_plan_ahead`), yielding between slices: keep the schedule
        covered (re-planned from a new plan: `replan`), re-solve the MPC when due or when the
        contact state changed, else read ahead for the next heavy tick."""
        c = self.config
        yield from self._cover_horizon_steps(t, est, op, replan=replan)
        # re-solve at once when the contact state changes (touch-down early or late, a held foot)
        contact_changed = self._contact_changed(t, contact)
        solved = False
        if t >= self._next_solve - 1e-9 or contact_changed:
            if self.mpc.asynchronous:
                if not self.mpc.busy:
                    # urgent (a change of contact): all at once, from this tick's estimate
                    ahead = 0.0 if contact_changed else c.wbic.dt
                    yield from self._solve_mpc_steps(t, est, op, contact, ahead)
                    self._next_solve = t + c.mpc_period
                    solved = True
            else:
                self._solve_mpc(t, est, op, contact)
                self._next_solve = t + c.mpc_period
                solved = True
                new = self.mpc.poll()
                if new is not None:
                    self.plan = new
                    if c.replan:      # re-plan the tail from the new prediction (next solve uses it)
                        self._cover_horizon(t, est, op, replan=True)
        if not solved and new is None and self._pending_request is None:
            # a tick without MPC work (nor a request to send): read ahead for the heavy ones
            if self._prefetch_line:
                self._prefetch_planner_line(t)
            else:
                self.schedule.prepare()

    def _command(self, t: float, est: EstimatorOutput, op, contact: np.ndarray, early, late,
                 inputs: ControllerInputs) -> JointCommand:
        """The joint command from the newest plan read at t: swing, hand and body targets, WBIC."""
        c = self.config
        ps = self.plan.sample(t)
        # --- targets -----------------------------------------------------------------
        f_ref = ps.f_W
        a_com = f_ref.sum(axis=0) / self.mass + G_W
        if c.carry_planned_force:
            f_ref = carry_planned_force(f_ref, contact)
        swing, reach, flat = {}, {}, []
        for f, foot in enumerate(self.wbc.foot_points):
            i = slice(2 * f, 2 * f + 2)
            if contact[i].any():
                continue
            traj, phase = self._swing_target(f, t, est)
            if traj is not None:
                smp = traj.evaluate(t)
                # heading turned from the start foothold's to the target's over the first 70 %
                s_ph = min(max((t - phase.t_liftoff) / (phase.t_touchdown - phase.t_liftoff) / 0.7, 0.0), 1.0)
                yaw0 = self._swings[f][2]        # measured heading at lift-off
                yaw_f = yaw0 + s_ph * math.remainder(phase.target.yaw - yaw0, 2 * math.pi)
                swing[foot] = (smp.p_W, smp.v_W, smp.a_W, yaw_f)
                if self._ends_flight(phase):
                    if c.landing_reach > 0.0:
                        reach[foot] = c.landing_reach
                    if c.landing_flat:
                        flat.append(foot)
            elif late[f]:
                ph = [p for p in self.schedule.swing_phases(f) if p.t_touchdown <= t + 1e-9][-1]
                tgt = ph.target.p_W + np.array([0.0, 0.0, self._zoff - c.late_td_speed * (t - ph.t_touchdown)])
                swing[foot] = (tgt, np.array([0.0, 0.0, -c.late_td_speed]), np.zeros(3), ph.target.yaw)
        hands = self._hand_targets(est) if op.carry else {}
        tgt = WbicTargets(R_WB_des=ps.R_WB, w_W_des=ps.R_WB @ ps.w_B, p_WCoM_des=ps.p_WC, v_WCoM_des=ps.v_WC,
                          a_WCoM_des=a_com, swing=swing, hands=hands, swing_reach=reach,
                          swing_flat=tuple(flat))
        out = self.wbic.step(est.q, est.v, contact, f_ref, tgt)
        self.last_wbic = out
        self.last_debug = WalkDebug(t, contact, tuple(early), tuple(late), self.plan.t0,
                                    self.schedule.action_at(t))
        return self.wbic.joint_command(out, inputs.q, inputs.qd)

    def _hand_targets(self, est: EstimatorOutput) -> dict:
        """Hand tasks that carry a box: each hand held where it is on the body."""
        R, p = est.R_WB, est.p_WB
        w_W = R @ est.w_B
        hands = {}
        for n, p_B in self.p_B_hands.items():
            r_W = R @ p_B
            hands[n] = (p + r_W, est.v_WB + np.cross(w_W, r_W), np.zeros(3))
        return hands

    def _hold(self, inputs: ControllerInputs, est: EstimatorOutput, contact: np.ndarray) -> JointCommand:
        """A tick before the first plan has come from the worker (real time, after a reset):
        stand where the reset found the body (its CoM, level at the held heading), the weight
        shared equally by the points in contact (the schedule starts with `start_delay` s of
        double support). The WBIC's QP corrects the forces to the floating-base dynamics."""
        p_hold, R_hold = self._hold_at
        f_ref = np.zeros((self.wbc.num_contacts, 3))
        n = int(contact.sum())
        if n:
            f_ref[contact, 2] = self.mass * GRAVITY / n
        zero = np.zeros(3)
        tgt = WbicTargets(R_WB_des=R_hold, w_W_des=zero, p_WCoM_des=p_hold, v_WCoM_des=zero,
                          a_WCoM_des=zero, swing={}, hands=self._hand_targets(est) if inputs.operator.carry else {},
                          swing_reach={}, swing_flat=())
        out = self.wbic.step(est.q, est.v, contact, f_ref, tgt)
        self.last_wbic = out
        return self.wbic.joint_command(out, inputs.q, inputs.qd)

    def _damp(self, inputs: ControllerInputs) -> JointCommand:
        nj = self.wbc.nj
        return JointCommand(q_des=inputs.q, qd_des=np.zeros(nj), kp=np.zeros(nj), kd=self.robot.kd_damp,
                            tau_ff=np.zeros(nj), mode=CommandMode.DAMP)

    def close(self) -> None:
        self.mpc.close()
