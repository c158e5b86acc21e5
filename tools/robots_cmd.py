"""`bgloco robots list | show NAME | render NAME --out PNG`: thin front end over bgloco.robots."""

from __future__ import annotations

import argparse
import os
import sys


def _robot(name: str):
    from bgloco import robots

    try:
        return robots.load(name)
    except robots.RobotModelError as exc:
        print(f"bgloco robots: {exc}", file=sys.stderr)
        return None


def _list(args: argparse.Namespace) -> int:
    from bgloco import robots

    for name in robots.names():
        r = robots.load(name)
        print(f"{name:<14} {r.config.description}  ({r.srbd.mass:.2f} kg, {r.n_joints} joints)")
    return 0


def _show(args: argparse.Namespace) -> int:
    r = _robot(args.name)
    if r is None:
        return 2
    print(r.summary())
    return 0


def _render(args: argparse.Namespace) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    r = _robot(args.name)
    if r is None:
        return 2
    from bgloco.robots.render import render_standing

    try:
        out = render_standing(r, args.out, width=args.width, height=args.height)
    except RuntimeError as exc:
        print(f"bgloco robots render: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0


def register(subparsers) -> None:
    """Add the `robots` sub-command to `subparsers` (argparse sub-parsers action)."""
    p = subparsers.add_parser("robots", help="list, show and render the robot models",
                              description="The robots in robots/: MJCF + typed config.")
    sub = p.add_subparsers(dest="robots_cmd", metavar="{list,show,render}")
    sub.required = True
    pl = sub.add_parser("list", help="list the robots")
    pl.set_defaults(func=_list)
    ps = sub.add_parser("show", help="mass, height, DoF, limits and SRBD inertia of a robot")
    ps.add_argument("name", help="robot name (see `bgloco robots list`)")
    ps.set_defaults(func=_show)
    pr = sub.add_parser("render", help="render the robot standing to a PNG (offscreen, MUJOCO_GL=egl)")
    pr.add_argument("name", help="robot name (see `bgloco robots list`)")
    pr.add_argument("--out", required=True, help="PNG file to write")
    pr.add_argument("--width", type=int, default=900, help="pixels (default 900)")
    pr.add_argument("--height", type=int, default=1200, help="pixels (default 1200)")
    pr.set_defaults(func=_render)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (`python -m bgloco.tools.robots_cmd ...`), same as `bgloco robots ...`."""
    parser = argparse.ArgumentParser(prog="bgloco")
    register(parser.add_subparsers(dest="cmd", required=True))
    args = parser.parse_args(argv)  # e.g. ["robots", "show", "tello"]
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
