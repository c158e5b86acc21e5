"""`bgloco log flights`: the flight phases of simulated runs, read from their logs' ground truth.

    bgloco log flights run.lcmlog [more.lcmlog ...] [--min-flight 0.02] [--json OUT]

A leap or a jump succeeds or fails on a few centimetres at its take-off and its landing. This
reads them off a `bgloco sim` log (or each log of `bgloco eval --log-dir`): for every flight, the
state of the body at the take-off and at the touch-down relative to the feet, so that runs that
crossed and runs that fell can be set side by side.

It reads the simulator's truth (BG_SIM_TRUTH: the true contact flags of both feet, the CoM, and
the joint configuration, whose forward kinematics on the robot's MJCF gives the sole midpoints
of the feet, the toe and heel sites' mean). A robot's own log has no truth: it is refused with a
clear error. The courses run along world x, so "ahead" is +x.

Per flight (neither foot in contact for at least `--min-flight` s; where both feet take off or
land together, "both", the states are given against the right foot):
- take-off: the foot (or feet) down on the last truth sample before it; the time that foot had
  stood alone since the other foot lifted (`support_s`); and, at the other foot's lift-off (the
  start of that single support) and at the take-off, the CoM's x and height relative to the
  take-off foot's sole midpoint and its velocity;
- touch-down: the first foot down again, the CoM's x relative to it, the CoM's velocity, and the
  step: the landing foot's x less the take-off foot's x;
- the run's verdict (the judge's, from the last truth sample) is given per log.

A contact that lasts less than `--min-flight` between two flights does not split them: a foot
that grazes the ground for one sample does not end a flight. The harness publishes the truth
every `truth_every`-th control period (lockstep default: 100 Hz of simulated time), so times
and states are to that sample spacing (10 ms by default).
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bgloco.tools.log_tools import _feet_from_truth, _run_info, index_runs, read_log, sim_section

FEET = ("left", "right")


@dataclass(frozen=True)
class BodyState:
    """The CoM relative to a foot's sole midpoint (x along the course, z above it), and its
    velocity, world frame, at one truth sample."""

    t: float          # simulation time, s
    dx: float         # CoM x - foot x, m (> 0: the CoM is ahead of the foot)
    dz: float         # CoM z - foot z, m
    vx: float         # CoM velocity, m/s
    vz: float
    foot_x: float     # the foot's sole midpoint x, m (world)


@dataclass(frozen=True)
class Flight:
    """One flight phase (module docstring)."""

    t_takeoff: float              # s, the first truth sample with no foot down
    t_touchdown: float            # s, the first with a foot down again (NaN: the log ends in the air)
    duration: float               # s
    takeoff_foot: str             # "left", "right" or "both": down on the last sample before
    support_s: float              # s, that foot alone on the ground before the take-off (NaN: "both")
    support_start: BodyState | None  # at the other foot's lift-off, relative to the take-off foot
    takeoff: BodyState            # the last sample before the flight, relative to the take-off foot
    landing_foot: str             # "left", "right", "both" or "" (none: the log ends in the air)
    landing: BodyState | None     # the first sample after, relative to the landing foot
    step: float                   # m, landing foot x - take-off foot x (NaN without a landing)


@dataclass(frozen=True)
class RunFlights:
    """The flights of one log and the run's verdict."""

    path: str
    robot: str
    course: str
    seed: int | None
    verdict: str                  # "success", "failure: <reason>", or "running" (no verdict logged)
    distance_m: float
    flights: tuple[Flight, ...]

    def to_dict(self) -> dict:
        """As plain JSON values: NaN (no landing, no single support) becomes None."""
        def clean(v):
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v
        return clean(asdict(self))


def _truth_series(data, robot_name: str):
    """(t (k,), contact (k, 2) bool, feet {side: (k, 3)}, com (k, 3), vcom (k, 3), last message)."""
    truth = data.decoded("BG_SIM_TRUTH")
    if not truth:
        raise ValueError(f"{data.path}: no BG_SIM_TRUTH messages: flights are read from the simulator's "
                         "truth (a `bgloco sim --log` log), which a robot's log does not have")
    missing: list[str] = []
    feet = _feet_from_truth(truth, robot_name, missing)
    if not feet:
        raise ValueError(f"{data.path}: no foot positions from the truth ({'; '.join(missing) or 'no robot'}); "
                         "--robot R names the robot when the log's run config does not")
    msgs = sorted((m for _, m in truth), key=lambda m: m.utime)     # the order of `feet`'s samples
    t = np.array([m.utime * 1e-6 for m in msgs])
    contact = np.stack([feet[s]["contact"] for s in FEET], axis=1)
    com = np.array([m.p_WCoM for m in msgs], dtype=float)
    vcom = np.array([m.v_WCoM for m in msgs], dtype=float)
    return t, contact, {s: feet[s]["p"] for s in FEET}, com, vcom, msgs[-1]


