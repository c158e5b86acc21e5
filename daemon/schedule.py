"""Sliding window of gait sequences: the contact schedule the MPC sees.

The planner (BG-policy or scripted) issues `BgAction`s; each one becomes a
`SequenceEntry`: the action, its absolute start time and the world footholds
of both feet before and after it. Entries follow each other back to back, so
the queue is a piecewise-constant contact table on the 0.05 s gait grid
(daemon/gait.py) in absolute time.

Seed paper, "maintain constant prediction horizon" figure: each action covers
0.6 s, the MPC predicts 0.5 s; whenever the queued sequences no longer cover
[t, t + horizon], the planner must be asked for a new action (from the MPC's
predicted state). `ContactSchedule.covers` answers that question.

Contact points are the toe and heel of each foot (gait.CONTACT_POINTS order:
left_toe, left_heel, right_toe, right_heel). A foothold is the foot's
reference point on the ground plus the foot's heading; toe and heel lie
`toe_x` ahead / `heel_x` behind it along that heading (world z unchanged:
flat contact patches).

Outside the queue the feet stand on their last known footholds (before the
first entry: the initial footholds; after the last entry: the last targets,
double support). That fallback keeps the MPC well posed when the planner is
late; `covers()` / `ContactWindow.covered` report it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from bgloco.daemon.gait import CONTACT_POINTS, GAIT_DURATION, GAITS, KNOT_DT, NUM_KNOTS, BgAction, GaitSequence

_EPS_T = 1e-9
"""Time tolerance, s: a time within this of a knot boundary belongs to the later knot."""


def _frozen(a, dtype=float) -> np.ndarray:
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Foothold:
    """Where a foot stands.

    p_W: (3,) foot reference point on the ground (between toe and heel), world, m.
    yaw: heading of the foot (direction heel -> toe) about world z, rad.
    """

    p_W: np.ndarray
    yaw: float

    def __post_init__(self):
        p = np.asarray(self.p_W, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)) or not math.isfinite(self.yaw):
            raise ValueError(f"Foothold not finite: p_W={p}, yaw={self.yaw}")
        object.__setattr__(self, "p_W", _frozen(p))
        object.__setattr__(self, "yaw", float(self.yaw))


@dataclass(frozen=True)
class FootGeometry:
    """Toe/heel contact points of a line foot (robot fact, from robots/<name>/config.toml).

    toe_x: toe point ahead of the foot reference point along the foot heading, m (> 0).
    heel_x: heel point behind the foot reference point along the foot heading, m (> 0).
    """

    toe_x: float = 0.08
    heel_x: float = 0.04

    def points_W(self, foothold: Foothold) -> np.ndarray:
        """(2, 3) world positions of (toe, heel) of a foot standing on `foothold`, m."""
        d = np.array([math.cos(foothold.yaw), math.sin(foothold.yaw), 0.0])
        return np.stack([foothold.p_W + self.toe_x * d, foothold.p_W - self.heel_x * d])


@dataclass(frozen=True)
class SequenceEntry:
    """One queued action: its 0.6 s gait sequence placed in absolute time.

    action: the planner's decision.
    t_start: absolute start time, s.
    start: (left, right) footholds when the action starts (world).
    target: (left, right) new footholds each foot swings to (world).
    sequence: the gait's contact table (gait.GAITS[action.gait]).
    """

    action: BgAction
    t_start: float
    start: tuple[Foothold, Foothold]
    target: tuple[Foothold, Foothold]
    sequence: GaitSequence

    @property
    def t_end(self) -> float:
        """Absolute end time, s."""
        return self.t_start + GAIT_DURATION

    def tables(self, geometry: FootGeometry) -> tuple[np.ndarray, np.ndarray]:
        """Per gait knot: the contact points' world positions (NUM_KNOTS, 4, 3), m (the footholds
        each foot stands on or travels to, as `ContactSchedule.feet_at`), and the mean height of
        the footholds under the points down (NUM_KNOTS,), m (NaN in flight). Built on first use for
        `geometry` and kept (the entry is immutable): the schedule's bulk reads index them."""
        c = self.__dict__.get("_tables")
        if c is None or c[0] is not geometry:
            fh = self.sequence.foothold                                   # (K, 2): on the target
            P = np.empty((NUM_KNOTS, len(CONTACT_POINTS), 3))
            for f in range(2):
                P[:, 2 * f:2 * f + 2] = np.where(fh[:, f, None, None], geometry.points_W(self.target[f]),
                                                 geometry.points_W(self.start[f]))
            zf = np.where(fh, [self.target[0].p_W[2], self.target[1].p_W[2]],
                          [self.start[0].p_W[2], self.start[1].p_W[2]])  # (K, 2) foothold z per foot
            down = self.sequence.contact
            # the feet's z under the points down, summed in point order (adding the 0 of a point
            # not down changes no bit), over the count: support_heights' rule (test)
            m = down.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                z = np.where(m > 0, (zf[:, [0, 0, 1, 1]] * down).sum(axis=1) / m, np.nan)
            c = (geometry, P, z)
            object.__setattr__(self, "_tables", c)
        return c[1], c[2]

    def knot(self, t: float) -> int:
        """Knot index (0..NUM_KNOTS-1) of absolute time t, clipped to the sequence."""
        k = math.floor((t - self.t_start) / KNOT_DT + _EPS_T)
        return min(max(k, 0), NUM_KNOTS - 1)

    def liftoff_time(self, foot: int) -> float:
        """Absolute liftoff time of `foot` (0 left, 1 right), s."""
        return self.t_start + self.sequence.liftoff_knot[foot] * KNOT_DT

    def touchdown_time(self, foot: int) -> float:
        """Absolute touchdown time of `foot` on its target foothold, s."""
        return self.t_start + self.sequence.touchdown_knot[foot] * KNOT_DT


