"""Bridge core over python-can `virtual` buses with emulated motor firmware, in one process."""

from __future__ import annotations

import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from bgloco.tools.can_bridge import BusBudgetError, load_motor_config
from bgloco.tools.can_bridge.bridge import BridgeError, CanBridge, JointCommand, open_buses
from bgloco.tools.can_bridge.codec import decode_command
from bgloco.tools.can_bridge.config import BusConfig, MotorConfig, MotorMapConfig
from bgloco.tools.can_bridge.emulated_motor import EmulatedMotor, EmulatedMotorNode, EmulatedMotorParams

TELLO = Path(__file__).resolve().parents[1] / "robots" / "tello" / "motors.toml"
DT = 0.002  # s, 500 Hz


def tello_J(cfg) -> np.ndarray:
    """dp/dq of Tello written out from robots.md: p2 = q3 + q2, p3 = q3 − q2, p4 = q4 − k q5, p5 = q4 + k q5."""
    jx = {j: i for i, j in enumerate(cfg.joints)}
    mx = {m.name: i for i, m in enumerate(cfg.motors)}
    k = {d.name: d.k for d in cfg.differentials}
    J = np.zeros((18, 18))
    for s in ("left", "right"):
        J[mx[f"{s}_hip_yaw"], jx[f"{s}_hip_yaw"]] = 1
        J[mx[f"{s}_hip_a"], jx[f"{s}_hip_pitch"]] = 1
        J[mx[f"{s}_hip_a"], jx[f"{s}_hip_roll"]] = 1
        J[mx[f"{s}_hip_b"], jx[f"{s}_hip_pitch"]] = 1
        J[mx[f"{s}_hip_b"], jx[f"{s}_hip_roll"]] = -1
        J[mx[f"{s}_knee_a"], jx[f"{s}_knee"]] = 1
        J[mx[f"{s}_knee_a"], jx[f"{s}_ankle_pitch"]] = -k[f"{s}_knee_ankle"]
        J[mx[f"{s}_knee_b"], jx[f"{s}_knee"]] = 1
        J[mx[f"{s}_knee_b"], jx[f"{s}_ankle_pitch"]] = k[f"{s}_knee_ankle"]
        for j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow"):
            J[mx[f"{s}_{j}"], jx[f"{s}_{j}"]] = 1
    return J


class Rig:
    """Bridge + emulated motors + a sniffer on each bus; the 'physics' holds q, qd fixed per step."""

    def __init__(self, cfg: MotorMapConfig):
        prefix = f"test-{uuid.uuid4().hex[:8]}-"
        self.cfg = cfg
        self.host_buses = open_buses(cfg, interface="virtual", channel_prefix=prefix)
        self.motor_buses = open_buses(cfg, interface="virtual", channel_prefix=prefix)
        self.sniff_buses = open_buses(cfg, interface="virtual", channel_prefix=prefix)
        self.bridge = CanBridge(cfg, self.host_buses)
        self.models = models = cfg.model_table()
        self.motors = [EmulatedMotor(EmulatedMotorParams(m.can_id, models[m.model])) for m in cfg.motors]
        self.nodes = [
            EmulatedMotorNode(self.motor_buses[b.name], [self.motors[i] for i, m in enumerate(cfg.motors)
                                                         if m.bus == b.name])
            for b in cfg.buses
        ]
        self.t = 0.0
        self.J = None

    def step(self, p: np.ndarray, v: np.ndarray):
        """One control cycle with motor shaft angles p (rad) and speeds v (rad/s); returns
        (JointState, applied motor torques (n,), {motor index: decoded frame bytes} sent this cycle)."""
        self.t += DT
        for m, pi, vi in zip(self.motors, p, v):
            m.set_measured(pi, vi)
        self.bridge.send_cycle(self.t)
        for node in self.nodes:
            node.poll(self.t)
        state = self.bridge.collect_replies(0.0, self.t)
        torques = np.array([m.torque(self.t) for m in self.motors])
        return state, torques, self.sniff()

    def sniff(self) -> dict[int, bytes]:
        frames = {}
        for b in self.cfg.buses:
            bus = self.sniff_buses[b.name]
            msg = bus.recv(timeout=0)
            while msg is not None:
                ids = [i for i, m in enumerate(self.cfg.motors) if m.bus == b.name and m.can_id == msg.arbitration_id]
                if ids:  # a command to a configured motor (replies go to the host id)
                    frames[ids[0]] = bytes(msg.data)
                msg = bus.recv(timeout=0)
        return frames

    def close(self):
        for d in (self.host_buses, self.motor_buses, self.sniff_buses):
            for bus in d.values():
                bus.shutdown()


