"""`bgloco bench to`: fast TO (condensed SQP on proxsuite) vs the casadi + Ipopt reference.

Per gait, on the same sampled problems: median solve time of each, their ratio,
and the rollout-cost ratio (each solver's forces rolled out in the true bilinear
dynamics). Implementation: bgloco.policies.to2d.bench_to.
"""

from __future__ import annotations

import json
import sys

from bgloco.tools.benchmarks import write_json


def run(args) -> int:
    if args.problems < 10:
        print(f"bgloco bench to: --problems {args.problems} is too few (use >= 10)", file=sys.stderr)
        return 2
    from bgloco.policies.to2d import bench_to

    result = write_json(args.json_out, bench_to(args.problems, args.seed, None, args.qps))
    print(json.dumps(result, indent=2))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("to", help="fast TO vs Ipopt: solve time and rollout cost per gait")
    p.add_argument("--problems", type=int, default=1000, help="sampled problems per gait (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--qps", type=int, default=3, help="QPs per fast solve (>= 2)")
    p.add_argument("--robot", default="tello", choices=("tello",),
                   help="training robot (the 2D world is Tello's)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=run)