@dataclass(frozen=True)
class SwingPhase:
    """One swing of one foot.

    foot: 0 left, 1 right.
    t_liftoff, t_touchdown: absolute times, s.
    start, target: footholds the foot leaves and lands on (world).
    """

    foot: int
    t_liftoff: float
    t_touchdown: float
    start: Foothold
    target: Foothold


@dataclass(frozen=True)
class ContactWindow:
    """The contact schedule over the MPC horizon, per knot and contact point.

    t_knots: (N+1,) absolute knot boundaries, s; knot k is [t_knots[k], t_knots[k+1]).
    contact: (N, 4) bool, columns gait.CONTACT_POINTS, sampled at each knot's midpoint.
    p_W: (N, 4, 3) world positions of the contact points, m (where the foot stands
        or, in swing, will land; only meaningful where `contact`).
    v_des: (N,) desired forward speed along the heading of the action active at
        each knot, m/s (0 outside the queue).
    support_z: (N+1,) ground height under the robot at each knot boundary, m:
        the mean height of the points in contact, interpolated in time across
        flight phases (used as the terrain under the CoM reference).
    covered: True when the queued sequences cover the whole window.
    """

    t_knots: np.ndarray
    contact: np.ndarray
    p_W: np.ndarray
    v_des: np.ndarray
    support_z: np.ndarray
    covered: bool

    @property
    def num_knots(self) -> int:
        return len(self.t_knots) - 1


