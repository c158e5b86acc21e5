"""`bgloco eval`: success rate of the walking controller on random validation courses, or on one
course over many device seeds.

    bgloco eval --robot tello --courses 30 --seed 2024 --planner scripted --jobs 2 --json out/eval_tello.json
    bgloco eval --robot tello --course gap_0.3 --courses 16 --seed 0 --jobs 2 --json out/eval_gap.json

Run i is `--course random --seed SEED + i` (the seed paper's validation courses:
3 obstacles, gaps / platforms / stairs, 1-1.5 m apart; sim_harness/courses.py). With
`--course NAME` (a shipped course such as gap_0.3 or platform_0.15, or a .toml / .json file),
run i is that course with device seed SEED + i (the sensors' noise, the height map's samples):
lockstep runs of one course differ only there, and their count is how often it is crossed. Each runs
as one `bgloco sim` (harness + daemon, two processes, lockstep: deterministic for a seed)
with the `walk` controller and the chosen high-level planner, `--goal cross`: success when
the robot reaches the course's end, failure with the judge's reason (torso too low, a body
other than the feet touching, a foot in a gap, timeout). The duration allowed is the
course length at `--min-speed` plus `--slack` seconds. `--jobs N` runs N courses at a time
(each is its own pair of processes; lockstep keeps every course's result independent of N).

Figures (JSON, `--json`): the `$BGLOCO_WALK_CONFIG` overlay and the effective walk config the
runs used; the success rate with its Wilson 95 % interval (`bgloco eval-compare` tells whether
two results differ by more than chance); per-course verdict / reason / distance / sim time /
obstacles passed; the failure reasons counted, a per-terrain breakdown (for each obstacle
kind: passed, failed at, failed after it (within `LANDING_M` past its far end: a landing), not
reached; and the falls on the flat between obstacles), the machine line. `--plot-dir DIR`: for
each failed course the log's figures (`bgloco log plot`: the footsteps over the terrain profile, CoM
against the plan, forces, tick time) as DIR/<robot>_seed<S>_*.png. Progress: one line per
course on stderr, with the running success count.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import threading
import time
from collections import Counter
from pathlib import Path

from bgloco.tools.benchmarks import write_json
from bgloco.tools.eval_compare import wilson_interval



APPROACH_M = 0.5
"""A failure within this distance before an obstacle's start counts as failing at that obstacle
(the run-up: the planner shortens steps and takes off there)."""

LANDING_M = 0.6
"""A failure within this distance past an obstacle's far end counts as failing after it (the
landing of a leap or a jump, the first steps after stairs: one step's length), not on the flat."""


def _x_end(summary: dict) -> float | None:
    """The CoM's course x at the run's end (the harness's final truth), m; None if unknown."""
    h = summary.get("harness") or {}
    x = h.get("com_x_final")
    return float(x) if x is not None else None


def _check_harness_args(args: tuple[str, ...]) -> None:
    """Parse `args` as `bgloco harness` would (ValueError naming the flag when it would not)."""
    if not args:
        return
    import contextlib
    import io

    from bgloco.tools import harness_cmd

    parser = argparse.ArgumentParser(prog="bgloco", add_help=False)
    harness_cmd.register(parser.add_subparsers())
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            parser.parse_args(["harness", *args])
    except SystemExit:
        why = (err.getvalue().strip().splitlines() or ["not valid"])[-1]
        raise ValueError(f"--harness-args {shlex.join(args)!r}: {why} (see `bgloco harness --help`)") from None


