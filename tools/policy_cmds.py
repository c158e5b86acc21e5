"""`bgloco train`, `bgloco export`, `bgloco eval2d`, `bgloco eval-adapt`: the BG-policy's training tools.

Thin front ends over bgloco.policies (train.py, export.py, evaluate.py). Training
and export need the training extra (`make train-deps`: torch CPU,
stable-baselines3, gymnasium); eval2d and eval-adapt need only onnxruntime.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from bgloco.tools.benchmarks import write_json


def _need_training_extra() -> str | None:
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:
        return (f"the training extra is not installed ({exc.name} missing): run `make train-deps` "
                "(torch 2.13.0 CPU, stable-baselines3, gymnasium, tensorboard, onnx)")
    return None


def _train(args) -> int:
    if args.steps <= 0:
        print(f"bgloco train: --steps {args.steps} must be > 0", file=sys.stderr)
        return 2
    from bgloco.policies.action import V_RANGE

    lo, hi = V_RANGE
    if not lo < args.v_nominal <= hi:
        print(f"bgloco train: --v-nominal {args.v_nominal} m/s is outside the action's v_des range "
              f"({lo}, {hi}] m/s: give a speed the policy can command", file=sys.stderr)
        return 2
    from bgloco.policies.srbd import training_srbd

    z_lo = training_srbd().kin_z_lo
    for flag, value, ok, rule in (
            ("--kin-x-half", args.kin_x_half, lambda v: 0.0 < v <= 1.0, "in (0, 1] m"),
            ("--kin-z-top", args.kin_z_top, lambda v: z_lo < v <= 1.5,
             f"above the box's bottom ({z_lo:.3f} m, the robot's [kinematic_box] -z_max) and <= 1.5 m"),
            ("--kin-reach", args.kin_reach, lambda v: 0.0 < v <= 2.0, "in (0, 2] m (the hip-to-ankle distance)")):
        if value is not None and not ok(value):
            print(f"bgloco train: {flag} {value} must be {rule}", file=sys.stderr)
            return 2
    problem = _need_training_extra()
    if problem:
        print(f"bgloco train: {problem}", file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from bgloco.policies.train import run_from_args

    print(run_from_args(args))
    return 0


def _export(args) -> int:
    problem = _need_training_extra()
    if problem:
        print(f"bgloco export: {problem}", file=sys.stderr)
        return 2
    if not Path(args.model).exists():
        print(f"bgloco export: model {args.model!r} not found (an SB3 .zip from `bgloco train`, "
              "e.g. runs/sac_seed0/best_model.zip)", file=sys.stderr)
        return 2
    from bgloco.policies.export import export

    print(json.dumps(export(args.model, args.out, args.algo), indent=2))
    return 0


def _policy_file(command: str, model: str | None) -> Path | None:
    """The ONNX policy a command evaluates (--model, else the shipped one); None, with the error
    printed, when there is no such file."""
    from bgloco.policies.evaluate import SHIPPED_MODEL

    path = Path(model or SHIPPED_MODEL)
    if not path.exists():
        print(f"bgloco {command}: no policy at {path} (train one: `bgloco train`, then `bgloco export`)",
              file=sys.stderr)
        return None
    return path


def _eval2d(args) -> int:
    from bgloco.policies.evaluate import eval2d, world_of
    from bgloco.policies.runtime import OnnxPolicy

    model = _policy_file("eval2d", args.model)
    if model is None:
        return 2
    if args.episodes <= 0:
        print(f"bgloco eval2d: --episodes {args.episodes} must be > 0", file=sys.stderr)
        return 2
    world = world_of(model)
    result = eval2d(args.episodes, args.seed, OnnxPolicy(str(model)).act, config=world, purpose=args.courses)
    result = write_json(args.json_out, {"model": str(model), "episodes": args.episodes, "seed": args.seed,
                                        "kinematic_box": {"kin_x_half": world.kin_x_half,
                                                          "kin_z_top": world.kin_z_top,
                                                          "kin_reach": world.kin_reach},
                                        **result})
    print(json.dumps(result, indent=2))
    return 0


def _eval_adapt(args) -> int:
    from bgloco.policies import adaptability
    from bgloco.policies.runtime import OnnxPolicy

    model = _policy_file("eval-adapt", args.model)
    if model is None:
        return 2
    bad = [d for d in args.distances if not d > 0.0]
    if bad or len(args.distances) < 1:
        print(f"bgloco eval-adapt: --distances {args.distances}: give one or more distances > 0 m from the "
              "start to the gap's near edge (e.g. --distances 1.2 1.5)", file=sys.stderr)
        return 2
    if not args.gap > 0.0:
        print(f"bgloco eval-adapt: --gap {args.gap}: the gap's width must be > 0 m (e.g. --gap 0.3)", file=sys.stderr)
        return 2
    policy = OnnxPolicy(str(model)).act
    runs = [adaptability.run(policy, d, args.gap) for d in args.distances]
    for r in runs:
        print(adaptability.summary(r))
    png = adaptability.plot(runs, args.plot)
    print(f"figure: {png}")
    write_json(args.json_out, {"benchmark": "eval-adapt", "model": str(model), "world": "2d",
                               "start_seed": adaptability.START_SEED, "gap": args.gap, "runs": runs,
                               "plot": str(png)})
    return 0


def register(sub) -> None:
    from bgloco.policies.train import add_arguments

    p = sub.add_parser("train", help="train the BG-policy in the 2D world (SAC or PPO)",
                       description="Train the BG-policy (stable-baselines3) in the 2D single-rigid-body "
                                   "world; resumes from the newest checkpoint in --out.")
    add_arguments(p)
    p.set_defaults(func=_train)

    p = sub.add_parser("export", help="export a trained policy to ONNX + metadata JSON",
                       description="ONNX (deterministic actor) + metadata JSON; checks onnxruntime "
                                   "against torch.")
    p.add_argument("model", help="SB3 model .zip")
    p.add_argument("--algo", choices=("sac", "ppo"), default="sac")
    p.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "policies" / "bg_policy.onnx"))
    p.set_defaults(func=_export)

    p = sub.add_parser("eval2d", help="success rate of a policy on random 2D courses",
                       description="Success rate of an ONNX BG-policy on random 2D courses: the seed "
                                   "paper's validation courses (3 obstacles) by default, or its "
                                   "10-obstacle training courses.")
    p.add_argument("--courses", choices=("validation", "training"), default="validation",
                   help="course kind (default validation: 3 obstacles; training: 10)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--model", default=None, help="ONNX policy (default policies/bg_policy.onnx)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=_eval2d)

    p = sub.add_parser("eval-adapt", help="the seed paper's adaptability figure, in the 2D world",
                       description="The same start state, a gap at each of --distances from the start: "
                                   "the policy's actions (gait, footholds, v_des), the TO's CoM path and "
                                   "speeds per step, printed, plotted (--plot) and written (--json). The "
                                   "2D world only: it has no --robot (its single rigid body is the "
                                   "training one).")
    p.add_argument("--distances", type=float, nargs="+", default=[1.2, 1.5], metavar="M",
                   help="start-to-gap distances, m (default 1.2 1.5)")
    p.add_argument("--gap", type=float, default=0.3, help="gap width, m (default 0.3)")
    p.add_argument("--model", default=None, help="ONNX policy (default policies/bg_policy.onnx)")
    p.add_argument("--plot", default="out/adaptability.png", help="figure path (default out/adaptability.png)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the figures here")
    p.set_defaults(func=_eval_adapt)