class ContactSchedule:
    """Queue of (action, absolute start time, footholds) made of 0.6 s gait sequences.

    Mutable (the daemon owns one); queries never change it.
    """

    def __init__(self, left: Foothold, right: Foothold, t_start: float,
                 geometry: FootGeometry = FootGeometry()):
        """left, right: initial footholds (world); t_start: when the first action may start, s."""
        self.geometry = geometry
        self._initial = (left, right)
        self._t_first = float(t_start)
        self._entries: list[SequenceEntry] = []
        self._starts: list[float] = []
        self._version = 0           # changes with the queue (append, drop_*, retarget_last)
        self._phases: dict[int, tuple[int, list[SwingPhase]]] = {}   # swing_phases per foot, per version

    # -- queue ------------------------------------------------------------
    @property
    def entries(self) -> tuple[SequenceEntry, ...]:
        return tuple(self._entries)

    @property
    def t_end(self) -> float:
        """Absolute time the queued sequences run out, s (t_start when empty)."""
        return self._entries[-1].t_end if self._entries else self._t_first

    def last_footholds(self) -> tuple[Foothold, Foothold]:
        """(left, right) footholds after the last queued action (world)."""
        return self._entries[-1].target if self._entries else self._initial

    def append(self, action: BgAction, target_left: Foothold, target_right: Foothold,
               t_start: float | None = None) -> SequenceEntry:
        """Queue `action` with its new footholds (world); starts at the queue's end by default.

        A later start than the queue's end leaves a double-support gap; an earlier one
        is refused (sequences do not overlap).
        """
        t = self.t_end if t_start is None else float(t_start)
        if t < self.t_end - 1e-9:
            raise ValueError(f"action at t={t:.4f} s overlaps the queue ending at {self.t_end:.4f} s")
        entry = SequenceEntry(action, t, self.last_footholds(), (target_left, target_right),
                              GAITS[action.gait])
        self._entries.append(entry)
        self._starts.append(t)
        self._version += 1
        return entry

    def drop_after(self, t: float) -> int:
        """Forget queued entries that start after t (not begun yet: a planner may re-plan them
        from a newer prediction); returns how many were dropped."""
        n = 0
        while self._entries and self._entries[-1].t_start > t + 1e-9:
            self._entries.pop()
            self._starts.pop()
            n += 1
        self._version += n > 0
        return n

    def retarget_last(self, foot: int, foothold: Foothold) -> SequenceEntry:
        """Move the new foothold of `foot` (0 left, 1 right) of the LAST queued entry (a foot
        whose swing has not begun may still be re-placed, e.g. from a newer prediction of the
        state at its lift-off); later queries see the new target. Returns the new entry."""
        if not self._entries:
            raise ValueError("retarget_last: the queue is empty")
        e = self._entries[-1]
        target = tuple(foothold if f == foot else e.target[f] for f in range(2))
        self._entries[-1] = SequenceEntry(e.action, e.t_start, e.start, target, e.sequence)
        self._version += 1
        return self._entries[-1]

    def drop_before(self, t: float) -> None:
        """Forget entries that ended before t (keeps their last footholds as the initial ones)."""
        while self._entries and self._entries[0].t_end <= t - 1e-9:
            entry = self._entries.pop(0)
            self._starts.pop(0)
            self._initial = entry.target
            self._t_first = entry.t_end
            self._version += 1

    def covers(self, t: float, horizon: float) -> bool:
        """True when the queued sequences cover [t, t + horizon] (the paper's re-plan rule)."""
        return t + horizon <= self.t_end + 1e-9

    def _entry_at(self, t: float) -> SequenceEntry | None:
        i = bisect.bisect_right(self._starts, t + _EPS_T) - 1
        if i < 0:
            return None
        entry = self._entries[i]
        return entry if t < entry.t_end - _EPS_T else None

    # -- per-time queries -------------------------------------------------
    def feet_at(self, t: float) -> tuple[np.ndarray, tuple[Foothold, Foothold]]:
        """Contact state of each foot at absolute time t.

        Returns (contact (4,) bool per CONTACT_POINTS, (left, right) footholds the
        feet stand on or, in swing, travel to).
        """
        c, feet, _ = self._feet_entry(t)
        return c.copy(), feet

    def _feet_entry(self, t: float) -> tuple[np.ndarray, tuple[Foothold, Foothold], SequenceEntry | None]:
        """feet_at(t) plus the entry running at t (None outside the queue); the contact row is
        the gait table's own (read-only use) or a new all-True array."""
        entry = self._entry_at(t)
        if entry is None:
            # Outside the queue: stand on the last known footholds.
            i = bisect.bisect_right(self._starts, t + _EPS_T) - 1
            feet = self._initial if i < 0 else self._entries[i].target
            return np.ones(len(CONTACT_POINTS), dtype=bool), feet, None
        k = entry.knot(t)
        row = entry.sequence.foothold[k]
        feet = (entry.target[0] if row[0] else entry.start[0], entry.target[1] if row[1] else entry.start[1])
        return entry.sequence.contact[k], feet, entry

    def _locate(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For times ts (n,): the index of the last entry started by each (`_feet_entry`'s bisect;
        -1 before the first) and the gait knot in it (-1 outside the queue: before it, in a gap
        between entries or after it), the same float operations as `_entry_at` and
        `SequenceEntry.knot`, all times at once."""
        i = np.searchsorted(np.asarray(self._starts, dtype=float), ts + _EPS_T, side="right") - 1
        k = np.full(ts.size, -1)
        if self._entries:
            t_start = np.array(self._starts)
            t_end = t_start + GAIT_DURATION
            ic = np.maximum(i, 0)
            inside = (i >= 0) & (ts < t_end[ic] - _EPS_T)
            kk = np.floor((ts - t_start[ic]) / KNOT_DT + _EPS_T).astype(int)
            k = np.where(inside, np.minimum(np.maximum(kk, 0), NUM_KNOTS - 1), -1)
        return i, k

    def prepare(self) -> None:
        """Build the knot tables of the queued entries that have none yet (`window` and
        `support_heights` build them on first use otherwise): a re-plan makes new entries, and the
        tick of the next MPC request need not pay for them."""
        for e in self._entries:
            e.tables(self.geometry)

    def _outside_feet(self, i: int) -> tuple[Foothold, Foothold]:
        return self._initial if i < 0 else self._entries[i].target

    def support_heights(self, ts) -> np.ndarray:
        """(len(ts),) mean height of the contact points down at each time of ts (NaN where none
        is), m: `contact_points_W(t)[contact_at(t), 2].mean()` per time, summed in the same order
        (so bit for bit the same), without building the points: a toe's or heel's z is its
        foothold's (flat contact patches)."""
        ts = np.asarray(ts, dtype=float).ravel()
        out = np.full(ts.size, np.nan)
        if not ts.size:
            return out
        # (this runs in the control tick: per entry its knot table, SequenceEntry.tables)
        i, k = self._locate(ts)
        inside = k >= 0
        for e in np.unique(i[inside]).tolist():
            sel = inside & (i == e)
            out[sel] = self._entries[e].tables(self.geometry)[1][k[sel]]
        for e in np.unique(i[~inside]).tolist():      # outside the queue: all points down
            feet = self._outside_feet(e)
            acc = 0.0
            for j in range(len(CONTACT_POINTS)):
                acc += float(feet[j >> 1].p_W[2])
            out[~inside & (i == e)] = acc / len(CONTACT_POINTS)
        return out

    def contact_at(self, t: float) -> np.ndarray:
        """(4,) bool: which contact points are down at absolute time t."""
        return self.feet_at(t)[0]

    def contact_points_W(self, t: float) -> np.ndarray:
        """(4, 3) world positions of the contact points at time t, m (targets for feet in swing)."""
        entry = self._entry_at(t)
        if entry is None:
            return self._points(self.feet_at(t)[1])
        return entry.tables(self.geometry)[0][entry.knot(t)].copy()   # (the knot's row of its table)

    def _points(self, feet: tuple[Foothold, Foothold]) -> np.ndarray:
        return np.concatenate([self.geometry.points_W(feet[0]), self.geometry.points_W(feet[1])])

    def action_at(self, t: float) -> BgAction | None:
        entry = self._entry_at(t)
        return None if entry is None else entry.action

    def window(self, t_knots: np.ndarray) -> ContactWindow:
        """Contact schedule over knots with absolute boundaries t_knots (N+1,), s.

        Each knot's contact flags and points are those at its midpoint (the MPC puts
        knot boundaries on the gait grid, so a midpoint is inside one gait knot).
        """
        t_knots = np.asarray(t_knots, dtype=float)
        n = len(t_knots) - 1
        contact = np.ones((n, 4), dtype=bool)
        p_W = np.zeros((n, 4, 3))
        v_des = np.zeros(n)
        # (the MPC request is built inside a control tick: each knot's row read from its entry's
        # table, SequenceEntry.tables)
        tl = t_knots.tolist()
        for n_k in range(n):
            t_mid = 0.5 * (tl[n_k] + tl[n_k + 1])
            entry = self._entry_at(t_mid)
            if entry is None:                # outside the queue: all down on the last feet
                p_W[n_k] = self._points(self.feet_at(t_mid)[1])
                continue
            k = entry.knot(t_mid)
            contact[n_k] = entry.sequence.contact[k]
            p_W[n_k] = entry.tables(self.geometry)[0][k]
            v_des[n_k] = entry.action.v_des
        support_z = _support_height(t_knots, contact, p_W)
        covered = self.covers(float(t_knots[0]), float(t_knots[-1] - t_knots[0]))
        return ContactWindow(_frozen(t_knots), _frozen(contact, bool), _frozen(p_W), _frozen(v_des),
                             _frozen(support_z), covered)

    def swing_phases(self, foot: int) -> list[SwingPhase]:
        """All queued swings of `foot` (0 left, 1 right), in time order (a new list; the phases are
        made once per change of the queue: the control tick asks for them several times)."""
        c = self._phases.get(foot)
        if c is None or c[0] != self._version:
            c = self._phases[foot] = (self._version, [
                SwingPhase(foot, e.liftoff_time(foot), e.touchdown_time(foot), e.start[foot], e.target[foot])
                for e in self._entries])
        return list(c[1])

    def swing_phase(self, foot: int, t: float) -> SwingPhase | None:
        """The swing of `foot` in progress at t, else the next one to come, else None."""
        for phase in self.swing_phases(foot):
            if t < phase.t_touchdown - _EPS_T:
                return phase
        return None


def _support_height(t_knots: np.ndarray, contact: np.ndarray, p_W: np.ndarray) -> np.ndarray:
    """(N+1,) ground height under the robot at knot boundaries, m.

    Per knot: mean z of the points in contact; knots in flight take the value
    interpolated in time between the neighbouring supported knots (held at the ends).
    Boundary k takes knot k's value (the last boundary the last knot's).
    """
    n = contact.shape[0]
    t_mid = 0.5 * (t_knots[:-1] + t_knots[1:])
    supported = contact.any(axis=1)
    z = np.zeros(n)
    if supported.any():
        # per knot the mean z of the points down, summed in point order as numpy's mean of the
        # selection does (bit for bit), in Python floats: this runs inside the control tick
        z_sup = []
        for row, zk in zip(contact.tolist(), p_W[:, :, 2].tolist()):
            acc, m = 0.0, 0
            for down, zj in zip(row, zk):
                if down:
                    acc += zj
                    m += 1
            if m:
                z_sup.append(acc / m)
        z = np.interp(t_mid, t_mid[supported], np.array(z_sup))
    else:
        z[:] = p_W[:, :, 2].mean()
    return np.append(z, z[-1])
