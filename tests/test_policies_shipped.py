"""The shipped BG-policy (policies/bg_policy.onnx + .json): its contract and its bar."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bgloco.policies.evaluate import SHIPPED_MODEL, eval2d
from bgloco.policies.observation import OBS_DIM
from bgloco.policies.runtime import OnnxPolicy

META = SHIPPED_MODEL.with_suffix(".json")


def test_shipped_policy_files_and_layout():
    assert SHIPPED_MODEL.is_file() and META.is_file()
    meta = json.loads(META.read_text())
    assert len(meta["observation"]["layout"]) == OBS_DIM and meta["action"]["dim"] == 4
    pol = OnnxPolicy(str(SHIPPED_MODEL))
    a = pol.act(np.zeros(OBS_DIM, dtype=np.float32))
    assert a.shape == (4,) and np.all(np.abs(a) <= 1.0)


def test_shipped_policy_crosses_90_percent_of_the_validation_courses():
    # the bar, `bgloco eval2d --episodes 100 --seed 12345` (deterministic: seeded
    # courses and observation noise, a deterministic policy)
    r = eval2d(100, 12345)
    assert r["success_rate"] >= 0.90, r


@pytest.mark.parametrize("seed", [0])
def test_shipped_policy_is_deterministic(seed):
    assert eval2d(5, seed)["mean_return"] == eval2d(5, seed)["mean_return"]