def evaluate(robot: str = "tello", n_courses: int = 30, seed: int = 2024, planner: str = "scripted",
             speed: float = 0.5, carry_box_kg: float | None = None, min_speed: float = 0.2,
             slack: float = 10.0, json_out: str | None = None, log_dir: str | None = None,
             out=None, jobs: int = 1, plot_dir: str | None = None, course: str = "random",
             harness_args: tuple[str, ...] = ()) -> dict:
    """Run the courses (`jobs` at a time); returns (and writes) the figures. `course`: "random"
    (run i: the validation course of seed `seed` + i) or one course for every run (run i: device
    seed `seed` + i). Progress goes to `out` (None: sys.stderr as it is at the call, not at
    import: a caller may have replaced it since)."""
    out = sys.stderr if out is None else out
    import shutil
    import tempfile
    from concurrent.futures import ThreadPoolExecutor

    from bgloco.sim_harness.courses import CourseError, resolve
    from bgloco.tools import sim_cmd

    from bgloco.daemon.walk import WALK_PLANNERS as PLANNERS

    if planner not in PLANNERS:
        raise ValueError(f"--planner {planner!r}: unknown; known planners: {list(PLANNERS)}")
    if n_courses <= 0:
        raise ValueError(f"--courses {n_courses}: must be > 0")
    if speed <= 0 or min_speed <= 0:
        raise ValueError(f"--speed {speed} / --min-speed {min_speed}: must be > 0 m/s")
    if jobs < 1:
        raise ValueError(f"--jobs {jobs}: must be >= 1")
    _check_harness_args(tuple(harness_args))      # a bad flag fails here, not in every run
    fixed = None                                   # the one course of every run (None: random)
    if course != "random":
        try:
            fixed = resolve(course, seed)          # a bad name or file fails here, before any run
        except CourseError as exc:
            raise ValueError(str(exc)) from None
    tag = "" if fixed is None else f"{fixed.name}_"   # in log and figure names
    settings = run_settings(robot, planner)        # a bad walk config fails here, before any run
    # a failure's figures are drawn from its log: without --log-dir the logs go to a scratch
    # folder, removed at the end
    scratch = tempfile.mkdtemp(prefix="bgloco_eval_") if plot_dir and not log_dir else None
    logs_in = log_dir or scratch
    t0 = time.monotonic()
    lock = threading.Lock()
    finished: list[dict] = []

    def one(i: int) -> dict:
        s = seed + i
        crs = fixed if fixed is not None else resolve("random", s)
        duration = crs.length / min_speed + slack
        log = os.path.join(logs_in, f"{robot}_{tag}seed{s}.lcmlog") if logs_in else ""
        cfg = sim_cmd.SimConfig(robot=robot, course=course, seed=s, mode="lockstep",
                                duration_s=duration, controller="walk", planner=planner, speed=speed,
                                carry_box_kg=carry_box_kg, goal="cross", log=log, progress=False,
                                harness_args=tuple(harness_args))
        run_error = False
        try:
            r = sim_cmd.run(cfg)
        except Exception as exc:  # noqa: BLE001 - a run that cannot start must not lose the others' results
            run_error = True
            r = {"success": False, "reason": f"run error: {type(exc).__name__}",
                 "error": f"{type(exc).__name__}: {exc}"}
        obstacles = list((r.get("harness") or {}).get("obstacles") or [])
        row = {"seed": s, "course": crs.name,
               "obstacles": [o.kind for o in crs.obstacles],
               "obstacles_passed": [bool(o.get("passed")) for o in obstacles],
               "obstacle_x_start": [float(o.get("x_start", 0.0)) for o in obstacles],
               "obstacle_x_end": [float(o.get("x_end", o.get("x_start", 0.0))) for o in obstacles],
               "x_end_m": _x_end(r),
               "success": bool(r["success"]), "reason": r["reason"],
               "distance_m": r.get("distance_m"), "sim_time_s": r.get("sim_time_s"),
               "wall_time_s": r.get("wall_time_s"), "error": r.get("error", ""), "plots": []}
        if run_error:
            row["run_error"] = True           # no result: `bgloco eval-compare` leaves it out
        if plot_dir and not row["success"] and log and os.path.exists(log):
            from bgloco.tools.log_tools import plot_log
            try:
                row["plots"] = [str(x) for x in plot_log(log, plot_dir, prefix=f"{robot}_{tag}seed{s}_")]
            except Exception as exc:  # noqa: BLE001 - a figure must not lose the course's result
                row["plots_error"] = f"{type(exc).__name__}: {exc}"
        with lock:
            finished.append(row)
            done = sum(x["success"] for x in finished)
            verdict = ("SUCCESS (" if row["success"] else f"ERROR ({row['error']}; "
                       if row.get("run_error") else f"FAILURE ({row['reason']}, ")
            print(f"[{len(finished)}/{n_courses}] seed {s} {'+'.join(row['obstacles'])}: {verdict}"
                  f"{(row['distance_m'] or 0.0):.2f} m) — {done}/{len(finished)} so far, "
                  f"{time.monotonic() - t0:.0f} s", file=out, flush=True)
        return row

    try:
        if plot_dir:
            os.makedirs(plot_dir, exist_ok=True)
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            runs = list(pool.map(one, range(n_courses)))      # in course order
    finally:
        if scratch:
            shutil.rmtree(scratch, ignore_errors=True)
    n_ok = sum(r["success"] for r in runs)
    result = {
        "benchmark": "eval_courses", "robot": robot, "planner": planner, "course": course,
        "courses": n_courses, "seed": seed, "speed": speed, "carry_box_kg": carry_box_kg, "jobs": jobs,
        "harness_args": list(harness_args),
        "successes": n_ok,
        "success_rate": n_ok / n_courses,
        # Wilson 95 % interval of the rate: with 16 runs near 50 % it spans about 50 points
        # (`bgloco eval-compare` pairs two results by seed)
        "success_rate_ci95": list(wilson_interval(n_ok, n_courses)),
        "failure_reasons": dict(Counter(r["reason"] for r in runs if not r["success"])),
        "run_errors": sum(bool(r.get("run_error")) for r in runs),   # runs that did not start (no result)
        "per_terrain": per_terrain(runs),
        "runs": runs, "wall_time_s": time.monotonic() - t0,
        **settings,
    }
    return write_json(json_out, result)


