"""`bgloco log`: tools for lcm-logger files.

    bgloco log summary run.lcmlog [--json out.json]
    bgloco log plot run.lcmlog [--out DIR] [--prefix log_]
    bgloco log export run.lcmlog [--out DIR]
    bgloco log estimator run.lcmlog [--config EST.toml ...] [--json OUT]
    bgloco log flights run.lcmlog [more.lcmlog ...] [--json OUT]

`summary`: channels, message counts, rates, gaps (largest inter-message gap per channel,
count of gaps > 3x the median period) and duration.
`plot`: PNGs (matplotlib, Agg): CoM and orientation against the MPC plan, reaction forces,
footsteps over the terrain profile, tick-time histogram; what the log lacks is named in
each figure (bgloco.tools.log_tools.plot_log). Default DIR: next to the log, <log>_plots/.
`export`: one CSV per channel (flattened fields, array elements with index suffixes:
q_0, q_1, f_W_3_2), the run config event as JSON. Default DIR: <log>_csv/.
`estimator`: the state estimator re-run on the log's joint states, IMU and contact flags with
other EstimatorConfig settings, against the truth and the logged estimate
(bgloco.tools.log_estimator).
`flights`: each flight phase of simulated runs (leaps, jumps) from the truth: the CoM relative
to the take-off and landing feet, velocities, support time and step length, with each run's
verdict (bgloco.tools.log_flights).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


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


def _default_dir(log: str, suffix: str) -> Path:
    p = Path(log)
    return p.with_name(p.stem + suffix)


def plot_main(args) -> int:
    from bgloco.tools import log_tools

    out = Path(args.out) if args.out else _default_dir(args.log, "_plots")
    try:
        paths = log_tools.plot_log(args.log, out, prefix=args.prefix)
    except (FileNotFoundError, OSError) as exc:
        print(f"bgloco log plot: {exc}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


def export_main(args) -> int:
    from bgloco.tools import log_tools

    out = Path(args.out) if args.out else _default_dir(args.log, "_csv")
    try:
        written = log_tools.export_csv(args.log, out)
    except (FileNotFoundError, OSError) as exc:
        print(f"bgloco log export: {exc}", file=sys.stderr)
        return 2
    data_channels = set(log_tools.read_log(args.log).events)
    for ch, p in written.items():
        print(f"{ch:<20} {p}")
    skipped = sorted(data_channels - set(written))
    if skipped:
        print(f"skipped (not bgloco types): {', '.join(skipped)}", file=sys.stderr)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="log_command", metavar="COMMAND", required=True)
    ps = sub.add_parser("summary", help="channels, counts, rates, gaps and duration of a log")
    ps.add_argument("log", metavar="LOG", help="lcm-logger file")
    ps.add_argument("--json", metavar="OUT", help="also write the summary as JSON here")
    ps.set_defaults(func=summary_main)
    pp = sub.add_parser("plot", help="PNG figures: CoM/orientation vs plan, forces, footsteps, tick time")
    pp.add_argument("log", metavar="LOG", help="lcm-logger file")
    pp.add_argument("--out", metavar="DIR", help="folder for the PNGs (default <log>_plots/)")
    pp.add_argument("--prefix", default="log_", help="file name prefix (default log_)")
    pp.set_defaults(func=plot_main)
    pe = sub.add_parser("export", help="one CSV per channel (flattened fields)")
    pe.add_argument("log", metavar="LOG", help="lcm-logger file")
    pe.add_argument("--out", metavar="DIR", help="folder for the CSVs (default <log>_csv/)")
    pe.set_defaults(func=export_main)
    from bgloco.tools import log_estimator

    pr = sub.add_parser("estimator", help="replay the state estimator on a log with other settings (open loop)",
                        description=log_estimator.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    log_estimator.add_arguments(pr)
    from bgloco.tools import log_flights

    pf = sub.add_parser("flights", help="flight phases of sim runs: the body at take-off and touch-down",
                        description=log_flights.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    log_flights.add_arguments(pf)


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