@pytest.fixture
def tello():
    rig = Rig(load_motor_config(TELLO))
    rig.J = tello_J(rig.cfg)
    yield rig
    rig.close()


def enable(rig: Rig, p, v):
    """Poll until every motor has replied, then enter motor mode."""
    with pytest.raises(BridgeError, match="without a reply"):
        rig.bridge.enter_motor_mode(rig.t)
    rig.step(p, v)
    rig.step(p, v)  # the arm bus (rate divider 2) has replied by now as well
    rig.bridge.enter_motor_mode(rig.t)
    _, _, frames = rig.step(p, v)
    assert all(f.hex() == "fffffffffffffffc" for f in frames.values()) and len(frames) == 18
    assert rig.bridge.motor_mode and all(m.motor_mode for m in rig.motors)


def random_state(rng, n=18):
    q = rng.uniform(-0.5, 0.5, n)
    qd = rng.uniform(-1.0, 1.0, n)
    return q, qd


@pytest.mark.parametrize("gains", ["matched", "unmatched"])
def test_joint_pd_gives_expected_joint_torque(tello, gains):
    rng = np.random.default_rng(7 if gains == "matched" else 8)
    J = tello.J
    q, qd = random_state(rng)
    p, v = J @ q, J @ qd
    enable(tello, p, v)
    q_des = q + rng.uniform(-0.05, 0.05, 18)
    qd_des = rng.uniform(-0.5, 0.5, 18)
    if gains == "matched":  # hip roll = pitch, ankle = k² knee (k = 1): realisable in the motors
        kp = np.array([30, 25, 25, 40, 40] * 2 + [10] * 8, dtype=float)
        kd = np.array([0.5, 0.8, 0.8, 1.0, 1.0] * 2 + [0.3] * 8)
    else:
        kp = np.array([30, 15, 45, 50, 20] * 2 + [10] * 8, dtype=float)
        kd = np.array([0.5, 0.4, 1.2, 1.0, 0.3] * 2 + [0.3] * 8)
    tau_ff = rng.uniform(-2, 2, 18)
    expected = kp * (q_des - q) + kd * (qd_des - qd) + tau_ff
    for _ in range(2):  # two cycles so the arm bus (every 2nd cycle) is commanded too
        tello.bridge.set_command(JointCommand(q_des, qd_des, kp, kd, tau_ff), tello.t)
        state, torques, frames = tello.step(p, v)
    tau_joint = J.T @ torques  # virtual work, independent of the bridge's map
    # Tolerance from quantisation: kp·Δp + Δkp·|e| + kd·Δv + Δkd·|ė| + Δt, a few 1e-2 N·m.
    np.testing.assert_allclose(tau_joint, expected, atol=0.08)
    status = {s.name: s for s in tello.bridge.motor_status()}
    diff_motors = [m.name for m in tello.cfg.motors if not m.joint]
    kinds = {status[n].last_frame for n in diff_motors}
    assert kinds == ({"command"} if gains == "matched" else {"host_torque"})
    if gains == "unmatched":  # pure torque frames: kp = kd = 0 on the wire
        for i, m in enumerate(tello.cfg.motors):
            if not m.joint and i in frames:
                c = decode_command(frames[i], tello.models[m.model])
                assert c.kp == 0.0 and c.kd == 0.0
    # back through the map: the replies' torques read as joint torques (a reply carries the
    # torque applied when its frame arrived, so it lags one commanded cycle: run two more)
    for _ in range(2):
        tello.bridge.set_command(JointCommand(q_des, qd_des, kp, kd, tau_ff), tello.t)
        state, _, _ = tello.step(p, v)
    np.testing.assert_allclose(state.tau, expected, atol=0.1)
    np.testing.assert_allclose(state.q, q, atol=1e-3)
    np.testing.assert_allclose(state.qd, qd, atol=0.07)
    assert state.valid.all() and state.motor_mode and not state.faults


