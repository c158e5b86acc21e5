"""`bgloco log summary`: counts, rates, gaps and duration of a log with known timestamps."""

from __future__ import annotations

import json
import subprocess
import sys

import lcm
import numpy as np
import pytest

from bgloco.tools import log_tools


def write_log(path, events):
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for utime, channel, data in events:
        log.write_event(utime, channel, data)
    log.close()


@pytest.fixture
def known_log(tmp_path):
    t0 = 1_000_000_000
    events = []
    # A: 1 kHz for 1 s (1001 messages) with one 10 ms gap (9 messages missing after t = 0.5 s)
    for i in range(1001):
        if 501 <= i <= 509:
            continue
        events.append((t0 + i * 1000, "A", b"x" * 10))
    # B: 100 Hz, 101 messages, regular
    for i in range(101):
        events.append((t0 + i * 10_000, "B", b"yy"))
    # C: a single message
    events.append((t0 + 250_000, "C", b"z"))
    events.sort()
    path = tmp_path / "known.lcmlog"
    write_log(path, events)
    return path


def test_summary_counts_rates_gaps(known_log):
    s = log_tools.summarize_log(known_log)
    assert s.events == 992 + 101 + 1
    assert s.duration_s == pytest.approx(1.0)
    a, b, c = s.channel("A"), s.channel("B"), s.channel("C")
    assert a.count == 992 and a.bytes == 9920
    assert a.median_period_s == pytest.approx(1e-3)
    assert a.max_gap_s == pytest.approx(10e-3)
    assert a.max_gap_at_s == pytest.approx(0.510)
    assert a.gaps_over_3x_median == 1
    assert a.rate_hz == pytest.approx(991 / 1.0)
    assert b.count == 101 and b.rate_hz == pytest.approx(100.0)
    assert b.gaps_over_3x_median == 0 and b.max_gap_s == pytest.approx(0.01)
    assert c.count == 1 and c.rate_hz == 0.0 and c.first_s == pytest.approx(0.25)
    assert s.counts() == {"A": 992, "B": 101, "C": 1}


def test_summary_cli_writes_json(known_log, tmp_path):
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "summary", str(known_log),
                        "--json", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "A" in r.stdout and "992" in r.stdout
    data = json.loads(out.read_text())
    assert {c["channel"]: c["count"] for c in data["channels"]} == {"A": 992, "B": 101, "C": 1}


def test_summary_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        log_tools.summarize_log(tmp_path / "nope.lcmlog")


def test_empty_log(tmp_path):
    path = tmp_path / "empty.lcmlog"
    write_log(path, [])
    s = log_tools.summarize_log(path)
    assert s.events == 0 and s.channels == ()


# ---------------------------------------------------------------------------- export / plot
def _truth_msg(robot, seq, x=0.0, contact=(True, True)):
    from bgloco.messages import bglcm

    m = bglcm.sim_truth_t()
    m.utime, m.seq = seq * 2000, seq
    qpos = list(robot.qpos_nominal)
    qpos[0] += x
    m.nq, m.qpos = len(qpos), qpos
    m.nv, m.qvel = robot.nv, [0.0] * robot.nv
    m.p_WCoM, m.v_WCoM = [x, 0.0, 0.6], [0.0, 0.0, 0.0]
    m.foot_contact = list(contact)
    return m.encode()


