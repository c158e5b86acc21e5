"""`bgloco sim`: orchestration of harness + daemon processes over a private LCM URL.

Uses a protocol-exact fake harness (this file run as a script: the lockstep/real-time
exchange of docs/sim_protocol.md with a trivial plant) so the orchestration, the daemon
process, the log and the summary merge are tested without MuJoCo; and, when
`bgloco harness` is registered, the real end-to-end run on Tello.
"""

from __future__ import annotations

import argparse
import json
import random
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve()


# ----------------------------------------------------------------------------- fake harness
def fake_harness_main(argv=None) -> int:
    """A minimal harness speaking the protocol: IMU, JOINT_STATE (seq n), SIM_TRUTH; waits for
    the command with state_seq == n (lockstep) or runs on the wall clock (realtime)."""
    import signal

    stop = [False]  # a stop request may arrive during the (slow, cold-cache) imports below
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    import numpy as np

    from bgloco.daemon.controller import robot_facts
    from bgloco.messages import bglcm, channels, connect, decode, joint_order_hash

    p = argparse.ArgumentParser()
    for flag in ("--robot", "--course", "--mode", "--summary-json"):
        p.add_argument(flag)
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float)
    args, _ = p.parse_known_args(argv)
    robot = robot_facts(args.robot)
    n = robot.num_joints
    lc = connect()
    got = {}

    def on_cmd(_c, data):
        m = decode(bglcm.joint_command_t, data)
        got[m.state_seq] = m

    lc.subscribe(channels.JOINT_COMMAND, on_cmd)
    q = robot.q_nominal + 0.05          # starts displaced; the hold PD pulls it back
    qd = np.zeros(n)
    T = 0.002
    steps = int(round(args.duration / T))
    published = {channels.IMU: 0, channels.JOINT_STATE: 0, channels.SIM_TRUTH: 0}
    lost = ""
    t0 = time.monotonic()
    for k in range(steps):
        if stop[0]:
            break
        utime = k * 2000 if args.mode == "lockstep" else int(time.monotonic() * 1e6)
        imu = bglcm.imu_t()
        imu.utime, imu.seq, imu.quat, imu.gyro, imu.accel = utime, k, [1, 0, 0, 0], [0] * 3, [0, 0, 9.81]
        lc.publish(channels.IMU, imu.encode())
        js = bglcm.joint_state_t()
        js.utime, js.seq, js.joint_order_hash, js.num_joints = utime, k, joint_order_hash(robot.joint_names), n
        js.q, js.qd, js.tau = q.tolist(), qd.tolist(), [0.0] * n
        lc.publish(channels.JOINT_STATE, js.encode())
        tr = bglcm.sim_truth_t()
        tr.utime, tr.seq, tr.nq, tr.qpos, tr.nv, tr.qvel = utime, k, n, q.tolist(), n, qd.tolist()
        tr.p_WCoM = tr.v_WCoM = [0.0] * 3
        tr.foot_contact = [True, True]
        tr.distance = 0.001 * k
        lc.publish(channels.SIM_TRUTH, tr.encode())
        for ch in published:
            published[ch] += 1
        cmd = None
        if args.mode == "lockstep":
            deadline = time.monotonic() + 5.0
            while k not in got:
                if time.monotonic() > deadline:
                    lost = f"daemon lost at seq {k}"
                    break
                lc.handle_timeout(100)
            if lost:
                break
            cmd = got.pop(k)
        else:
            while lc.handle_timeout(0) > 0:
                pass
            if got:
                cmd = got[max(got)]
                got.clear()
            sleep = t0 + (k + 1) * T - time.monotonic()
            if sleep > 0:
                time.sleep(sleep)
        if cmd is not None:  # unit-inertia joints, firmware PD law
            tau = (np.array(cmd.kp) * (np.array(cmd.q_des) - q) + np.array(cmd.kd) * (np.array(cmd.qd_des) - qd)
                   + np.array(cmd.tau_ff))
            qd = qd + T * tau / 0.05
            q = q + T * qd
    err = float(np.max(np.abs(q - robot.q_nominal)))
    Path(args.summary_json).write_text(json.dumps({
        "success": not lost, "reason": lost, "distance": 0.001 * max(0, k), "sim_time": (k + 1) * T,
        "published": published, "final_pose_error": err}))
    return 0


