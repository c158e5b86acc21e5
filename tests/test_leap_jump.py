"""Leaping and jumping: the scripted planner's leap / jump rules (fast), and the crossings of the
shipped gap and platform courses in MuJoCo from estimated state (slow, judged by the course judge).

The closed loop is tests/test_walk.py's `run_walking` (lockstep, in-process Emulator: the
controller gets only what the emulated devices deliver; ground truth is read by the judge)."""

from __future__ import annotations

from dataclasses import replace as dc_replace

import numpy as np
import pytest

from bgloco.daemon.footholds import HeightMapLine
from bgloco.daemon.gait import GAITS, BgAction, Gait
from bgloco.daemon.planner import PlannerObs, ScriptedPlanner
from bgloco.daemon.schedule import Foothold
from bgloco.daemon.walk import WalkConfig
from bgloco.sim_harness import judge as judge_mod

from test_walk import run_walking, swing_target_of

TOE = HEEL = 0.075        # Tello's half sole (foothold = sole midpoint)
RES = 0.01


def _obs(x_c=-0.05, vx=0.6, v=0.5):
    return PlannerObs(t=0.0, p_WC=np.array([x_c, 0.0, 0.6]), v_WC=np.array([vx, 0.0, 0.0]), yaw=0.0,
                      stance_left=Foothold([-0.15, 0.12, 0.0], 0.0),
                      stance_right=Foothold([0.0, -0.12, 0.0], 0.0), v_nominal=v)


def _line(heights):
    """Height line starting 0.5 m behind the stance foot (x = 0), 1 cm samples."""
    return HeightMapLine(np.array([-0.5, 0.0]), 0.0, RES, np.array(heights, float), gap_below=-0.25)


def _terrain(edges_z, n=250):
    """Heights from [(x_from, z), ...] in the stance frame (x_from ascending)."""
    x = -0.5 + RES * np.arange(n)
    h = np.zeros(n)
    for x0, z in edges_z:
        h[x >= x0] = z
    return h


def test_gait_tables_have_the_flight_phases_the_rules_rely_on():
    assert not GAITS[Gait.WALK].has_flight()
    assert GAITS[Gait.LEAP].has_flight() and GAITS[Gait.JUMP].has_flight()
    assert GAITS[Gait.JUMP].touchdown_knot == (8, 8)


def test_leap_over_a_wide_gap_lands_beyond_it_with_margin():
    """A 0.3 m gap 0.15 m past the stance foot's toe margin: no walking stride crosses it
    (max_step), so the planner leaps; the left foot (toe and heel) lands beyond the far edge with
    the edge margin, the right further on, and v_des is raised for the flight."""
    pl = ScriptedPlanner(TOE, HEEL)
    x_gap, w = 0.11, 0.3
    line = _line(_terrain([(x_gap, -1.0), (x_gap + w, 0.0)]))
    a = pl.plan(_obs(), line)
    assert a.gait == Gait.LEAP, pl.last_reason
    far = x_gap + w
    assert a.step_x_left - HEEL - pl.config.edge_margin >= far - RES
    assert a.step_x_right >= a.step_x_left
    assert a.v_des > 0.5


@pytest.mark.parametrize("w", [0.26, 0.28, 0.3, 0.33])
def test_leap_span_min_gives_a_narrow_gap_the_leap_of_a_wider_one(w):
    """With `leap_span_min` = 0.3 the left foot lands where it would beyond a 0.3 m gap for any
    narrower gap (same near edge), and beyond the far edge as before for a wider one; off (0), the
    landing follows the far edge. (Each of these gaps is too wide for a walking stride.)"""
    x_gap, span = 0.11, 0.3
    line = _line(_terrain([(x_gap, -1.0), (x_gap + w, 0.0)]))
    base = ScriptedPlanner(TOE, HEEL).config
    off = ScriptedPlanner(TOE, HEEL).plan(_obs(), line)
    pl = ScriptedPlanner(TOE, HEEL, dc_replace(base, leap_span_min=span))
    on = pl.plan(_obs(), line)
    assert off.gait == on.gait == Gait.LEAP, pl.last_reason
    c = pl.config
    beyond = lambda far: far + HEEL + c.edge_margin + c.leap_extra  # noqa: E731
    # the line's 1 cm samples put an edge within one sample of its nominal x
    assert off.step_x_left == pytest.approx(beyond(x_gap + w), abs=RES)
    assert on.step_x_left == pytest.approx(beyond(x_gap + max(w, span)), abs=RES)
    assert on.step_x_right == pytest.approx(on.step_x_left + c.leap_right_ahead)
    if w < span:
        assert on.v_des > off.v_des          # the longer leap carries the CoM further
    for bad in (-0.1, float("nan"), c.leap_reach + 0.1):
        with pytest.raises(ValueError, match="leap_span_min"):
            dc_replace(c, leap_span_min=bad)


