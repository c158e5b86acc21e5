"""`bgloco daemon`: run the controller daemon (thin entry point over bgloco.daemon.app.run).

    bgloco daemon --robot tello --mode lockstep --controller hold --summary-json out/daemon.json

Stops cleanly on SIGINT/SIGTERM (or after --duration), writing its summary JSON.
Also runnable as `python -m bgloco.tools.daemon_cmd ...` (what `bgloco sim` starts).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading

from bgloco.tools import typed_config


def _config(args) -> "DaemonConfig":  # noqa: F821
    from bgloco.daemon.app import DaemonConfig

    base = typed_config.load(DaemonConfig, args.config) if args.config else DaemonConfig()
    changes = {}
    for flag, name in (("robot", "robot"), ("mode", "mode"), ("controller", "controller"),
                       ("lcm_url", "lcm_url"), ("duration", "duration_s")):
        value = getattr(args, flag)
        if value is not None:
            changes[name] = value
    return dataclasses.replace(base, **changes)


def main(args) -> int:
    from bgloco.daemon import app
    from bgloco.messages.transport import LcmUnavailable

    try:
        config = _config(args)
    except (typed_config.ConfigError, ValueError) as exc:
        print(f"bgloco daemon: bad config: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {}

    def on_signal(signum, _frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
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