def run_settings(robot: str, planner: str) -> dict:
    """What the runs of an evaluation are made with, for its JSON (the machine line has the commit):
    the overlay file of $BGLOCO_WALK_CONFIG (path and text) and the effective walk config
    (WalkConfig's defaults, the robot's walk.toml, the overlay; `bgloco eval-compare` lists the
    keys in which two results differ). The daemons of the runs inherit the variable and build the
    same config."""
    from bgloco.daemon.walk import walk_config_from_env
    from bgloco.robots.model import ROBOTS_DIR, names
    from bgloco.tools import typed_config

    if robot not in names():
        raise ValueError(f"--robot {robot!r}: unknown; known robots: {list(names())}")
    try:
        cfg = typed_config.to_dict(walk_config_from_env(ROBOTS_DIR / robot))
    except typed_config.ConfigError as exc:
        raise ValueError(f"walk config: {exc}") from None
    cfg["planner"] = planner                        # the daemon's --planner, as each run passes it
    path = os.environ.get("BGLOCO_WALK_CONFIG")
    overlay = None
    if path:
        overlay = {"path": path, "toml": Path(path).read_text()}
    return {"walk_config_overlay": overlay, "walk_config": cfg}


def per_terrain(runs: list[dict]) -> dict:
    """For each obstacle kind, every run that met it counted once, in one of:

    - passed: the CoM got more than `LANDING_M` past its far end (or the run crossed the course);
    - failed_at: the first obstacle a failed run did not pass, when the run ended within
      `APPROACH_M` of its start or on it;
    - failed_after: the run ended within `LANDING_M` past its far end (the landing of a leap or
      a jump, the first steps off stairs): before, such a fall counted as passing the obstacle
      and failing on the flat;
    - not_reached: later obstacles, or the first one when the run ended before its approach.

    "flat" counts the falls on the ground between obstacles: farther than `LANDING_M` past the
    last obstacle passed and farther than `APPROACH_M` before the next one, and a run whose end
    is unknown (x_end_m None). Rows without "obstacle_x_end" (older JSON) take each obstacle's
    start as its end."""
    out: dict[str, dict] = {}

    def count(kind: str, key: str) -> None:
        d = out.setdefault(kind, {"passed": 0, "failed_at": 0, "failed_after": 0, "not_reached": 0})
        d[key] += 1

    for r in runs:
        kinds, passed = r["obstacles"], r["obstacles_passed"]
        x0s = r["obstacle_x_start"]
        x1s = r.get("obstacle_x_end") or x0s
        x = r["x_end_m"]
        if r["success"]:
            for kind in kinds:
                count(kind, "passed")
            continue
        j = next((i for i, p in enumerate(passed) if not p), len(kinds))   # first not passed
        # where the run ended: at obstacle j, just after obstacle j - 1, or on the flat
        if j < len(kinds) and x is not None and x >= x0s[j] - APPROACH_M:
            at, key = j, "failed_at"
        elif j > 0 and x is not None and x <= x1s[j - 1] + LANDING_M:
            at, key = j - 1, "failed_after"
        else:
            at, key = None, ""
            out.setdefault("flat", {"failed_at": 0})["failed_at"] += 1
        for i, kind in enumerate(kinds):
            if i == at:
                count(kind, key)
            else:
                count(kind, "passed" if i < j else "not_reached")
    return out