def test_far_gap_is_approached_with_a_step_to_its_edge():
    """The gap is out of leap reach: walk, the right foot ends at the edge (toe margin kept) and
    no foot is placed in the gap."""
    pl = ScriptedPlanner(TOE, HEEL)
    x_gap = 0.40
    line = _line(_terrain([(x_gap, -1.0), (x_gap + 0.3, 0.0)]))
    a = pl.plan(_obs(), line)
    assert a.gait == Gait.WALK
    for x in (a.step_x_left, a.step_x_right):
        assert x + TOE + pl.config.edge_margin <= x_gap + RES
    assert a.step_x_right == pytest.approx(x_gap - TOE - pl.config.edge_margin, abs=RES)


def test_leap_run_up_ends_with_a_step_of_its_length_at_the_take_off_spot():
    """`leap_run_up`: before a leap out of reach, the right foot's steps split the way to the
    take-off spot so that the last one has that length (steps before it even, none over
    max_step); with `leap_takeoff_margin` the spot keeps that much ground ahead of the toe, not
    edge_margin. Planned from each new stance, the run-up lands on the spot, and a leap follows
    there. Without them (the defaults) a nominal step could leave a last step of a few cm."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    x_gap = 0.98                                         # within the lookahead, 0.905 m to the spot
    spot = x_gap - TOE                                   # leap_takeoff_margin 0: the toe at the edge
    cfg = ScriptedPlannerConfig(leap_run_up=0.42, leap_takeoff_margin=0.0)
    pl = ScriptedPlanner(TOE, HEEL, cfg)
    heights = _terrain([(x_gap, -1.0), (x_gap + 0.3, 0.0)], n=300)

    def run_up(planner):
        """The right foot's steps until the planner leaps, re-planned from each new right stance."""
        at, steps = 0.0, []
        for _ in range(4):
            line = HeightMapLine(np.array([-0.5 - at, 0.0]), 0.0, RES, heights, gap_below=-0.25)
            a = planner.plan(_obs(), line)
            if a.gait == Gait.LEAP:
                return at, steps
            assert a.gait == Gait.WALK and a.step_x_right <= planner.config.max_step + 1e-9, (a, planner.last_reason)
            assert a.step_x_left <= a.step_x_right
            steps.append(a.step_x_right)
            at += a.step_x_right
        pytest.fail(f"no leap after the run-up {steps}")

    at, steps = run_up(pl)
    assert at == pytest.approx(spot, abs=RES), steps      # (the line's 1 cm samples place the edge)
    assert steps[-1] == pytest.approx(0.42, abs=RES) and len(steps) == 3, steps
    assert steps[0] == pytest.approx(steps[1], abs=RES), steps
    base = ScriptedPlanner(TOE, HEEL)                    # defaults: the spot edge_margin before the edge
    at, steps = run_up(base)
    assert at == pytest.approx(x_gap - TOE - base.config.edge_margin, abs=RES), steps
    assert min(steps) < 0.2, f"the default run-up has no short last step here: vacuous {steps}"
    for bad in (dict(leap_run_up=-0.1), dict(leap_run_up=0.6), dict(leap_takeoff_margin=float("nan"))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ScriptedPlannerConfig(**bad)


def test_leap_run_up_com_speeds_a_run_up_step_whose_com_would_lag():
    """`leap_run_up_com`: a split run-up step (leap_run_up) gets the v_des that brings the predicted
    CoM to that far behind its right foot by the action's end, when the nominal speed would leave it
    further behind (capped at leap_speed_max); the footholds, and a CoM already close enough, are
    unchanged; off (None) by default."""
    from bgloco.daemon.gait import GAIT_DURATION
    from bgloco.daemon.planner import ScriptedPlannerConfig
    x_gap = 0.98                                         # within the lookahead: a run-up of 3 steps
    line = _line(_terrain([(x_gap, -1.0), (x_gap + 0.3, 0.0)], n=300))
    base = ScriptedPlannerConfig(leap_run_up=0.42, leap_takeoff_margin=0.0)
    off = ScriptedPlanner(TOE, HEEL, base)
    on = ScriptedPlanner(TOE, HEEL, dc_replace(base, leap_run_up_com=0.06))
    for x_c, speeds_up in ((-0.15, True), (0.10, False)):
        obs = _obs(x_c=x_c, vx=0.5, v=0.5)
        a0, a1 = off.plan(obs, line), on.plan(obs, line)
        assert off.last_reason == on.last_reason == "approach", (a0, a1)
        assert (a1.step_x_left, a1.step_x_right, a1.gait) == (a0.step_x_left, a0.step_x_right, Gait.WALK)
        want = (a1.step_x_right - 0.06 - x_c) / GAIT_DURATION
        if speeds_up:
            assert want > a0.v_des and a1.v_des == pytest.approx(want, rel=1e-12), (a0, a1)
        else:
            assert want < a0.v_des and a1.v_des == a0.v_des, (a0, a1)
    fast = ScriptedPlanner(TOE, HEEL, dc_replace(base, leap_run_up_com=-0.5))
    assert fast.plan(_obs(x_c=-0.15, vx=0.5), line).v_des == pytest.approx(base.leap_speed_max)
    assert ScriptedPlannerConfig().leap_run_up_com is None
    with pytest.raises(ValueError, match="leap_run_up_com"):
        ScriptedPlannerConfig(leap_run_up_com=float("nan"))


def test_leap_gather_brings_the_left_foot_up_to_the_take_off_spot():
    """`leap_gather`: on the take-off step (the right foot to the gap's edge) the left foot lands at
    most that far behind it: at the leap the trailing leg then starts less stretched (Tello's hip
    pitch had reached its extension stop at the leap's lift-off, 27 cm behind the CoM); 0 keeps
    the walking step; no foot goes past the edge."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    x_gap = 0.40
    line = _line(_terrain([(x_gap, -1.0), (x_gap + 0.3, 0.0)]))
    base = ScriptedPlanner(TOE, HEEL).plan(_obs(), line)
    pl = ScriptedPlanner(TOE, HEEL, ScriptedPlannerConfig(leap_gather=0.05))
    a = pl.plan(_obs(), line)
    edge = x_gap - TOE - pl.config.edge_margin
    assert a.gait == base.gait == Gait.WALK
    assert a.step_x_right == pytest.approx(edge, abs=RES) and a.step_x_right == base.step_x_right
    assert base.step_x_left < a.step_x_right - 0.05 - 1e-6, "the walking step is already gathered: vacuous"
    assert a.step_x_left == pytest.approx(a.step_x_right - 0.05, abs=1e-9)
    assert a.step_x_left + TOE + pl.config.edge_margin <= x_gap + RES


def test_narrow_gap_is_stepped_over():
    """A gap a walking stride crosses is not leapt (by default); with `leap_stride_max` one whose
    shortest stride over it is longer than that is, and one whose stride is shorter still is not."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    pl = ScriptedPlanner(TOE, HEEL)
    line = _line(_terrain([(0.15, -1.0), (0.22, 0.0)]))
    a = pl.plan(_obs(), line)
    assert a.gait == Gait.WALK
    stride = 0.07 + TOE + HEEL + 2 * pl.config.edge_margin        # this gap's shortest stride over it
    assert stride < pl.config.max_step
    short = ScriptedPlanner(TOE, HEEL, ScriptedPlannerConfig(leap_stride_max=stride - 0.02))
    assert short.plan(_obs(), line).gait == Gait.LEAP, short.last_reason
    long = ScriptedPlanner(TOE, HEEL, ScriptedPlannerConfig(leap_stride_max=stride + 0.02))
    assert long.plan(_obs(), line).gait == Gait.WALK
    for bad in (0.0, float("inf")):
        with pytest.raises(ValueError, match="leap_stride_max"):
            ScriptedPlannerConfig(leap_stride_max=bad)


@pytest.mark.parametrize("dz", [0.15, -0.15])
def test_platform_edge_is_jumped_with_both_feet_on_the_new_level(dz):
    pl = ScriptedPlanner(TOE, HEEL)
    x_edge = 0.12
    line = _line(_terrain([(x_edge, dz)]))
    a = pl.plan(_obs(), line)
    assert a.gait == Gait.JUMP, pl.last_reason
    assert a.step_x_left == a.step_x_right
    assert a.step_x_left - HEEL - pl.config.edge_margin >= x_edge - RES
    # out of reach: walking steps stay on the stance level
    line = _line(_terrain([(0.45, dz)]))
    b = pl.plan(_obs(), line)
    assert b.gait == Gait.WALK
    assert max(b.step_x_left, b.step_x_right) + TOE + pl.config.edge_margin <= 0.45 + RES


def test_jump_up_clearance_keeps_the_approach_further_from_a_higher_edge():
    """jump_up_clearance: before a jump UP, the approach steps end that much further before the edge
    (the crouched knee leans the shank out over the toe: Tello's shank hit the platform's corner
    8 cm ahead of its toe); before a jump down the approach is unchanged."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    x_edge = 0.45
    base = ScriptedPlanner(TOE, HEEL)
    far = ScriptedPlanner(TOE, HEEL, ScriptedPlannerConfig(jump_up_clearance=0.15))
    up = _line(_terrain([(x_edge, 0.15)]))
    a, b = base.plan(_obs(), up), far.plan(_obs(), up)
    assert a.gait == b.gait == Gait.WALK
    edge = x_edge - TOE - base.config.edge_margin
    assert max(a.step_x_left, a.step_x_right) == pytest.approx(edge, abs=2 * RES)
    assert max(b.step_x_left, b.step_x_right) <= edge - 0.15 + 1e-9
    down = _line(_terrain([(x_edge, -0.15)]))
    c, d = base.plan(_obs(), down), far.plan(_obs(), down)
    assert (c.step_x_left, c.step_x_right) == (d.step_x_left, d.step_x_right)


def test_stairs_are_not_jumped():
    """A 0.1 m riser onto a short tread is the stair rule's, not a jump."""
    pl = ScriptedPlanner(TOE, HEEL)
    line = _line(_terrain([(0.15, 0.1), (0.45, 0.2), (0.75, 0.3)]))
    assert pl.plan(_obs(), line).gait == Gait.WALK


# ----------------------------------------------------------------------------- slow
def _run(course, seconds, robot="tello"):
    """run_walking's log of a scripted walk over `course`, its verdict printed."""
    log = run_walking(robot, seconds, course=course, speed=0.5)
    v = log["verdict"]
    print(f"{robot} {course}: verdict {v}, x {log['x'][-1] - log['x'][0]:.2f} m, t {log['t'][-1]:.1f} s, "
          f"{len(log['vetoes'])} safety vetoes {log['vetoes'][:2]}")
    return log


def _eval_course(robot, n, tmp_path, course="gap_0.3"):
    """`bgloco eval --robot R --course C --courses n --seed 0` (daemon and harness over LCM,
    lockstep, scripted planner): its result, and the gaits of each crossing's BG_POLICY actions."""
    import io

    from bgloco.tools import eval_cmd
    from bgloco.tools.log_tools import read_log

    r = eval_cmd.evaluate(robot, n, 0, course=course, jobs=2, json_out=str(tmp_path / "e.json"),
                          log_dir=str(tmp_path / "logs"), out=io.StringIO())
    print(f"{robot} {course}, device seeds 0-{n - 1}:", [(row["seed"], row["success"], row["reason"]) for row in r["runs"]])
    gaits = {}
    for row in r["runs"]:
        if row["success"]:
            log = next((tmp_path / "logs").glob(f"*seed{row['seed']}.lcmlog"))
            gaits[row["seed"]] = {int(m.gait) for _, m in read_log(str(log)).decoded("BG_POLICY")}
    return r, gaits


@pytest.mark.slow
def test_tello_leaps_the_gap_in_most_device_seeds(tmp_path):
    """The product path (`bgloco eval --robot tello --course gap_0.3 --courses 8 --seed 0`): Tello
    crosses gap_0.3 in at least 5 of device seeds 0-7, each crossing with a leap
    (robots/tello/walk.toml: the gap's edges read finer than the height map's samples, the take-off
    with the toe at the edge after a run-up of even steps and a 0.42 m last one). Whether one run
    crosses depends on its device seed (sensor noise), so one run is no measure: seeds 0-47 cross 47
    of 48 (session 32, the landing planned early; 42 in session 30, 36 in session 29, 19 before the
    run-up), seeds 0-7 8 of 8. About 2 minutes on two cores."""
    r, gaits = _eval_course("tello", 8, tmp_path)
    assert r["successes"] >= 5, r["runs"]
    for seed, g in gaits.items():
        assert int(Gait.LEAP) in g, (seed, g)


@pytest.mark.slow
def test_tello_jumps_onto_and_off_the_platform_in_device_seeds(tmp_path):
    """The product path (`bgloco eval --robot tello --course platform_0.15 --courses 8 --seed 0`):
    Tello crosses platform_0.15 in at least 3 of device seeds 0-7, each crossing past both of its
    edges and with jumps. A third of the seeds cross: seeds 0-47 20 of 48, held-out seeds 1000-1031
    7 of 32 (session 30: line feet as spheres, the estimator's height-map rows, the walk 7 mm lower;
    0 of 16 before); seeds 0-7 cross 4 of 8. About 2 minutes on two cores."""
    r, gaits = _eval_course("tello", 8, tmp_path, course="platform_0.15")
    assert r["successes"] >= 3, r["runs"]
    for row in r["runs"]:
        if row["success"]:
            assert row["obstacles"] == ["platform_up", "platform_down"] and all(row["obstacles_passed"]), row
            assert int(Gait.JUMP) in gaits[row["seed"]], (row["seed"], gaits[row["seed"]])


@pytest.mark.slow
def test_digit_leaps_the_gap_scripted():
    """Scripted planner, lockstep in-process: Digit crosses gap_0.3 (judge's success), and with a
    leap, not a walk over it (robots/digit/walk.toml: its leap reach and its trailing foot landing
    beside the leading one)."""
    log = _run("gap_0.3", 30.0, "digit")
    v = log["verdict"]
    assert v is not None and v.status == judge_mod.SUCCESS, v
    assert any(a.gait == Gait.LEAP for _, a in log["ctrl"].actions)


@pytest.mark.slow
def test_mit_humanoid_leaps_the_gap_in_most_device_seeds(tmp_path):
    """The product path (`bgloco eval --robot mit_humanoid --course gap_0.3 --courses 8 --seed 0`:
    daemon and harness over LCM, lockstep, scripted planner): the MIT Humanoid crosses gap_0.3 in at
    least half of device seeds 0-7, each crossing with a leap (robots/mit_humanoid/walk.toml: Digit's
    leap settings). Whether one run crosses depends on its device seed (sensor noise) as for Tello, so
    one in-process run is no measure: seeds 0-7 cross 5 of 8 and seeds 8-23 14 of 16 (session 25);
    in-process seed 0 falls at 1.95 m. About 2 minutes on two cores."""
    r, gaits = _eval_course("mit_humanoid", 8, tmp_path)
    assert r["successes"] >= 4, r["runs"]
    for seed, g in gaits.items():
        assert int(Gait.LEAP) in g, (seed, g)


def _walk_leap_walk(cfg):
    """A Tello walk controller (config `cfg`) whose schedule is walk [0, 0.6), leap [0.6, 1.2)
    (flight 0.8-1.0 s), walk [1.2, 1.8)."""
    from bgloco import robots
    from bgloco.daemon.controller import robot_facts_from_robot
    from bgloco.daemon.schedule import ContactSchedule
    from bgloco.daemon.walk import WalkController

    robot = robots.load("tello")
    ctrl = WalkController(robot_facts_from_robot(robot), robot, cfg)
    sch = ContactSchedule(Foothold([0, 0.1, 0], 0.0), Foothold([0, -0.1, 0], 0.0), 0.0)
    sch.append(BgAction(0.5, 0.2, 0.3, Gait.WALK), Foothold([0.2, 0.1, 0], 0.0), Foothold([0.3, -0.1, 0], 0.0))
    sch.append(BgAction(0.9, 0.6, 0.7, Gait.LEAP), Foothold([0.9, 0.1, 0], 0.0), Foothold([1.0, -0.1, 0], 0.0))
    sch.append(BgAction(0.7, 0.2, 0.4, Gait.WALK), Foothold([1.2, 0.1, 0], 0.0), Foothold([1.4, -0.1, 0], 0.0))
    ctrl.schedule = sch
    return ctrl


def test_flight_drop_lowers_the_height_reference_only_around_flight_actions():
    """`com_height_drop_flight`: zero over walking actions, the full drop inside a leap (after the
    fade-in ramp), faded out after it; off (all zero) by default, so walking is unchanged."""
    cfg = WalkConfig()
    ctrl = _walk_leap_walk(dc_replace(cfg, com_height_drop_flight=0.04, flight_drop_after=0.1, flight_drop_ramp=0.1))
    try:
        tk = np.array([0.3, 0.6, 0.65, 0.8, 1.0, 1.2, 1.25, 1.3, 1.5])   # leap: [0.6, 1.2)
        drop = ctrl._flight_drop(tk)
        np.testing.assert_allclose(drop, [0.0, 0.0, 0.02, 0.04, 0.04, 0.04, 0.02, 0.0, 0.0], atol=1e-12)
        ctrl.config = cfg                               # default: off
        assert not ctrl._flight_drop(tk).any()
    finally:
        ctrl.close()


def test_mpc_landing_lead_puts_a_flight_landing_foot_down_early_in_the_mpc_window():
    """`mpc_landing_lead`: in the MPC's window the foot that ends a leap's flight (the left foot,
    planned down at 1.0 s) stands on its new foothold from that long before its planned
    touch-down, with that foothold's height as the knot's support height; so the ballistic arc
    over the flight is that much shorter. No other knot changes, a jump's landing keeps its time,
    and off (0, the default) the window is the schedule's."""
    from types import SimpleNamespace
    cfg = dc_replace(WalkConfig(), mpc_actual_contact=False, mpc_early_landing=False, mpc_estimator_z=False)
    ctrl = _walk_leap_walk(cfg)
    try:
        t = 0.55
        tk = np.round(np.arange(0.55, 1.56, 0.05), 12)
        est = SimpleNamespace(p_W_contacts=ctrl.schedule.contact_points_W(t))
        now = ctrl.schedule.contact_at(t)
        plain = ctrl._window_with_measured_stance(ctrl.schedule.window(tk), t, est, now)
        ctrl.config = dc_replace(cfg, mpc_landing_lead=0.1)
        led = ctrl._window_with_measured_stance(ctrl.schedule.window(tk), t, est, now)
        tm = 0.5 * (tk[:-1] + tk[1:])
        moved = (tm > 0.9) & (tm < 1.0)                    # the last 0.1 s of the flight (0.8-1.0 s)
        assert moved.sum() == 2
        assert not plain.contact[moved].any()
        np.testing.assert_array_equal(led.contact[moved], [[True, True, False, False]] * 2)
        np.testing.assert_array_equal(led.contact[~moved], plain.contact[~moved])
        np.testing.assert_array_equal(led.p_W[~moved], plain.p_W[~moved])
        landed = plain.p_W[np.flatnonzero(tm > 1.0)[0], :2]          # the left foot's new foothold
        for k in np.flatnonzero(moved):
            np.testing.assert_allclose(led.p_W[k, :2], landed)
            assert led.support_z[k] == pytest.approx(landed[:, 2].mean())
        flight = lambda w: int((~np.asarray(w.contact).any(axis=1)).sum())   # noqa: E731
        assert flight(plain) == 4 and flight(led) == 2
        ground = np.zeros(len(tk))
        _, vz_plain = type(ctrl)._ballistic_flight_ref(tk, plain, ground)
        _, vz_led = type(ctrl)._ballistic_flight_ref(tk, led, ground)
        assert vz_plain.max() == pytest.approx(0.5 * 9.81 * 0.2) and vz_led.max() == pytest.approx(0.5 * 9.81 * 0.1)
        # a jump's landing (both feet, 1.0 s) keeps its planned time
        from bgloco.daemon.schedule import ContactSchedule
        sch = ContactSchedule(Foothold([0, 0.1, 0], 0.0), Foothold([0, -0.1, 0], 0.0), 0.0)
        sch.append(BgAction(0.5, 0.2, 0.3, Gait.WALK), Foothold([0.2, 0.1, 0], 0.0), Foothold([0.3, -0.1, 0], 0.0))
        sch.append(BgAction(0.5, 0.6, 0.6, Gait.JUMP), Foothold([0.9, 0.1, 0], 0.0), Foothold([0.9, -0.1, 0], 0.0))
        ctrl.schedule = sch
        est = SimpleNamespace(p_W_contacts=sch.contact_points_W(t))
        jump = ctrl._window_with_measured_stance(sch.window(tk), t, est, sch.contact_at(t))
        ctrl.config = cfg
        jump_off = ctrl._window_with_measured_stance(sch.window(tk), t, est, sch.contact_at(t))
        assert flight(jump_off) == 4
        np.testing.assert_array_equal(jump.contact, jump_off.contact)
        np.testing.assert_array_equal(jump.p_W, jump_off.p_W)
    finally:
        ctrl.close()
    for bad in (-0.05, 0.2, float("nan")):
        with pytest.raises(ValueError, match="mpc_landing_lead"):
            _walk_leap_walk(dc_replace(cfg, mpc_landing_lead=bad))


def test_landing_limits_bound_the_mpc_only_around_a_flight_landing():
    """`landing_f_max` / `landing_mu`: per-knot MPC bounds from the flight's start to
    `landing_f_max_time` after its planned touch-down (leap at 0.6 s: flight 0.8-1.0 s), none on
    walking knots; off by default (None)."""
    cfg = WalkConfig()
    ctrl = _walk_leap_walk(cfg)
    try:
        tk = np.arange(0.5, 1.51, 0.05)                 # knot midpoints 0.525 ... 1.475
        assert ctrl._landing_limits(tk) == (None, None)
        ctrl.config = dc_replace(cfg, landing_f_max=0.9, landing_mu=0.2, landing_f_max_time=0.2)
        f_max, mu = ctrl._landing_limits(tk)
        tm = 0.5 * (tk[:-1] + tk[1:])
        on = (tm > 0.8) & (tm < 1.2)
        np.testing.assert_allclose(f_max[on], 0.9 * ctrl.mass * 9.81)
        np.testing.assert_allclose(mu[on], 0.2)
        assert np.all(np.isinf(f_max[~on])) and np.all(np.isinf(mu[~on]))
        assert ctrl._landing_limits(np.arange(1.5, 2.01, 0.05)) == (None, None)   # walking only
    finally:
        ctrl.close()


def test_flight_force_weight_applies_only_around_flight_actions():
    """`mpc_q_f_flight`: the MPC's force weight over a leap ([0.6, 1.2)) and `flight_drop_after`
    s after it, the walking weight (mpc.q_f) elsewhere; None when off or with no flight action
    in the horizon (the MPC then uses its own q_f: walking is unchanged)."""
    cfg = WalkConfig()
    ctrl = _walk_leap_walk(dc_replace(cfg, mpc_q_f_flight=0.02, flight_drop_after=0.1))
    try:
        tk = np.arange(0.4, 1.61, 0.05)                 # knot midpoints 0.425 ... 1.575
        tm = 0.5 * (tk[:-1] + tk[1:])
        w = ctrl._flight_force_weight(tk)
        on = (tm > 0.6) & (tm < 1.3)
        np.testing.assert_allclose(w[on], 0.02)
        np.testing.assert_allclose(w[~on], cfg.mpc.q_f)
        assert ctrl._flight_force_weight(np.arange(1.5, 2.01, 0.05)) is None   # walking only
        ctrl.config = cfg                               # default: off
        assert ctrl._flight_force_weight(tk) is None
    finally:
        ctrl.close()


# ----------------------------------------------------------------------------- jump down
def _down_line(x_edge, dz=-0.15):
    return _line(_terrain([(x_edge, dz)]))


def test_jump_down_reach_waits_for_the_edge_before_a_jump_down_only():
    """`jump_down_reach`: a jump down is taken only once its landing is within that reach of the
    stance foot (the take-off then comes from the edge), a jump up keeps `jump_reach`; None
    (default) is `jump_reach` for both."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    x_edge = 0.12                                   # landing 0.12 + heel + margins = 0.255 ahead
    base = ScriptedPlanner(TOE, HEEL)
    near = ScriptedPlanner(TOE, HEEL, ScriptedPlannerConfig(jump_down_reach=0.24))
    assert base.plan(_obs(), _down_line(x_edge)).gait == Gait.JUMP
    a = near.plan(_obs(), _down_line(x_edge))
    assert a.gait == Gait.WALK, near.last_reason
    assert max(a.step_x_left, a.step_x_right) + TOE + near.config.edge_margin <= x_edge + RES
    assert near.plan(_obs(), _line(_terrain([(x_edge, 0.15)]))).gait == Gait.JUMP
    assert near.plan(_obs(), _down_line(x_edge - 0.03)).gait == Gait.JUMP


def test_jump_down_time_over_sets_the_speed_that_carries_the_com_over_the_landing():
    """`jump_down_time_over` T: a jump down's v_des = (x_land - x_c) / T (x_c: the CoM's x in the
    stance frame), so the CoM is over the new feet at the touch-down; a jump up keeps x / 0.6 s."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    pl = ScriptedPlanner(TOE, HEEL, ScriptedPlannerConfig(jump_down_time_over=0.4))
    obs = _obs(x_c=-0.05)
    a = pl.plan(obs, _down_line(0.12))
    assert a.gait == Gait.JUMP
    assert a.v_des == pytest.approx((a.step_x_left - (-0.05)) / 0.4, rel=1e-9)
    b = pl.plan(obs, _line(_terrain([(0.12, 0.15)])))
    assert b.gait == Gait.JUMP and b.v_des == pytest.approx(b.step_x_left / 0.6, rel=1e-9)