def find_flights(t: np.ndarray, contact: np.ndarray, feet: dict, com: np.ndarray, vcom: np.ndarray,
                 min_flight: float = 0.02) -> list[Flight]:
    """The flights in a truth series (module docstring). t (k,) s; contact (k, 2) bool (left,
    right); feet {"left", "right": (k, 3) sole midpoints, m}; com, vcom (k, 3)."""
    if min_flight < 0 or not math.isfinite(min_flight):
        raise ValueError(f"--min-flight {min_flight!r}: must be a finite time >= 0 s")
    runs = index_runs(~contact.any(axis=1))
    # join flights separated by a contact shorter than min_flight; then drop the short ones
    joined: list[list[int]] = []
    for a, b in runs:
        if joined and t[a] - t[joined[-1][1]] < min_flight:
            joined[-1][1] = b
        else:
            joined.append([a, b])
    out = []
    for a, b in joined:
        if a == 0:
            continue                                      # in the air from the first sample
        end_t = t[b] if b < len(t) else t[-1]
        if end_t - t[a] < min_flight:
            continue
        i0 = a - 1                                        # the last sample with a foot down
        down = contact[i0]
        side = "both" if down.all() else FEET[int(np.flatnonzero(down)[0])]
        ref = "right" if side == "both" else side         # "both": relative to the right foot
        k = FEET.index(ref)

        def rel(i: int, foot: str) -> BodyState:
            p = feet[foot][i]
            return BodyState(float(t[i]), float(com[i, 0] - p[0]), float(com[i, 2] - p[2]),
                             float(vcom[i, 0]), float(vcom[i, 2]), float(p[0]))

        support_s, start = math.nan, None
        if side != "both":
            other = contact[:a, 1 - k]
            j = np.flatnonzero(other)
            lift = int(j[-1]) + 1 if j.size else 0         # the other foot's lift-off
            if j.size and contact[lift:a, k].all():
                support_s = float(t[a] - t[lift])
                start = rel(lift, ref)
        landing_foot, landing, step, td = "", None, math.nan, math.nan
        if b < len(t):
            td = float(t[b])
            d = contact[b]
            landing_foot = "both" if d.all() else FEET[int(np.flatnonzero(d)[0])]
            lref = "right" if landing_foot == "both" else landing_foot
            landing = rel(b, lref)
            step = float(feet[lref][b, 0] - feet[ref][i0, 0])
        out.append(Flight(float(t[a]), td, (td if b < len(t) else float(t[-1])) - float(t[a]), side,
                          support_s, start, rel(i0, ref), landing_foot, landing, step))
    return out


def read_flights(path: str | Path, robot: str | None = None, min_flight: float = 0.02) -> RunFlights:
    """The flights of one log (module docstring). robot: overrides the log's run config."""
    data = read_log(path)
    robot_name = robot or _run_info(data)[0]
    if not robot_name:
        raise ValueError(f"{path}: the log names no robot (no run config event): pass --robot")
    t, contact, feet, com, vcom, last = _truth_series(data, robot_name)
    sim = sim_section(data.run_config)
    from bgloco.messages import bglcm

    judge = {bglcm.sim_truth_t.JUDGE_SUCCESS: "success", bglcm.sim_truth_t.JUDGE_FAILURE: "failure"}
    verdict = judge.get(last.judge, "running")
    if verdict == "failure" and last.reason:
        verdict += f": {last.reason}"
    seed = sim.get("seed")
    return RunFlights(str(path), robot_name, str(sim.get("course", "")), None if seed is None else int(seed),
                      verdict, float(last.distance), tuple(find_flights(t, contact, feet, com, vcom, min_flight)))


def _f(v: float, fmt: str = "{:+.3f}") -> str:
    return "-" if v is None or not math.isfinite(v) else fmt.format(v)


def format_runs(runs: list[RunFlights]) -> str:
    """One line per flight (and one per log without any), logs in the order given."""
    head = (f"{'log':<28} {'verdict':<30} {'take-off':>8} {'foot':>5} {'alone':>5} {'dx0':>6} "
            f"{'dx':>6} {'dz':>5} {'vx':>5} {'vz':>5} | {'air':>5} {'land':>5} {'dx':>6} {'vx':>5} "
            f"{'vz':>5} {'step':>5}")
    lines = [head,
             "(dx0: CoM - take-off foot x as that foot is left alone; dx, dz, vx, vz: CoM relative to the "
             "take-off foot at the take-off, and to the landing foot at the touch-down; m, m/s, s)"]
    for r in runs:
        name = Path(r.path).name[:28]
        verdict = r.verdict[:30]
        if not r.flights:
            lines.append(f"{name:<28} {verdict:<30} (no flight)")
        for f in r.flights:
            s0 = f.support_start.dx if f.support_start else math.nan
            lnd = f.landing
            lines.append(
                f"{name:<28} {verdict:<30} {f.t_takeoff:8.3f} {f.takeoff_foot:>5} {_f(f.support_s, '{:.3f}'):>5} "
                f"{_f(s0):>6} {_f(f.takeoff.dx):>6} {f.takeoff.dz:5.3f} {f.takeoff.vx:5.2f} {f.takeoff.vz:+5.2f} | "
                f"{f.duration:5.3f} {f.landing_foot or '-':>5} {_f(lnd.dx if lnd else math.nan):>6} "
                f"{_f(lnd.vx if lnd else math.nan, '{:5.2f}'):>5} {_f(lnd.vz if lnd else math.nan, '{:+5.2f}'):>5} "
                f"{_f(f.step, '{:.3f}'):>5}")
    return "\n".join(lines)


def main(args) -> int:
    from bgloco.tools.benchmarks import write_json

    runs = []
    try:
        for p in args.logs:
            runs.append(read_flights(p, robot=args.robot, min_flight=args.min_flight))
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"bgloco log flights: {exc}", file=sys.stderr)
        return 2
    print(format_runs(runs))
    if args.json:
        write_json(args.json, {"min_flight_s": args.min_flight, "runs": [r.to_dict() for r in runs]})
    return 0


def add_arguments(p) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="lcm-logger files of `bgloco sim` runs")
    p.add_argument("--min-flight", type=float, default=0.02, metavar="S",
                   help="shortest flight (and shortest contact that splits two), s (default 0.02)")
    p.add_argument("--robot", help="robot (default: the log's run config)")
    p.add_argument("--json", metavar="OUT", help="write the flights as JSON here (with a machine line)")
    p.set_defaults(func=main)