def register(sub) -> None:
    p = sub.add_parser("eval", help="success rate on random validation courses, or on one course "
                                    "over device seeds (walk controller)",
                       description=__doc__.split("\n\n")[1],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--course", default="random",
                   help="random (default: run i is the validation course of seed SEED + i), or one "
                        "course for every run: a shipped name (gap_0.3, platform_0.15, ...) or a "
                        ".toml / .json file, run i with device seed SEED + i")
    p.add_argument("--courses", type=int, default=30, help="number of runs (default 30)")
    p.add_argument("--seed", type=int, default=2024, help="seed of the first run (default 2024)")
    p.add_argument("--planner", default="scripted",
                   help="high-level planner of the walk controller: scripted (the rules) or bg_policy "
                        "(the ONNX BG-policy, $BGLOCO_POLICY or policies/bg_policy.onnx); default scripted")
    p.add_argument("--speed", type=float, default=0.5, help="operator's nominal speed, m/s (default 0.5)")
    p.add_argument("--carry-box", dest="carry_box", type=float, metavar="KG", help="carry a box of KG")
    p.add_argument("--min-speed", type=float, default=0.2,
                   help="time allowed: course length at this speed + --slack (default 0.2 m/s)")
    p.add_argument("--slack", type=float, default=10.0, help="extra seconds allowed (default 10)")
    p.add_argument("--log-dir", help="write one log per course here")
    p.add_argument("--jobs", type=int, default=1, help="courses run at a time (default 1)")
    p.add_argument("--plot-dir", help="figures of each failed course here (from its log)")
    p.add_argument("--harness-args", dest="harness_args", metavar="ARGS",
                   help='further arguments of every run\'s harness, one string (e.g. "--perception-frame world")')
    p.add_argument("--json", dest="json_out", metavar="OUT", help="write the figures here")
    p.set_defaults(func=_main)


def _main(args) -> int:
    try:
        if args.log_dir:
            os.makedirs(args.log_dir, exist_ok=True)
        result = evaluate(args.robot, args.courses, args.seed, args.planner, args.speed, args.carry_box,
                          args.min_speed, args.slack, args.json_out, args.log_dir, jobs=args.jobs,
                          plot_dir=args.plot_dir, course=args.course,
                          harness_args=tuple(shlex.split(args.harness_args or "")))
    except ValueError as exc:
        print(f"bgloco eval: {exc}", file=sys.stderr)
        return 2
    summary = {k: result[k] for k in ("robot", "planner", "course", "courses", "successes", "success_rate",
                                      "success_rate_ci95", "failure_reasons", "per_terrain", "run_errors")}
    print(json.dumps(summary, indent=2))
    if result["run_errors"]:
        print(f"bgloco eval: {result['run_errors']} of {result['courses']} runs did not start (their rows have "
              "'run_error' and the error; counted as failures here, left out by `bgloco eval-compare`): "
              "run those seeds again", file=sys.stderr)
        return 1
    return 0

