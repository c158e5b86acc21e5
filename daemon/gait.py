"""High-level action and the three gaits (walk, leap, jump).

The BG-policy (and any other *planner*) outputs one `BgAction`: desired forward
velocity, the x of the next left and right footsteps in the stance-foot frame,
and a gait. Each gait is a fixed 0.6 s contact sequence for the next two steps
(seed paper, "Three gait types ... all gaits have the same length with
different contact sequence"), given per foot and per toe/heel point on a grid
of `KNOT_DT` = 0.05 s knots (12 knots), the same grid the 2D trajectory
optimisation uses.

The policy acts when the right foot is in stance (the local frame's origin is
at the right foot). The sequences, knot k covering [k·dt, (k+1)·dt):

    walk  L: swing 0-0.3 s, stance 0.3-0.6 s   R: stance 0-0.3 s, swing 0.3-0.6 s
    leap  L: swing 0-0.4 s, stance 0.4-0.6 s   R: stance 0-0.2 s, swing 0.2-0.6 s
          (flight 0.2-0.4 s: the long step that clears a gap)
    jump  L: stance 0-0.2 s, swing 0.2-0.4 s, stance 0.4-0.6 s
          R: stance 0-0.2 s, swing 0.2-0.4 s, stance 0.4-0.6 s
          (both feet together: push off, flight, land: onto/off platforms)

Every sequence ends with the right foot in stance on its new foothold
`step_x_right` (walk and leap: it lands at 0.6 s; jump: both feet land at
0.4 s), so the next action again starts from a right stance. A foot
that has swung stands on its new foothold (`step_x_left` / `step_x_right`);
before its first swing it stands where it was. Toe and heel of a foot are in
contact together (flat line foot); the per-point table keeps room for
heel-toe gaits.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

KNOT_DT = 0.05
"""Knot spacing of gait sequences, s."""
GAIT_DURATION = 0.6
"""Length of every gait's contact sequence, s."""
NUM_KNOTS = 12
"""GAIT_DURATION / KNOT_DT."""

CONTACT_POINTS = ("left_toe", "left_heel", "right_toe", "right_heel")
"""Order of the contact-point columns in a contact table."""
FEET = ("left", "right")


class Gait(enum.IntEnum):
    """Gait coding shared by the policy's output, the MPC and the messages."""

    WALK = 0
    LEAP = 1
    JUMP = 2


@dataclass(frozen=True)
class BgAction:
    """One high-level decision of a planner (the BG-policy or the scripted one).

    v_des: desired forward velocity along the robot's heading, m/s.
    step_x_left, step_x_right: x of the next left and right footholds, m, in
        the stance (right) foot frame, measured along the heading.
    gait: which contact sequence the next 0.6 s follow.
    """

    v_des: float
    step_x_left: float
    step_x_right: float
    gait: Gait

    def __post_init__(self):
        for name in ("v_des", "step_x_left", "step_x_right"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"BgAction.{name} = {value!r} is not finite")
        object.__setattr__(self, "gait", Gait(self.gait))


def _foot_phases(stance_knots: tuple[tuple[int, int], ...]) -> np.ndarray:
    """Contact flags over NUM_KNOTS for one foot from half-open stance intervals."""
    flags = np.zeros(NUM_KNOTS, dtype=bool)
    for start, stop in stance_knots:
        flags[start:stop] = True
    return flags


# Stance intervals per foot, in knots: (start, stop) half-open.
_STANCE = {
    Gait.WALK: {"left": ((6, 12),), "right": ((0, 6),)},
    Gait.LEAP: {"left": ((8, 12),), "right": ((0, 4),)},
    Gait.JUMP: {"left": ((0, 4), (8, 12)), "right": ((0, 4), (8, 12))},
}


@dataclass(frozen=True)
class GaitSequence:
    """The contact schedule of one gait over its 0.6 s.

    contact: (NUM_KNOTS, 4) bool, columns CONTACT_POINTS; True = in contact.
    foothold: (NUM_KNOTS, 2) int per foot (left, right): 0 = the foothold the
        foot had when the action started, 1 = the new foothold from the action.
        Meaningful where the foot is in contact (and, in swing, it is the
        target the foot travels to).
    touchdown_knot: per foot, the knot at which it lands on its new foothold.
    liftoff_knot: per foot, the knot at which it first leaves the ground.
    """

    gait: Gait
    contact: np.ndarray
    foothold: np.ndarray
    touchdown_knot: tuple[int, int]
    liftoff_knot: tuple[int, int]

    def foot_contact(self, foot: int) -> np.ndarray:
        """(NUM_KNOTS,) bool: foot 0 = left, 1 = right (toe or heel down)."""
        return self.contact[:, 2 * foot] | self.contact[:, 2 * foot + 1]

    def has_flight(self) -> bool:
        """True when some knot has no contact at all."""
        return bool((~self.contact.any(axis=1)).any())


def gait_sequence(gait: Gait) -> GaitSequence:
    """The documented contact sequence of `gait` (fresh arrays; callers may keep them)."""
    gait = Gait(gait)
    contact = np.zeros((NUM_KNOTS, len(CONTACT_POINTS)), dtype=bool)
    foothold = np.zeros((NUM_KNOTS, 2), dtype=np.int8)
    touchdown = [0, 0]
    liftoff = [0, 0]
    for f, foot in enumerate(FEET):
        flags = _foot_phases(_STANCE[gait][foot])
        contact[:, 2 * f] = flags
        contact[:, 2 * f + 1] = flags
        swing = np.flatnonzero(~flags)  # every gait swings each foot once
        touchdown[f] = int(swing[-1] + 1)
        liftoff[f] = int(swing[0])
        foothold[liftoff[f]:, f] = 1
    contact.setflags(write=False)
    foothold.setflags(write=False)
    return GaitSequence(gait, contact, foothold, tuple(touchdown), tuple(liftoff))


GAITS = {g: gait_sequence(g) for g in Gait}
"""The three sequences, built once."""
