"""ONNX export of the deterministic actor equals the torch policy within 1e-5."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")
pytest.importorskip("onnx")


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_export_matches_torch(tmp_path, algo):
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from bgloco.policies import export
    from bgloco.policies.env2d import Env2d
    from bgloco.policies.runtime import OnnxPolicy

    env = DummyVecEnv([Env2d])
    cls = SAC if algo == "sac" else PPO
    kw = {"buffer_size": 1000} if algo == "sac" else {"n_steps": 64}
    model = cls("MlpPolicy", env, policy_kwargs={"net_arch": [256, 256]}, seed=3, **kw)
    # move the weights off their initialisation so the check has something to see
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    model.save(tmp_path / "m")
    out = tmp_path / "bg_policy.onnx"
    check = export.export(tmp_path / "m.zip", out, algo, n_check=500)
    assert check["max_abs_err_module"] <= 1e-5 and check["max_abs_err_predict"] <= 1e-5
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["algo"] == algo and len(meta["observation"]["layout"]) == 26
    assert "training" not in meta              # no run config beside this model
    assert meta["action"]["dim"] == 4 and meta["srbd"]["mass"] > 0
    # independent check against SB3's predict on fresh observations
    pol = OnnxPolicy(out)
    obs = np.random.default_rng(1).normal(size=(64, 26)).astype(np.float32)
    loaded = cls.load(tmp_path / "m.zip", device="cpu")
    np.testing.assert_allclose(pol.act(obs), loaded.predict(obs, deterministic=True)[0], atol=1e-5)
    assert np.all(np.abs(pol.act(obs)) <= 1.0)


def test_check_equal_detects_a_difference(tmp_path):
    """The equality check can fail: a perturbed ONNX file is caught."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from bgloco.policies import export
    from bgloco.policies.env2d import Env2d

    model = SAC("MlpPolicy", DummyVecEnv([Env2d]), buffer_size=1000, seed=0)
    mod = export.actor_module(model, "sac")
    out = tmp_path / "p.onnx"
    torch.onnx.export(mod, (torch.zeros(1, 26),), str(out), input_names=["obs"],
                      output_names=["action"], dynamic_axes={"obs": {0: "b"}, "action": {0: "b"}},
                      dynamo=False)
    with torch.no_grad():
        model.policy.actor.mu.bias.add_(1e-3)
    with pytest.raises(AssertionError):
        export.check_equal(model, export.actor_module(model, "sac"), out, "sac", n=50)


def test_export_records_the_training_run_beside_the_model(tmp_path):
    """A model `bgloco train` wrote has its config.json beside it: the metadata carries the run's
    algorithm, samples, seed and nominal speed (what speed the policy holds)."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from bgloco.policies import export
    from bgloco.policies.env2d import Env2d

    SAC("MlpPolicy", DummyVecEnv([Env2d]), buffer_size=1000, seed=0).save(tmp_path / "best_model")
    (tmp_path / "config.json").write_text(json.dumps(
        {"algo": "sac", "steps": 1000000, "seed": 4, "v_nominal": 0.5, "n_envs": 12,
         "env": {"vel_b": 16.0, "kin_x_half": 0.16, "kin_z_top": 0.625, "kin_reach": 0.46}}))
    out = tmp_path / "p.onnx"
    export.export(tmp_path / "best_model.zip", out, "sac", n_check=50)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["training"] == {"algo": "sac", "steps": 1000000, "seed": 4, "v_nominal": 0.5, "vel_b": 16.0,
                                "kin_x_half": 0.16, "kin_z_top": 0.625, "kin_reach": 0.46}