def test_command_timeout_gives_damping_within_20ms(tello):
    q, qd = np.zeros(18), np.zeros(18)
    p, v = tello.J @ q, tello.J @ qd
    enable(tello, p, v)
    kp = np.full(18, 20.0)
    tello.bridge.set_command(JointCommand(q + 0.1, qd, kp, np.full(18, 0.5), np.zeros(18)), tello.t)
    t_cmd = tello.t
    first_damping = None
    leg0 = tello.cfg.motors.index(next(m for m in tello.cfg.motors if m.name == "left_hip_yaw"))
    while tello.t - t_cmd < 0.030:
        _, _, frames = tello.step(p, v)
        c = decode_command(frames[leg0], tello.models["tello_leg"])
        age = tello.t - t_cmd
        if c.kp == 0.0:
            first_damping = first_damping or age
            assert c.kd == pytest.approx(tello.cfg.damping_kd, abs=5 / 4095)
            assert abs(c.t_ff) <= tello.models["tello_leg"].lsb("t") and age >= 0.020 - 1e-9
            legs = [s for s in tello.bridge.motor_status() if s.bus != "can2"]
            assert all(s.last_frame == "damping" for s in legs)
        else:
            assert c.kp == pytest.approx(20.0, abs=500 / 4095) and age < 0.020 + 1e-9
    assert first_damping is not None and first_damping <= 0.020 + 1e-9


def test_damp_mode_sends_damping(tello):
    p = v = np.zeros(18)
    enable(tello, p, v)
    tello.bridge.set_command(JointCommand(np.ones(18), p, np.full(18, 50.0), np.ones(18), np.ones(18), mode="damp"),
                             tello.t)
    _, torques, frames = tello.step(p, v)
    for i, data in frames.items():
        c = decode_command(data, tello.models[tello.cfg.motors[i].model])
        assert c.kp == 0.0 and c.kd == pytest.approx(tello.cfg.damping_kd, abs=5 / 4095)
    # zero is not on the 12-bit grids of v and t (it falls between two codes), so a
    # damping frame at rest leaves kd·LSB_v + LSB_t of torque at most
    r = tello.models["tello_leg"]
    assert np.all(np.abs(torques) <= tello.cfg.damping_kd * r.lsb("v") + r.lsb("t"))


def test_silent_motor_faults_and_damps_everyone(tello):
    p, v = np.zeros(18), np.full(18, 0.2)
    enable(tello, p, v)
    kp = np.full(18, 10.0)
    silent = [m.name for m in tello.cfg.motors].index("right_knee_a")
    tello.motors[silent].responsive = False
    for k in range(14):
        tello.bridge.set_command(JointCommand(np.full(18, 0.2), np.zeros(18), kp, np.zeros(18), np.zeros(18)), tello.t)
        state, torques, frames = tello.step(p, v)
        status = tello.bridge.motor_status()[silent]
        if k < 9:
            assert status.fault == "" and not state.faults
    assert status.fault.startswith("no reply for 10 cycles")
    assert state.faults == ("right_knee_a",)
    names = list(tello.cfg.joints)
    assert not state.valid[names.index("right_knee")] and not state.valid[names.index("right_ankle_pitch")]
    assert state.valid[names.index("left_knee")]
    for i, data in frames.items():  # every motor damped (damp_on_fault)
        assert decode_command(data, tello.models[tello.cfg.motors[i].model]).kp == 0.0
    with pytest.raises(BridgeError):  # faulted: motor mode would be refused again after an exit
        tello.bridge.exit_motor_mode()
        tello.step(p, v), tello.step(p, v)
        tello.bridge.enter_motor_mode(tello.t)
    tello.motors[silent].responsive = True
    tello.step(p, v)
    tello.bridge.clear_faults()
    tello.bridge.enter_motor_mode(tello.t)