def test_jump_down_gather_brings_the_left_foot_beside_the_take_off_foot():
    """`jump_down_gather` g: on the walking step after which the jump down is in reach of the new
    right foothold, the left foot lands at most g behind it (0: beside it): both feet take off
    from the edge. A step after which the jump is still out of reach is a walking step."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    cfg = ScriptedPlannerConfig(jump_down_reach=0.27, jump_down_gather=0.0)
    x_edge = 0.45
    base = ScriptedPlanner(TOE, HEEL, dc_replace(cfg, jump_down_gather=None)).plan(_obs(), _down_line(x_edge))
    pl = ScriptedPlanner(TOE, HEEL, cfg)
    a = pl.plan(_obs(), _down_line(x_edge))
    assert a.gait == base.gait == Gait.WALK
    assert base.step_x_left < base.step_x_right - 0.05, "the walking step is already gathered: vacuous"
    assert a.step_x_right == base.step_x_right
    assert a.step_x_left == pytest.approx(a.step_x_right, abs=1e-12)
    far = pl.plan(_obs(), _down_line(1.0))          # the jump still out of reach after this step
    assert far.step_x_left < far.step_x_right - 0.05
    with pytest.raises(ValueError, match="jump_down_gather = -0.1 must be >= 0"):
        ScriptedPlannerConfig(jump_down_gather=-0.1)


def _flight_window(levels, n_before=4, n_flight=4, n_after=2, dt=0.05):
    """A window of supported / flight / supported knots: contact rows and a support line."""
    from types import SimpleNamespace
    n = n_before + n_flight + n_after
    contact = np.ones((n, 4), bool)
    contact[n_before:n_before + n_flight] = False
    tk = 1.0 + dt * np.arange(n + 1)
    z_a, z_b = levels
    ground = np.where(np.arange(n + 1) < n_before, z_a, z_b).astype(float)
    ground[n_before:n_before + n_flight] = np.linspace(z_a, z_b, n_flight + 1)[:-1]   # the support line
    return SimpleNamespace(contact=contact), tk, ground, (n_before, n_before + n_flight)


@pytest.mark.parametrize("z_b", [-0.15, 0.0, 0.15])
def test_ballistic_flight_reference_is_a_free_fall_between_the_two_levels(z_b):
    """`flight_ground_ballistic`: over a flight phase the height reference is the ballistic arc
    that leaves the level before it and reaches the level after it in the flight's time, with
    its own vertical velocity (z'' = -g; dz/dt the returned v_z); the knots outside keep theirs
    and v_z 0. "down" leaves a level or upward flight on the support line, "not_up" an upward one."""
    from bgloco.daemon.walk import WalkController
    g = 9.81
    window, tk, ground, (k0, k1) = _flight_window((0.0, z_b))
    z, vz = WalkController._ballistic_flight_ref(tk, window, ground)
    t_a, T = tk[k0], tk[k1] - tk[k0]
    tt = tk[k0:k1 + 1] - t_a
    assert z[k0] == pytest.approx(0.0, abs=1e-12) and z[k1] == pytest.approx(z_b, abs=1e-12)
    np.testing.assert_allclose(z[k0:k1 + 1], z[k0] + vz[k0] * tt - 0.5 * g * tt ** 2, atol=1e-12)
    np.testing.assert_allclose(vz[k0:k1 + 1], vz[k0] - g * tt, atol=1e-12)
    assert vz[k0] == pytest.approx(z_b / T + 0.5 * g * T, rel=1e-12)
    out = np.r_[0:k0, k1 + 1:len(tk)]
    np.testing.assert_array_equal(z[out], ground[out])
    assert not vz[out].any()
    zd, vzd = WalkController._ballistic_flight_ref(tk, window, ground, "down")
    if z_b < 0.0:
        np.testing.assert_array_equal(zd, z)
    else:
        assert vzd is None and np.array_equal(zd, ground)
    zn, vzn = WalkController._ballistic_flight_ref(tk, window, ground, "not_up")
    if z_b <= 0.0:
        np.testing.assert_array_equal(zn, z)
    else:
        assert vzn is None and np.array_equal(zn, ground)
    with pytest.raises(ValueError, match="which = 'up'"):
        WalkController._ballistic_flight_ref(tk, window, ground, "up")
    # no flight with support on both sides in the window: unchanged
    stance = type(window)(contact=np.ones_like(window.contact))
    assert WalkController._ballistic_flight_ref(tk, stance, ground)[1] is None


def test_make_reference_carries_a_vertical_velocity_reference():
    """`make_reference(..., v_z=)`: the reference's vertical velocity per boundary (default 0);
    a wrong shape is a clear error."""
    from bgloco.daemon import mpc as M
    tk = np.arange(11) * 0.05
    state = M.SrbState(np.array([0.0, 0.0, 0.6]), np.eye(3), np.zeros(3), np.zeros(3))
    vz = np.linspace(0.5, -0.5, 11)
    ref = M.make_reference(tk, state, 0.5, 0.0, 0.6, np.zeros(11), v_z=vz)
    np.testing.assert_array_equal(ref.v_WC[:, 2], vz)
    assert not M.make_reference(tk, state, 0.5, 0.0, 0.6, np.zeros(11)).v_WC[:, 2].any()
    with pytest.raises(ValueError, match=r"v_z must be \(11,\) finite"):
        M.make_reference(tk, state, 0.5, 0.0, 0.6, np.zeros(11), v_z=np.zeros(10))


@pytest.mark.parametrize("dz", [-0.15, 0.15])
def test_flight_swing_down_options_act_on_a_landing_onto_a_lower_level_only(dz):
    """`swing_clearance_flight_down` and `swing_td_depth_flight_down`: a flight's landing swing
    onto a level 0.15 m lower has that apex over the level it leaves and aims that far (plus
    `swing_td_depth`) below its foothold; a jump up keeps the flight's sums."""
    from bgloco.daemon.schedule import SwingPhase
    cfg = dc_replace(WalkConfig(), swing_clearance=0.12, swing_clearance_step=-0.05, swing_clearance_flight=0.0,
                     swing_td_depth=0.015, swing_td_depth_flight=0.08,
                     swing_clearance_flight_down=0.02, swing_td_depth_flight_down=0.03)
    start = Foothold(np.array([0.0, 0.1, 0.15]), 0.0)
    target = Foothold(np.array([0.3, 0.1, 0.15 + dz]), 0.0)
    phase = SwingPhase(0, 1.0, 1.3, start, target)
    traj = swing_target_of(cfg, phase, flight=True, z0=0.15)
    if dz < 0:
        assert traj.z_apex == pytest.approx(0.15 + 0.02, abs=1e-12)
        assert traj.p_target_W[2] == pytest.approx(0.0 - 0.015 - 0.03, abs=1e-12)
    else:
        assert traj.z_apex == pytest.approx(0.30 - 0.015 - 0.08 + 0.12 - 0.05, abs=1e-12)   # over the aim point
        assert traj.p_target_W[2] == pytest.approx(0.30 - 0.015 - 0.08, abs=1e-12)
