"""`bgloco bench walk-tick`: the walking controller's tick in real time, with the MPC solving in
its worker process.

    bgloco bench walk-tick --robot tello --seconds 10 --json out/bench_walk_tick.json

What the daemon does per tick in real-time mode (`bgloco daemon --mode realtime --controller
walk`), without LCM: each tick starts on a 2 ms deadline of the monotonic clock (sleep, then a
short spin), hands the walk controller what the emulated devices delivered (encoders, IMU,
height map) and times the tick: `WalkController.step_command` (estimator, reading the plan,
swing, WBIC), the `joint_command_t` encode, then `after_command` (this tick's slice of the plan
work: planner queries, footholds, building and sending the MPC request), with the wall clock and
the thread's CPU time; the command latency (up to the encoded command) is reported beside it. The
MPC solves in its worker process (`mpc_worker = "process"`, as the daemon runs in real time) at
the controller's MPC period.

The robot's physics (the harness's `Emulator`) runs in a process of its own (`--physics
process`, the default): it takes each command, advances 2 ms and sends the next inputs back,
which wait for the next deadline. On the robot computer the daemon shares its cores with the MPC
worker only; MuJoCo stepping inside the daemon's process (`--physics inline`) would also evict
the tick's working set from the core's caches between ticks (the tick is then ~20 % slower).

Also reported: the worker's CPU time per solve, the plans' age when read (tick time - plan t0),
how far the robot walked and whether it fell (a fall ends the run early), and the time of a
pure-Python loop of 1e7 additions in this process (the README's machine-speed figure).

Target (#6 item 3): tick p99 <= 2 ms in real time while the MPC runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import sys
import time

import numpy as np

TARGET_P99_MS = 2.0
PERIOD_S = 0.002
PHYSICS_STEPS = 4            # 0.5 ms physics steps per tick


def python_loop_s(n: int = 10_000_000) -> float:
    """Seconds for a pure-Python loop of n additions at module level (global variables), the
    README's machine-speed figure (`python -c "s=0\nfor i in range(10000000): s+=i"`)."""
    code = compile(f"s = 0\nfor i in range({int(n)}):\n    s += i\n", "<machine-speed>", "exec")
    t0 = time.perf_counter()
    exec(code, {})
    return time.perf_counter() - t0


def _reader(emu, speed: float):
    """The controller inputs of the next tick from the emulator, the operator asking for `speed` m/s."""
    from bgloco.daemon.controller import OperatorRequest
    from bgloco.sim_harness.emulator import InputsReader

    reader, op = InputsReader(emu), OperatorRequest(nominal_speed=speed, yaw_rate=0.0)
    return lambda: reader.inputs(op)


class _InlinePhysics:
    """The emulator in this process (`--physics inline`)."""

    def __init__(self, robot: str, course: str, seed: int, speed: float):
        from bgloco import robots
        from bgloco.sim_harness.courses import resolve
        from bgloco.sim_harness.emulator import Emulator

        self.emu = Emulator(robots.load(robot), resolve(course), seed=seed, take_every=PHYSICS_STEPS)
        self.reader = _reader(self.emu, speed)

    def start(self):
        """(inputs, com x) at t = 0."""
        return self.reader(), float(self.emu.com()[0][0])

    def send(self, cmd_bytes: bytes) -> None:
        self._reply = _advance(self.emu, self.reader, cmd_bytes)

    def recv(self):
        """(inputs, com x, failure (t, reason) or None) after the command sent last."""
        return self._reply

    def close(self) -> None:
        pass


def _advance(emu, reader, cmd_bytes: bytes):
    from bgloco.messages import bglcm
    from bgloco.sim_harness import judge as judge_mod

    emu.apply_command(bglcm.joint_command_t.decode(cmd_bytes))
    emu.advance(PHYSICS_STEPS)
    v = emu.judge_update()
    fail = (float(emu.t), v.reason) if v.status == judge_mod.FAILURE else None
    return reader(), float(emu.com()[0][0]), fail


def _physics_main(conn, robot: str, course: str, seed: int, speed: float) -> None:
    """The physics process: start inputs, then one reply per command (None: stop)."""
    phys = _InlinePhysics(robot, course, seed, speed)
    conn.send(phys.start())
    while True:
        cmd = conn.recv()
        if cmd is None:
            return
        conn.send(_advance(phys.emu, phys.reader, cmd))


class _ProcessPhysics:
    """The emulator in a child process (`--physics process`, the default)."""

    def __init__(self, robot: str, course: str, seed: int, speed: float):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_physics_main, args=(child, robot, course, seed, speed), daemon=True)
        self.proc.start()
        child.close()

    def start(self):
        if not self.conn.poll(120.0):
            raise RuntimeError("the physics process did not start in 120 s")
        return self.recv()

    def send(self, cmd_bytes: bytes) -> None:
        self.conn.send(cmd_bytes)

    def recv(self):
        try:
            return self.conn.recv()
        except EOFError:
            raise RuntimeError(f"the physics process ended (exit code {self.proc.exitcode}); "
                               "its error is printed above") from None

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.terminate()


