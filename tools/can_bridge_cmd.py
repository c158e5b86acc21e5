"""`bgloco can-bridge`: LCM joint commands ⇄ MIT-mode CAN frames (thin entry point over
bgloco.tools.can_bridge.process.run).

    bgloco can-bridge --robot tello                        # the robot: socketcan can0..can2 from motors.toml
    bgloco can-bridge --interface udp_multicast --udp-port 43200 --enable    # simulation, with
        python -m bgloco.tools.can_bridge.emulator_node --interface udp_multicast --udp-port 43200

Motor mode is entered only on an operator request (BG_OPERATOR motor_request ENABLE);
--enable enters it at start and is for SIMULATION ONLY (emulated motors): on the robot
the motors would take the first joint command without a person asking for it.
--lockstep (SIMULATION ONLY, with --enable) cycles on the daemon's answers in simulated
time instead of a timer: `bgloco sim --via-can --mode lockstep` (process.py's docstring).
SIGINT/SIGTERM (or the end of --duration): one cycle of all-zero commands, the
exit-motor-mode frame, then stop.

Exit codes: 0 stopped cleanly; 2 bad configuration, or a bus layout that cannot meet its
rate (the message says which bus and the fix); 3 a CAN bus or LCM cannot be opened.
Also runnable as `python -m bgloco.tools.can_bridge_cmd ...`.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import signal
import sys
import threading
from pathlib import Path


def default_motor_map(robot: str) -> Path:
    """robots/<robot>/motors.toml of the installed bgloco (found without importing bgloco.robots)."""
    spec = importlib.util.find_spec("bgloco.robots")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("cannot locate the bgloco.robots folder")
    return Path(list(spec.submodule_search_locations)[0]) / robot / "motors.toml"


def _config(args):
    from bgloco.tools.can_bridge.process import CanBridgeProcessConfig

    motors = args.config or str(default_motor_map(args.robot))
    kwargs = dict(motors=motors, interface=args.interface or "", channel_prefix=args.channel_prefix,
                  udp_group=args.udp_group, udp_port=args.udp_port, lcm_url=args.lcm_url or "",
                  duration_s=args.duration, enable_at_start=args.enable, motor_state_hz=args.motor_state_hz,
                  lockstep=args.lockstep)
    return CanBridgeProcessConfig(**kwargs)


def main(args) -> int:
    logging.basicConfig(level=getattr(logging, args.log_level.upper()), stream=sys.stderr,
                        format="bgloco can-bridge: %(levelname)s %(message)s")
    import can

    from bgloco.messages.transport import LcmUnavailable
    from bgloco.tools.can_bridge.budget import BusBudgetError
    from bgloco.tools.can_bridge.process import run, write_summary
    from bgloco.tools.typed_config import ConfigError

    try:
        config = _config(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"bgloco can-bridge: bad configuration: {exc}", file=sys.stderr)
        return 2
    if config.enable_at_start:
        logging.getLogger("bgloco.can_bridge").warning(
            "--enable: motor mode at start without an operator request (SIMULATION ONLY)")
    stop = threading.Event()
    previous = {}

    def on_signal(signum, _frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
        from bgloco.tools.lifetime import exit_with_parent
        exit_with_parent("bgloco can-bridge")          # started by `bgloco sim`: stop when it dies
        summary = run(config, stop=stop)
    except BusBudgetError as exc:
        print(f"bgloco can-bridge: refused: {exc}", file=sys.stderr)
        return 2
    except (ConfigError, FileNotFoundError) as exc:
        print(f"bgloco can-bridge: bad motor map: {exc}", file=sys.stderr)
        return 2
    except LcmUnavailable as exc:
        print(f"bgloco can-bridge: {exc}", file=sys.stderr)
        return 3
    except (can.CanError, OSError) as exc:
        print(f"bgloco can-bridge: cannot open the CAN buses of {config.motors}: {exc} (on the robot: are can0.. "
              "up, `ip link set can0 up type can bitrate 1000000`? In simulation: --interface udp_multicast with "
              "python -m bgloco.tools.can_bridge.emulator_node)", file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"bgloco can-bridge: bad configuration: {exc}", file=sys.stderr)
        return 2
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.summary_json:
        write_summary(summary, args.summary_json)
    lp = summary.loop
    rejects = sum(summary.rejects.values())
    print(f"bgloco can-bridge: {summary.cycles} cycles, runtime p99 {lp.get('runtime_p99', 0) * 1e3:.3f} ms "
          f"max {lp.get('max_runtime', 0) * 1e3:.3f} ms, jitter max {lp.get('max_jitter', 0) * 1e3:.3f} ms, "
          f"{lp.get('overruns', 0)} overruns; {summary.commands_accepted} commands, {rejects} rejected "
          f"{summary.rejects or ''}; faults: {_short(summary.faults)}; "
          f"motor mode at exit: {summary.motor_mode_at_exit}", file=sys.stderr)
    return 0


def _short(faults: dict) -> str:
    if not faults:
        return "none"
    names = list(faults)
    head = ", ".join(f"{n} ({faults[n]})" for n in names[:3])
    return head + (f", ... ({len(names)} motors)" if len(names) > 3 else "")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="tello", help="robot whose robots/<robot>/motors.toml to use (default tello)")
    p.add_argument("--config", help="motor map file (default: robots/<robot>/motors.toml)")
    p.add_argument("--interface", choices=("socketcan", "virtual", "udp_multicast"),
                   help="python-can interface for every bus (default: each bus's own, socketcan on the robot); "
                        "udp_multicast for emulated motors in another process, virtual only inside one process")
    p.add_argument("--channel-prefix", dest="channel_prefix", default="",
                   help="prefix for virtual/socketcan channel names (keeps test runs apart)")
    p.add_argument("--udp-group", dest="udp_group", default="239.74.163.2",
                   help="udp_multicast: IPv4 multicast group (default python-can's 239.74.163.2)")
    p.add_argument("--udp-port", dest="udp_port", type=int, default=43113,
                   help="udp_multicast: UDP port of the first bus; bus i uses PORT + i (default 43113)")
    p.add_argument("--lcm-url", dest="lcm_url", help="LCM URL (default $LCM_DEFAULT_URL or the bgloco default)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: until SIGINT/SIGTERM)")
    p.add_argument("--enable", action="store_true",
                   help="SIMULATION ONLY: enter motor mode at start, as soon as every motor replies "
                        "(on the robot, motor mode is entered only on an operator ENABLE request)")
    p.add_argument("--lockstep", action="store_true",
                   help="SIMULATION ONLY (needs --enable): one cycle per joint command, in simulated time, "
                        "for a lockstep harness (`bgloco sim --via-can --mode lockstep`)")
    p.add_argument("--motor-state-hz", dest="motor_state_hz", type=float, default=100.0,
                   help="BG_MOTOR_STATE rate in Hz (also published whenever a motor faults; default 100)")
    p.add_argument("--summary-json", dest="summary_json", help="write the run summary JSON here at exit")
    p.add_argument("--log-level", dest="log_level", default="info", choices=("debug", "info", "warning", "error"),
                   help="stderr log level (default info)")


def register(subparsers) -> None:
    p = subparsers.add_parser("can-bridge", help="LCM joint commands <-> MIT-mode CAN motor frames",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=main)


def _standalone(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bgloco can-bridge", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(_standalone())
