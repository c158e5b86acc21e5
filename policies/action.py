"""The BG-policy action: a Box(−1, 1, (4,)) vector decoded to a `BgAction`.

    index  meaning                        decoding (a ∈ [−1, 1], clipped)
    0      desired forward velocity       v_des = V_MID + V_HALF a0            ∈ [0, 1.5] m/s
    1      next left foothold x           step_x_left = L_MID + L_HALF a1      ∈ [−0.1, 0.7] m
    2      next right foothold x          step_x_right = R_MID + R_HALF a2     ∈ [0.0, 1.0] m
    3      gait (continuous code)         a3 < −1/3 → WALK, −1/3 ≤ a3 < 1/3 → LEAP, a3 ≥ 1/3 → JUMP

Footholds are foot-centre x in the stance (right) foot frame along the
heading, the frame of `BgAction` (bgloco.daemon.gait).
"""

from __future__ import annotations

import numpy as np

from bgloco.daemon.gait import BgAction, Gait

ACT_DIM = 4
V_RANGE = (0.0, 1.5)
"""m/s, v_des range."""
LEFT_RANGE = (-0.1, 0.7)
"""m, step_x_left range (stance frame)."""
RIGHT_RANGE = (0.0, 1.0)
"""m, step_x_right range (stance frame)."""
GAIT_THRESHOLDS = (-1.0 / 3.0, 1.0 / 3.0)
"""a3 below the first → WALK, below the second → LEAP, else JUMP."""


def _affine(a: float, rng: tuple[float, float]) -> float:
    lo, hi = rng
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * a


def decode_action(action: np.ndarray) -> BgAction:
    """(4,) policy output in [−1, 1] (clipped) → BgAction (table in the module docstring)."""
    a = np.clip(np.asarray(action, dtype=float).ravel(), -1.0, 1.0)
    if a.shape != (ACT_DIM,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action must be 4 finite numbers, got {action!r}")
    if a[3] < GAIT_THRESHOLDS[0]:
        gait = Gait.WALK
    elif a[3] < GAIT_THRESHOLDS[1]:
        gait = Gait.LEAP
    else:
        gait = Gait.JUMP
    return BgAction(_affine(a[0], V_RANGE), _affine(a[1], LEFT_RANGE),
                    _affine(a[2], RIGHT_RANGE), gait)


def encode_action(act: BgAction) -> np.ndarray:
    """Inverse of decode_action (gait → the centre of its band): (4,) in [−1, 1]."""
    def inv(v, rng):
        lo, hi = rng
        return (2.0 * v - (lo + hi)) / (hi - lo)
    return np.array([inv(act.v_des, V_RANGE), inv(act.step_x_left, LEFT_RANGE),
                     inv(act.step_x_right, RIGHT_RANGE), (-2.0 / 3.0, 0.0, 2.0 / 3.0)[int(act.gait)]])


def action_metadata() -> dict:
    """Action scaling and gait coding for the export metadata."""
    return {
        "dim": ACT_DIM,
        "box": [-1.0, 1.0],
        "fields": [
            {"name": "v_des", "unit": "m/s", "range": list(V_RANGE)},
            {"name": "step_x_left", "unit": "m", "range": list(LEFT_RANGE), "frame": "stance (right) foot"},
            {"name": "step_x_right", "unit": "m", "range": list(RIGHT_RANGE), "frame": "stance (right) foot"},
            {"name": "gait", "coding": "a3 < t0 -> WALK(0); t0 <= a3 < t1 -> LEAP(1); a3 >= t1 -> JUMP(2)",
             "thresholds": list(GAIT_THRESHOLDS)},
        ],
        "decode": "value = mid + half * clip(a, -1, 1), mid/half from range",
    }
