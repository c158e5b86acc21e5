"""`bgloco bench sim`: real-time factor of a lockstep run (MuJoCo harness + hold daemon).

    bgloco bench sim --robot tello --duration 10 --json out/bench_sim.json

Runs `bgloco sim` (lockstep, flat course, hold controller; two processes over a private
LCM URL) and reports, as JSON:

- `real_time_factor`: simulated time / wall time of the stepping itself (the harness's
  `realtime_factor`, measured from the first command to the end): the figure the target
  (>= 10x for Tello) is about;
- `real_time_factor_end_to_end`: simulated time / wall time of the whole `bgloco sim`
  call, including process start-up (robot model loading in both processes) and shutdown;
- the daemon's tick runtime percentiles and its per-period budget at that speed;
- `cpu_per_period_us`: CPU time (all threads, user + system) per 2 ms control period of
  `harness` (from its first command to its end: the stepping only), `daemon` (its run()),
  `sim` (the `bgloco sim` process: recorder thread and status line) and `harness_process`
  (the harness's whole process, start-up and model loading included, as before);
- `cpu_bound_real_time_factor` = 2 ms / (harness + daemon CPU per period): lockstep
  serialises the two, so on an idle host this bounds the real-time factor (the wake-ups
  between them are part of those CPU times). On a loaded host both the wall-clock factor and
  the CPU times are worse (waiting for a core, cold caches): `load_average` says how loaded
  it was (`machine.load_average` is the 1/5/15-min load at the end).

With `--log` the recorder writes the log too (the cost of logging shows in the figures).
`--timestep` runs the harness with that MuJoCo timestep (a harness config file; the default
is the harness's, 0.5 ms). `--repeat N` runs N times and reports the median run (by
`real_time_factor`) with every run's figures in `runs`.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

from bgloco.tools.benchmarks import write_json

TARGET_RTF = 10.0
"""Lockstep real-time factor target for Tello (harness + hold daemon)."""


def bench_sim(robot: str = "tello", duration: float = 10.0, json_out: str | None = None, *,
              log: bool = False, seed: int = 0, timestep: float | None = None, repeat: int = 1) -> dict:
    """Run `repeat` lockstep sims and return (and write to `json_out`, if given) the figures of
    the median run (by real_time_factor), every run's in `runs` when repeat > 1."""
    runs = [_one_run(robot, duration, log=log, seed=seed, timestep=timestep) for _ in range(max(1, repeat))]
    ranked = sorted(runs, key=lambda r: r["real_time_factor"])
    result = dict(ranked[(len(ranked) - 1) // 2])
    if len(runs) > 1:
        result["runs"] = [{k: r[k] for k in ("real_time_factor", "cpu_bound_real_time_factor", "cpu_per_period_us",
                                              "load_average", "error")} for r in runs]
        result["real_time_factor_median"] = statistics.median(r["real_time_factor"] for r in runs)
        bounds = [r["cpu_bound_real_time_factor"] for r in runs if r["cpu_bound_real_time_factor"]]
        result["cpu_bound_real_time_factor_median"] = statistics.median(bounds) if bounds else None
    return write_json(json_out, result)


def _one_run(robot: str, duration: float, *, log: bool, seed: int, timestep: float | None) -> dict:
    from bgloco.tools import sim_cmd

    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bgloco_bench_") as tmp:
        harness_args = ()
        if timestep is not None:
            cfg = Path(tmp) / "harness.toml"
            cfg.write_text(f"[scene]\ntimestep = {float(timestep)!r}\n")
            harness_args = ("--config", str(cfg))
        config = sim_cmd.SimConfig(robot=robot, course="flat", seed=seed, mode="lockstep",
                                   duration_s=duration, controller="hold",
                                   log=str(Path(tmp) / "bench.lcmlog") if log else "",
                                   harness_args=harness_args, progress=False)
        s = sim_cmd.run(config)
    h, d = s["harness"], s["daemon"]
    rtf = float(h.get("realtime_factor", 0.0))
    periods = max(1, int(h.get("periods") or d.get("ticks") or 1))
    ticks = max(1, int(d.get("ticks") or 1))
    cpu = {}
    if h.get("cpu_time"):
        cpu["harness"] = 1e6 * h["cpu_time"] / periods
    if "cpu_time_s" in d:
        cpu["daemon"] = 1e6 * d["cpu_time_s"] / ticks
    cpu_s = s.get("cpu_s", {})
    if "sim" in cpu_s:
        cpu["sim"] = 1e6 * cpu_s["sim"] / periods
    if "harness" in cpu_s:
        cpu["harness_process"] = 1e6 * cpu_s["harness"] / periods
    serial = [cpu[k] for k in ("harness", "daemon") if cpu.get(k)]
    return {
        "benchmark": "sim_lockstep_hold",
        "robot": robot,
        "course": "flat",
        "duration_s": duration,
        "logged": log,
        "timestep_s": (h.get("config", {}).get("scene", {}) or {}).get("timestep"),
        "truth_every": h.get("config", {}).get("truth_every"),
        "published": h.get("published"),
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
        # CPU per control period (see the module docstring); lockstep serialises harness and
        # daemon, so 2 ms / their sum bounds the factor on an idle host
        "cpu_per_period_us": cpu,
        "cpu_bound_real_time_factor": (2000.0 / sum(serial)) if len(serial) == 2 else None,
        "load_average": {"before": list(load_before), "after": list(os.getloadavg())},
        "overruns": d.get("overruns"),
        "rejects": d.get("rejects"),
        "verdict": {"success": s["success"], "reason": s["reason"]},
        "error": s["error"],
    }


def _ms(x):
    return None if x is None else 1e3 * float(x)


def register(subparsers) -> None:
    """Adds `sim` to `bgloco bench`'s sub-commands."""
    p = subparsers.add_parser("sim", help="lockstep real-time factor of harness + hold daemon")
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    p.add_argument("--log", action="store_true", help="also write the log (measures its cost)")
    p.add_argument("--timestep", type=float, default=None, metavar="S",
                   help="MuJoCo timestep of the harness, s (default: the harness's, 0.0005)")
    p.add_argument("--repeat", type=int, default=1, metavar="N", help="runs; the median run is reported")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=run)


def run(args) -> int:
    result = bench_sim(args.robot, args.duration, args.json_out, log=args.log, timestep=args.timestep,
                       repeat=args.repeat)
    print(json.dumps(result, indent=2))
    return 0 if not result["error"] else 1


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="bgloco bench")
    register(ap.add_subparsers(dest="cmd", required=True))
    a = ap.parse_args(sys.argv[1:] or ["sim"])
    raise SystemExit(a.func(a))