def test_export_csv_flattens_arrays_with_index_suffixes(tmp_path):
    from bgloco.messages import bglcm

    events = []
    for i, n in enumerate((2, 3)):                      # variable-length: the union of columns
        hm = bglcm.heightmap_t()
        hm.utime, hm.seq, hm.origin, hm.yaw, hm.resolution = 10 * i, i, [1.0, 2.0, 3.0], 0.5, 0.05
        hm.num_samples, hm.heights = n, [0.1 * k for k in range(n)]
        events.append((1_000_000 + 1000 * i, "BG_HEIGHTMAP", hm.encode()))
    plan = bglcm.mpc_plan_t()
    plan.num_knots, plan.num_contacts = 2, 2
    plan.t_knot = [0.0, 0.05]
    plan.p_WCoM = plan.rpy_WB = plan.v_WCoM = plan.w_B = [[0.0] * 3] * 2
    plan.f_W = [[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], [[7.0, 8.0, 9.0], [10.0, 11.0, 12.0]]]
    plan.contact = [[True, False], [False, True]]
    events.append((1_003_000, "BG_MPC_PLAN", plan.encode()))
    events.append((1_000_000, "BGLOCO_RUN_CONFIG", b'{"sim": {"robot": "tello"}}'))
    events.append((1_004_000, "SOMETHING_ELSE", b"xyz"))
    events.sort()
    path = tmp_path / "x.lcmlog"
    write_log(path, events)
    written = log_tools.export_csv(path, tmp_path / "csv")
    assert set(written) == {"BG_HEIGHTMAP", "BG_MPC_PLAN", "BGLOCO_RUN_CONFIG"}
    import csv

    rows = list(csv.DictReader(open(written["BG_HEIGHTMAP"])))
    assert len(rows) == 2
    assert [k for k in rows[0] if k.startswith("heights_")] == ["heights_0", "heights_1", "heights_2"]
    assert rows[0]["heights_2"] == "" and float(rows[1]["heights_2"]) == pytest.approx(0.2)
    assert float(rows[1]["log_time_s"]) == pytest.approx(0.001)
    assert rows[0]["origin_1"] == "2.0" and rows[1]["num_samples"] == "3"
    prow = next(csv.DictReader(open(written["BG_MPC_PLAN"])))
    assert prow["f_W_1_0_2"] == "9.0" and prow["contact_0_1"] == "0" and prow["contact_1_1"] == "1"
    assert json.loads(written["BGLOCO_RUN_CONFIG"].read_text()) == {"sim": {"robot": "tello"}}


def test_plot_writes_every_figure_and_names_what_is_missing(tmp_path):
    try:
        from bgloco import robots
        robot = robots.load("tello")
    except Exception as exc:  # the robot loader is another engineer's
        pytest.skip(f"tello unavailable: {exc}")
    from bgloco.messages import bglcm

    events = [(1_000_000, "BGLOCO_RUN_CONFIG",
               json.dumps({"sim": {"robot": "tello", "course": "flat", "seed": 0, "mode": "lockstep",
                                   "controller": "hold"}}).encode())]
    for k in range(200):
        t = 1_000_000 + 2000 * k
        st = bglcm.joint_state_t()
        st.seq, st.utime, st.num_joints = k, 2000 * k, 18
        st.q = st.qd = st.tau = [0.0] * 18
        events.append((t, "BG_JOINT_STATE", st.encode()))
        c = bglcm.joint_command_t()
        c.seq, c.state_seq, c.num_joints = k, k, 18
        c.q_des = c.qd_des = c.kp = c.kd = c.tau_ff = [0.0] * 18
        events.append((t + 300 + 10 * (k % 7), "BG_JOINT_COMMAND", c.encode()))
        events.append((t + 50, "BG_SIM_TRUTH", _truth_msg(robot, k, x=0.001 * k,
                                                           contact=(k % 50 < 25, True))))
        if k % 10 == 0:
            s = bglcm.status_t()
            s.utime, s.tick, s.period, s.last_runtime, s.max_runtime = 2000 * k, k + 1, 0.002, 3e-4, 5e-4
            events.append((t + 400, "BG_STATUS", s.encode()))
    events.sort()
    path = tmp_path / "run.lcmlog"
    write_log(path, events)
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "plot", str(path), "--out",
                        str(tmp_path / "png")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    pngs = sorted((tmp_path / "png").glob("log_*.png"))
    assert [p.name for p in pngs] == ["log_com.png", "log_crossing.png", "log_footsteps.png",
                                      "log_forces.png", "log_tick_time.png"]
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000
    # the latency the figure reports comes from the receive times: 0.30-0.36 ms here
    lat = log_tools._state_command_latency(log_tools.read_log(path))
    assert lat.size == 200 and lat.min() == pytest.approx(3e-4) and lat.max() == pytest.approx(3.6e-4)
    # the left foot lifts off and lands again: 4 touchdowns (incl. the first sample)
    feet = log_tools._feet_from_truth(log_tools.read_log(path).decoded("BG_SIM_TRUTH"), "tello", [])
    assert len(feet["left"]["touchdowns"]) == 4 and len(feet["right"]["touchdowns"]) == 1
    assert feet["left"]["p"][-1, 0] - feet["left"]["p"][0, 0] == pytest.approx(0.199, abs=1e-6)


def test_plot_and_export_missing_file(tmp_path):
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "plot", str(tmp_path / "nope")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no log file" in r.stderr


