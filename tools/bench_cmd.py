"""`bgloco bench …`: benchmark commands, each writing JSON (`--json OUT`) with a machine line.

Benchmarks are commands, never timed unit tests: they report medians, p99 and
ratios against a baseline measured in the same run.
"""

from __future__ import annotations

import importlib

BENCH_MODULES = [
    "bgloco.tools.bench_sim",
    "bgloco.tools.bench_mpc",
    "bgloco.tools.bench_tick",
    "bgloco.tools.bench_walk_tick",
    "bgloco.tools.bench_to",
    "bgloco.tools.bench_all",
]


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (JSON output with --json OUT)",
                       description="Benchmarks; each writes its figures with --json OUT.")
    bench_sub = p.add_subparsers(dest="bench", metavar="BENCH")
    for name in BENCH_MODULES:
        importlib.import_module(name).register(bench_sub)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
