"""The BG-policy action: a Box(−1, 1, (4,)) vector decoded to a `BgAction`.

    index  meaning                        decoding (a ∈ [−1, 1], clipped)
    0      desired forward velocity       v_des = V_MID + V_HALF a0                 ∈ [0, 1.5] m/s
    2      next right foothold x          step_x_right = STRIDE_TIME v_des + R_HALF a2
    1      next left foothold x           step_x_left = LEFT_SHARE step_x_right + L_HALF a1
    3      gait (continuous code)         a3 < −1/3 → LEAP, −1/3 ≤ a3 < 1/3 → WALK, a3 ≥ 1/3 → JUMP

Footholds are foot-centre x in the stance (right) foot frame along the
heading, the frame of `BgAction` (bgloco.daemon.gait).

The footholds are coded relative to the steady gait at v_des: in 0.6 s the
body moves STRIDE_TIME·v_des, so a steady walk puts the right foot that far
ahead and the left foot half-way. The paper's action is the same four numbers
(v_des, both step x, gait); coding them as offsets from the steady gait makes
the zero action a steady 0.75 m/s walk, so the untrained policy's exploration
starts where the TO is feasible (an absolute coding put most random actions
outside the kinematic box: 1-2 steps per episode) and the range still covers
a leap over the widest gap (right foot 0.6·1.5 + 0.4 = 1.3 m ahead). WALK is
the middle gait band for the same reason.
"""

from __future__ import annotations

import numpy as np

from bgloco.daemon.gait import GAIT_DURATION, BgAction, Gait

ACT_DIM = 4
V_RANGE = (0.0, 1.5)
"""m/s, v_des range."""
STRIDE_TIME = GAIT_DURATION
"""s: a steady gait moves the right foot STRIDE_TIME·v_des per action."""
R_HALF = 0.4
"""m, half-range of step_x_right about STRIDE_TIME·v_des."""
LEFT_SHARE = 0.5
"""The steady left foothold as a fraction of step_x_right."""
L_HALF = 0.4
"""m, half-range of step_x_left about LEFT_SHARE·step_x_right."""
GAIT_THRESHOLDS = (-1.0 / 3.0, 1.0 / 3.0)
"""a3 below the first → LEAP, below the second → WALK, else JUMP."""
GAIT_CODE = {Gait.LEAP: -2.0 / 3.0, Gait.WALK: 0.0, Gait.JUMP: 2.0 / 3.0}
"""The centre of each gait's band (encode_action)."""


def decode_action(action: np.ndarray) -> BgAction:
    """(4,) policy output in [−1, 1] (clipped) → BgAction (table in the module docstring)."""
    a = np.clip(np.asarray(action, dtype=float).ravel(), -1.0, 1.0)
    if a.shape != (ACT_DIM,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action must be 4 finite numbers, got {action!r}")
    if a[3] < GAIT_THRESHOLDS[0]:
        gait = Gait.LEAP
    elif a[3] < GAIT_THRESHOLDS[1]:
        gait = Gait.WALK
    else:
        gait = Gait.JUMP
    lo, hi = V_RANGE
    v = 0.5 * (lo + hi) + 0.5 * (hi - lo) * a[0]
    right = STRIDE_TIME * v + R_HALF * a[2]
    left = LEFT_SHARE * right + L_HALF * a[1]
    return BgAction(float(v), float(left), float(right), gait)


def encode_action(act: BgAction) -> np.ndarray:
    """Inverse of decode_action (gait → the centre of its band): (4,), in [−1, 1] when `act`
    is in the decodable range (outside it the values exceed 1 and decode clips them)."""
    lo, hi = V_RANGE
    a0 = (2.0 * act.v_des - (lo + hi)) / (hi - lo)
    a2 = (act.step_x_right - STRIDE_TIME * act.v_des) / R_HALF
    a1 = (act.step_x_left - LEFT_SHARE * act.step_x_right) / L_HALF
    return np.array([a0, a1, a2, GAIT_CODE[Gait(act.gait)]])


def action_metadata() -> dict:
    """Action scaling and gait coding for the export metadata."""
    return {
        "dim": ACT_DIM,
        "box": [-1.0, 1.0],
        "fields": [
            {"name": "v_des", "unit": "m/s", "range": list(V_RANGE),
             "decode": "v_des = mid + half * a0"},
            {"name": "step_x_left", "unit": "m", "frame": "stance (right) foot",
             "decode": f"step_x_left = {LEFT_SHARE} * step_x_right + {L_HALF} * a1"},
            {"name": "step_x_right", "unit": "m", "frame": "stance (right) foot",
             "decode": f"step_x_right = {STRIDE_TIME} * v_des + {R_HALF} * a2"},
            {"name": "gait", "coding": "a3 < t0 -> LEAP(1); t0 <= a3 < t1 -> WALK(0); a3 >= t1 -> JUMP(2)",
             "thresholds": list(GAIT_THRESHOLDS)},
        ],
        "decode": "a = clip(a, -1, 1); then each field's decode, in the order v_des, step_x_right, step_x_left",
    }
