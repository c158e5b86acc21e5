"""`bgloco log flights`: flight phases, take-off and landing states from a log with a known truth."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import lcm
import pytest

from bgloco.tools import log_flights

DT = 0.002          # s between truth samples (utime steps of 2 ms)


def _write_log(path, events):
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for utime, channel, data in events:
        log.write_event(utime, channel, data)
    log.close()


def _contact(k: int) -> tuple[bool, bool]:
    """Both down, then the right alone (k 20-39), a flight (k 40-59) with a 2 ms graze of the right
    foot at k 50, the left lands (k 60), the right joins at k 80; a 2 ms blip in the air at k 100."""
    if k == 50:
        return (False, True)
    if 40 <= k < 60:
        return (False, False)
    if k == 100:
        return (False, False)
    if 20 <= k < 40:
        return (False, True)
    if 60 <= k < 80:
        return (True, False)
    return (True, True)


def _base_x(k: int) -> float:
    return 0.01 * k


def _com_x(k: int) -> float:
    return _base_x(k) + 0.05 + 0.001 * k


@pytest.fixture(scope="module")
def tello():
    try:
        from bgloco import robots
        return robots.load("tello")
    except Exception as exc:  # the robot loader is another engineer's
        pytest.skip(f"tello unavailable: {exc}")


def _pose(robot, left_hip_pitch: float = 0.0) -> list[float]:
    """The nominal qpos, with the left hip pitch moved by this (the feet then differ in x)."""
    import mujoco

    qpos = list(robot.qpos_nominal)
    j = mujoco.mj_name2id(robot.mj_model, mujoco.mjtObj.mjOBJ_JOINT, "left_hip_pitch")
    qpos[int(robot.mj_model.jnt_qposadr[j])] += left_hip_pitch
    return qpos


def _sole_offsets(robot, left_hip_pitch: float = 0.0) -> dict[str, float]:
    """x of each foot's sole midpoint (toe and heel sites' mean) less the base x in `_pose`
    (MuJoCo forward kinematics here, independent of the tool's reading)."""
    import mujoco

    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = _pose(robot, left_hip_pitch)
    mujoco.mj_kinematics(m, d)
    out = {}
    for side in ("left", "right"):
        f = getattr(robot.config.feet, side)
        mid = 0.5 * (d.site_xpos[robot.mj_site_id[f.toe]] + d.site_xpos[robot.mj_site_id[f.heel]])
        out[side] = float(mid[0] - d.qpos[0])
    return out


def _make_log(path, tello, contact, left_hip_pitch: float = 0.0):
    """A log of 150 truth samples, the base moving along x in `_pose`, the feet down per contact(k)."""
    from bgloco.messages import bglcm

    events = [(1_000_000, "BGLOCO_RUN_CONFIG",
               json.dumps({"sim": {"robot": "tello", "course": "gap_0.3", "seed": 7}}).encode())]
    for k in range(150):
        m = bglcm.sim_truth_t()
        m.utime, m.seq = int(round(k * DT * 1e6)), k
        qpos = _pose(tello, left_hip_pitch)
        qpos[0] += _base_x(k)
        m.nq, m.qpos = len(qpos), qpos
        m.nv, m.qvel = tello.nv, [0.0] * tello.nv
        m.p_WCoM = [_com_x(k), 0.0, 0.6 + 0.001 * k]
        m.v_WCoM = [1.0 + 0.01 * k, 0.0, 0.5 - 0.01 * k]
        m.foot_contact = list(contact(k))
        m.judge = m.JUDGE_FAILURE if k == 149 else m.JUDGE_RUNNING
        m.reason = "torso too low" if k == 149 else ""
        m.distance = 1.25
        events.append((1_000_100 + m.utime, "BG_SIM_TRUTH", m.encode()))
    _write_log(path, events)
    return path


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory, tello):
    return _make_log(tmp_path_factory.mktemp("flights") / "leap.lcmlog", tello, _contact, left_hip_pitch=0.3)


