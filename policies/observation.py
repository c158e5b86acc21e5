"""The BG-policy observation: ONE function, called by the 2D world and the daemon.

Layout (26 float32), seed paper "Basal Ganglia Policy Training", obs = [pᵀ θ vᵀ ω h_tᵀ]ᵀ:

    index   quantity                                           unit    scaling
    0, 1    CoM position − stance-foot position (x, z)         m       1
    2       pitch θ about +y (positive = nose down)            rad     1
    3, 4    CoM velocity (x, z) (the stance foot is at rest)   m/s     1
    5       pitch rate ω about +y                              rad/s   1
    6..25   terrain height at x_stance + 0.05 (i + 1), i = 0..19   m   (h − z_stance) / 0.5,
            (0.05 .. 1.0 m ahead of the stance foot)                   clipped to [−1, 1]

All in the sagittal frame: x along the heading, z up, origin anywhere (only
differences enter). The stance foot is the right foot (the policy acts in
right stance); its position is its foothold (foot centre x, sole z).
A terrain sample that is not finite, or lies more than HEIGHT_CLIP below the
stance sole (a gap's bottom), reads −1.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

OBS_DIM = 26
N_HEIGHTS = 20
HEIGHT_SPACING = 0.05
"""m between terrain samples."""
HEIGHT_CLIP = 0.5
"""m: heights are (h − z_stance) / HEIGHT_CLIP, clipped to [−1, 1]."""
HEIGHT_OFFSETS = HEIGHT_SPACING * np.arange(1, N_HEIGHTS + 1)
"""(20,) x offsets of the terrain samples ahead of the stance foot, m."""
LAYOUT = (
    ("com_x_rel_stance", "m", 1.0),
    ("com_z_rel_stance", "m", 1.0),
    ("pitch", "rad", 1.0),
    ("com_vx", "m/s", 1.0),
    ("com_vz", "m/s", 1.0),
    ("pitch_rate", "rad/s", 1.0),
) + tuple((f"height_{i}", "m", 1.0 / HEIGHT_CLIP) for i in range(N_HEIGHTS))
"""(name, unit, scale) of each observation entry (export metadata)."""


def build_observation(p_com: np.ndarray, v_com: np.ndarray, pitch: float, pitch_rate: float,
                      p_stance: np.ndarray,
                      height_fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """The 26-vector the BG-policy reads (layout in the module docstring).

    p_com: (2,) CoM position (x, z), m, sagittal frame.
    v_com: (2,) CoM velocity (x, z), m/s, sagittal frame.
    pitch: rad about +y (nose down positive). pitch_rate: rad/s about +y.
    p_stance: (2,) stance (right) foot position (x, z), m, same frame.
    height_fn: maps an array of x (m, same frame) to terrain z (m); non-finite
        where there is no ground.
    Returns (26,) float32.
    """
    p_com = np.asarray(p_com, dtype=float)
    v_com = np.asarray(v_com, dtype=float)
    p_stance = np.asarray(p_stance, dtype=float)
    obs = np.empty(OBS_DIM, dtype=np.float32)
    obs[0:2] = p_com - p_stance
    obs[2] = pitch
    obs[3:5] = v_com
    obs[5] = pitch_rate
    h = np.asarray(height_fn(p_stance[0] + HEIGHT_OFFSETS), dtype=float)
    rel = (h - p_stance[1]) / HEIGHT_CLIP
    rel = np.where(np.isfinite(rel), rel, -1.0)
    obs[6:] = np.clip(rel, -1.0, 1.0)
    return obs
