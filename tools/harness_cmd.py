"""`bgloco harness`: the MuJoCo hardware-emulation harness (bgloco.sim_harness.harness).

    bgloco harness --robot tello --course gap_0.3 --seed 1 --mode lockstep \
        --duration 20 --summary-json runs/h.json --push "t=2,force=0:30:0,duration=0.1"

    bgloco harness --robot tello --mode realtime --via-can --udp-group 239.74.163.2 --udp-port 43200
        # with: bgloco can-bridge --interface udp_multicast --udp-port 43200 --enable (sim only)
        # (--mode lockstep: the bridge with --lockstep as well)

Exit status: 0 when the run ended normally (whatever the verdict: read the
summary), 2 on bad arguments or configuration, 3 when the daemon was lost
(lockstep: no answer in time).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # --video renders offscreen; read when mujoco is first imported

from bgloco.tools import typed_config


def parse_push(text: str):
    """"t=2,force=fx:fy:fz,duration=0.1[,torque=tx:ty:tz]" -> PushConfig (units s, N, N*m)."""
    from bgloco.sim_harness.harness import PushConfig

    fields = {}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in ("t", "force", "torque", "duration"):
            raise ValueError(f"--push {text!r}: {part!r} is not t=S, force=FX:FY:FZ, torque=TX:TY:TZ or duration=S")
        try:
            if key in ("force", "torque"):
                vec = tuple(float(v) for v in value.split(":"))
                if len(vec) != 3:
                    raise ValueError
                fields[key] = vec
            else:
                fields[key] = float(value)
        except ValueError:
            raise ValueError(f"--push {text!r}: cannot read {key} = {value!r}") from None
    if "t" not in fields:
        raise ValueError(f"--push {text!r}: t=S (start time) is required")
    return PushConfig(**fields)


def parse_operator(text: str):
    """"t=0,mode=walk,speed=0.5,yaw_rate=0.3,carry=1" -> OperatorEvent (s, m/s, rad/s)."""
    from bgloco.sim_harness.harness import OperatorEvent, _MODE_REQUEST

    fields = {}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in ("t", "mode", "speed", "yaw_rate", "carry"):
            raise ValueError(f"--operator {text!r}: {part!r} is not t=S, mode=M, speed=V, yaw_rate=W or carry=0|1")
        if key == "mode":
            if value not in _MODE_REQUEST:
                raise ValueError(f"--operator {text!r}: mode {value!r} is not one of {sorted(_MODE_REQUEST)}")
            fields[key] = value
        elif key == "carry":
            if value not in ("0", "1", "true", "false"):
                raise ValueError(f"--operator {text!r}: carry={value!r}: use 0 or 1")
            fields[key] = value in ("1", "true")
        else:
            try:
                fields[key] = float(value)
            except ValueError:
                raise ValueError(f"--operator {text!r}: cannot read {key} = {value!r}") from None
    return OperatorEvent(**fields)


def config_from_args(args):
    """HarnessConfig from the parsed flags (a --config file first, flags override it)."""
    from bgloco.sim_harness.harness import HarnessConfig

    base = typed_config.load(HarnessConfig, args.config) if args.config else HarnessConfig()
    over = {}
    for name in ("robot", "course", "seed", "mode", "duration", "summary_json", "lcm_url", "video"):
        value = getattr(args, name)
        if value is not None:
            over[name] = value
    if args.carry_box is not None:
        over["carry_box_kg"] = args.carry_box
    if args.push:
        over["pushes"] = tuple(parse_push(p) for p in args.push)
    if args.operator:
        over["operator"] = tuple(parse_operator(o) for o in args.operator)
    if args.goal is not None:
        over["goal"] = args.goal
    if args.no_stop_on_verdict:
        over["stop_on_verdict"] = False
    if args.via_can:
        over["via_can"] = True
    can_over = {k: v for k, v in (("udp_group", args.udp_group), ("udp_port", args.udp_port),
                                  ("motors", args.motor_map)) if v is not None}
    if can_over:
        over["can"] = dataclasses.replace(base.can, **can_over)
    if args.perception_frame is not None:
        hm = dataclasses.replace(base.devices.heightmap, frame=args.perception_frame)
        over["devices"] = dataclasses.replace(base.devices, heightmap=hm)
    return dataclasses.replace(base, **over)


def _main(args) -> int:
    from bgloco.messages.transport import LcmUnavailable
    from bgloco.sim_harness import harness
    from bgloco.sim_harness.courses import CourseError

    try:
        config = config_from_args(args)
        if args.print_config:
            print(json.dumps(typed_config.to_dict(config), indent=2))
            return 0
        from bgloco.tools.lifetime import exit_with_parent
        exit_with_parent("bgloco harness")             # started by `bgloco sim`: stop when it dies
        summary = harness.run(config)
    except (ValueError, RuntimeError, CourseError, LcmUnavailable) as exc:  # ConfigError, RobotModelError: ValueErrors
        print(f"bgloco harness: error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        out = {k: v for k, v in dataclasses.asdict(summary).items() if k not in ("config", "course_json")}
        print(json.dumps(out, indent=2))
    return 3 if summary.reason == "daemon lost" else 0


def register(subparsers) -> None:
    """Add the `harness` sub-command."""
    p = subparsers.add_parser(
        "harness",
        help="run the MuJoCo hardware-emulation harness (the robot, in simulation, on LCM)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--robot", default=None, help="robot name (robots/<name>; default tello)")
    p.add_argument("--course", default=None,
                   help="flat | random | a shipped course name (gap_0.3, platform_0.15, stairs_5x0.1) | a .toml/.json file")
    p.add_argument("--seed", type=int, default=None, help="device-noise seed; with --course random also the course")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None, help="time mode (default lockstep)")
    p.add_argument("--duration", type=float, default=None, help="sim seconds before the judge's 'timeout' (default 30)")
    p.add_argument("--summary-json", dest="summary_json", default=None, help="write the run summary here")
    p.add_argument("--operator", action="append", default=[], metavar="SPEC",
                   help='scripted operator request on BG_OPERATOR: "t=0,mode=walk,speed=0.5,yaw_rate=0.3,carry=1" '
                        "(repeatable; sent at sim time t)")
    p.add_argument("--goal", choices=("cross", "survive"), default=None,
                   help="cross: success at the course end (default); survive: success if nothing fails "
                        "before --duration (standing, pushes)")
    p.add_argument("--push", action="append", default=[], metavar="SPEC",
                   help='push the torso: "t=2,force=fx:fy:fz,duration=0.1[,torque=tx:ty:tz]" (world frame; repeatable)')
    p.add_argument("--carry-box", dest="carry_box", type=float, default=None, metavar="KG",
                   help="carry a box of this mass between the hands")
    p.add_argument("--video", default=None, metavar="PATH",
                   help="record an offscreen video (EGL) of the run: .gif, or .mp4 when ffmpeg is on PATH")
    p.add_argument("--lcm-url", dest="lcm_url", default=None, help="LCM URL (default $LCM_DEFAULT_URL or the bgloco default)")
    p.add_argument("--config", default=None, help="HarnessConfig TOML/JSON file (flags override it)")
    p.add_argument("--perception-frame", dest="perception_frame", choices=("world", "odometry"), default=None,
                   help="frame of the emulated height-map scans: world (the course's: perfect localisation) or "
                        "odometry (placed with the daemon's BG_ESTIMATE, as a mapping node on the robot does; "
                        "default: the config's devices.heightmap.frame)")
    p.add_argument("--via-can", dest="via_can", action="store_true",
                   help="drive the joints with emulated MIT-mode CAN motors commanded by `bgloco can-bridge "
                        "--interface udp_multicast --enable` (same --udp-group/--udp-port); the bridge publishes "
                        "BG_JOINT_STATE, not the harness. In lockstep the bridge needs --lockstep too")
    p.add_argument("--udp-group", dest="udp_group", default=None,
                   help="--via-can: udp_multicast group of the CAN buses (default 239.74.163.2)")
    p.add_argument("--udp-port", dest="udp_port", type=int, default=None,
                   help="--via-can: UDP port of the first CAN bus; bus i uses PORT + i (default 43113)")
    p.add_argument("--motor-map", dest="motor_map", default=None,
                   help="--via-can: motor map file (default robots/<robot>/motors.toml)")
    p.add_argument("--no-stop-on-verdict", action="store_true", help="keep running after success/failure until --duration")
    p.add_argument("--print-config", action="store_true", help="print the effective config as JSON and exit")
    p.add_argument("--quiet", action="store_true", help="do not print the summary on stdout")
    p.set_defaults(func=_main)