def test_contact_runs_are_the_true_spans_of_a_flag():
    """The crossing figure's contact bars: one (start, end) per run of True, ending at the next
    sample's time (a contact held over the whole last sample interval)."""
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert log_tools._runs(t, [False, True, True, False, True, True]) == [(0.1, 0.3), (0.4, 0.5)]
    assert log_tools._runs(t, [True, False, False, False, False, True]) == [(0.0, 0.1), (0.5, 0.5)]
    assert log_tools._runs(t, [False] * 6) == []
    assert log_tools._runs(np.zeros(0), []) == []


def test_crossing_figure_draws_the_planned_and_actual_contacts(tmp_path):
    """Per toe/heel point one row of planned contact spans (MPC plan knot 0), per foot one of
    actual ones (truth), drawn at the CoM's x; a span with no planned contact is shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bgloco.messages import bglcm

    def rec(msg, utime):
        msg.utime = utime
        return (utime, bglcm.__dict__[type(msg).__name__].decode(msg.encode()))

    truth, plans = [], []
    for k in range(100):                               # CoM x = t (1 m/s); left foot down for t < 0.5
        m = bglcm.sim_truth_t()
        m.nq, m.qpos, m.nv, m.qvel = 0, [], 0, []
        m.p_WCoM, m.v_WCoM, m.foot_contact = [0.01 * k, 0.0, 0.6], [1.0, 0.0, 0.0], [k < 50, True]
        truth.append(rec(m, 10_000 * k))
        if k % 10 == 0:
            p = bglcm.mpc_plan_t()
            p.num_knots, p.num_contacts, p.t_knot = 1, 4, [0.0]
            p.p_WCoM = p.rpy_WB = p.v_WCoM = p.w_B = [[0.0, 0.0, 0.6]]
            p.f_W = [[[0.0] * 3] * 4]
            p.contact = [[k < 50, k < 50, k < 30, k < 30]]   # flight from t = 0.5 s
            plans.append(rec(p, 10_000 * k))
    fig = log_tools._crossing_figure(plt, "t", None, "no course", truth, [], plans, [], {})
    ax = fig.axes[3]
    bars = {lab.get_text(): None for lab in ax.get_yticklabels()}
    assert list(bars) == ["right (actual)", "left (actual)", "R heel (plan)", "R toe (plan)",
                          "L heel (plan)", "L toe (plan)"]
    rows = sorted(ax.collections, key=lambda c: -c.get_paths()[0].vertices[:, 1].mean())
    spans = [[(round(p.vertices[:, 0].min(), 3), round(p.vertices[:, 0].max(), 3)) for p in c.get_paths()]
             for c in rows]
    assert spans[0] == [(0.0, 0.5)] and spans[2] == [(0.0, 0.3)]          # L toe plan; R toe plan
    assert spans[4] == [(0.0, 0.5)] and spans[5] == [(0.0, 0.99)]         # left, right actual
    shaded = [p for p in ax.patches if p.get_facecolor()[3] < 0.5]
    assert len(shaded) == 1 and shaded[0].get_x() == pytest.approx(0.5)   # the flight span
    plt.close(fig)


def test_feet_from_truth_with_a_carried_box():
    """A carried box adds its free joint (7 qpos) after the robot's: the feet come from the
    robot's part, the same as without the box; any other size is named as missing."""
    try:
        from bgloco import robots
        robot = robots.load("tello")
    except Exception as exc:  # the robot loader is another engineer's
        pytest.skip(f"tello unavailable: {exc}")
    from bgloco.messages import bglcm

    plain, boxed, odd = [], [], []
    for k in range(5):
        m = bglcm.sim_truth_t.decode(_truth_msg(robot, k, x=0.01 * k))
        plain.append((k, m))
        b = bglcm.sim_truth_t.decode(_truth_msg(robot, k, x=0.01 * k))
        b.qpos = list(b.qpos) + [0.3, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]
        b.nq = len(b.qpos)
        boxed.append((k, b))
        o = bglcm.sim_truth_t.decode(_truth_msg(robot, k))
        o.qpos, o.nq = list(o.qpos) + [0.0], len(o.qpos) + 1
        odd.append((k, o))
    a = log_tools._feet_from_truth(plain, "tello", [])
    b = log_tools._feet_from_truth(boxed, "tello", [])
    np.testing.assert_array_equal(a["left"]["p"], b["left"]["p"])
    np.testing.assert_array_equal(a["right"]["touchdowns"], b["right"]["touchdowns"])
    missing = []
    assert log_tools._feet_from_truth(odd, "tello", missing) == {} and "nq" in missing[0]
