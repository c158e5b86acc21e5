"""`bgloco bench sim`: real-time factor of a lockstep run (MuJoCo harness + hold daemon).

    bgloco bench sim --robot tello --duration 10 --json out/bench_sim.json

Runs `bgloco sim` (lockstep, flat course, hold controller; two processes over a private
LCM URL) and reports, as JSON:

- `real_time_factor`: simulated time / wall time of the stepping itself (the harness's
  `realtime_factor`, measured from the first command to the end): the figure the target
  (>= 10x for Tello) is about;
- `real_time_factor_end_to_end`: simulated time / wall time of the whole `bgloco sim`
  call, including process start-up (robot model loading in both processes) and shutdown;
- the daemon's tick runtime percentiles and its per-period budget at that speed.

With `--log` the recorder writes the log too (the cost of logging shows in the figures).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from bgloco.tools.benchmarks import write_json

TARGET_RTF = 10.0
"""Lockstep real-time factor target for Tello (harness + hold daemon)."""


def bench_sim(robot: str = "tello", duration: float = 10.0, json_out: str | None = None, *,
              log: bool = False, seed: int = 0) -> dict:
    """Run one lockstep sim and return (and write to `json_out`, if given) the figures."""
    from bgloco.tools import sim_cmd

    with tempfile.TemporaryDirectory(prefix="bgloco_bench_") as tmp:
        config = sim_cmd.SimConfig(robot=robot, course="flat", seed=seed, mode="lockstep",
                                   duration_s=duration, controller="hold",
                                   log=str(Path(tmp) / "bench.lcmlog") if log else "",
                                   progress=False)
        s = sim_cmd.run(config)
    h, d = s["harness"], s["daemon"]
    rtf = float(h.get("realtime_factor", 0.0))
    periods = max(1, int(d.get("ticks") or 1))
    cpu = {}
    if "cpu_time_s" in d:
        cpu["daemon"] = 1e6 * d["cpu_time_s"] / periods
    if "harness" in s.get("cpu_s", {}):
        cpu["harness_process"] = 1e6 * s["cpu_s"]["harness"] / periods
    result = {
        "benchmark": "sim_lockstep_hold",
        "robot": robot,
        "course": "flat",
        "duration_s": duration,
        "logged": log,
        "sim_time_s": s["sim_time_s"],
        "wall_time_s": s["wall_time_s"],
        "real_time_factor": rtf,
        "real_time_factor_end_to_end": s["real_time_factor"],
        "target_real_time_factor": TARGET_RTF,
        "meets_target": rtf >= TARGET_RTF,
        "wall_per_period_ms": (2.0 / rtf) if rtf > 0 else None,
        "daemon_ticks": d.get("ticks"),
        "tick_runtime_p50_ms": _ms(d.get("tick_runtime_p50_s")),
        "tick_runtime_p99_ms": _ms(d.get("tick_runtime_p99_s")),
        "tick_runtime_max_ms": _ms(d.get("tick_runtime_max_s")),
        # CPU per control period: the harness's whole process, the daemon's run() only
        # (lockstep serialises the two, so 2 ms / their sum bounds the factor on an idle host)
        "cpu_per_period_us": cpu,
        "cpu_bound_real_time_factor": (2000.0 / sum(cpu.values())) if cpu and all(cpu.values()) else None,
        "overruns": d.get("overruns"),
        "rejects": d.get("rejects"),
        "verdict": {"success": s["success"], "reason": s["reason"]},
        "error": s["error"],
    }
    return write_json(json_out, result)


def _ms(x):
    return None if x is None else 1e3 * float(x)


def register(subparsers) -> None:
    """Adds `sim` to `bgloco bench`'s sub-commands."""
    p = subparsers.add_parser("sim", help="lockstep real-time factor of harness + hold daemon")
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    p.add_argument("--log", action="store_true", help="also write the log (measures its cost)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=run)


def run(args) -> int:
    result = bench_sim(args.robot, args.duration, args.json_out, log=args.log)
    print(json.dumps(result, indent=2))
    return 0 if not result["error"] else 1


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="bgloco bench")
    register(ap.add_subparsers(dest="cmd", required=True))
    a = ap.parse_args(sys.argv[1:] or ["sim"])
    raise SystemExit(a.func(a))