def test_a_two_foot_jump_is_read_against_the_right_foot(tmp_path, tello):
    """Both feet leave together (k 30) and land together (k 70): "both", states against the right
    foot, no single support."""
    off = _sole_offsets(tello, 0.3)
    assert abs(off["left"] - off["right"]) > 0.05, off      # the feet apart in x: which one is read shows
    path = _make_log(tmp_path / "jump.lcmlog", tello, lambda k: (False, False) if 30 <= k < 70 else (True, True),
                     left_hip_pitch=0.3)
    (f,) = log_flights.read_flights(path).flights
    assert f.takeoff_foot == f.landing_foot == "both"
    assert math.isnan(f.support_s) and f.support_start is None
    assert f.takeoff.dx == pytest.approx(_com_x(29) - _base_x(29) - off["right"], abs=1e-9)
    assert f.landing.dx == pytest.approx(_com_x(70) - _base_x(70) - off["right"], abs=1e-9)
    assert f.step == pytest.approx(_base_x(70) - _base_x(29), abs=1e-9)


def test_one_flight_with_its_take_off_and_landing_states(flight_log, tello):
    off = _sole_offsets(tello, 0.3)
    assert abs(off["left"] - off["right"]) > 0.05, off      # the feet apart in x: which one is read shows
    r = log_flights.read_flights(flight_log)
    assert (r.robot, r.course, r.seed) == ("tello", "gap_0.3", 7)
    assert r.verdict == "failure: torso too low" and r.distance_m == pytest.approx(1.25)
    # the 2 ms graze at k 50 does not split the flight; the 2 ms blip at k 100 is no flight
    assert len(r.flights) == 1, r.flights
    f = r.flights[0]
    assert f.t_takeoff == pytest.approx(40 * DT) and f.t_touchdown == pytest.approx(60 * DT)
    assert f.duration == pytest.approx(20 * DT)
    assert f.takeoff_foot == "right" and f.landing_foot == "left"
    assert f.support_s == pytest.approx(20 * DT)           # the right foot alone from k 20 to 40
    # relative states: the CoM against the take-off foot (right) at k 20 and k 39, the landing
    # foot (left) at k 60
    for state, k, side in ((f.support_start, 20, "right"), (f.takeoff, 39, "right"), (f.landing, 60, "left")):
        foot_x = _base_x(k) + off[side]
        assert state.t == pytest.approx(k * DT)
        assert state.foot_x == pytest.approx(foot_x, abs=1e-9)
        assert state.dx == pytest.approx(_com_x(k) - foot_x, abs=1e-9)
        assert state.vx == pytest.approx(1.0 + 0.01 * k) and state.vz == pytest.approx(0.5 - 0.01 * k)
    assert f.step == pytest.approx(_base_x(60) + off["left"] - _base_x(39) - off["right"], abs=1e-9)


def test_min_flight_decides_what_counts(flight_log):
    # with no minimum the graze splits the flight in two and the blip is a third
    r = log_flights.read_flights(flight_log, min_flight=0.0)
    assert [round(f.t_takeoff / DT) for f in r.flights] == [40, 51, 100]
    assert r.flights[0].landing_foot == "right" and r.flights[0].duration == pytest.approx(10 * DT)
    # a minimum longer than the whole flight leaves none
    assert log_flights.read_flights(flight_log, min_flight=0.05).flights == ()
    with pytest.raises(ValueError, match="min-flight"):
        log_flights.read_flights(flight_log, min_flight=-1.0)


def test_cli_table_json_and_the_error_for_a_log_without_truth(flight_log, tmp_path):
    out = tmp_path / "flights.json"
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "flights", str(flight_log),
                        "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    row = [ln for ln in r.stdout.splitlines() if ln.startswith("leap.lcmlog")]
    assert len(row) == 1 and "failure: torso too low" in row[0] and " right " in row[0] and " left " in row[0]
    d = json.loads(out.read_text())
    assert "machine" in d and d["min_flight_s"] == 0.02
    (f,) = d["runs"][0]["flights"]
    assert f["takeoff_foot"] == "right" and math.isclose(f["duration"], 20 * DT)
    assert d["runs"][0]["distance_m"] == pytest.approx(1.25) and d["runs"][0]["seed"] == 7
    # a log with no truth (a robot's log) is refused, naming the channel
    bare = tmp_path / "robot.lcmlog"
    _write_log(bare, [(1_000_000, "BG_STATUS", b"")])
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "flights", str(bare), "--robot", "tello"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "BG_SIM_TRUTH" in r.stderr, r.stderr
