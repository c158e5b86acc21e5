"""Benchmark of the daemon's control tick: estimator + reference forces + WBIC + encoding the
joint_command_t that would be published.

    bench_tick("tello", n_ticks=30000, json_out="out/bench_tick.json")
    python -m bgloco.tools.bench_tick --robot tello --robot mit_humanoid --json out/bench_tick.json
    bgloco bench tick ...        (once tools/bench_cmd.py lists bgloco.tools.bench_tick)

The tick is the standing controller's (`bgloco.daemon.stand.StandController`): the state
estimator, the force distribution that stands in for reading the MPC plan, the WBIC (task
recursion, proxsuite QP, inverse dynamics, joint command) and `joint_command_t.encode()`.
Inputs are a pre-generated stream of a robot standing at its nominal pose with the
harness's sensor noise (seeded), so only the tick itself is timed. Each stage is timed with
the wall clock (`time.perf_counter`) and with the thread's CPU time (`time.thread_time`):
on a shared machine the wall-clock tail also holds preemption by other processes, the CPU
time does not. Figures: median, p99 and max in ms, after `warmup` ticks.

Target (the task): p99 <= 1 ms and max <= 2 ms of the whole tick for Tello.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path

import numpy as np

from bgloco.tools.benchmarks import RealtimeRequests, wait_until

TARGET_P99_MS = 1.0
TARGET_MAX_MS = 2.0
PERIOD_S = 0.002             # the daemon's control period (a paced run: --rt-priority)
STAGES = ("estimator", "forces", "wbic", "encode", "tick")


def _inputs(robot, n: int, seed: int):
    from bgloco.daemon.controller import ControllerInputs
    from bgloco.sim_harness.devices import EncoderConfig, ImuConfig

    rng = np.random.default_rng(seed)
    enc, imu = EncoderConfig(), ImuConfig()
    nj = robot.n_joints
    q0 = np.array(robot.q_nominal)
    gyro_bias = imu.gyro_bias * rng.standard_normal(3)
    acc_bias = imu.accel_bias * rng.standard_normal(3)
    out = []
    for k in range(n):
        out.append(ControllerInputs(
            t=0.002 * k, state_seq=k, q=q0 + enc.q_resolution * rng.standard_normal(nj),
            qd=enc.qd_noise * rng.standard_normal(nj), tau=np.zeros(nj),
            imu_quat=np.array([1.0, 0.0, 0.0, 0.0]),
            imu_gyro=gyro_bias + imu.gyro_noise * rng.standard_normal(3),
            imu_accel=np.array([0.0, 0.0, 9.81]) + acc_bias + imu.accel_noise * rng.standard_normal(3)))
    return out


def _stats(a_s: np.ndarray) -> dict:
    from bgloco.tools.benchmarks import stats_ms

    return stats_ms(a_s)


def _loop(inputs, est, wbic, dist, ctrl, contact, msg, wall, cpu, pc, tt, period: float = 0.0):
    """The timed ticks (StandController.step, stage by stage, plus the encode); fills wall and
    cpu (n, 5) in s; returns (ticks whose force distribution needed the QP, ticks whose WBIC
    needed proxsuite (not the closed-form fast path), last WbicOutput). period > 0: each tick
    starts on a deadline `period` s after the last (sleep, then a short spin: the daemon's loop)."""
    qp_count = 0
    wbic_qp_count = 0
    out = None
    t_next = pc()
    for k, inp in enumerate(inputs):
        if period > 0.0:
            t_next += period
            wait_until(t_next, pc)
        w0, c0 = pc(), tt()
        e = est.step(inp.t, inp.q, inp.qd, inp.imu_quat, inp.imu_gyro, inp.imu_accel, contact)
        w1, c1 = pc(), tt()
        tgt = ctrl.targets(e, inp.t, False)
        f_ref = dist.solve(e.p_W_contacts, e.p_WCoM, ctrl.desired_wrench(e, tgt))
        w2, c2 = pc(), tt()
        out = wbic.step(e.q, e.v, contact, f_ref, tgt)
        cmd = wbic.joint_command(out, inp.q, inp.qd)
        w3, c3 = pc(), tt()
        msg.utime = int(inp.t * 1e6)
        msg.seq = k
        msg.state_seq = inp.state_seq
        msg.mode = int(cmd.mode)
        msg.q_des = cmd.q_des.tolist()
        msg.qd_des = cmd.qd_des.tolist()
        msg.kp = cmd.kp.tolist()
        msg.kd = cmd.kd.tolist()
        msg.tau_ff = cmd.tau_ff.tolist()
        msg.encode()
        w4, c4 = pc(), tt()
        wall[k] = (w1 - w0, w2 - w1, w3 - w2, w4 - w3, w4 - w0)
        cpu[k] = (c1 - c0, c2 - c1, c3 - c2, c4 - c3, c4 - c0)
        qp_count += dist.used_qp
        wbic_qp_count += out.qp_iter > 0
    return qp_count, wbic_qp_count, out


def bench_tick(robot: str, n_ticks: int = 30000, json_out: str | Path | None = None, *,
               warmup: int = 500, seed: int = 0, disable_gc: bool = True, rt_priority: int = 0,
               lock_memory: bool = False, paced: bool | None = None, cpu_latency_us: int = -1) -> dict:
    """Time `n_ticks` control ticks of `robot` (a robot name); returns (and, with `json_out`,
    merges into that JSON file under the robot's name) per-stage wall and CPU statistics.

    `disable_gc`: run the timed loop with Python's cyclic garbage collector frozen and off
    (what a real-time loop does: the tick makes no reference cycles, so reference counting
    frees everything, and a generation-2 scan would otherwise land in some tick).
    `rt_priority` (1..99), `lock_memory`: the daemon's real-time requests (`bgloco daemon
    --rt-priority N --lock-memory`, as the systemd unit runs it; daemon.realtime.apply) for the
    timed loop, which then runs paced on the daemon's 2 ms period (back to back, a SCHED_FIFO loop
    would hold its core until the kernel's real-time throttling stopped it); the scheduler is given
    back after the loop. `cpu_latency_us` >= 0: the daemon's CPU latency limit (`--cpu-latency-us`,
    daemon.realtime.request_cpu_latency), held for the timed loop. Each request's outcome is in the
    figures ("realtime"). `paced`: run on the 2 ms period (None: when `rt_priority` is set)."""
    from bgloco import robots
    from bgloco.daemon.controller import robot_facts_from_robot
    from bgloco.daemon.realtime import freeze_heap, limit_blas_threads
    from bgloco.daemon.stand import StandController
    from bgloco.messages import bglcm, joint_order_hash
    from bgloco.tools.benchmarks import machine

    rt = RealtimeRequests(rt_priority, lock_memory, cpu_latency_us)    # (a bad request is an error here, first)
    rob = robots.load(robot)
    blas_one = limit_blas_threads(1)     # as the daemon does (daemon.app.run), and the other benches
    ctrl = StandController(robot_facts_from_robot(rob), rob)
    inputs = _inputs(rob, n_ticks + warmup, seed)
    msg = bglcm.joint_command_t()
    msg.joint_order_hash = joint_order_hash(rob.joint_names)
    msg.num_joints = rob.n_joints
    ctrl.reset(inputs[0])
    n_all = len(inputs)
    wall = np.zeros((n_all, 5))
    cpu = np.zeros((n_all, 5))
    est, wbic, dist = ctrl.estimator, ctrl.wbic, ctrl.dist
    contact = ctrl._contact
    pc, tt = time.perf_counter, time.thread_time
    period = PERIOD_S if (bool(rt_priority) if paced is None else paced) else 0.0
    gc_was_enabled = gc.isenabled()
    with rt as rt_lines:
        if disable_gc:
            freeze_heap()
            gc.disable()
        try:
            qp_used, wbic_qp_used, out = _loop(inputs, est, wbic, dist, ctrl, contact, msg, wall, cpu, pc, tt,
                                               period)
        finally:
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()

    wall, cpu = wall[warmup:], cpu[warmup:]
    tick = _stats(wall[:, 4])
    result = {
        "robot": robot, "n_ticks": n_ticks, "warmup": warmup, "nv": rob.nv,
        "wall": {s: _stats(wall[:, i]) for i, s in enumerate(STAGES)},
        "cpu": {s: _stats(cpu[:, i]) for i, s in enumerate(STAGES)},
        "target": {"p99_ms": TARGET_P99_MS, "max_ms": TARGET_MAX_MS,
                   "met_wall": tick["p99_ms"] <= TARGET_P99_MS and tick["max_ms"] <= TARGET_MAX_MS},
        "overruns_2ms": int(np.sum(wall[:, 4] > 2e-3)),
        "force_qp_ticks": int(qp_used),
        "wbic_proxsuite_ticks": int(wbic_qp_used),
        "gc_disabled": bool(disable_gc),
        "blas_one_thread": bool(blas_one),
        "realtime": rt_lines,
        "period_ms": period * 1e3,      # 0: ticks back to back
        "last_wbic_qp_status": int(out.qp_status),
        "machine": machine(),
    }
    if json_out is not None:
        path = Path(json_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        data = json.loads(path.read_text()) if path.exists() else {}
        data[robot] = result
        path.write_text(json.dumps(data, indent=2))
    return result


def _print(result: dict) -> None:
    for line in result.get("realtime", []):
        print(f"  {line}")
    paced = f", paced {result['period_ms']:.0f} ms" if result.get("period_ms") else ""
    print(f"{result['robot']} (nv {result['nv']}, {result['n_ticks']} ticks{paced}; {result['machine']['description']})")
    for clock in ("wall", "cpu"):
        for s in STAGES:
            st = result[clock][s]
            print(f"  {clock:4s} {s:9s} median {st['median_ms']:.3f}  p99 {st['p99_ms']:.3f}  max {st['max_ms']:.3f} ms")
    print(f"  target p99 <= {TARGET_P99_MS} ms, max <= {TARGET_MAX_MS} ms (wall): "
          f"{'met' if result['target']['met_wall'] else 'NOT met'}; ticks over 2 ms: {result['overruns_2ms']}")


def run(*, robots_: list[str], n_ticks: int, json_out: str | None, rt_priority: int = 0,
        lock_memory: bool = False, paced: bool | None = None, cpu_latency_us: int = -1) -> int:
    try:
        for r in robots_:
            _print(bench_tick(r, n_ticks, json_out, rt_priority=rt_priority, lock_memory=lock_memory, paced=paced,
                              cpu_latency_us=cpu_latency_us))
    except ValueError as exc:
        print(f"bgloco bench tick: {exc}", file=sys.stderr)
        return 2
    return 0


def register(subparsers) -> None:
    """Adds `tick` to `bgloco bench`'s sub-commands (tools/bench_cmd.py's BENCH_MODULES)."""
    p = subparsers.add_parser("tick", help="control tick: estimator + WBIC + joint_command_t encode")
    _add_args(p)
    p.set_defaults(func=_run_args)


def _run_args(a) -> int:
    return run(robots_=a.robot or _all_robots(), n_ticks=a.ticks, json_out=a.json_out, rt_priority=a.rt_priority,
               lock_memory=a.lock_memory, paced=True if a.paced else None, cpu_latency_us=a.cpu_latency_us)


def _add_args(p) -> None:
    p.add_argument("--robot", action="append", help="robot name (repeatable; default: all robots)")
    p.add_argument("--ticks", type=int, default=30000, help="timed ticks per robot (default 30000)")
    p.add_argument("--json", dest="json_out", default="out/bench_tick.json", metavar="OUT",
                   help="merge the figures into this JSON file (default out/bench_tick.json)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority 1..99 for the timed loop, as `bgloco daemon --rt-priority` (the "
                        "systemd unit: 80); the loop then runs paced on the daemon's 2 ms period")
    p.add_argument("--lock-memory", action="store_true", help="mlockall, as the daemon's --lock-memory")
    p.add_argument("--cpu-latency-us", type=int, default=-1, metavar="US",
                   help="hold a CPU wake-up latency limit for the timed loop, as the daemon's --cpu-latency-us (the "
                        "systemd unit: 0); default -1, none")
    p.add_argument("--paced", action="store_true", help="run the ticks on the daemon's 2 ms period (as with "
                                                        "--rt-priority) instead of back to back")


def _all_robots() -> list[str]:
    from bgloco import robots
    return list(robots.names())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_tick", description=__doc__.splitlines()[0])
    _add_args(parser)
    return _run_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
