"""Run an exported BG-policy with onnxruntime (no torch): what the daemon loads.

    pol = OnnxPolicy("policies/bg_policy.onnx")
    a = pol.act(obs)          # (4,) float32 in [−1, 1]
    bg = pol.action(obs)      # BgAction (bgloco.policies.action.decode_action)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from bgloco.daemon.gait import BgAction
from bgloco.policies.action import decode_action
from bgloco.policies.observation import OBS_DIM


def read_metadata(path: str | Path) -> dict:
    """The metadata `bgloco export` writes beside a policy file (`<name>.json` next to `<name>.onnx`);
    {} when there is none. A file that is there but unreadable raises (OSError, ValueError)."""
    meta = Path(path).with_suffix(".json")
    return json.loads(meta.read_text()) if meta.exists() else {}


class OnnxPolicy:
    """Deterministic actor from an ONNX file (input "obs" (B, 26) float32 → "action" (B, 4))."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        self.metadata = read_metadata(self.path)
        self._in = self.session.get_inputs()[0].name

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(26,) or (B, 26) observation → (4,) or (B, 4) action in [−1, 1]."""
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if x.shape[-1] != OBS_DIM:
            raise ValueError(f"observation must have {OBS_DIM} entries, got shape {x.shape}")
        y = self.session.run(None, {self._in: x.reshape(-1, OBS_DIM)})[0]
        return y[0] if single else y

    def action(self, obs: np.ndarray) -> BgAction:
        return decode_action(self.act(obs))
