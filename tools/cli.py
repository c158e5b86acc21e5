"""`bgloco`: one command, thin sub-commands (STYLE.md point 12).

Each sub-command lives in a module with `register(subparsers)`, which adds its
parser and sets `func` to a callable(args) -> exit code. Only modules listed
in COMMAND_MODULES are registered: a sub-command is listed once it works.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = [
    "bgloco.tools.spy",
    "bgloco.tools.robots_cmd",
    "bgloco.tools.harness_cmd",
    "bgloco.tools.daemon_cmd",
    "bgloco.tools.sim_cmd",
    "bgloco.tools.log_cmd",
    "bgloco.tools.bench_cmd",
    "bgloco.tools.can_bridge_cmd",
    "bgloco.tools.policy_cmds",
    "bgloco.tools.eval_cmd",
    "bgloco.tools.eval_compare",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bgloco",
        description="bgloco: humanoid locomotion across discrete terrain "
        "(BG-policy + convex MPC + WBIC over LCM).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our stdout went away (`bgloco ... | head`): stop quietly, as a
        # Unix tool does; stdout is pointed at /dev/null so the interpreter's final
        # flush does not raise again
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
