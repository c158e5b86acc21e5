"""Gait sequences, the sliding contact schedule, footholds and swing trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bgloco.daemon import gait as G
from bgloco.daemon.footholds import (FootholdParams, HeightMapLine, lateral_foothold, plan_footholds,
                                     velocity_reversal_gain)
from bgloco.daemon.gait import BgAction, Gait
from bgloco.daemon.schedule import ContactSchedule, FootGeometry, Foothold
from bgloco.daemon.swing import bezier, bezier_derivative, plan_swing, swing_for_phase


# ----- gait sequences: the shapes in daemon/gait.py's docstring -----
def stance_intervals(flags):
    """Half-open stance intervals in seconds from per-knot flags."""
    out, start = [], None
    for k, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = k
        if not f and start is not None:
            out.append((round(start * G.KNOT_DT, 6), round(k * G.KNOT_DT, 6)))
            start = None
    return out


@pytest.mark.parametrize("gait, left, right, flight", [
    (Gait.WALK, [(0.3, 0.6)], [(0.0, 0.3)], False),
    (Gait.LEAP, [(0.4, 0.6)], [(0.0, 0.2)], True),
    (Gait.JUMP, [(0.0, 0.2), (0.4, 0.6)], [(0.0, 0.2), (0.4, 0.6)], True),
])
def test_gait_sequences_have_documented_shapes(gait, left, right, flight):
    seq = G.GAITS[gait]
    assert seq.contact.shape == (G.NUM_KNOTS, 4) and seq.contact.dtype == bool
    assert G.NUM_KNOTS * G.KNOT_DT == pytest.approx(G.GAIT_DURATION)
    assert stance_intervals(seq.foot_contact(0)) == left
    assert stance_intervals(seq.foot_contact(1)) == right
    assert np.array_equal(seq.contact[:, 0], seq.contact[:, 1])      # toe and heel together
    assert np.array_equal(seq.contact[:, 2], seq.contact[:, 3])
    assert seq.has_flight() == flight
    # touchdown = start of the stance after the swing (walk/leap: right at 0.6 s; jump: both at 0.4 s;
    # gait.py's "every sequence ends with the right foot landing at 0.6 s" is not true of jump)
    for f, stance in ((0, left), (1, right)):
        td = ([a for a, b in stance if a > 0.0] + [G.GAIT_DURATION])[0]
        assert seq.touchdown_knot[f] * G.KNOT_DT == pytest.approx(td)
    assert seq.foot_contact(1)[0]                                    # starts in right stance
    for f in range(2):                                               # new foothold from liftoff on
        assert np.all(seq.foothold[:seq.liftoff_knot[f], f] == 0)
        assert np.all(seq.foothold[seq.liftoff_knot[f]:, f] == 1)


# ----- schedule -----
GEOM = FootGeometry(toe_x=0.08, heel_x=0.04)


def make_schedule(yaw=0.0, t0=1.0):
    c, s = math.cos(yaw), math.sin(yaw)
    return ContactSchedule(Foothold([-0.1 * s, 0.1 * c, 0.0], yaw), Foothold([0.1 * s, -0.1 * c, 0.0], yaw), t0, GEOM)


def test_schedule_contacts_footholds_and_coverage():
    sch = make_schedule()
    assert not sch.covers(1.0, 0.5)
    a = BgAction(0.5, 0.2, 0.35, Gait.LEAP)
    L1, R1 = Foothold([0.2, 0.1, 0.05], 0.0), Foothold([0.35, -0.1, 0.0], 0.0)
    sch.append(a, L1, R1)
    assert sch.t_end == pytest.approx(1.6)
    assert sch.covers(1.0, 0.5) and sch.covers(1.1, 0.5) and not sch.covers(1.11, 0.5)  # the paper's rule
    assert list(sch.contact_at(1.05)) == [False, False, True, True]   # left swings, right stands
    assert list(sch.contact_at(1.3)) == [False, False, False, False]  # flight
    assert list(sch.contact_at(1.45)) == [True, True, False, False]   # left landed on L1
    pts = sch.contact_points_W(1.45)
    assert np.allclose(pts[0], [0.28, 0.1, 0.05]) and np.allclose(pts[1], [0.16, 0.1, 0.05])
    assert list(sch.contact_at(1.7)) == [True] * 4                    # past the queue: stand
    assert np.allclose(sch.contact_points_W(1.7)[2], [0.43, -0.1, 0.0])
    # swing phases
    left = sch.swing_phase(0, 1.0)
    assert (left.t_liftoff, left.t_touchdown) == pytest.approx((1.0, 1.4))
    assert np.allclose(left.start.p_W, [0, 0.1, 0]) and np.allclose(left.target.p_W, L1.p_W)
    right = sch.swing_phase(1, 1.0)
    assert (right.t_liftoff, right.t_touchdown) == pytest.approx((1.2, 1.6))
    assert sch.swing_phase(1, 1.6) is None
    with pytest.raises(ValueError):
        sch.append(a, L1, R1, t_start=1.2)                            # overlaps


def test_schedule_window_per_knot_and_toe_heel_along_heading():
    yaw = 0.7
    sch = make_schedule(yaw=yaw, t0=0.0)
    d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    R0 = sch.last_footholds()[1]
    sch.append(BgAction(0.4, 0.15, 0.3, Gait.WALK), Foothold(R0.p_W + 0.15 * d + [-0.2 * d[1], 0.2 * d[0], 0], yaw),
               Foothold(R0.p_W + 0.3 * d, yaw))
    tk = np.array([0.0, 0.05, 0.1, 0.3, 0.35, 0.6, 0.7])
    w = sch.window(tk)
    assert w.contact.shape == (6, 4) and w.p_W.shape == (6, 4, 3)
    assert list(w.contact[0]) == [False, False, True, True]
    assert list(w.contact[3]) == [True, True, False, False]
    assert list(w.contact[5]) == [True] * 4 and not w.covered
    assert np.allclose(w.v_des[:5], 0.4) and w.v_des[5] == 0.0
    right = w.p_W[0, 2:]
    assert np.allclose(right[0] - right[1], 0.12 * d)                 # toe ahead of heel by 12 cm along heading
    assert np.allclose(right[1], R0.p_W - 0.04 * d)


def test_drop_before_keeps_queries_and_footholds():
    sch = make_schedule(t0=0.0)
    for _ in range(3):
        r = sch.last_footholds()[1]
        sch.append(BgAction(0.5, 0.1, 0.3, Gait.WALK), Foothold(r.p_W + [0.1, 0.2, 0], 0.0),
                   Foothold(r.p_W + [0.3, 0, 0], 0.0))
    before = sch.contact_points_W(1.5), sch.contact_at(1.5)
    sch.drop_before(1.3)                                              # entries end at 0.6, 1.2, 1.8
    assert len(sch.entries) == 1
    after = sch.contact_points_W(1.5), sch.contact_at(1.5)
    assert np.allclose(before[0], after[0]) and np.array_equal(before[1], after[1])


def _random_schedule(rng, n_actions=6):
    sch = make_schedule(yaw=float(rng.uniform(-3, 3)), t0=0.37)
    for _ in range(n_actions):
        left, right = sch.last_footholds()
        gait = Gait(int(rng.integers(0, 3)))
        yaw = right.yaw + float(rng.normal(0.0, 0.2))
        sch.append(BgAction(float(rng.uniform(0, 1)), 0.2, 0.4, gait),
                   Foothold(right.p_W + rng.normal(0.0, 0.2, 3), yaw), Foothold(right.p_W + rng.normal(0.0, 0.2, 3), yaw),
                   t_start=sch.t_end + float(rng.choice([0.0, 0.0, 0.013])))    # some gaps: double support
    return sch


def test_schedule_bulk_reads_equal_the_per_time_queries():
    """window(), support_heights() and contact_points_W() (read inside the control tick from
    per-entry tables, so written for speed) give bit for bit what the per-time queries define:
    contact_at / the points of feet_at's footholds / action_at at each knot's midpoint, and the mean
    z of the points down (NaN in flight), before, in and past the queue."""
    rng = np.random.default_rng(5)
    for n_case in range(20):
        sch = _random_schedule(rng)
        sch.support_heights([0.1, 1.0])             # the entries' tables built, then the queue changed:
        if n_case % 2:                              # a foot of the last entry re-placed, the oldest dropped
            last = sch.entries[-1]
            sch.retarget_last(1, Foothold(last.target[1].p_W + [0.05, 0.0, 0.02], last.target[1].yaw))
        if n_case % 3 == 0:
            sch.drop_before(sch.entries[0].t_end + 0.01)
        ts = np.sort(rng.uniform(0.0, sch.t_end + 0.5, 300))
        z = sch.support_heights(ts)
        for t, zt in zip(ts, z):
            c = sch.contact_at(t)
            if c.any():
                pts = np.concatenate([sch.geometry.points_W(f) for f in sch.feet_at(t)[1]])
                assert zt == float(pts[c, 2].mean())
                assert np.array_equal(sch.contact_points_W(t), pts)
            else:
                assert math.isnan(zt)
        assert np.isnan(z).any() and np.isfinite(z).any()            # flights and stances both met
        t0 = float(rng.uniform(0.3, sch.t_end))
        tk = np.concatenate([[t0], np.arange(math.ceil(t0 / 0.05 + 1e-9) * 0.05, t0 + 0.5, 0.05), [t0 + 0.5]])
        w = sch.window(tk)
        for k in range(len(tk) - 1):
            tm = 0.5 * (tk[k] + tk[k + 1])
            assert np.array_equal(w.contact[k], sch.contact_at(tm))
            feet_pts = np.concatenate([sch.geometry.points_W(f) for f in sch.feet_at(tm)[1]])
            assert np.array_equal(w.p_W[k], feet_pts) and np.array_equal(sch.contact_points_W(tm), feet_pts)
            a = sch.action_at(tm)
            assert w.v_des[k] == (0.0 if a is None else a.v_des)
        # support height per boundary: the mean z of each knot's points down, interpolated in time
        # over knots in flight, held at the ends (numpy's own arithmetic as the reference)
        tm = 0.5 * (tk[:-1] + tk[1:])
        sup = w.contact.any(axis=1)
        if sup.any():
            z_ref = np.interp(tm, tm[sup], np.array([w.p_W[k, w.contact[k], 2].mean()
                                                     for k in range(len(tm)) if sup[k]]))
            assert np.array_equal(w.support_z, np.append(z_ref, z_ref[-1]))


# ----- footholds -----
def test_velocity_reversal_gain_matches_formula():
    h, ts, g = 0.6, 0.3, 9.81
    x = ts / 2 * math.sqrt(g / h)
    expected = math.sqrt(h / g) * math.cosh(x) / math.sinh(x)
    assert velocity_reversal_gain(h, ts, g) == pytest.approx(expected, rel=1e-12)
    assert velocity_reversal_gain(h, ts) == pytest.approx(0.4566, abs=1e-4)   # paper's numbers
    assert FootholdParams().k_d == pytest.approx(expected, rel=1e-12)
    assert lateral_foothold(0.02, 0.3, 0.1, expected) == pytest.approx(0.02 + 0.1 + expected * 0.3)
    with pytest.raises(ValueError):
        velocity_reversal_gain(-0.6, 0.3)


def test_footholds_x_from_action_y_from_velocity_reversal_in_heading_frame():
    yaw = 0.5
    c, s = math.cos(yaw), math.sin(yaw)
    stance = Foothold([1.0, 2.0, 0.1], yaw)
    # CoM 0.03 m to the left of the stance foot, lateral velocity 0.2 m/s (heading frame)
    p_WC = np.array([1.0 - 0.03 * s + 0.1 * c, 2.0 + 0.03 * c + 0.1 * s, 0.7])
    v_WC = np.array([0.5 * c - 0.2 * s, 0.5 * s + 0.2 * c, 0.0])
    hm = HeightMapLine(origin_W=[1.0, 2.0], yaw=yaw, resolution=0.02,
                       heights=np.r_[np.full(10, 0.1), np.full(10, np.nan), np.full(20, 0.25)])
    params = FootholdParams(y0_left=0.1, y0_right=-0.1)
    plan = plan_footholds(BgAction(0.5, 0.1, 0.5, Gait.LEAP), stance, yaw, p_WC, v_WC, hm, params)
    kd = params.k_d
    for fh, x_h, y0, z in ((plan.left, 0.1, 0.1, 0.1), (plan.right, 0.5, -0.1, 0.25)):
        rel = fh.p_W[:2] - stance.p_W[:2]
        assert rel @ [c, s] == pytest.approx(x_h)                       # x along the heading
        assert rel @ [-s, c] == pytest.approx(0.03 + y0 + kd * 0.2)     # p_y + p_y0 + k_d v_y
        assert fh.p_W[2] == pytest.approx(z) and fh.yaw == yaw
    assert not plan.left_in_gap and not plan.right_in_gap
    gap = plan_footholds(BgAction(0.5, 0.3, 0.5, Gait.LEAP), stance, yaw, p_WC, v_WC, hm, params)
    assert gap.left_in_gap and not gap.right_in_gap                   # x = 0.3 lies over the pit


def test_height_map_line_queries():
    hm = HeightMapLine(origin_W=[0.0, 0.0, 5.0], yaw=0.0, resolution=0.1, heights=[0.0, 0.0, -1.0, 0.2, 0.2])
    assert hm.height_at(0.04) == 0.0 and hm.height_at(0.26) == 0.2   # nearest sample
    assert hm.is_gap(0.2) and not hm.is_gap(0.0)
    assert hm.height_at(-3.0) == 0.0 and hm.height_at(9.0) == 0.2    # ends hold
    assert hm.max_height_between(0.0, 0.4) == 0.2
    assert hm.height_at_xy(0.3, 7.0) == 0.2                          # projected onto the line


# ----- swing -----
def test_bezier_endpoint_and_derivative_properties():
    ctrl = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, -1.0], [4.0, 0.5]])
    assert np.allclose(bezier(ctrl, 0.0), ctrl[0]) and np.allclose(bezier(ctrl, 1.0), ctrl[-1])
    d = bezier_derivative(ctrl)
    assert np.allclose(bezier(d, 0.0), 3 * (ctrl[1] - ctrl[0]))
    s, h = 0.37, 1e-6
    assert np.allclose(bezier(d, s), (bezier(ctrl, s + h) - bezier(ctrl, s - h)) / (2 * h), atol=1e-8)


def test_swing_endpoints_velocities_exact_and_derivatives_consistent():
    p0, p1 = np.array([0.0, -0.1, 0.0]), np.array([0.4, -0.05, 0.15])
    traj = plan_swing(p0, p1, 2.0, 2.3, clearance=0.08)
    start, end = traj.evaluate(2.0), traj.evaluate(2.3)
    assert np.array_equal(start.p_W, p0) and np.array_equal(end.p_W, p1)
    assert np.array_equal(start.v_W, np.zeros(3)) and np.array_equal(end.v_W, np.zeros(3))
    # the curve itself tends to the endpoints with vanishing velocity (not only the clamp)
    eps = 1e-7
    for t, p in ((2.0 + eps, p0), (2.3 - eps, p1)):
        smp = traj.evaluate(t)
        assert np.allclose(smp.p_W, p, atol=1e-9) and np.abs(smp.v_W).max() < 1e-4
    h = 1e-6
    for t in (2.05, 2.1, 2.2, 2.27):
        a, b, m = traj.evaluate(t - h), traj.evaluate(t + h), traj.evaluate(t)
        assert np.allclose(m.v_W, (b.p_W - a.p_W) / (2 * h), atol=1e-6)
        assert np.allclose(m.a_W, (b.v_W - a.v_W) / (2 * h), atol=1e-4)
    zs = [traj.evaluate(t).p_W[2] for t in np.linspace(2.0, 2.3, 301)]
    assert max(zs) == pytest.approx(0.15 + 0.08) and min(zs) >= 0.0 - 1e-12
    assert traj.evaluate(2.15).p_W[2] == pytest.approx(0.23)          # apex at mid-swing


def test_swing_xy_end_reaches_the_foothold_early_and_leaves_z_unchanged():
    """xy_end = 0.8 (a leap's landing swing): x, y are at the target with zero velocity from 80 %
    of the swing on (an early touch-down lands on the foothold); before that the horizontal part
    is the same quintic on the shorter time (p, v, a consistent); z is the full-swing curve."""
    p0, p1 = np.array([0.0, -0.1, 0.0]), np.array([0.8, -0.05, 0.0])
    full = plan_swing(p0, p1, 2.0, 2.4, clearance=0.1)
    early = plan_swing(p0, p1, 2.0, 2.4, clearance=0.1, xy_end=0.8)
    for t in (2.32, 2.35, 2.399):
        smp = early.evaluate(t)
        assert np.allclose(smp.p_W[:2], p1[:2], atol=1e-15) and np.allclose(smp.v_W[:2], 0.0, atol=1e-15)
        assert np.allclose(smp.a_W[:2], 0.0, atol=1e-12)
    assert early.evaluate(2.32 - 1e-7).p_W[:2] == pytest.approx(p1[:2], abs=1e-9)
    # the horizontal part at phase s of the shorter swing equals the full swing's at s / 0.8
    for t in (2.05, 2.16, 2.3):
        s = (t - 2.0) / 0.4
        ref = full.evaluate(2.0 + 0.4 * s / 0.8)
        smp = early.evaluate(t)
        assert np.allclose(smp.p_W[:2], ref.p_W[:2], atol=1e-12)
        assert np.allclose(smp.v_W[:2], ref.v_W[:2] / 0.8, atol=1e-9)
        assert np.allclose(smp.a_W[:2], ref.a_W[:2] / 0.8 ** 2, atol=1e-7)
        assert smp.p_W[2] == full.evaluate(t).p_W[2] and smp.v_W[2] == full.evaluate(t).v_W[2]
    h = 1e-6
    for t in (2.1, 2.25, 2.31):
        a, b, m = early.evaluate(t - h), early.evaluate(t + h), early.evaluate(t)
        assert np.allclose(m.v_W, (b.p_W - a.p_W) / (2 * h), atol=1e-6)
    for bad in (0.0, -0.1, 1.2):
        with pytest.raises(ValueError, match="xy_end"):
            plan_swing(p0, p1, 2.0, 2.4, clearance=0.1, xy_end=bad)


def test_swing_clears_highest_terrain_under_it():
    box = lambda x, y: 0.3 if 0.15 < x < 0.25 else 0.0  # noqa: E731  an obstacle under the swing
    traj = plan_swing([0.0, 0.0, 0.0], [0.4, 0.0, 0.0], 0.0, 0.4, clearance=0.05, terrain=box)
    assert traj.z_apex == pytest.approx(0.35)
    sch = make_schedule(t0=0.0)
    sch.append(BgAction(0.5, 0.2, 0.4, Gait.WALK), Foothold([0.2, 0.1, 0.1], 0.0), Foothold([0.4, -0.1, 0.0], 0.0))
    tr = swing_for_phase(sch.swing_phase(0, 0.0), clearance=0.05)
    assert (tr.t_liftoff, tr.t_touchdown) == pytest.approx((0.0, 0.3)) and tr.z_apex == pytest.approx(0.15)
    with pytest.raises(ValueError):
        plan_swing([0, 0, 0], [1, 0, 0], 1.0, 1.0, 0.05)


def test_swing_phases_follow_every_change_of_the_queue():
    """swing_phases is kept between changes of the queue: a re-target, a drop at either end and an
    append each show in the next read, and a caller's list is its own."""
    rng = np.random.default_rng(9)
    sch = _random_schedule(rng)
    n = len(sch.entries)
    first = sch.swing_phases(1)
    first.clear()                                         # the caller's copy
    assert len(sch.swing_phases(1)) == n
    last = sch.entries[-1]
    moved = Foothold(last.target[1].p_W + [0.1, 0.0, 0.0], last.target[1].yaw)
    sch.retarget_last(1, moved)
    assert np.array_equal(sch.swing_phases(1)[-1].target.p_W, moved.p_W)
    assert sch.drop_after(sch.entries[-2].t_start + 1e-3) == 1
    assert len(sch.swing_phases(0)) == len(sch.swing_phases(1)) == n - 1
    sch.append(BgAction(0.4, 0.2, 0.3, Gait.WALK), *last.target)
    assert len(sch.swing_phases(1)) == n and sch.swing_phases(1)[-1].t_liftoff == sch.entries[-1].liftoff_time(1)
    sch.drop_before(sch.entries[0].t_end + 1e-3)
    assert len(sch.swing_phases(0)) == n - 1


def test_highest_terrain_reads_a_height_map_at_once_with_the_same_result():
    """A terrain with `many` (the walk controller's height map plus its z offset) is read in one
    call: the highest sample is exactly the one the point-by-point reads give (noisy scans with
    holes, swings over and beside them), and all-unknown ground is -inf either way."""
    from bgloco.daemon.swing import highest_terrain
    from bgloco.daemon.walk import TerrainMemory, _OffsetTerrain
    rng = np.random.default_rng(3)
    mem = TerrainMemory(2.0, fuse=5)
    for k in range(40):
        h = 0.02 * rng.standard_normal(30)
        h[rng.random(30) < 0.1] = np.nan
        mem.add(0.025 * k, HeightMapLine(np.array([0.01 * k, 0.0]), 0.02, 0.05, h))
    terrain = _OffsetTerrain(mem, 0.013)
    for _ in range(50):
        p0 = np.array([rng.uniform(-0.2, 1.5), rng.uniform(-0.2, 0.2), 0.0])
        p1 = p0 + np.array([rng.uniform(0.0, 0.6), rng.uniform(-0.1, 0.1), 0.05])
        one_by_one = highest_terrain(p0, p1, lambda x, y: terrain(x, y))
        assert highest_terrain(p0, p1, terrain) == one_by_one
    nan = TerrainMemory(2.0)
    nan.add(0.0, HeightMapLine(np.array([0.0, 0.0]), 0.0, 0.05, np.full(10, np.nan)))
    p0, p1 = np.zeros(3), np.array([0.3, 0.0, 0.0])
    assert highest_terrain(p0, p1, _OffsetTerrain(nan, 0.0)) == -math.inf
    assert highest_terrain(p0, p1, lambda x, y: _OffsetTerrain(nan, 0.0)(x, y)) == -math.inf
