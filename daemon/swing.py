"""Swing-foot trajectories from Bezier curves (seed paper: "the desired position,
velocity, and acceleration of the swing foot are calculated by using a Bezier curve").

Phase s = (t - t_liftoff) / T in [0, 1], T = t_touchdown - t_liftoff.

Horizontal (x, y): quintic Bezier with control points [P0, P0, P0, P1, P1, P1]
    (= P0 + (P1 - P0)(10 s^3 - 15 s^4 + 6 s^5)): zero velocity and acceleration at
    liftoff and touchdown, so the foot rises before it travels.
Vertical z: two cubic Beziers, [z0, z0, za, za] on s in [0, 1/2] and
    [za, za, z1, z1] on [1/2, 1]: each is monotone, so the apex is exactly za at
    s = 1/2, velocity is zero at liftoff, apex and touchdown, and continuous.
The apex za = max(z0, z1, highest terrain under the swing) + clearance.
Endpoints and end velocities are exact by construction (Bezier end properties).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from bgloco.daemon.schedule import SwingPhase

_BINOM = {n: np.array([math.comb(n, i) for i in range(n + 1)], dtype=float) for n in range(1, 8)}


def bezier(ctrl: np.ndarray, s: float) -> np.ndarray:
    """Bezier curve with control points ctrl (n+1, d) at s in [0, 1]; (d,)."""
    ctrl = np.asarray(ctrl, dtype=float)
    n = ctrl.shape[0] - 1
    i = np.arange(n + 1)
    basis = _BINOM[n] * s ** i * (1.0 - s) ** (n - i)
    return basis @ ctrl


def bezier_derivative(ctrl: np.ndarray) -> np.ndarray:
    """Control points (n, d) of d/ds of a Bezier curve with control points (n+1, d)."""
    ctrl = np.asarray(ctrl, dtype=float)
    n = ctrl.shape[0] - 1
    return n * (ctrl[1:] - ctrl[:-1])


@dataclass(frozen=True)
class SwingSample:
    """Swing-foot reference at one time: p_W (3,) m, v_W (3,) m/s, a_W (3,) m/s^2, world."""

    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray


@dataclass(frozen=True)
class SwingTrajectory:
    """Foot reference point from p_start_W to p_target_W (world, m) over [t_liftoff, t_touchdown] (s).

    z_apex: apex height, world z, m.
    xy_end: the horizontal (x, y) part runs over the first `xy_end` of the swing (0 < xy_end <= 1)
        and holds the target after it: a foot that lands early (a leap's landing) is already over its
        foothold. 1: over the whole swing.
    """

    p_start_W: np.ndarray
    p_target_W: np.ndarray
    t_liftoff: float
    t_touchdown: float
    z_apex: float
    xy_end: float = 1.0

    def __post_init__(self):
        if not self.t_touchdown > self.t_liftoff:
            raise ValueError(f"touchdown {self.t_touchdown} not after liftoff {self.t_liftoff}")
        if not 0.0 < self.xy_end <= 1.0:
            raise ValueError(f"xy_end {self.xy_end} not in (0, 1]")
        for name in ("p_start_W", "p_target_W"):
            a = np.array(getattr(self, name), dtype=float).reshape(3)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        p0, p1 = self.p_start_W, self.p_target_W
        xy = np.array([p0[:2]] * 3 + [p1[:2]] * 3)
        z_up = np.array([[p0[2]], [p0[2]], [self.z_apex], [self.z_apex]])
        z_dn = np.array([[self.z_apex], [self.z_apex], [p1[2]], [p1[2]]])
        object.__setattr__(self, "_xy", (xy, bezier_derivative(xy), bezier_derivative(bezier_derivative(xy))))
        object.__setattr__(self, "_z_up", (z_up, bezier_derivative(z_up), bezier_derivative(bezier_derivative(z_up))))
        object.__setattr__(self, "_z_dn", (z_dn, bezier_derivative(z_dn), bezier_derivative(bezier_derivative(z_dn))))

    @property
    def duration(self) -> float:
        return self.t_touchdown - self.t_liftoff

    def evaluate(self, t: float) -> SwingSample:
        """Position, velocity, acceleration at absolute time t, s (held at the ends outside)."""
        T = self.duration
        s = (t - self.t_liftoff) / T
        if s <= 0.0 or s >= 1.0:
            p = self.p_start_W if s <= 0.0 else self.p_target_W
            return SwingSample(p.copy(), np.zeros(3), np.zeros(3))
        c, dc, ddc = self._xy
        Th = T * self.xy_end                  # duration of the horizontal part
        sh = s / self.xy_end
        if sh < 1.0:
            p_xy, v_xy, a_xy = bezier(c, sh), bezier(dc, sh) / Th, bezier(ddc, sh) / Th ** 2
        else:
            p_xy, v_xy, a_xy = self.p_target_W[:2], np.zeros(2), np.zeros(2)
        # z: half-phase u in [0, 1] on each segment, du/ds = 2
        if s < 0.5:
            (c, dc, ddc), u = self._z_up, 2.0 * s
        else:
            (c, dc, ddc), u = self._z_dn, 2.0 * s - 1.0
        k = 2.0 / T
        z, vz, az = bezier(c, u)[0], bezier(dc, u)[0] * k, bezier(ddc, u)[0] * k * k
        return SwingSample(np.array([p_xy[0], p_xy[1], z]), np.array([v_xy[0], v_xy[1], vz]),
                           np.array([a_xy[0], a_xy[1], az]))


def highest_terrain(p_start_W: np.ndarray, p_target_W: np.ndarray, terrain: Callable[[float, float], float],
                    n_samples: int = 25) -> float:
    """Highest terrain z on the straight line between two points (world), m; non-finite samples
    skipped. A `terrain` with a `many(xs, ys)` method (the same heights at many points at once: the
    walk controller's height map) is read in one call (25 reads of the height map one by one took
    ~0.5 ms in the control tick of a foot's lift-off)."""
    many = getattr(terrain, "many", None)
    if many is not None:
        s = np.linspace(0.0, 1.0, n_samples)[:, None]
        xy = (1.0 - s) * np.asarray(p_start_W, float)[:2] + s * np.asarray(p_target_W, float)[:2]
        z = np.asarray(many(xy[:, 0], xy[:, 1]), float)
        z = z[np.isfinite(z)]
        return float(z.max()) if z.size else -math.inf
    best = -math.inf
    for s in np.linspace(0.0, 1.0, n_samples):
        x, y = (1.0 - s) * p_start_W[:2] + s * p_target_W[:2]
        z = float(terrain(x, y))
        if math.isfinite(z):
            best = max(best, z)
    return best


def plan_swing(p_start_W: np.ndarray, p_target_W: np.ndarray, t_liftoff: float, t_touchdown: float,
               clearance: float, terrain: Callable[[float, float], float] | None = None,
               terrain_max: float | None = None, xy_end: float = 1.0) -> SwingTrajectory:
    """Swing from p_start_W to p_target_W (world, m) with apex `clearance` (m) over the highest of
    the endpoints and the terrain under the swing (a callable (x, y) -> z, and/or a known maximum)."""
    p0 = np.asarray(p_start_W, dtype=float)
    p1 = np.asarray(p_target_W, dtype=float)
    top = max(p0[2], p1[2])
    if terrain is not None:
        top = max(top, highest_terrain(p0, p1, terrain))
    if terrain_max is not None and math.isfinite(terrain_max):
        top = max(top, terrain_max)
    return SwingTrajectory(p0, p1, float(t_liftoff), float(t_touchdown), top + clearance, float(xy_end))


def swing_for_phase(phase: SwingPhase, clearance: float, terrain: Callable[[float, float], float] | None = None
                    ) -> SwingTrajectory:
    """Swing trajectory of a ContactSchedule swing phase (foot reference points)."""
    return plan_swing(phase.start.p_W, phase.target.p_W, phase.t_liftoff, phase.t_touchdown, clearance, terrain)