def bench_walk_tick(robot: str = "tello", seconds: float = 10.0, *, speed: float = 0.5, course: str = "flat_12",
                    seed: int = 0, warmup_s: float = 0.5, mpc_worker: str = "process", physics: str = "process",
                    rt_priority: int = 0, lock_memory: bool = False, cpu_latency_us: int = -1,
                    json_out: str | None = None, progress=None) -> dict:
    """Run the walk controller for `seconds` of real time (module docstring); return the figures
    (and write them, with the machine line, to `json_out`). progress: optional callable(t_s).
    rt_priority, lock_memory, cpu_latency_us: the daemon's real-time requests (`bgloco daemon
    --rt-priority N --lock-memory --cpu-latency-us US`, as the systemd unit runs it) for the timed loop's
    process (the latency limit, a PM QoS request, holds for the whole machine), asked for after the
    MPC worker and the physics process have started (they keep the normal scheduler); each
    request's outcome is in the figures ("realtime")."""
    from bgloco import robots
    from bgloco.daemon.controller import robot_facts_from_robot
    from bgloco.daemon.realtime import freeze_heap, limit_blas_threads
    from bgloco.daemon.walk import WalkController, walk_config_from_env
    from bgloco.messages import bglcm, joint_order_hash
    from bgloco.sim_harness.courses import resolve
    from bgloco.tools.benchmarks import RealtimeRequests, stats_ms, wait_until, write_json

    if seconds <= warmup_s:
        raise ValueError(f"--seconds {seconds}: must exceed the {warmup_s} s warm-up")
    if speed <= 0.0:
        raise ValueError(f"--speed {speed}: must be > 0 m/s")
    if physics not in ("process", "inline"):
        raise ValueError(f"--physics {physics!r}: use 'process' or 'inline'")
    rt = RealtimeRequests(rt_priority, lock_memory, cpu_latency_us)    # (a bad request is an error here, first)
    rob = robots.load(robot)       # (a bad robot or course name is an error here, not in the child)
    resolve(course, seed)
    limit_blas_threads(1)          # as the daemon does (daemon.app.run)
    ctrl = WalkController(robot_facts_from_robot(rob), rob,
                          dataclasses.replace(walk_config_from_env(rob.dir), mpc_worker=mpc_worker))
    phys = (_ProcessPhysics if physics == "process" else _InlinePhysics)(robot, course, seed, speed)
    msg = bglcm.joint_command_t()
    msg.joint_order_hash = joint_order_hash(rob.joint_names)
    msg.num_joints = rob.n_joints

    n = int(round(seconds / PERIOD_S))
    wall = np.zeros(n)
    cmd_wall = np.zeros(n)
    cpu = np.zeros(n)
    late = np.zeros(n)
    age = np.full(n, np.nan)
    pc, tt = time.perf_counter, time.thread_time
    fell = None
    ticks = 0
    x = x0 = 0.0
    solve_cpu: list[float] = []
    try:
        inp, x0 = phys.start()
        x = x0
        ctrl.prepare()     # as the daemon does before its loop: the MPC worker is up
        ctrl.reset(inp)
        with rt:              # the daemon's real-time requests, as before its loop (if asked for)
            freeze_heap()     # what the daemon does before its loop (no cyclic-GC pause in a tick)
            t_next = pc()
            for k in range(n):
                t_next += PERIOD_S
                wait_until(t_next, pc)
                late[k] = pc() - t_next
                w0, c0 = pc(), tt()
                cmd = ctrl.step_command(inp)
                msg.seq, msg.mode = k, int(cmd.mode)
                msg.q_des, msg.qd_des = cmd.q_des.tolist(), cmd.qd_des.tolist()
                msg.kp, msg.kd, msg.tau_ff = cmd.kp.tolist(), cmd.kd.tolist(), cmd.tau_ff.tolist()
                data = msg.encode()
                cmd_wall[k] = pc() - w0
                ctrl.after_command()      # as the daemon: once the command is out
                wall[k], cpu[k] = pc() - w0, tt() - c0
                if ctrl.plan is not None:
                    age[k] = inp.t - ctrl.plan.t0
                phys.send(data)
                ticks = k + 1
                if progress is not None and k % 500 == 0:
                    progress(k * PERIOD_S)
                inp, x, fail = phys.recv()
                if fail is not None:
                    fell = {"t_s": fail[0], "reason": fail[1]}
                    break
    finally:
        gc.unfreeze()
        solve_cpu = list(getattr(ctrl.mpc, "solve_cpu_s", []))
        ctrl.close()
        phys.close()
    w0 = int(round(warmup_s / PERIOD_S))
    wall, cpu, late, age = wall[w0:ticks], cpu[w0:ticks], late[w0:ticks], age[w0:ticks]
    cmd_wall = cmd_wall[w0:ticks]
    tick = stats_ms(wall)
    figures = {
        "robot": robot, "course": course, "seed": seed, "speed_mps": speed, "seconds": seconds,
        "warmup_s": warmup_s, "mpc_worker": mpc_worker, "physics": physics, "realtime": rt.lines,
        "ticks_timed": int(wall.size),
        "tick_wall": tick, "tick_cpu": stats_ms(cpu), "command_wall": stats_ms(cmd_wall),
        "ticks_over_2ms": int(np.sum(wall > 2e-3)),
        "start_lateness": stats_ms(np.maximum(late, 0.0)),
        "mpc_solve_cpu": stats_ms(solve_cpu),
        "mpc_solves": len(solve_cpu),
        "plan_age": stats_ms(age[np.isfinite(age)]),
        "distance_m": x - x0,
        "fell": fell,
        "target": {"p99_ms": TARGET_P99_MS, "met": bool(tick.get("p99_ms", np.inf) <= TARGET_P99_MS)},
        "python_loop_1e7_s": python_loop_s(),
    }
    return write_json(json_out, figures)