def test_motor_error_code_faults(tello):
    p = v = np.zeros(18)
    tello.step(p, v)
    tello.motors[0].error_code = 2  # not used by the open family: no fault
    tello.step(p, v)
    assert tello.bridge.motor_status()[0].fault == ""
    arm = [m.name for m in tello.cfg.motors].index("left_elbow")  # AK80-9: error byte is read
    tello.motors[arm].error_code = 2
    tello.step(p, v), tello.step(p, v)
    assert tello.bridge.motor_status()[arm].fault == "motor error 2 (over-current)"


def test_exit_sends_zero_command_then_exit(tello):
    p = v = np.zeros(18)
    enable(tello, p, v)
    tello.bridge.set_command(JointCommand(np.ones(18), p, np.full(18, 50.0), np.ones(18), np.ones(18)), tello.t)
    tello.step(p, v)
    tello.bridge.exit_motor_mode()
    _, _, frames = tello.step(p, v)
    assert len(frames) == 18
    for i, data in frames.items():
        r = tello.models[tello.cfg.motors[i].model]
        c = decode_command(data, r)
        assert c.kp == 0.0 and c.kd == 0.0 and abs(c.t_ff) <= r.lsb("t")
    assert tello.bridge.motor_mode
    _, _, frames = tello.step(p, v)
    assert len(frames) == 18 and all(f.hex() == "fffffffffffffffd" for f in frames.values())
    assert not tello.bridge.motor_mode and not any(m.motor_mode for m in tello.motors)
    _, _, frames = tello.step(p, v)  # back to polling: zero commands, no motor mode
    assert not any(m.motor_mode for m in tello.motors)


def test_zero_only_on_calibrate_and_only_outside_motor_mode(tello):
    rng = np.random.default_rng(2)
    p_raw = rng.uniform(-1, 1, 18)
    v = np.zeros(18)
    for _ in range(20):  # ordinary cycles never zero
        tello.step(p_raw, v)
    assert all(m.zero_offset == 0.0 for m in tello.motors)
    tello.bridge.calibrate_zero(["left_hip_a"], tello.t)
    _, _, frames = tello.step(p_raw, v)
    i = [m.name for m in tello.cfg.motors].index("left_hip_a")
    assert frames[i].hex() == "fffffffffffffffe"
    assert tello.motors[i].zero_offset == p_raw[i]
    assert sum(m.zero_offset != 0.0 for m in tello.motors) == 1
    _, _, frames = tello.step(p_raw, v)
    assert frames == {}  # settling: nothing is sent
    with pytest.raises(BridgeError, match="zero_settle_s"):
        tello.bridge.enter_motor_mode(tello.t)
    while tello.t < 0.7:
        state, _, _ = tello.step(p_raw, v)
    assert abs(tello.bridge.motor_status()[i].reply.p) < 1e-3
    tello.bridge.enter_motor_mode(tello.t)
    tello.step(p_raw, v)
    with pytest.raises(BridgeError, match="outside motor mode"):
        tello.bridge.calibrate_zero()


def test_arm_bus_every_second_cycle(tello):
    p = v = np.zeros(18)
    counts = []
    for _ in range(6):
        _, _, frames = tello.step(p, v)
        counts.append(len(frames))
    assert counts == [18, 10, 18, 10, 18, 10]
    assert not tello.bridge.joint_state().faults