# ----------------------------------------------------------------------------- tests
def run_sim(tmp_path, *extra, mode="lockstep", duration=0.5, fake=True, timeout=90):
    log = tmp_path / "run.lcmlog"
    out = tmp_path / "summary.json"
    cmd = [sys.executable, "-m", "bgloco.tools.sim_cmd", "--robot", "tello", "--course", "flat",
           "--mode", mode, "--duration", str(duration), "--log", str(log), "--summary-json", str(out),
           "--quiet", *extra]
    if fake:
        cmd += ["--harness-cmd", f"{sys.executable} {HERE}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    return r, (json.loads(out.read_text()) if out.exists() else None), log


def robots_ready() -> bool:
    try:
        from bgloco.daemon.controller import robot_facts

        robot_facts("tello")
        return True
    except Exception:
        return False


needs_robot = pytest.mark.skipif(not robots_ready(), reason="bgloco.robots.load('tello') does not work yet")


@needs_robot
def test_sim_lockstep_with_fake_harness_logs_every_message(tmp_path):
    r, s, log = run_sim(tmp_path, duration=0.5)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "bgloco sim" in r.stdout and "tick" in r.stdout
    assert s["success"] is True and s["error"] == ""
    d, h = s["daemon"], s["harness"]
    assert d["ticks"] == 250 and d["commands"] == 250 and d["rejects"] == 0
    assert d["controller_ticks"] == 250 and d["damping_ticks"] == 0
    assert h["final_pose_error"] < 0.05          # the hold PD pulled the joints back
    assert s["sim_time_s"] == pytest.approx(0.5)
    assert s["tick_runtime_p99_s"] > 0 and s["overruns"] is not None
    lc = s["log_check"]
    assert lc["complete"], lc
    assert lc["channels"]["BG_JOINT_STATE"]["logged"] == 250
    assert lc["channels"]["BG_JOINT_COMMAND"]["logged"] == 250
    assert lc["channels"]["BG_STATUS"]["logged"] == d["status_published"]
    assert "BG_SIM_TRUTH" in lc["channels"]
    # the log summary tool reads the same log
    from bgloco.tools.log_tools import summarize_log

    assert summarize_log(log).counts()["BG_JOINT_COMMAND"] == 250
    # the effective config is the log's first event
    import lcm

    first = next(iter(lcm.EventLog(str(log), "r")))
    assert first.channel == "BGLOCO_RUN_CONFIG"
    assert json.loads(first.data)["sim"]["duration_s"] == 0.5


@needs_robot
def test_sim_realtime_with_fake_harness(tmp_path):
    r, s, _ = run_sim(tmp_path, mode="realtime", duration=1.0)
    assert r.returncode == 0, r.stdout + r.stderr
    d = s["daemon"]
    # ~500 ticks a second (the daemon starts before the harness, so a little more)
    assert d["ticks"] >= 400
    assert d["controller_ticks"] > 200
    assert s["daemon"]["mode"] == "realtime"
    assert s["log_check"]["channels"]["BG_JOINT_COMMAND"]["logged"] == d["commands"]


@needs_robot
def test_sim_reports_a_harness_that_fails(tmp_path):
    r, s, _ = run_sim(tmp_path, "--harness-cmd", f"{sys.executable} -c 'import sys; sys.exit(3)'",
                      fake=False)
    assert r.returncode == 1
    assert "harness exited with 3" in s["error"]
    assert s["exit_codes"]["daemon"] == 0     # the daemon was still stopped cleanly


@needs_robot
def test_sim_ctrl_c_stops_both_and_writes_the_summary(tmp_path):
    import signal

    out = tmp_path / "s.json"
    cmd = [sys.executable, "-m", "bgloco.tools.sim_cmd", "--robot", "tello", "--mode", "realtime",
           "--duration", "60", "--summary-json", str(out), "--quiet",
           "--harness-cmd", f"{sys.executable} {HERE}"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stdout + stderr
    s = json.loads(out.read_text())
    assert s["interrupted"] is True
    assert s["exit_codes"]["daemon"] == 0 and s["exit_codes"]["harness"] == 0
    assert s["daemon"]["ticks"] > 0 and s["harness"]["sim_time"] < 60


@needs_robot
def test_daemon_cmd_sigterm_writes_summary(tmp_path):
    import signal

    from bgloco.tools import sim_cmd

    import lcm

    from bgloco.messages import channels

    url = sim_cmd.private_url()
    lc = lcm.LCM(url)
    heard = []
    lc.subscribe(channels.STATUS, lambda c, d: heard.append(d))
    out = tmp_path / "d.json"
    p = subprocess.Popen([sys.executable, "-m", "bgloco.tools.daemon_cmd", "--robot", "tello",
                          "--mode", "realtime", "--lcm-url", url, "--summary-json", str(out),
                          "--quiet"], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while len(heard) < 5 and time.monotonic() < deadline:
        lc.handle_timeout(100)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    s = json.loads(out.read_text())
    assert s["mode"] == "realtime" and s["ticks"] > 0
    assert s["damping_ticks"] == s["ticks"]          # no hardware: damping from the first tick
    assert "STALE_STATE" in s["faults_seen"]
    assert len(heard) >= 5


PARENT = """
import subprocess, sys, time
from bgloco.tools.lifetime import child_env
p = subprocess.Popen([sys.executable, "-m", "bgloco.tools.daemon_cmd", "--robot", "tello",
                      "--mode", "lockstep", "--lcm-url", sys.argv[1], "--quiet"],
                     env=child_env(), start_new_session=True, stdin=subprocess.DEVNULL)
print(p.pid, flush=True)
time.sleep(600)
"""


def _gone(pid: int) -> bool:
    """The process has exited (absent, or a zombie no one has reaped yet)."""
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] == "Z"
    except (FileNotFoundError, IndexError):
        return True


@needs_robot
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_daemon_stops_when_its_parent_is_killed():
    """A daemon started with tools.lifetime.child_env (as `bgloco sim` starts it, in a session of
    its own) stops when its parent is SIGKILLed, instead of publishing on as an orphan."""
    import os
    import signal

    from bgloco.tools import sim_cmd

    url = sim_cmd.private_url()
    parent = subprocess.Popen([sys.executable, "-c", PARENT, url], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    try:
        time.sleep(3.0)                                  # past the daemon's imports and start-up
        assert not _gone(child), "the daemon should be running while its parent lives"
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 30
        while not _gone(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _gone(child), "the daemon outlived its SIGKILLed parent"
    finally:
        if not _gone(child):
            os.kill(child, signal.SIGKILL)
        if parent.poll() is None:
            parent.kill()


def harness_available() -> bool:
    """`bgloco harness` (bgloco.tools.harness_cmd with the MuJoCo harness) can be imported."""
    try:
        import bgloco.sim_harness.harness  # noqa: F401
        import bgloco.tools.harness_cmd  # noqa: F401
    except Exception:
        return False
    return True


@needs_robot
@pytest.mark.skipif(not harness_available(), reason="the MuJoCo harness (bgloco.tools.harness_cmd) is not there yet")
def test_sim_end_to_end_tello_flat_lockstep(tmp_path):
    r, s, log = run_sim(tmp_path, duration=2.0, fake=False, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    assert s["sim_time_s"] == pytest.approx(2.0, abs=0.01)
    d = s["daemon"]
    assert d["rejects"] == 0 and d["ticks"] >= 999
    assert s["log_check"]["complete"], s["log_check"]
    # hold keeps Tello standing: goal "survive" (auto for hold) is met, no failure reason
    assert s["goal"] == "survive" and s["success"] is True and s["reason"] == ""
    h = s["harness"]
    assert h["command_timeouts"] == 0 and h["commands_rejected"] == 0
    assert h["commands_accepted"] == d["commands"]
    assert abs(s["distance_m"]) < 0.05




@needs_robot
@pytest.mark.skipif(not harness_available(), reason="the MuJoCo harness (bgloco.tools.harness_cmd) is not there yet")
def test_sim_end_to_end_tello_flat_realtime(tmp_path):
    r, s, _ = run_sim(tmp_path, mode="realtime", duration=1.0, fake=False, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    d, h = s["daemon"], s["harness"]
    assert d["mode"] == "realtime" and d["rejects"] == 0
    assert d["ticks"] >= 250                     # its own 500 Hz timer (loose: shared CI cores)
    assert h["commands_accepted"] > 100 and h["commands_rejected"] == 0
    assert s["log_check"]["channels"]["BG_JOINT_COMMAND"]["logged"] == d["commands"]


def _lockstep_order_ok(url: str, subscribe_order, periods: int = 1500) -> bool:
    """Publish lockstep periods (IMU, every 20th a height map, joint state) on `url` and receive
    them on another LCM object subscribed in `subscribe_order`, waiting for each period's joint
    state like the daemon; True if every period's IMU and height map came before its joint state."""
    import struct

    from bgloco.messages import channels, connect

    rx, tx = connect(url), connect(url)
    got = []
    subs = [rx.subscribe(ch, lambda c, d: got.append((c, struct.unpack(">q", d[:8])[0])))
            for ch in subscribe_order]
    tx.publish("BG_WARMUP", b"")  # sets up tx's receive side (mpudpm self test) before timing
    ok = True
    for k in range(periods):
        msg = struct.pack(">q", k) + bytes(200)
        expect = [channels.IMU] + ([channels.HEIGHTMAP] if k % 20 == 0 else []) + [channels.JOINT_STATE]
        for ch in expect:
            tx.publish(ch, msg)
        start = len(got)
        deadline = time.monotonic() + 5.0
        while not got[start:] or got[-1] != (channels.JOINT_STATE, k):
            assert time.monotonic() < deadline, "lost messages"
            rx.handle_timeout(100)
        while rx.handle_timeout(0) > 0:  # (nothing else is pending in lockstep)
            pass
        ok &= [c for c, _ in got[start:]] == expect if channels.HEIGHTMAP not in expect else (
            got[-1][0] == channels.JOINT_STATE and len(got) - start == len(expect))
    for sub in subs:
        rx.unsubscribe(sub)
    return ok


def test_private_url_keeps_a_lockstep_period_in_order():
    """`bgloco sim`'s private URL delivers a period's IMU and height map before its joint state
    to a daemon subscribed like bgloco.daemon.app.

    (This is why it stays udpm: one socket, one queue. LCM's multi-port provider, mpudpm, would
    spare every process the traffic it does not subscribe to, about half the transport cost of
    a period, but it puts channels on different ports, and no nports puts BG_IMU, BG_HEIGHTMAP
    and BG_JOINT_STATE on one port; across sockets the order is lost: `_lockstep_order_ok` saw
    tens of misordered periods in 3000 with mpudpm, whatever the subscription order.)"""
    from bgloco.daemon.app import SUBSCRIBED
    from bgloco.tools import sim_cmd

    url = sim_cmd.private_url()
    assert url.startswith("udpm://")
    assert _lockstep_order_ok(url, SUBSCRIBED)


if __name__ == "__main__":
    sys.exit(fake_harness_main())


def test_sim_planner_flag_is_checked():
    """--planner: an unknown name lists the known ones; a controller without a planner is refused;
    the flag reaches SimConfig (which hands it to the daemon as $BGLOCO_WALK_PLANNER)."""
    from bgloco.tools import sim_cmd

    with pytest.raises(ValueError, match="known planners.*bg_policy"):
        sim_cmd.SimConfig(controller="walk", planner="nope")
    with pytest.raises(ValueError, match="needs --controller walk"):
        sim_cmd.SimConfig(controller="stand", planner="bg_policy")
    p = argparse.ArgumentParser()
    sim_cmd.add_arguments(p)
    assert sim_cmd._config(p.parse_args(["--controller", "walk", "--planner", "bg_policy"])).planner == "bg_policy"
    assert sim_cmd._config(p.parse_args([])).planner == ""


def test_eval_per_terrain_breakdown_counts_where_runs_failed():
    """`bgloco eval`'s per-terrain figures: each run that met an obstacle counts once for it:
    passed (more than LANDING_M past its far end), failed at it (within the approach before it
    or on it), failed after it (within LANDING_M past its far end: the landing), not reached;
    and falls on the flat between obstacles (before the first one's approach, or farther than
    LANDING_M after the last one passed)."""
    from bgloco.tools.eval_cmd import APPROACH_M, LANDING_M, per_terrain

    def run(success, passed, x_end, kinds=("gap", "stairs_up", "platform_up"), x0=(2.0, 4.0, 6.0),
            x1=(2.3, 5.0, 6.0)):
        return {"success": success, "obstacles": list(kinds), "obstacles_passed": list(passed),
                "obstacle_x_start": list(x0), "obstacle_x_end": list(x1), "x_end_m": x_end}

    runs = [run(True, (1, 1, 1), 8.0),                       # crossed
            run(False, (1, 0, 0), 4.1),                      # fell on the stairs
            run(False, (1, 0, 0), 4.0 - APPROACH_M + 0.1),   # in the run-up to the stairs
            run(False, (0, 0, 0), 0.9),                      # on the flat before the gap's approach
            run(False, (1, 1, 1), 6.0 + LANDING_M + 0.4),    # on the flat after the last obstacle
            run(False, (1, 1, 1), 6.0 + LANDING_M - 0.1),    # landing on the platform
            run(False, (1, 0, 0), 2.3 + LANDING_M - 0.2)]    # landing after the gap
    t = per_terrain(runs)
    assert t["gap"] == {"passed": 5, "failed_at": 0, "failed_after": 1, "not_reached": 1}
    assert t["stairs_up"] == {"passed": 3, "failed_at": 2, "failed_after": 0, "not_reached": 2}
    n = len(runs)
    for kind in ("gap", "stairs_up", "platform_up"):
        assert sum(t[kind].values()) == n, (kind, t[kind])
    assert t["platform_up"] == {"passed": 2, "failed_at": 0, "failed_after": 1, "not_reached": 4}
    assert t["flat"] == {"failed_at": 2}
    # a run whose end is unknown counts on the flat, not at or after an obstacle
    unknown = per_terrain([run(False, (1, 0, 0), None)])
    assert unknown["flat"] == {"failed_at": 1}
    assert unknown["gap"] == {"passed": 1, "failed_at": 0, "failed_after": 0, "not_reached": 0}
    # older JSON without the far ends: an obstacle ends where it starts
    old = [{k: v for k, v in r.items() if k != "obstacle_x_end"} for r in runs[:2]]
    assert per_terrain(old)["stairs_up"]["failed_at"] == 1


def test_eval_one_course_over_device_seeds(monkeypatch, tmp_path):
    """`bgloco eval --course NAME`: run i is that course with device seed SEED + i (each passed to
    `bgloco sim` as its --course and --seed), the rows and the JSON name the course, and a course
    that does not exist fails before any run with the flag, the value and the known courses."""
    from bgloco.sim_harness.courses import resolve
    from bgloco.tools import eval_cmd, sim_cmd

    calls = []

    def fake_run(cfg):
        calls.append((cfg.course, cfg.seed, cfg.goal, cfg.mode))
        ok = cfg.seed % 2 == 0
        obstacles = [{"passed": True, "x_start": o.x_start, "x_end": o.x_end}
                     for o in resolve(cfg.course, cfg.seed).obstacles]
        x = obstacles[-1]["x_end"] + (2.0 if ok else 0.1)          # a failure 0.1 m past the last one
        return {"success": ok, "reason": "" if ok else "torso too low", "distance_m": x,
                "sim_time_s": 7.0, "wall_time_s": 1.0, "harness": {"obstacles": obstacles, "com_x_final": x}}

    monkeypatch.setattr(sim_cmd, "run", fake_run)
    out = tmp_path / "eval.json"
    r = eval_cmd.evaluate("tello", 4, 10, course="gap_0.3", json_out=str(out), out=open(tmp_path / "log", "w"))
    assert sorted(calls) == [("gap_0.3", s, "cross", "lockstep") for s in (10, 11, 12, 13)]
    assert [row["seed"] for row in r["runs"]] == [10, 11, 12, 13]
    assert {row["course"] for row in r["runs"]} == {"gap_0.3"}
    assert all(row["obstacles"] == ["gap"] for row in r["runs"])
    assert r["course"] == "gap_0.3" and r["successes"] == 2
    lo, hi = r["success_rate_ci95"]                     # Wilson 95 % of 2 of 4
    assert lo == pytest.approx(0.150, abs=1e-3) and hi == pytest.approx(0.850, abs=1e-3)
    # what the runs were made with: Tello's walk.toml on WalkConfig, no overlay
    assert r["walk_config"]["scripted"]["jump_up_clearance"] == 0.15 and r["walk_config_overlay"] is None
    assert r["walk_config"]["planner"] == "scripted"
    assert r["per_terrain"]["gap"] == {"passed": 2, "failed_at": 0, "failed_after": 2, "not_reached": 0}
    assert json.loads(out.read_text())["course"] == "gap_0.3"
    # random courses: the course is drawn per seed, as before
    calls.clear()
    eval_cmd.evaluate("tello", 2, 2024, out=open(tmp_path / "log2", "w"))
    assert sorted(calls) == [("random", 2024, "cross", "lockstep"), ("random", 2025, "cross", "lockstep")]
    with pytest.raises(ValueError, match=r"--course 'no_such_course'.*gap_0\.3"):
        eval_cmd.evaluate("tello", 2, 0, course="no_such_course")
    assert len(calls) == 2
    # an overlay ($BGLOCO_WALK_CONFIG) is recorded with its text and in the effective config; a bad
    # one fails before any run
    overlay = tmp_path / "over.toml"
    overlay.write_text("mpc_period = 0.02\n")
    monkeypatch.setenv("BGLOCO_WALK_CONFIG", str(overlay))
    r = eval_cmd.evaluate("tello", 1, 0, course="gap_0.3", out=open(tmp_path / "log3", "w"))
    assert r["walk_config"]["mpc_period"] == 0.02
    assert r["walk_config_overlay"] == {"path": str(overlay), "toml": "mpc_period = 0.02\n"}
    overlay.write_text("mpc_perod = 0.02\n")
    with pytest.raises(ValueError, match="walk config: .*mpc_perod"):
        eval_cmd.evaluate("tello", 1, 0, course="gap_0.3")
    assert len(calls) == 3


def test_exit_with_parent_contract(monkeypatch):
    """No variable: nothing asked; a malformed one: an error naming it; a dead parent: SIGTERM
    at once; a live one that is not the direct parent (a wrapper between): asked, no signal."""
    import os
    import signal

    from bgloco.tools import lifetime

    monkeypatch.delenv(lifetime.PARENT_PID_ENV, raising=False)
    assert lifetime.exit_with_parent("t") is False
    monkeypatch.setenv(lifetime.PARENT_PID_ENV, "abc")
    with pytest.raises(ValueError, match="BGLOCO_PARENT_PID"):
        lifetime.exit_with_parent("t")
    if not sys.platform.startswith("linux"):
        return
    got = []
    old = signal.signal(signal.SIGTERM, lambda s, f: got.append(s))
    try:
        dead = subprocess.Popen([sys.executable, "-c", "pass"])
        dead.wait()
        monkeypatch.setenv(lifetime.PARENT_PID_ENV, str(dead.pid))
        assert lifetime.exit_with_parent("t") is True
        assert got == [signal.SIGTERM]
        got.clear()
        monkeypatch.setenv(lifetime.PARENT_PID_ENV, str(os.getpid()))    # alive, not our parent
        assert lifetime.exit_with_parent("t") is True
        assert got == []
    finally:
        import ctypes
        ctypes.CDLL(None).prctl(1, 0, 0, 0, 0)                         # this pytest: no death signal
        signal.signal(signal.SIGTERM, old)


def test_private_ports_stay_below_the_ephemeral_range(monkeypatch, tmp_path):
    """A run's private LCM / CAN ports are drawn below the kernel's first ephemeral port (a sender's
    auto-bound socket there blocks LCM's bind); a low or unreadable range falls back."""
    from bgloco.tools import sim_cmd

    f = tmp_path / "ip_local_port_range"
    monkeypatch.setattr(sim_cmd, "EPHEMERAL_PORTS_FILE", str(f))
    f.write_text("32768\t60999\n")
    assert sim_cmd.private_port_range() == (20000, 32767)
    rng = random.Random(5)
    ports = [sim_cmd.url_port(sim_cmd.private_url(rng)) for _ in range(200)]
    assert min(ports) >= 20000 and max(ports) <= 32767
    group, port = sim_cmd.private_can_bus("udpm://239.255.76.67:25000?ttl=0", rng)
    assert 20000 <= port <= 32757 and not port - 5 <= 25000 <= port + 10
    f.write_text("15000 60999\n")
    assert sim_cmd.private_port_range() == (20000, 60000)
    f.unlink()
    assert sim_cmd.private_port_range() == (20000, 32767)


def test_a_port_lcm_cannot_bind_is_an_error_and_a_private_one_is_drawn_again(monkeypatch):
    """When LCM cannot bind its receive socket (a socket without SO_REUSEADDR holds the port),
    `subscribe` gives nothing: the recorder says so instead of running deaf, and a run on a private
    URL draws another one."""
    import socket

    from bgloco.messages.transport import LcmUnavailable
    from bgloco.tools import sim_cmd

    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("0.0.0.0", 0))                    # no SO_REUSEADDR: LCM's bind of this port fails
    port = blocker.getsockname()[1]
    blocked = f"udpm://239.255.76.67:{port}?ttl=0"
    try:
        with pytest.raises(LcmUnavailable, match=f"on '{re.escape(blocked)}.*cannot subscribe.*could not bind"):
            sim_cmd._Recorder(blocked, None)
        drawn = iter([blocked, sim_cmd.private_url()])
        monkeypatch.setattr(sim_cmd, "private_url", lambda rng=None: next(drawn))
        url, rec = sim_cmd._recorder_for(sim_cmd.SimConfig(robot="tello", course="flat"))
        assert url != blocked and rec.lc is not None
        with pytest.raises(LcmUnavailable):           # a URL given by the user is not replaced
            sim_cmd._recorder_for(sim_cmd.SimConfig(robot="tello", course="flat", lcm_url=blocked))
    finally:
        blocker.close()


def test_eval_keeps_the_other_runs_when_one_cannot_start(monkeypatch, tmp_path, capsys):
    """A run that raises (its LCM could not start, say) becomes a row with `run_error` and the
    error; the evaluation finishes, counts it in `run_errors`, exits 1 from the CLI, and
    `bgloco eval-compare` leaves that seed out."""
    from bgloco.sim_harness.courses import resolve
    from bgloco.tools import cli, eval_cmd, sim_cmd
    from bgloco.tools.eval_compare import compare

    def fake_run(cfg):
        if cfg.seed == 11:
            raise RuntimeError("cannot subscribe")
        obstacles = [{"passed": True, "x_start": o.x_start, "x_end": o.x_end}
                     for o in resolve(cfg.course, cfg.seed).obstacles]
        x = obstacles[-1]["x_end"] + 2.0
        return {"success": True, "reason": "", "distance_m": x, "sim_time_s": 7.0, "wall_time_s": 1.0,
                "harness": {"obstacles": obstacles, "com_x_final": x}}

    monkeypatch.setattr(sim_cmd, "run", fake_run)
    out = tmp_path / "eval.json"
    r = eval_cmd.evaluate("tello", 3, 10, course="gap_0.3", json_out=str(out), out=open(tmp_path / "log", "w"))
    assert [row["seed"] for row in r["runs"]] == [10, 11, 12]
    bad = r["runs"][1]
    assert bad["run_error"] and not bad["success"] and bad["error"] == "RuntimeError: cannot subscribe"
    assert r["run_errors"] == 1 and r["successes"] == 2
    assert "seed 11 gap: ERROR (RuntimeError: cannot subscribe" in (tmp_path / "log").read_text()
    cmp = compare([str(out)], [str(out)])
    assert cmp["paired_seeds"] == 2 and cmp["left_out"]["base_only_seeds"] == []
    assert cli.main(["eval", "--robot", "tello", "--course", "gap_0.3", "--courses", "3", "--seed", "10",
                     "--json", str(tmp_path / "e2.json")]) == 1
    assert "1 of 3 runs did not start" in capsys.readouterr().err


def test_daemon_on_a_port_lcm_cannot_bind_exits_with_the_reason(capsys):
    """messages.subscribe: the daemon (and the harness and CAN bridge, which subscribe the same
    way) on a URL whose port LCM cannot bind stops with exit 3 and the reason, instead of running
    deaf (its safety damping for ever on stale inputs)."""
    import socket

    import lcm

    from bgloco.messages import subscribe
    from bgloco.messages.transport import LcmUnavailable
    from bgloco.tools import cli

    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("0.0.0.0", 0))
    blocked = f"udpm://239.255.76.67:{blocker.getsockname()[1]}?ttl=0"
    try:
        with pytest.raises(LcmUnavailable, match="cannot subscribe to 'BG_IMU'"):
            subscribe(lcm.LCM(blocked), "BG_IMU", lambda c, d: None)
        assert cli.main(["daemon", "--robot", "tello", "--mode", "realtime", "--duration", "0.1",
                         "--lcm-url", blocked, "--quiet"]) == 3
        assert "could not bind its receive socket" in capsys.readouterr().err
    finally:
        blocker.close()


def test_sim_says_why_a_walk_without_a_speed_timed_out(monkeypatch, capsys):
    """`bgloco sim --controller walk` without --speed (nor --operator): the operator asks for
    nothing and the robot steps in place; a run that times out says so and names the flag. With
    a speed, or another verdict, no such line."""
    import argparse
    from bgloco.tools import sim_cmd

    verdict = {"success": False, "reason": "timeout"}

    def fake_run(cfg, stop=None):
        return {**verdict, "goal": "cross", "robot": cfg.robot, "course": cfg.course, "seed": cfg.seed,
                "mode": cfg.mode, "controller": cfg.controller, "distance_m": 0.02, "sim_time_s": 2.0,
                "wall_time_s": 2.5, "real_time_factor": 0.8, "tick_runtime_p50_s": 1e-3,
                "tick_runtime_p99_s": 2e-3, "tick_runtime_max_s": 3e-3, "ticks": 1000, "overruns": 0,
                "missed_deadlines": 0, "rejects": 0, "error": "", "log_check": None, "interrupted": False}

    monkeypatch.setattr(sim_cmd, "run", fake_run)
    parser = argparse.ArgumentParser()
    sim_cmd.register(parser.add_subparsers())
    hint = "no --speed (nor --operator) was given"
    for argv, want in ((["sim", "--controller", "walk", "--course", "flat"], True),
                       (["sim", "--controller", "walk", "--course", "flat", "--speed", "0.5"], False),
                       (["sim", "--controller", "stand"], False)):
        assert sim_cmd.main(parser.parse_args(argv)) == 0
        assert (hint in capsys.readouterr().err) == want, argv
    verdict["reason"] = "torso too low"
    sim_cmd.main(parser.parse_args(["sim", "--controller", "walk", "--course", "flat"]))
    assert hint not in capsys.readouterr().err