def _print(r: dict) -> None:
    w, c = r["tick_wall"], r["tick_cpu"]
    for line in r.get("realtime", []):
        print(f"  {line}")
    print(f"{r['robot']} walk tick, real time, MPC {r['mpc_worker']}, physics {r['physics']} ({r['ticks_timed']} ticks after "
          f"{r['warmup_s']} s; {r['machine']['description']}; 1e7-addition loop {r['python_loop_1e7_s']:.2f} s)")
    print(f"  wall  median {w['median_ms']:.3f}  p99 {w['p99_ms']:.3f}  max {w['max_ms']:.3f} ms; "
          f"ticks over 2 ms: {r['ticks_over_2ms']}")
    print(f"  cpu   median {c['median_ms']:.3f}  p99 {c['p99_ms']:.3f}  max {c['max_ms']:.3f} ms")
    m = r["command_wall"]
    print(f"  command latency (inputs to encoded command; the plan work follows it) median "
          f"{m['median_ms']:.3f}  p99 {m['p99_ms']:.3f}  max {m['max_ms']:.3f} ms")
    if r["mpc_solves"]:
        m, a = r["mpc_solve_cpu"], r["plan_age"]
        print(f"  MPC worker: {r['mpc_solves']} solves, CPU median {m['median_ms']:.2f}  p99 {m['p99_ms']:.2f} ms; "
              f"plan age median {a['median_ms']:.1f}  max {a['max_ms']:.1f} ms")
    print(f"  walked {r['distance_m']:.2f} m" + (f"; FELL at {r['fell']['t_s']:.2f} s ({r['fell']['reason']})"
                                                 if r["fell"] else ", no fall"))
    print(f"  target tick p99 <= {TARGET_P99_MS} ms: {'met' if r['target']['met'] else 'NOT met'}")


def _add_args(p) -> None:
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--seconds", type=float, default=10.0, help="real-time seconds to walk (default 10)")
    p.add_argument("--speed", type=float, default=0.5, help="commanded speed, m/s (default 0.5)")
    p.add_argument("--course", default="flat_12", help="course name or file (default flat_12)")
    p.add_argument("--seed", type=int, default=0, help="course / device seed (default 0)")
    p.add_argument("--mpc", choices=("process", "sync"), default="process",
                   help="process: the real-time worker (default); sync: solves inside the tick, for comparison")
    p.add_argument("--physics", choices=("process", "inline"), default="process",
                   help="process: the emulator in its own process (default, as on a robot); inline: in this one")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority 1..99 for the timed loop, as `bgloco daemon --rt-priority` (the "
                        "systemd unit: 80); default 0, the normal scheduler")
    p.add_argument("--lock-memory", action="store_true", help="mlockall the loop's process, as the daemon's "
                                                              "--lock-memory")
    p.add_argument("--cpu-latency-us", type=int, default=-1, metavar="US",
                   help="hold a CPU wake-up latency limit while timing, as the daemon's --cpu-latency-us (the "
                        "systemd unit: 0); default -1, none")
    p.add_argument("--json", dest="json_out", metavar="OUT", help="write the figures here")


def _run(a) -> int:
    from bgloco.robots import RobotModelError

    try:
        r = _bench(a)
    except (ValueError, RobotModelError, RuntimeError, OSError) as exc:
        print(f"\nbgloco bench walk-tick: {exc}", file=sys.stderr)
        return 2
    print("", file=sys.stderr)
    _print(r)
    return 0


def _bench(a) -> dict:
    return bench_walk_tick(a.robot, a.seconds, speed=a.speed, course=a.course, seed=a.seed, mpc_worker=a.mpc,
                           physics=a.physics, rt_priority=a.rt_priority, lock_memory=a.lock_memory,
                           cpu_latency_us=a.cpu_latency_us, json_out=a.json_out,
                           progress=lambda t: print(f"\r  {t:5.1f} / {a.seconds:.0f} s", end="", file=sys.stderr,
                                                    flush=True))


def register(subparsers) -> None:
    """Adds `walk-tick` to `bgloco bench` (tools/bench_cmd.py's BENCH_MODULES)."""
    p = subparsers.add_parser("walk-tick", help="walk controller tick in real time, MPC in its worker process",
                              description=__doc__.splitlines()[0])
    _add_args(p)
    p.set_defaults(func=_run)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_walk_tick", description=__doc__.splitlines()[0])
    _add_args(parser)
    return _run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