def test_malformed_and_foreign_frames_are_counted_not_raised(tello):
    p = v = np.zeros(18)
    tello.step(p, v)
    bus = tello.motor_buses["can0"]
    bus.send(can.Message(arbitration_id=0, data=b"\x01\x02\x03", is_extended_id=False))
    bus.send(can.Message(arbitration_id=0, data=bytes([42, 0, 0, 0, 0, 0, 0, 0]), is_extended_id=False))
    bus.send(can.Message(arbitration_id=0, data=bytes.fromhex("fffffffffffffffc"), is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
    tello.step(p, v)
    stats = tello.bridge.bus_stats()[0]
    assert stats.frame_errors == 3 and stats.foreign_frames == 1
    assert "special frame" in stats.last_error or "bytes" in stats.last_error or "not configured" in stats.last_error
    assert not tello.bridge.joint_state().faults


def test_command_shape_and_values_checked(tello):
    with pytest.raises(ValueError, match="joints"):
        tello.bridge.set_command(JointCommand(*[np.zeros(10)] * 5), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        JointCommand(np.full(18, np.nan), *[np.zeros(18)] * 4)
    with pytest.raises(ValueError, match="mode"):
        JointCommand(*[np.zeros(18)] * 5, mode="walk")


def test_commands_from_before_enter_are_dropped(tello):
    p = v = np.zeros(18)
    tello.step(p, v), tello.step(p, v)
    tello.bridge.set_command(JointCommand(np.ones(18), p, np.full(18, 50.0), p, p), tello.t)
    tello.bridge.enter_motor_mode(tello.t)
    tello.step(p, v)
    _, _, frames = tello.step(p, v)
    assert all(decode_command(d, tello.models[tello.cfg.motors[i].model]).kp == 0.0 for i, d in frames.items())


def test_bridge_refuses_a_config_over_budget():
    cfg = MotorMapConfig(
        robot="crowded", joints=tuple(f"j{i}" for i in range(10)), buses=(BusConfig("can0"),),
        motors=tuple(MotorConfig(f"m{i}", "can0", i + 1, "AK80-9", joint=f"j{i}") for i in range(10)),
    )
    with pytest.raises(BusBudgetError, match="'can0': 10 motors"):
        CanBridge(cfg, {"can0": None})


def test_random_traffic_never_raises(tello):
    """Random frames (ids, lengths 0-8, bytes) on every bus: counted, never raised, state stays sane."""
    import random

    rnd = random.Random(5)
    p = v = np.zeros(18)
    tello.step(p, v)
    sent = 0
    for b in tello.cfg.buses:
        bus = tello.motor_buses[b.name]
        for _ in range(1500):
            arb = 0 if rnd.random() < 0.7 else rnd.randrange(0x800)
            bus.send(can.Message(arbitration_id=arb, data=rnd.randbytes(rnd.randrange(9)), is_extended_id=False))
            sent += 1
    tello.bridge.collect_replies(0.0, tello.t)
    stats = tello.bridge.bus_stats()
    handled = sum(s.frame_errors + s.foreign_frames for s in stats)
    replies = sum(s.replies for s in tello.bridge.motor_status()) - 18
    assert handled + replies == sent
    state = tello.bridge.joint_state()
    assert np.all(np.isfinite(state.q)) and np.all(np.isfinite(state.tau))


def test_cycle_waits_for_replies_from_a_motor_thread(tello):
    """cycle(): send, then wait (wall clock) until every commanded motor answered; motors on a thread."""
    import threading

    stop = threading.Event()

    def serve():
        while not stop.is_set():
            for node in tello.nodes:
                node.poll(0.0, timeout_s=0.0005)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        for k in range(3):
            state = tello.bridge.cycle(now_s=0.002 * (k + 1), reply_timeout_s=0.5)
        assert state.valid.all()
        assert all(s.replies >= 2 for s in tello.bridge.motor_status())
    finally:
        stop.set()
        th.join(timeout=2)
