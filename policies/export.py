"""Export a trained SB3 policy to ONNX (deterministic actor) + metadata JSON.

    python -m bgloco.policies.export runs/sac_seed0/best_model.zip --algo sac \
        --out policies/bg_policy.onnx

The ONNX graph maps "obs" (B, 26) float32 to "action" (B, 4) float32 in
[−1, 1]: SAC's mean action squashed by tanh (what `predict(deterministic=True)`
returns), PPO's mean action clipped to the box (what SB3's predict does).
The JSON beside it holds the observation layout and scaling, the action
scaling and gait coding, the training robot, its SRBD parameters and the git
commit. `export` checks that onnxruntime reproduces the torch policy within
1e-5 on random observations and raises otherwise.

torch is imported here and in train.py only.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bgloco.policies.action import action_metadata
from bgloco.policies.observation import (HEIGHT_CLIP, HEIGHT_OFFSETS, LAYOUT, OBS_DIM,
                                         build_observation)
from bgloco.policies.srbd import training_srbd

TOLERANCE = 1e-5


def actor_module(model, algo: str):
    """A torch Module obs → deterministic action in [−1, 1] for an SB3 SAC or PPO model."""
    import torch

    class SacActor(torch.nn.Module):
        def __init__(self, actor):
            super().__init__()
            self.features = actor.features_extractor
            self.latent = actor.latent_pi
            self.mu = actor.mu

        def forward(self, obs):
            return torch.tanh(self.mu(self.latent(self.features(obs))))

    class PpoActor(torch.nn.Module):
        def __init__(self, policy):
            super().__init__()
            self.policy = policy

        def forward(self, obs):
            p = self.policy
            feats = p.extract_features(obs, p.pi_features_extractor)
            return torch.clamp(p.action_net(p.mlp_extractor.forward_actor(feats)), -1.0, 1.0)

    mod = SacActor(model.policy.actor) if algo == "sac" else PpoActor(model.policy)
    return mod.eval()


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=10).stdout.strip() or "none"
    except Exception:
        return "unknown"


def metadata(algo: str, extra: dict | None = None) -> dict:
    srbd = training_srbd()
    return {
        "format": "bgloco-bg-policy-1",
        "algo": algo,
        "onnx": {"input": "obs", "output": "action", "obs_dim": OBS_DIM, "act_dim": 4},
        "observation": {
            "builder": "bgloco.policies.observation.build_observation",
            "layout": [{"index": i, "name": n, "unit": u, "scale": s} for i, (n, u, s) in enumerate(LAYOUT)],
            "height_offsets_m": HEIGHT_OFFSETS.tolist(),
            "height_clip_m": HEIGHT_CLIP,
            "frame": "sagittal; positions relative to the stance (right) foot; pitch about +y, nose down positive",
        },
        "action": action_metadata(),
        "training_robot": "tello",
        "srbd": asdict(srbd),
        "git_commit": _git_commit(),
        **(extra or {}),
    }


def export(model_path: str | Path, out_path: str | Path, algo: str = "sac",
           extra_meta: dict | None = None, n_check: int = 2000) -> dict:
    """Write out_path (.onnx) and its .json; returns the equality check's figures."""
    import torch
    from stable_baselines3 import PPO, SAC

    model = {"sac": SAC, "ppo": PPO}[algo].load(str(model_path), device="cpu")
    mod = actor_module(model, algo)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, OBS_DIM)
    torch.onnx.export(mod, (dummy,), str(out), input_names=["obs"], output_names=["action"],
                      dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}}, opset_version=17,
                      dynamo=False)
    check = check_equal(model, mod, out, algo, n_check)
    extra = {"source_model": str(model_path), "export_check": check}
    run_config = Path(model_path).parent / "config.json"   # what `train` wrote beside its models
    if run_config.exists():
        run = json.loads(run_config.read_text())
        training = {k: run[k] for k in ("algo", "steps", "seed", "v_nominal") if k in run}
        for key in ("vel_b", "kin_x_half", "kin_z_top", "kin_reach"):
            if run.get("env", {}).get(key) is not None:
                training[key] = run["env"][key]
        extra["training"] = training
    meta = metadata(algo, {**extra, **(extra_meta or {})})
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    return check


def check_equal(model, mod, onnx_path: Path, algo: str, n: int = 2000, seed: int = 0) -> dict:
    """max |onnxruntime − torch| over observations like the env's (and SB3's predict)."""
    import torch

    from bgloco.policies.runtime import OnnxPolicy

    rng = np.random.default_rng(seed)
    obs = np.empty((n, OBS_DIM), dtype=np.float32)
    for i in range(n):
        steps = rng.uniform(-1, 1, 4)
        obs[i] = build_observation(rng.normal([0.0, 0.6], [0.1, 0.05]), rng.normal([0.8, 0.0], 0.3),
                                   rng.normal(0, 0.1), rng.normal(0, 0.5), np.zeros(2),
                                   lambda xs: np.where(xs > 0.5 + 0.3 * steps[0], 0.1 * steps[1], 0.0))
    with torch.no_grad():
        ref = mod(torch.as_tensor(obs)).numpy()
    got = OnnxPolicy(onnx_path).act(obs)
    pred = model.predict(obs, deterministic=True)[0]
    err = float(np.max(np.abs(got - ref)))
    err_pred = float(np.max(np.abs(got - pred)))
    if err > TOLERANCE or err_pred > TOLERANCE:
        raise AssertionError(f"ONNX differs from torch: {err:.3g} (module), {err_pred:.3g} (predict)")
    return {"n": n, "max_abs_err_module": err, "max_abs_err_predict": err_pred, "tolerance": TOLERANCE}


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="Export an SB3 BG-policy to ONNX + metadata")
    ap.add_argument("model")
    ap.add_argument("--algo", choices=("sac", "ppo"), default="sac")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "bg_policy.onnx"))
    a = ap.parse_args(argv)
    print(json.dumps(export(a.model, a.out, a.algo), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
