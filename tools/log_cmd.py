"""`bgloco log`: tools for lcm-logger files.

    bgloco log summary run.lcmlog [--json out.json]

`summary`: channels, message counts, rates, gaps (largest inter-message gap per channel,
count of gaps > 3x the median period) and duration.
"""

from __future__ import annotations

import argparse
import sys


def summary_main(args) -> int:
    from bgloco.tools import log_tools

    try:
        s = log_tools.summarize_log(args.log)
    except (FileNotFoundError, OSError, IOError) as exc:
        print(f"bgloco log summary: {exc}", file=sys.stderr)
        return 2
    print(log_tools.format_summary(s))
    if args.json:
        log_tools.write_json(s, args.json)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="log_command", metavar="COMMAND", required=True)
    ps = sub.add_parser("summary", help="channels, counts, rates, gaps and duration of a log")
    ps.add_argument("log", metavar="LOG", help="lcm-logger file")
    ps.add_argument("--json", metavar="OUT", help="also write the summary as JSON here")
    ps.set_defaults(func=summary_main)


def register(subparsers) -> None:
    p = subparsers.add_parser("log", help="analyse LCM logs", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)


def _standalone(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bgloco log", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(_standalone())
