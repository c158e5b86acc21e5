"""`bgloco daemon`: run the controller daemon (thin entry point over bgloco.daemon.app.run).

    bgloco daemon --robot tello --mode lockstep --controller hold --summary-json out/daemon.json

Stops cleanly on SIGINT/SIGTERM (or after --duration), writing its summary JSON.
Real-time set-up: --rt-priority N (SCHED_FIFO), --cpus 2,3, --lock-memory (mlockall),
--cpu-latency-us 0 (idle cores poll: the PM QoS request), or the [realtime] table of a
--config file; each request's outcome is printed, and one that is not permitted says what
to change (LimitRTPRIO=, LimitMEMLOCK=, the udev rule) and runs on.
Under systemd (Type=notify) it sends READY=1 after the first tick and WATCHDOG=1 from the
loop (systemd/bgloco-daemon.service, docs/install-systemd.md).
Also runnable as `python -m bgloco.tools.daemon_cmd ...` (what `bgloco sim` starts).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
import threading

from bgloco.tools import lifetime, typed_config


def _config(args) -> "DaemonConfig":  # noqa: F821
    from bgloco.daemon.app import DaemonConfig

    base = typed_config.load(DaemonConfig, args.config) if args.config else DaemonConfig()
    changes = {}
    for flag, name in (("robot", "robot"), ("mode", "mode"), ("controller", "controller"),
                       ("lcm_url", "lcm_url"), ("duration", "duration_s")):
        value = getattr(args, flag)
        if value is not None:
            changes[name] = value
    rt = {}
    if args.rt_priority is not None:
        rt["fifo_priority"] = args.rt_priority
    if args.cpus is not None:
        rt["cpus"] = parse_cpus(args.cpus)
    if args.lock_memory:
        rt["lock_memory"] = True
    if args.cpu_latency_us is not None:
        rt["cpu_latency_us"] = args.cpu_latency_us
    if rt:
        changes["realtime"] = dataclasses.replace(base.realtime, **rt)
    return dataclasses.replace(base, **changes)


def parse_cpus(text: str) -> tuple[int, ...]:
    """"2,3" or "2-3" or "" (no affinity) -> CPU numbers."""
    cpus: list[int] = []
    for part in text.replace(" ", ",").split(","):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            cpus.extend(range(int(lo), int(hi) + 1) if sep else [int(lo)])
        except ValueError:
            raise ValueError(f"--cpus {text!r}: expected CPU numbers like 2,3 or 2-3") from None
    return tuple(cpus)


def main(args) -> int:
    from bgloco.daemon import app
    from bgloco.daemon.qp import BUILD_ENV
    from bgloco.messages.transport import LcmUnavailable

    try:
        config = _config(args)
    except (typed_config.ConfigError, ValueError) as exc:
        print(f"bgloco daemon: bad config: {exc}", file=sys.stderr)
        return 2
    if config.mode == "lockstep":
        # proxsuite's plain build, so the run repeats bit for bit: set before proxsuite loads, at
        # its first use (bgloco.daemon.qp; importing the daemon's modules does not load it). An
        # explicit $BGLOCO_PROXSUITE_BUILD is kept (the daemon then says what it means).
        os.environ.setdefault(BUILD_ENV, "plain")
    stop = threading.Event()
    previous = {}

    def on_signal(signum, _frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
        lifetime.exit_with_parent("bgloco daemon")     # started by `bgloco sim`: stop when it dies
        summary = app.run(config, stop=stop)
    except LcmUnavailable as exc:
        print(f"bgloco daemon: {exc}", file=sys.stderr)
        return 3
    except (RuntimeError, ValueError) as exc:
        print(f"bgloco daemon: {exc}", file=sys.stderr)
        return 2
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.summary_json:
        app.write_summary(summary, args.summary_json)
    if not args.quiet:
        print(f"bgloco daemon: {summary.ticks} ticks, runtime p50 {summary.tick_runtime_p50_s*1e3:.3f} ms"
              f" p99 {summary.tick_runtime_p99_s*1e3:.3f} ms max {summary.tick_runtime_max_s*1e3:.3f} ms,"
              f" {summary.overruns} overruns, {summary.rejects} rejects", file=sys.stderr)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", help="robot name (robots/<name>/); default tello")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="time mode; default realtime")
    p.add_argument("--controller", help="controller to run (bgloco.daemon.controller.CONTROLLERS); default hold")
    p.add_argument("--config", help="DaemonConfig TOML/JSON file; flags override it")
    p.add_argument("--lcm-url", dest="lcm_url", help="LCM URL (default $LCM_DEFAULT_URL or udpm default)")
    p.add_argument("--duration", type=float, help="stop after S seconds (lockstep: simulated time)")
    p.add_argument("--rt-priority", dest="rt_priority", type=int,
                   help="ask for SCHED_FIFO at this priority (1-99; 0 = off); refused -> a clear message, runs on")
    p.add_argument("--cpus", help="pin the daemon to these CPUs (e.g. 2,3 or 2-3; empty = leave it)")
    p.add_argument("--lock-memory", dest="lock_memory", action="store_true",
                   help="mlockall the process (needs LimitMEMLOCK=infinity / ulimit -l unlimited)")
    p.add_argument("--cpu-latency-us", dest="cpu_latency_us", type=int, metavar="US",
                   help="hold a CPU wake-up latency limit of US microseconds while running (0: idle cores "
                        "poll; -1 = leave it alone, the default); needs write access to /dev/cpu_dma_latency")
    p.add_argument("--summary-json", dest="summary_json", help="write the run summary JSON here")
    p.add_argument("--quiet", action="store_true", help="no summary line on stderr")


def register(subparsers) -> None:
    p = subparsers.add_parser("daemon", help="run the controller daemon over LCM",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=main)


def _standalone(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bgloco daemon", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(_standalone())
