"""`bgloco bench policy` and `bgloco bench all`.

`policy`: onnxruntime inference time of the shipped BG-policy (one thread,
preallocated input, as the daemon runs it), with the observation build.
`all`: tick, MPC, policy inference, TO vs Ipopt and the full-stack lockstep
real-time factor gathered into one JSON (each section also says its machine
load; `--quick` shortens every section for a smoke run).
"""

from __future__ import annotations

import json
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from bgloco.tools.benchmarks import machine, stats_ms, write_json

SHIPPED = Path(__file__).resolve().parents[1] / "policies" / "bg_policy.onnx"


def bench_policy(model: str | Path = SHIPPED, n: int = 20000, seed: int = 0) -> dict:
    """Median / p99 / max of observation build + ONNX inference + action decode."""
    from bgloco.policies.observation import build_observation
    from bgloco.policies.runtime import OnnxPolicy

    model = Path(model)
    if not model.exists():
        raise FileNotFoundError(f"no policy at {model} (train and export one: bgloco train, bgloco export)")
    pol = OnnxPolicy(model)
    rng = np.random.default_rng(seed)
    heights = rng.uniform(-0.1, 0.1, size=64)
    height_fn = lambda x: np.interp(x, np.linspace(-0.5, 2.5, heights.size), heights)  # noqa: E731
    obs_t, inf_t = [], []
    for k in range(n + 200):
        p = np.array([rng.uniform(-0.2, 0.2), 0.6 + rng.uniform(-0.05, 0.05)])
        v = rng.normal(size=2) * 0.3
        t0 = time.perf_counter()
        obs = build_observation(p, v, float(rng.normal() * 0.05), float(rng.normal() * 0.2),
                                np.zeros(2), height_fn)
        t1 = time.perf_counter()
        pol.action(obs)
        t2 = time.perf_counter()
        if k >= 200:
            obs_t.append(t1 - t0)
            inf_t.append(t2 - t1)
    return {"model": str(model), "observation": stats_ms(obs_t), "inference": stats_ms(inf_t)}


def _section(name, fn, out):
    t0 = time.perf_counter()
    print(f"bench all: {name} ...", file=sys.stderr, flush=True)
    try:
        out[name] = fn()
        out[name]["load_average_after"] = list(__import__("os").getloadavg())
    except Exception as exc:  # noqa: BLE001 - one failing section must not lose the others
        out[name] = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=3)}
    out[name]["section_wall_s"] = time.perf_counter() - t0


def bench_all(robot: str = "tello", quick: bool = False, json_out: str | None = None) -> dict:
    from bgloco import robots
    from bgloco.policies.to2d import bench_to
    from bgloco.tools.bench_mpc import bench_mpc
    from bgloco.tools.bench_sim import bench_sim
    from bgloco.tools.bench_tick import bench_tick

    srbd = robots.load(robot).srbd
    out: dict = {"robot": robot, "quick": quick, "machine": machine()}
    _section("tick", lambda: bench_tick(robot, 2000 if quick else 30000), out)
    _section("mpc", lambda: bench_mpc(float(srbd.mass), np.asarray(srbd.I_C_B), 30 if quick else 500), out)
    _section("policy", lambda: bench_policy(n=500 if quick else 20000), out)
    _section("to", lambda: bench_to(20 if quick else 1000, 0, None), out)
    _section("sim", lambda: bench_sim(robot, 1.0 if quick else 20.0, None), out)
    return write_json(json_out, out)


def _run_policy(args) -> int:
    try:
        result = bench_policy(args.model or SHIPPED, args.n)
    except FileNotFoundError as exc:
        print(f"bgloco bench policy: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(write_json(args.json_out, result), indent=2))
    return 0


def _run_all(args) -> int:
    result = bench_all(args.robot, args.quick, args.json_out)
    print(json.dumps({k: ({kk: vv for kk, vv in v.items() if kk != "traceback"} if isinstance(v, dict) else v)
                      for k, v in result.items()}, indent=2, default=str))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("policy", help="BG-policy observation + ONNX inference time")
    p.add_argument("--model", default=None, help="ONNX policy (default policies/bg_policy.onnx)")
    p.add_argument("--n", type=int, default=20000, help="timed queries (default 20000)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=_run_policy)
    p = subparsers.add_parser("all", help="tick, MPC, policy, TO vs Ipopt, full-stack real-time factor")
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--quick", action="store_true", help="short sections (a smoke run, not figures to quote)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=_run_all)
