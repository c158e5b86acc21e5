"""eval2d: success rate of a BG-policy on random 2D courses (no torch needed).

Episode i runs on `courses.generate(seed + i, purpose=purpose)`: by default
the seed paper's validation courses (3 obstacles: gaps, platforms, stairs);
`purpose="training"` gives the 10-obstacle training courses. The env's
observation noise is seeded by seed + i, the policy acting deterministically. Success: both feet past the last obstacle within
the episode's steps without a step into a gap or a failed TO.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from bgloco.policies.env2d import Env2d, Env2dConfig
from bgloco.sim_harness import courses

SHIPPED_MODEL = Path(__file__).resolve().parent / "bg_policy.onnx"
"""The shipped policy (ONNX); its metadata is bg_policy.json beside it."""


def world_of(model_path: str | Path) -> Env2dConfig:
    """The 2D world a policy was trained in, as far as success depends on it: its TO's kinematic
    box and reach from the metadata beside the .onnx (`training.kin_x_half` / `kin_z_top` /
    `kin_reach`, which `bgloco export` copies from the run; absent: the robot's box, no reach:
    Env2dConfig's defaults)."""
    from bgloco.policies.runtime import read_metadata

    training = read_metadata(model_path).get("training", {})
    return Env2dConfig(kin_x_half=training.get("kin_x_half"), kin_z_top=training.get("kin_z_top"),
                       kin_reach=training.get("kin_reach"))


def eval2d(episodes: int = 100, seed: int = 12345,
           policy: Callable[[np.ndarray], np.ndarray] | None = None,
           config: Env2dConfig | None = None, env: Env2d | None = None,
           purpose: str = "validation") -> dict:
    """Run `episodes` episodes; returns success_rate, mean return/length and failure causes.

    policy: obs (26,) float32 → action (4,) in [−1, 1]; default: the shipped ONNX model.
    """
    if policy is None:
        from bgloco.policies.runtime import OnnxPolicy

        policy = OnnxPolicy(SHIPPED_MODEL).act
    env = env or Env2d(config)
    succ, rets, lens, violate, to_fail, timeout = 0, [], [], 0, 0, 0
    gait_counts = np.zeros(3, dtype=int)
    for i in range(episodes):
        course = courses.generate(seed + i, purpose=purpose)
        obs, _ = env.reset(seed=seed + i, options={"course": course})
        ret, n = 0.0, 0
        while True:
            obs, r, term, trunc, info = env.step(policy(obs))
            ret += r
            n += 1
            gait_counts[info["gait"]] += 1
            if term or trunc:
                break
        succ += info["success"]
        violate += info["violate"]
        to_fail += info["to_failed"]
        timeout += bool(trunc and not info["success"])
        rets.append(ret)
        lens.append(n)
    return {"episodes": episodes, "seed": seed, "courses": purpose, "success_rate": succ / episodes,
            "mean_return": float(np.mean(rets)), "mean_length": float(np.mean(lens)),
            "fail_violate": violate, "fail_to": to_fail, "fail_timeout": timeout,
            "gait_counts": {"walk": int(gait_counts[0]), "leap": int(gait_counts[1]),
                            "jump": int(gait_counts[2])}}


def main(argv=None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(description="Success rate of a BG-policy on random 2D courses")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--model", default=str(SHIPPED_MODEL), help="ONNX policy file")
    a = ap.parse_args(argv)
    from bgloco.policies.runtime import OnnxPolicy

    print(json.dumps(eval2d(a.episodes, a.seed, OnnxPolicy(a.model).act), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
