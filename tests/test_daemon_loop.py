"""The daemon's loop, safety path, hold controller and LCM behaviour (fast, no robot files needed)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from bgloco.daemon import app
from bgloco.daemon.controller import (CommandMode, ControllerInputs, ControllerMode, JointCommand,
                                      RobotFacts, make_controller)
from bgloco.daemon.hold import HoldController
from bgloco.daemon.loop import FixedRateLoop
from bgloco.daemon.safety import Fault, SafetyChecker, damping_command
from bgloco.messages import bglcm, channels, joint_order_hash

T = 0.002


class FakeClock:
    """A clock tests drive: sleep_until jumps to the deadline plus a fixed wake-up latency."""

    def __init__(self, t0: float = 100.0, wake_latency: float = 0.0):
        self.t = t0
        self.wake_latency = wake_latency
        self.sleeps = []

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.sleeps.append(t)
        if t > self.t:
            self.t = t + self.wake_latency

    def advance(self, dt: float) -> None:
        self.t += dt


def fake_robot(n: int = 4) -> RobotFacts:
    names = tuple(f"j{i}" for i in range(n))
    return RobotFacts(name="fake", joint_names=names,
                      q_nominal=np.linspace(-0.3, 0.4, n), kp_hold=np.full(n, 40.0),
                      kd_hold=np.full(n, 1.5), kd_damp=np.full(n, 0.8), tau_max=np.full(n, 30.0),
                      q_min=np.full(n, -2.0), q_max=np.full(n, 2.0))


def run_ticks(loop: FixedRateLoop, runtimes):
    """Run one tick per runtime (each tick advances the fake clock by it); return start times."""
    clock = loop.clock
    starts = []
    todo = list(runtimes)

    def tick():
        starts.append(clock.now())
        clock.advance(todo.pop(0))

    loop.run_realtime(tick, lambda: not todo)
    return starts


# ---------------------------------------------------------------------------- loop timing
def test_loop_on_schedule_no_overruns_and_exact_grid():
    clock = FakeClock()
    loop = FixedRateLoop(T, clock)
    starts = run_ticks(loop, [0.0005] * 10)
    assert loop.ticks == 10
    assert loop.overruns == 0 and loop.missed_deadlines == 0
    np.testing.assert_allclose(np.diff(starts), T, atol=1e-12)
    assert loop.last_runtime == pytest.approx(0.0005)
    assert loop.max_jitter == pytest.approx(0.0, abs=1e-12)


def test_loop_counts_overrun_and_catches_up_without_burst():
    clock = FakeClock()
    loop = FixedRateLoop(T, clock)
    t0 = clock.now()
    # tick 2 takes 3.5 periods: deadlines at t0+2T and t0+3T are passed, t0+4T... let's see:
    # tick 2 starts at t0+2T and ends at t0+5.5T. Deadlines 3T, 4T, 5T have passed: only the
    # latest (5T) runs, at once; 3T and 4T are dropped. Then 6T, 7T on the grid.
    starts = run_ticks(loop, [0.0005, 0.0005, 3.5 * T, 0.0005, 0.0005, 0.0005])
    assert loop.overruns == 1
    assert loop.missed_deadlines == 2
    assert loop.max_runtime == pytest.approx(3.5 * T)
    rel = (np.array(starts) - t0) / T
    np.testing.assert_allclose(rel, [0, 1, 2, 5.5, 6, 7], atol=1e-9)
    # the late tick was 0.5 T behind its (5T) deadline: that is the jitter
    assert loop.max_jitter == pytest.approx(0.5 * T)
    # never two ticks closer than the period except the one late tick catching up
    assert np.all(np.diff(rel) >= 0.5 - 1e-9)


def test_loop_measures_wakeup_jitter_and_period_error():
    clock = FakeClock(wake_latency=1e-4)
    loop = FixedRateLoop(T, clock)
    run_ticks(loop, [0.0003] * 5)
    # first tick starts at t0 (no sleep needed); later ones wake 0.1 ms late each time
    assert loop.max_jitter == pytest.approx(1e-4)
    assert loop.last_lateness == pytest.approx(1e-4)
    assert loop.max_period_error == pytest.approx(1e-4)   # between tick 0 (on time) and tick 1
    assert loop.overruns == 0


def test_loop_percentiles_and_ring():
    clock = FakeClock()
    loop = FixedRateLoop(T, clock, history=8)
    run_ticks(loop, [1e-4 * (i + 1) for i in range(20)])
    rt = loop.runtimes()
    np.testing.assert_allclose(rt, [1e-4 * (i + 1) for i in range(12, 20)])
    st = loop.stats()
    assert st.runtime_p50 == pytest.approx(np.percentile(rt, 50))
    assert st.max_runtime == pytest.approx(2e-3)
    assert st.overruns == 0  # 2e-3 is not > period


def test_loop_real_clock_counts_a_tick_that_sleeps_longer_than_the_period():
    loop = FixedRateLoop(0.005)
    n = [0]

    def tick():
        n[0] += 1
        if n[0] == 3:
            time.sleep(0.012)

    loop.run_realtime(tick, lambda: n[0] >= 6)
    assert loop.ticks == 6
    assert loop.overruns == 1
    assert loop.max_runtime >= 0.012
    assert loop.missed_deadlines >= 1
    assert loop.max_jitter > 0


def test_loop_lockstep_tick_now_measures_runtime_without_jitter():
    clock = FakeClock()
    loop = FixedRateLoop(T, clock)
    loop.tick_now(lambda: clock.advance(0.001))
    loop.tick_now(lambda: clock.advance(0.003))
    assert loop.ticks == 2 and loop.overruns == 1
    assert loop.max_jitter == 0.0


# ---------------------------------------------------------------------------- hold + safety
def inputs_at(robot: RobotFacts, q, t=0.0, qd=None, quat=(1.0, 0.0, 0.0, 0.0)) -> ControllerInputs:
    n = robot.num_joints
    return ControllerInputs(t=t, state_seq=0, q=q, qd=np.zeros(n) if qd is None else qd,
                            tau=np.zeros(n), imu_quat=quat, imu_gyro=np.zeros(3),
                            imu_accel=np.array([0, 0, 9.81]))


def test_hold_at_nominal_pose_is_zero_error():
    robot = fake_robot()
    ctl = make_controller("hold", robot)
    assert isinstance(ctl, HoldController)
    x = inputs_at(robot, robot.q_nominal)
    ctl.reset(x)
    for t in (0.0, 0.1, 1.0):
        cmd = ctl.step(inputs_at(robot, robot.q_nominal, t=t))
        assert cmd.mode == CommandMode.ACTIVE
        np.testing.assert_array_equal(cmd.q_des - robot.q_nominal, 0.0)
        np.testing.assert_array_equal(cmd.torque(robot.q_nominal, np.zeros(4)), 0.0)
        np.testing.assert_array_equal(cmd.kp, robot.kp_hold)
        np.testing.assert_array_equal(cmd.kd, robot.kd_hold)


def test_hold_ramps_from_reset_pose_and_restores_with_config_gains():
    robot = fake_robot()
    ctl = HoldController(robot, ramp_s=0.5)
    q0 = robot.q_nominal + 0.2
    ctl.reset(inputs_at(robot, q0, t=1.0))
    np.testing.assert_allclose(ctl.step(inputs_at(robot, q0, t=1.0)).q_des, q0)
    np.testing.assert_allclose(ctl.step(inputs_at(robot, q0, t=1.25)).q_des, robot.q_nominal + 0.1)
    cmd = ctl.step(inputs_at(robot, q0, t=2.0))
    np.testing.assert_allclose(cmd.q_des, robot.q_nominal)
    # displaced by +0.2 rad at rest: the restoring torque is -kp * 0.2
    np.testing.assert_allclose(cmd.torque(q0, np.zeros(4)), -robot.kp_hold * 0.2)


def test_inputs_and_commands_are_frozen_copies():
    robot = fake_robot()
    q = robot.q_nominal.copy()
    x = inputs_at(robot, q)
    q[0] = 99.0
    assert x.q[0] != 99.0
    with pytest.raises(ValueError):
        x.q[0] = 1.0
    with pytest.raises(Exception):
        x.t = 3.0  # frozen dataclass
    with pytest.raises(ValueError):
        JointCommand(q_des=np.zeros(3), qd_des=np.zeros(4), kp=np.zeros(3), kd=np.zeros(3),
                     tau_ff=np.zeros(3))


def test_damping_command_and_post_check():
    robot = fake_robot()
    d = damping_command(robot)
    assert d.mode == CommandMode.DAMP
    np.testing.assert_array_equal(d.kp, 0.0)
    np.testing.assert_array_equal(d.kd, robot.kd_damp)
    np.testing.assert_array_equal(d.tau_ff, 0.0)
    safety = SafetyChecker(robot)
    assert safety.post_check(d) == ""
    z = np.zeros(4)
    bad = JointCommand(q_des=z, qd_des=z, kp=z, kd=z, tau_ff=np.array([0, 0, 50.0, 0]))
    assert "tau_ff[j2]" in safety.post_check(bad)
    nan = JointCommand(q_des=np.array([0, np.nan, 0, 0]), qd_des=z, kp=z, kd=z, tau_ff=z)
    assert "not finite" in safety.post_check(nan)
    # pre-checks: no state -> stale; tilted 90 deg -> fall (latched until STAND)
    assert safety.pre_check(0.0, None, None, (1, 0, 0, 0), True) & Fault.STALE_STATE
    s = math.sqrt(0.5)
    assert safety.pre_check(0.0, 0.0, 0.0, (s, s, 0, 0), True) & Fault.FALL
    assert safety.pre_check(0.0, 0.0, 0.0, (1, 0, 0, 0), True) & Fault.FALL
    from bgloco.daemon.controller import ModeRequest
    safety.operator_request(ModeRequest.STAND)
    assert safety.pre_check(0.0, 0.0, 0.0, (1, 0, 0, 0), True) == Fault.NONE
    assert safety.pre_check(1.0, 0.0, 0.0, (1, 0, 0, 0), True) & Fault.STALE_STATE


def test_post_check_fast_path_agrees_with_the_checks_one_by_one():
    """post_check's one-comparison fast path passes only commands every check passes: random
    commands near the limits get the same verdict as the field-by-field checks."""
    robot = fake_robot()
    safety = SafetyChecker(robot)
    rng = np.random.default_rng(3)
    n = robot.num_joints
    verdicts = set()
    for _ in range(400):
        rows = np.vstack((rng.uniform(robot.q_min - 0.3, robot.q_max + 0.3),
                          rng.normal(0.0, 1.0, n),
                          rng.uniform(-1.0, 1.2, n) * safety._kp_max,
                          rng.uniform(-0.1, 1.2, n) * safety._kd_max,
                          rng.uniform(-1.2, 1.2, n) * robot.tau_max))
        rows[:, rng.random(n) < 0.5] = np.vstack((robot.q_nominal, np.zeros((4, n))))[:, :1]
        if rng.random() < 0.1:
            rows[rng.integers(5), rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
        cmd = JointCommand(*rows, mode=CommandMode(int(rng.integers(2))))
        fast = safety.post_check(cmd)
        lo, hi = safety._rows_lo, safety._rows_hi
        safety._rows_lo, safety._rows_hi = np.full_like(lo, np.inf), np.full_like(hi, -np.inf)  # fast path off
        slow = safety.post_check(cmd)
        safety._rows_lo, safety._rows_hi = lo, hi
        assert fast == slow
        verdicts.add(fast == "")
    assert verdicts == {True, False}


def test_command_bytes_are_those_of_the_generated_encoder():
    lc, robot, d, _ = memq_daemon(mode="lockstep")
    rng = np.random.default_rng(0)
    n = robot.num_joints
    for mode in (CommandMode.ACTIVE, CommandMode.DAMP):
        cmd = JointCommand(*rng.normal(size=(5, n)), mode=mode)
        m = bglcm.joint_command_t()
        m.utime, m.seq, m.state_seq, m.joint_order_hash = 123456, d.commands, 77, joint_order_hash(robot.joint_names)
        m.mode, m.num_joints = int(mode), n
        m.q_des, m.qd_des, m.kp, m.kd, m.tau_ff = cmd.rows.tolist()
        assert d.encode_command(cmd, 77, 123456) == m.encode()


# ---------------------------------------------------------------------------- daemon over LCM
def joint_state(robot, seq, q=None, utime=None, n=None, hash_=None) -> bglcm.joint_state_t:
    m = bglcm.joint_state_t()
    m.utime = seq * 2000 if utime is None else utime
    m.seq = seq
    m.joint_order_hash = joint_order_hash(robot.joint_names) if hash_ is None else hash_
    k = robot.num_joints if n is None else n
    m.num_joints = k
    m.q = list(robot.q_nominal[:k]) + [0.0] * max(0, k - robot.num_joints) if q is None else list(q)
    m.qd = [0.0] * k
    m.tau = [0.0] * k
    return m


def imu(seq=0, quat=(1.0, 0.0, 0.0, 0.0)) -> bglcm.imu_t:
    m = bglcm.imu_t()
    m.utime = seq * 2000
    m.seq = seq
    m.quat = list(quat)
    m.gyro = [0.0] * 3
    m.accel = [0.0, 0.0, 9.81]
    return m


class Collector:
    def __init__(self):
        self.commands = []
        self.status = []

    def on_command(self, _c, data):
        self.commands.append(bglcm.joint_command_t.decode(data))

    def on_status(self, _c, data):
        self.status.append(bglcm.status_t.decode(data))


def memq_daemon(mode="realtime", clock=None):
    import lcm

    lc = lcm.LCM("memq://")
    robot = fake_robot()
    config = app.DaemonConfig(robot="fake", mode=mode)
    d = app.Daemon(config, robot, make_controller("hold", robot), lc, clock=clock)
    col = Collector()
    lc.subscribe(channels.JOINT_COMMAND, col.on_command)
    lc.subscribe(channels.STATUS, col.on_status)
    return lc, robot, d, col


def drain(lc):
    while lc.handle_timeout(0) > 0:
        pass


def test_rejects_nan_and_wrong_count_messages():
    clock = FakeClock()
    lc, robot, d, col = memq_daemon(clock=clock)
    q = robot.q_nominal.copy()
    q[1] = float("nan")
    lc.publish(channels.JOINT_STATE, joint_state(robot, 1, q=q).encode())      # NaN
    lc.publish(channels.JOINT_STATE, joint_state(robot, 2, n=3).encode())      # wrong count
    lc.publish(channels.JOINT_STATE, joint_state(robot, 3, hash_=12345).encode())  # wrong order
    lc.publish(channels.IMU, imu(quat=(1.0, 1.0, 0.0, 0.0)).encode())          # not unit
    lc.publish(channels.HEIGHTMAP, b"\x00\x01garbage")                         # undecodable
    drain(lc)
    assert d.rejects_by_channel[channels.JOINT_STATE] == 3
    assert d.rejects_by_channel[channels.IMU] == 1
    assert d.rejects_by_channel[channels.HEIGHTMAP] == 1
    assert d.rejects == 5
    assert d._state is None and d._imu is None
    d.publish_status(0)
    drain(lc)
    assert col.status[-1].rejects == 5
    # a valid pair is accepted and not counted
    lc.publish(channels.IMU, imu().encode())
    lc.publish(channels.JOINT_STATE, joint_state(robot, 4).encode())
    drain(lc)
    assert d.rejects == 5 and d.states == 1


def test_realtime_tick_damps_without_state_runs_hold_then_damps_when_stale():
    clock = FakeClock()
    lc, robot, d, col = memq_daemon(clock=clock)
    d.tick()
    drain(lc)
    c = col.commands[-1]
    assert c.mode == bglcm.joint_command_t.MODE_DAMP and c.state_seq == -1
    assert list(c.kd) == list(robot.kd_damp) and list(c.kp) == [0.0] * 4
    assert col.status[-1].mode == bglcm.status_t.MODE_INIT
    lc.publish(channels.IMU, imu().encode())
    lc.publish(channels.JOINT_STATE, joint_state(robot, 7).encode())
    drain(lc)
    clock.advance(0.002)
    d.tick()
    drain(lc)
    c = col.commands[-1]
    assert c.mode == bglcm.joint_command_t.MODE_ACTIVE and c.state_seq == 7
    np.testing.assert_allclose(c.q_des, robot.q_nominal)
    assert d.status_mode() == ControllerMode.STAND
    clock.advance(0.05)  # past the 20 ms state timeout
    d.tick()
    drain(lc)
    assert col.commands[-1].mode == bglcm.joint_command_t.MODE_DAMP
    assert d.faults & Fault.STALE_STATE
    assert d.status_mode() == ControllerMode.DAMP


def test_the_daemon_lets_its_controller_prepare_before_the_loop(monkeypatch):
    """A controller's `prepare()` (the walk controller's MPC worker start-up, ~1 s) runs before
    the loop, so no tick waits on it; a controller without one is fine."""
    lc, robot, d, col = memq_daemon(clock=FakeClock())
    calls = []
    monkeypatch.setattr(d, "_run_loop", lambda stop: calls.append("loop"))
    d.run()
    assert calls == ["loop"]                          # the hold controller has no prepare
    d.controller.prepare = lambda: (calls.append("prepare"), 0.0)[1]
    d.run()
    assert calls == ["loop", "prepare", "loop"]


def test_estop_latches_damping():
    clock = FakeClock()
    lc, robot, d, col = memq_daemon(clock=clock)
    lc.publish(channels.IMU, imu().encode())
    lc.publish(channels.JOINT_STATE, joint_state(robot, 1).encode())
    op = bglcm.operator_t()
    op.mode_request = bglcm.operator_t.MODE_REQUEST_ESTOP
    lc.publish(channels.OPERATOR, op.encode())
    drain(lc)
    d.tick()
    op.mode_request = bglcm.operator_t.MODE_REQUEST_STAND
    lc.publish(channels.OPERATOR, op.encode())
    drain(lc)
    d.tick()
    drain(lc)
    assert all(c.mode == bglcm.joint_command_t.MODE_DAMP for c in col.commands)
    assert d.status_mode() == ControllerMode.ESTOP


def private_url() -> str:
    from bgloco.tools.sim_cmd import private_url as url
    return url()


def test_lockstep_daemon_answers_each_state_with_its_seq():
    import lcm

    url = private_url()
    robot = fake_robot()
    config = app.DaemonConfig(robot="fake", mode="lockstep", lcm_url=url)
    stop = threading.Event()
    result = {}
    th = threading.Thread(target=lambda: result.setdefault("s", app.run(config, stop=stop, robot=robot)))
    th.start()
    try:
        lc = lcm.LCM(url)
        col = Collector()
        lc.subscribe(channels.JOINT_COMMAND, col.on_command)
        time.sleep(0.2)
        answered = []
        for seq in range(20):
            lc.publish(channels.IMU, imu(seq).encode())
            q = robot.q_nominal.copy()
            if seq == 10:
                q[0] = float("nan")   # rejected, still answered (damping) so lockstep goes on
            lc.publish(channels.JOINT_STATE, joint_state(robot, seq, q=q).encode())
            deadline = time.monotonic() + 2.0
            while not any(c.state_seq == seq for c in col.commands) and time.monotonic() < deadline:
                lc.handle_timeout(20)
            answered.append(seq)
        got = {c.state_seq: c for c in col.commands}
        assert sorted(got) == list(range(20))
        assert len(col.commands) == 20            # exactly one command per state
        # a re-sent state (the harness repeats its first state until answered) gets the same
        # answer again, byte for byte, without a new tick
        lc.publish(channels.JOINT_STATE, joint_state(robot, 19).encode())
        deadline = time.monotonic() + 2.0
        while len(col.commands) < 21 and time.monotonic() < deadline:
            lc.handle_timeout(20)
        assert len(col.commands) == 21
        assert col.commands[-1].encode() == col.commands[-2].encode()
        for seq, c in got.items():
            assert c.utime == seq * 2000          # carries the state's utime
            expect = bglcm.joint_command_t.MODE_DAMP if seq == 10 else bglcm.joint_command_t.MODE_ACTIVE
            assert c.mode == expect, seq
    finally:
        stop.set()
        th.join(5)
    s = result["s"]
    assert s.ticks == 20 and s.commands == 20 and s.rejects == 1 and s.repeated_answers == 1
    assert s.states == 19
    assert s.sim_time_s == pytest.approx(19 * 0.002)


# ---------------------------------------------------------------------------- fast decode == decode
def test_daemon_subscribes_to_exactly_its_four_channels_never_sim_truth():
    class RecordingLcm:
        def __init__(self):
            self.channels = []

        def subscribe(self, channel, handler):
            self.channels.append(channel)
            return channel

        def unsubscribe(self, sub):
            pass

        def publish(self, channel, data):
            pass

    lc = RecordingLcm()
    robot = fake_robot()
    d = app.Daemon(app.DaemonConfig(robot="fake"), robot, make_controller("hold", robot), lc)
    assert sorted(lc.channels) == sorted([channels.JOINT_STATE, channels.IMU, channels.HEIGHTMAP,
                                          channels.OPERATOR])
    assert channels.SIM_TRUTH not in lc.channels
    assert all(c.isidentifier() for c in lc.channels)   # exact names, no patterns
    d.close()


def test_daemon_package_imports_neither_can_nor_torch():
    import subprocess
    import sys

    code = ("import sys; import bgloco.daemon.app, bgloco.daemon.hold, bgloco.daemon.loop, "
            "bgloco.daemon.safety, bgloco.tools.daemon_cmd; "
            "bad = [m for m in ('can', 'torch') if m in sys.modules]; print(bad); sys.exit(bool(bad))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_robot_facts_from_the_tello_config_and_hold_at_its_nominal_pose():
    try:
        from bgloco import robots
        tello = robots.load("tello")
    except Exception as exc:  # the robot loader is another engineer's, landing in parallel
        pytest.skip(f"bgloco.robots.load('tello') unavailable: {exc}")
    from bgloco.daemon.controller import robot_facts_from_robot

    facts = robot_facts_from_robot(tello)
    assert facts.joint_names == tuple(j.name for j in tello.config.joints)
    for i, j in enumerate(tello.config.joints):
        assert (facts.q_nominal[i], facts.kp_hold[i], facts.kd_hold[i], facts.kd_damp[i],
                facts.tau_max[i]) == (j.q_nominal, j.kp, j.kd, j.kd_damp, j.tau_max)
    ctl = make_controller("hold", facts)
    x = inputs_at(facts, facts.q_nominal)
    ctl.reset(x)
    cmd = ctl.step(x)
    np.testing.assert_array_equal(cmd.torque(facts.q_nominal, np.zeros(facts.num_joints)), 0.0)
    assert SafetyChecker(facts).post_check(cmd) == ""


def test_unknown_controller_names_the_known_ones():
    with pytest.raises(ValueError, match="known: \\['hold'"):
        make_controller("walk-on-water", fake_robot())


def test_a_controller_that_raises_or_commands_nonsense_is_vetoed_to_damping():
    clock = FakeClock()
    lc, robot, d, col = memq_daemon(clock=clock)

    class Broken:
        name = "broken"
        mode = ControllerMode.STAND
        calls = 0

        def reset(self, inputs):
            pass

        def step(self, inputs):
            Broken.calls += 1
            if Broken.calls == 1:
                raise RuntimeError("boom")
            n = inputs.num_joints
            return JointCommand(q_des=np.full(n, np.nan), qd_des=np.zeros(n), kp=np.ones(n),
                                kd=np.ones(n), tau_ff=np.zeros(n))

    d.controller = Broken()
    lc.publish(channels.IMU, imu().encode())
    lc.publish(channels.JOINT_STATE, joint_state(robot, 1).encode())
    drain(lc)
    d.tick()
    d.tick()
    drain(lc)
    assert [c.mode for c in col.commands] == [bglcm.joint_command_t.MODE_DAMP] * 2
    assert d.safety.vetoes == 2 and "not finite" in d.safety.last_veto
    assert d.faults & Fault.LIMIT


def test_a_split_controller_works_after_its_command_is_published():
    """A controller with `step_command` and `after_command` (the walk controller in real time):
    the daemon calls `step_command` (never `step`), publishes the command, then `after_command`;
    not after a vetoed command; after an `after_command` that raised the controller is reset
    before its next command (as after a vetoed one)."""
    clock = FakeClock()
    lc, robot, d, col = memq_daemon(clock=clock)
    events = []

    class Split:
        name = "split"
        mode = ControllerMode.STAND
        bad = raise_after = False

        def reset(self, inputs):
            events.append("reset")

        def step(self, inputs):
            raise AssertionError("the daemon calls step_command on a split controller")

        def step_command(self, inputs):
            events.append(("command", len(col.commands)))
            n = inputs.num_joints
            q = np.full(n, np.nan) if self.bad else robot.q_nominal.copy()
            return JointCommand(q_des=q, qd_des=np.zeros(n), kp=np.ones(n), kd=np.ones(n), tau_ff=np.zeros(n))

        def after_command(self):
            drain(lc)                               # what was published before this call
            events.append(("after", len(col.commands)))
            if self.raise_after:
                raise RuntimeError("planning failed")

    ctl = Split()
    d.controller = ctl

    def tick():
        lc.publish(channels.IMU, imu().encode())
        lc.publish(channels.JOINT_STATE, joint_state(robot, len(col.commands) + 1).encode())
        drain(lc)
        clock.advance(0.002)
        d.tick()
        drain(lc)

    tick()
    tick()
    assert events == ["reset", ("command", 0), ("after", 1), ("command", 1), ("after", 2)]
    assert [c.mode for c in col.commands] == [bglcm.joint_command_t.MODE_ACTIVE] * 2
    events.clear()
    ctl.bad = True                                  # vetoed: no after_command
    tick()
    assert events == [("command", 2)] and col.commands[-1].mode == bglcm.joint_command_t.MODE_DAMP
    events.clear()
    ctl.bad, ctl.raise_after = False, True
    tick()                                          # reset, command out, after_command raises
    assert events == ["reset", ("command", 3), ("after", 4)]
    assert col.commands[-1].mode == bglcm.joint_command_t.MODE_ACTIVE
    assert "raised RuntimeError after its command: planning failed" in d.message
    events.clear()
    ctl.raise_after = False
    tick()                                          # the controller is reset before its next command
    assert events == ["reset", ("command", 4), ("after", 5)]


def test_fast_decoder_gives_the_generated_decoders_message_or_defers_to_it():
    """messages.decode's struct decoder of flat types (joint state, IMU, height map, command):
    the message of the generated decoder, field by field and type by type; truncated, padded
    or foreign bytes go to the generated decoder, so they fail (or pass) exactly as before."""
    from bgloco.messages import ValidationError, decode
    from bgloco.messages.validate import _FlatDecoder

    rng = np.random.default_rng(1)
    robot = fake_robot()
    msgs = [joint_state(robot, 5), imu(3)]
    hm = bglcm.heightmap_t()
    hm.utime, hm.seq, hm.origin, hm.yaw, hm.resolution = 1, 2, (0.1, 0.2, 0.3), 0.4, 0.05
    hm.num_samples, hm.heights = 7, tuple(rng.normal(size=7))
    cmd = bglcm.joint_command_t()
    cmd.num_joints, cmd.mode = 3, 1
    cmd.q_des, cmd.qd_des, cmd.kp, cmd.kd, cmd.tau_ff = (tuple(rng.uniform(0, 1, 3)) for _ in range(5))
    msgs += [hm, cmd]
    for m in msgs:
        cls, data = type(m), m.encode()
        fast = _FlatDecoder(cls)(data)
        ref = cls.decode(data)
        for f in cls.__slots__:
            assert getattr(fast, f) == getattr(ref, f) and type(getattr(fast, f)) is type(getattr(ref, f)), f
        assert _FlatDecoder(cls)(data[:-1]) is None and _FlatDecoder(cls)(data + b"\0") is None
        with pytest.raises(ValidationError):
            decode(cls, data[:-1])
        assert decode(cls, data).seq == m.seq


def test_a_short_stale_input_dropout_damps_but_does_not_reset_the_controller():
    """Real time: joint states missing for a few ticks (stale: damping, status DAMP) and then back
    within `resume_ticks`: the controller goes on without a reset (a reset would start a new gait
    from a standstill under a moving robot); a longer dropout, or a veto, resets it."""
    clock = FakeClock()
    lc, robot, d, col = memq_daemon(clock=clock)
    resets = []
    real_reset = d.controller.reset
    d.controller.reset = lambda inputs: (resets.append(inputs.t), real_reset(inputs))
    seq = [0]

    def tick(with_state=True):
        if with_state:
            seq[0] += 1
            lc.publish(channels.IMU, imu().encode())
            lc.publish(channels.JOINT_STATE, joint_state(robot, seq[0]).encode())
            drain(lc)
        clock.advance(0.002)
        d.tick()
        drain(lc)
        return col.commands[-1].mode

    assert tick() == bglcm.joint_command_t.MODE_ACTIVE and len(resets) == 1
    modes = [tick(with_state=False) for _ in range(6)]          # 12 ms without a joint state
    assert modes[-1] == bglcm.joint_command_t.MODE_DAMP and d.faults & Fault.STALE_STATE
    assert d.status_mode() == ControllerMode.DAMP
    assert tick() == bglcm.joint_command_t.MODE_ACTIVE
    assert len(resets) == 1 and d.resumes == 1                  # went on, no reset
    for _ in range(d.config.resume_ticks + 5):                    # a dropout past resume_ticks
        tick(with_state=False)
    assert tick() == bglcm.joint_command_t.MODE_ACTIVE and len(resets) == 2 and d.resumes == 1
