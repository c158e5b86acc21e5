"""`bgloco eval`: success rate of the walking controller on random validation courses.

    bgloco eval --robot tello --courses 30 --seed 2024 --planner scripted --json out/eval_tello.json

Course i is `--course random --seed SEED + i` (the seed paper's validation courses:
3 obstacles, gaps / platforms / stairs, 1-1.5 m apart; sim_harness/courses.py). Each runs
as one `bgloco sim` (harness + daemon, two processes, lockstep: deterministic for a seed)
with the `walk` controller and the chosen high-level planner, `--goal cross`: success when
the robot reaches the course's end, failure with the judge's reason (torso too low, a body
other than the feet touching, a foot in a gap, timeout). The duration allowed is the
course length at `--min-speed` plus `--slack` seconds.

Figures (JSON, `--json`): success rate, per-course verdict / reason / distance / sim time,
the failure reasons counted, the machine line. Progress: one line per course on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter

from bgloco.tools.benchmarks import write_json



def evaluate(robot: str = "tello", n_courses: int = 30, seed: int = 2024, planner: str = "scripted",
             speed: float = 0.5, carry_box_kg: float | None = None, min_speed: float = 0.2,
             slack: float = 10.0, json_out: str | None = None, log_dir: str | None = None,
             out=sys.stderr) -> dict:
    """Run the courses one after another; returns (and writes) the figures."""
    from bgloco.sim_harness.courses import resolve
    from bgloco.tools import sim_cmd

    from bgloco.daemon.walk import WALK_PLANNERS as PLANNERS

    if planner not in PLANNERS:
        raise ValueError(f"--planner {planner!r}: unknown; known planners: {list(PLANNERS)}")
    if n_courses <= 0:
        raise ValueError(f"--courses {n_courses}: must be > 0")
    if speed <= 0 or min_speed <= 0:
        raise ValueError(f"--speed {speed} / --min-speed {min_speed}: must be > 0 m/s")
    runs = []
    t0 = time.monotonic()
    for i in range(n_courses):
        s = seed + i
        course = resolve("random", s)
        duration = course.length / min_speed + slack
        log = os.path.join(log_dir, f"{robot}_seed{s}.lcmlog") if log_dir else ""
        cfg = sim_cmd.SimConfig(robot=robot, course="random", seed=s, mode="lockstep",
                                duration_s=duration, controller="walk", planner=planner, speed=speed,
                                carry_box_kg=carry_box_kg, goal="cross", log=log, progress=False)
        r = sim_cmd.run(cfg)
        row = {"seed": s, "course": course.name,
               "obstacles": [o.kind for o in course.obstacles],
               "success": bool(r["success"]), "reason": r["reason"],
               "distance_m": r.get("distance_m"), "sim_time_s": r.get("sim_time_s"),
               "wall_time_s": r.get("wall_time_s"), "error": r.get("error", "")}
        runs.append(row)
        done = sum(x["success"] for x in runs)
        print(f"[{i + 1}/{n_courses}] seed {s} {'+'.join(row['obstacles'])}: "
              f"{'SUCCESS' if row['success'] else 'FAILURE'} ({row['reason']}, "
              f"{(row['distance_m'] or 0.0):.2f} m) — {done}/{i + 1} so far, "
              f"{time.monotonic() - t0:.0f} s", file=out, flush=True)
    n_ok = sum(r["success"] for r in runs)
    result = {
        "benchmark": "eval_courses", "robot": robot, "planner": planner, "courses": n_courses,
        "seed": seed, "speed": speed, "carry_box_kg": carry_box_kg, "successes": n_ok,
        "success_rate": n_ok / n_courses,
        "failure_reasons": dict(Counter(r["reason"] for r in runs if not r["success"])),
        "runs": runs, "wall_time_s": time.monotonic() - t0,
    }
    return write_json(json_out, result)


def register(sub) -> None:
    p = sub.add_parser("eval", help="success rate on random validation courses (walk controller)",
                       description=__doc__.split("\n\n")[1],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--courses", type=int, default=30, help="number of courses (default 30)")
    p.add_argument("--seed", type=int, default=2024, help="seed of the first course (default 2024)")
    p.add_argument("--planner", default="scripted",
                   help="high-level planner of the walk controller: scripted (the rules) or bg_policy "
                        "(the ONNX BG-policy, $BGLOCO_POLICY or policies/bg_policy.onnx); default scripted")
    p.add_argument("--speed", type=float, default=0.5, help="operator's nominal speed, m/s (default 0.5)")
    p.add_argument("--carry-box", dest="carry_box", type=float, metavar="KG", help="carry a box of KG")
    p.add_argument("--min-speed", type=float, default=0.2,
                   help="time allowed: course length at this speed + --slack (default 0.2 m/s)")
    p.add_argument("--slack", type=float, default=10.0, help="extra seconds allowed (default 10)")
    p.add_argument("--log-dir", help="write one log per course here")
    p.add_argument("--json", dest="json_out", metavar="OUT", help="write the figures here")
    p.set_defaults(func=_main)


def _main(args) -> int:
    try:
        if args.log_dir:
            os.makedirs(args.log_dir, exist_ok=True)
        result = evaluate(args.robot, args.courses, args.seed, args.planner, args.speed, args.carry_box,
                          args.min_speed, args.slack, args.json_out, args.log_dir)
    except ValueError as exc:
        print(f"bgloco eval: {exc}", file=sys.stderr)
        return 2
    summary = {k: result[k] for k in ("robot", "planner", "courses", "successes", "success_rate",
                                      "failure_reasons")}
    print(json.dumps(summary, indent=2))
    return 0

