"""The `bgloco can-bridge` process: across processes, and in one process with a fake clock.

Across processes: the bridge (`python -m bgloco.tools.can_bridge_cmd`), the emulator node
(`python -m bgloco.tools.can_bridge.emulator_node`) on udp_multicast buses, and, where a
test needs one, a fake daemon publishing BG_JOINT_COMMAND at 500 Hz. Both CAN processes
load the same motor map: Tello's motors.toml with one change, `reply_fault_cycles` 100
instead of 10, because the Python emulator on a shared 2-core host stalls for tens of ms
(real firmware does not); the exact 10-cycle watchdog is tested in one process below and
in tests/test_can_bridge.py. The test process listens to LCM and sniffs bus can0; the
sniffer's frames carry kernel receive timestamps (CLOCK_REALTIME), the clock the fake
daemon stamps its commands with. Each test uses its own LCM URL (random port, ttl=0) and
its own UDP ports, so parallel runs on this host do not cross; they are skipped, with the
reason, where the host has no multicast route.

In one process (always run, no multicast needed): the same BridgeProcess on memq:// LCM,
a fake clock and buses that hand every frame straight to emulated firmware: rejects,
the command-timeout arithmetic on every bus's grid, ENABLE refusal / fault
acknowledgement, and the stop sequence, all exact.

Figures (damping latency, fault detection time, joint-state rate) are printed: run with -s.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import lcm
import numpy as np
import pytest

from bgloco.messages import bglcm, channels, joint_order_hash
from bgloco.tools.can_bridge import load_motor_config
from bgloco.tools.can_bridge.codec import PRESETS, SpecialFrame, decode_command, special_frame, special_kind
from bgloco.tools.can_bridge.maps import JointActuatorMap

ROOT = Path(__file__).resolve().parents[1]
TELLO = ROOT / "robots" / "tello" / "motors.toml"
PY = sys.executable
ORPHAN_S = 90.0  # s, every child process ends by itself after this long (should the test runner die)
LCM_ALLOWANCE_S = 0.080  # s, sanity bound on LCM delivery + process wake-up on a loaded shared host
REPLY_FAULT_CYCLES = 100  # missed replies → fault, in the chain tests (Tello's 10 with a stall-free emulator)
SPRING = 1.0  # N·m/rad, the emulator's spring (passed explicitly)
KP, KD = 20.0, 1.0  # joint gains of the fake daemon's PD hold
Q_TARGET = np.round(np.linspace(-0.3, 0.3, 18), 4)  # rad, hold target per joint (Tello joint order)
Q_MARK = 4e-4  # rad, added as Q_MARK·(seq % 8) to the even joints: consecutive commands differ on the wire
MARK = (np.arange(18) % 2 == 0).astype(float)

FAKE_DAEMON = r"""
import sys, time
import numpy as np
from bgloco import messages
from bgloco.messages import bglcm, channels
from bgloco.tools.can_bridge import load_motor_config
cfg = load_motor_config(sys.argv[1])
target = np.array([float(x) for x in sys.argv[2].split(",")])
kp, kd, q_mark, hash_offset = float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
lc = messages.connect()
n = len(cfg.joints)
m = bglcm.joint_command_t()
m.num_joints = n
m.joint_order_hash = messages.joint_order_hash(cfg.joints) + hash_offset
m.mode = m.MODE_ACTIVE
m.state_seq = -1
m.kp, m.kd, m.qd_des, m.tau_ff = [kp] * n, [kd] * n, [0.0] * n, [0.0] * n
mark = (np.arange(n) % 2 == 0).astype(float)  # one joint of every differential pair: every motor sees it
T = 0.002
t0 = time.monotonic()
k = 0
print("publishing", flush=True)
while time.monotonic() - t0 < float(sys.argv[7]):  # an orphan (test runner killed) ends by itself
    k += 1
    dt = t0 + k * T - time.monotonic()
    if dt > 0:
        time.sleep(dt)
    m.seq = k
    m.utime = time.time_ns() // 1000  # CLOCK_REALTIME, us: comparable with the sniffer's frame timestamps
    m.q_des = (target + q_mark * (k % 8) * mark).tolist()
    lc.publish(channels.JOINT_COMMAND, m.encode())
"""


def _ports() -> tuple[int, int]:
    """(LCM port, first of three CAN-bus UDP ports): random below the ephemeral range and apart
    (the ports `bgloco sim` draws, tools/sim_cmd.py)."""
    from bgloco.tools.sim_cmd import private_can_bus, private_url, url_port

    url = private_url()
    return url_port(url), private_can_bus(url)[1]


def _multicast_or_skip(url: str, udp_port: int) -> None:
    try:
        lcm.LCM(url)
        bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", port=udp_port, hop_limit=0, fd=False)
        bus.shutdown()
    except Exception as exc:  # no multicast route, no msgpack: the chain cannot cross processes here
        pytest.skip(f"udp multicast unavailable on this host ({type(exc).__name__}: {exc}); "
                    "add a route with `sudo ip route add 224.0.0.0/4 dev lo`")


class LcmTap:
    """Records raw LCM messages (receive time CLOCK_REALTIME s, bytes) per channel, in a thread."""

    def __init__(self, url: str, chans):
        self.lc = lcm.LCM(url)
        self.msgs = {c: [] for c in chans}
        self._lock = threading.Lock()
        for c in chans:
            self.lc.subscribe(c, self._on)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on(self, channel, data):
        with self._lock:
            self.msgs[channel].append((time.time(), data))

    def _run(self):
        while not self._stop.is_set():
            self.lc.handle_timeout(20)

    def get(self, channel, cls, since: float = 0.0):
        with self._lock:
            raw = [(t, d) for t, d in self.msgs[channel] if t >= since]
        return [(t, cls.decode(d)) for t, d in raw]

    def last(self, channel, cls):
        with self._lock:
            if not self.msgs[channel]:
                return None
            t, d = self.msgs[channel][-1]
        return t, cls.decode(d)

    def publish(self, channel, msg):
        self.lc.publish(channel, msg.encode())

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)


class Sniffer:
    """Every frame on one udp_multicast bus: (kernel timestamp CLOCK_REALTIME s, arbitration id, data)."""

    def __init__(self, port: int):
        self.bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", port=port, hop_limit=0, fd=False)
        self.frames: list[tuple[float, int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()


class Chain:
    """Starts and stops the processes of one test; every process's stderr goes to tmp_path."""

    def __init__(self, tmp_path: Path):
        self.tmp = tmp_path
        self.lcm_port, self.udp_port = _ports()
        self.url = f"udpm://239.255.76.67:{self.lcm_port}?ttl=0"
        _multicast_or_skip(self.url, self.udp_port)
        self.env = dict(os.environ, LCM_DEFAULT_URL=self.url, PYTHONUNBUFFERED="1")
        self.procs: dict[str, subprocess.Popen] = {}
        # Tello's motor map with one change: the reply watchdog. The emulator is Python on shared
        # CI cores and can stall for tens of ms, which the real firmware does not; the exact
        # 10-cycle watchdog is tested in-process (tests/test_can_bridge.py).
        text = TELLO.read_text()
        assert "reply_fault_cycles = 10 " in text
        self.motors = tmp_path / "motors.toml"
        self.motors.write_text(text.replace("reply_fault_cycles = 10 ", f"reply_fault_cycles = {REPLY_FAULT_CYCLES} "))
        self.cfg = load_motor_config(self.motors)
        self.map = JointActuatorMap.from_config(self.cfg)
        self.tap = LcmTap(self.url, [channels.JOINT_STATE, channels.MOTOR_STATE, channels.JOINT_COMMAND])
        self.sniffer: Sniffer | None = None

    def sniff(self) -> Sniffer:
        """Start sniffing bus can0 (bus 0, the left leg): only where a test needs frames (it costs CPU)."""
        self.sniffer = Sniffer(self.udp_port)
        return self.sniffer

    def start(self, name: str, *args: str) -> subprocess.Popen:
        with open(self.tmp / f"{name}.err", "w") as err:
            p = subprocess.Popen([PY, *args], env=self.env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        self.procs[name] = p
        return p

    def emulator(self, *extra: str) -> subprocess.Popen:
        return self.start("emulator", "-m", "bgloco.tools.can_bridge.emulator_node", "--config", str(self.motors),
                          "--udp-port", str(self.udp_port), "--spring", str(SPRING),
                          "--summary-json", str(self.tmp / "emulator.json"), "--duration", str(ORPHAN_S), *extra)

    def bridge(self, *extra: str) -> subprocess.Popen:
        return self.start("bridge", "-m", "bgloco.tools.can_bridge_cmd", "--config", str(self.motors),
                          "--interface", "udp_multicast", "--udp-port", str(self.udp_port),
                          "--summary-json", str(self.tmp / "bridge.json"), "--duration", str(ORPHAN_S), *extra)

    def fake_daemon(self, hash_offset: int = 0) -> subprocess.Popen:
        return self.start("daemon", "-c", FAKE_DAEMON, str(self.motors), ",".join(map(str, Q_TARGET)), str(KP), str(KD),
                          str(Q_MARK), str(hash_offset), str(ORPHAN_S))

    def stderr(self, name: str) -> str:
        return (self.tmp / f"{name}.err").read_text()

    def stop(self, name: str, timeout: float = 10.0) -> int:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            pytest.fail(f"{name} did not stop within {timeout} s of SIGTERM:\n{self.stderr(name)}")

    def summary(self, name: str) -> dict:
        return json.loads((self.tmp / f"{name}.json").read_text())

    def wait_motor_state(self, predicate, timeout: float, what: str):
        """The first BG_MOTOR_STATE (time, msg) for which predicate(msg), received from now on."""
        t0 = time.time()
        while time.time() - t0 < timeout:
            for name, p in self.procs.items():
                if p.poll() is not None and name != "daemon":
                    pytest.fail(f"{name} exited with {p.returncode} while waiting for {what}:\n{self.stderr(name)}")
            for t, msg in self.tap.get(channels.MOTOR_STATE, bglcm.motor_state_t, since=t0):
                if predicate(msg):
                    return t, msg
            time.sleep(0.02)
        pytest.fail(f"no BG_MOTOR_STATE with {what} within {timeout} s\nbridge:\n{self.stderr('bridge')}"
                    f"\nemulator:\n{self.stderr('emulator')}")

    def close(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        self.tap.close()
        if self.sniffer is not None:
            self.sniffer.close()


@pytest.fixture
def chain(tmp_path):
    c = Chain(tmp_path)
    yield c
    c.close()


def _operator(motor_request: int, seq: int) -> bglcm.operator_t:
    m = bglcm.operator_t()
    m.utime, m.seq, m.motor_request = time.time_ns() // 1000, seq, motor_request
    return m


def _enable(chain: Chain, timeout: float = 15.0) -> None:
    """Operator ENABLE (repeated until the bridge is in motor mode: it refuses until every motor replied)."""
    t0, seq = time.time(), 0
    while time.time() - t0 < timeout:
        chain.tap.publish(channels.OPERATOR, _operator(bglcm.operator_t.MOTOR_REQUEST_ENABLE, seq))
        seq += 1
        last = chain.tap.last(channels.MOTOR_STATE, bglcm.motor_state_t)
        if last and last[0] > t0 and all(last[1].motor_mode) and not any(last[1].fault):
            return
        time.sleep(0.1)
    pytest.fail(f"bridge never entered motor mode on ENABLE:\n{chain.stderr('bridge')}")


def _motor_frames(frames, can_id: int, since: float = 0.0):
    """Frames the host sent to motor `can_id` on the sniffed bus: (t, data)."""
    return [(t, d) for t, i, d in frames if i == can_id and t >= since]


def _is_damping(data: bytes, ranges, kd: float) -> bool:
    if special_kind(data) is not None:
        return False
    c = decode_command(data, ranges)
    return c.kp == 0.0 and abs(c.kd - kd) <= ranges.lsb("kd") and abs(c.t_ff) <= ranges.lsb("t") \
        and abs(c.p_des) <= ranges.lsb("p")


def test_pd_hold_damping_after_daemon_killed_and_safe_exit(chain: Chain):
    cfg, m = chain.cfg, chain.map
    ranges = cfg.model_table()["tello_leg"]
    chain.emulator()
    chain.bridge()
    chain.fake_daemon()
    _enable(chain)

    # --- a PD hold around Q_TARGET moves the emulated joints to the spring-loaded equilibrium.
    # Motor space: kp_m = J^-T Kq J^-1 (diagonal: uniform joint gains), spring K on every shaft:
    # equilibrium kp_m (p_des - p) = K p  ->  p = kp_m p_des / (kp_m + K).
    kp_m, _, local = m.motor_gains(np.full(18, KP), np.full(18, KD))
    assert local.all()
    p_des = m.motor_positions(Q_TARGET + 3.5 * Q_MARK * MARK)  # the mean of the daemon's marks
    p_eq = kp_m * p_des / (kp_m + SPRING)
    q_eq = m.joint_positions(p_eq)
    # Settles in ~0.4 s (J = 0.022 kg m^2, zeta ~ 0.5); on a loaded shared host the daemon or the
    # bridge can stall past the command timeout, and the damping episodes slow it: wait for it.
    t_start, err = time.time(), np.inf
    while time.time() - t_start < 8.0:
        time.sleep(0.25)
        states = chain.tap.get(channels.JOINT_STATE, bglcm.joint_state_t, since=time.time() - 0.25)
        if states:
            q = np.median([st.q for _, st in states], axis=0)
            tau = np.median([st.tau for _, st in states], axis=0)
            err = np.max(np.abs(q - q_eq))
            if err < 6e-3 and np.max(np.abs(tau - m.joint_torques(SPRING * p_eq))) < 0.08:
                break
    print(f"\nPD hold: at the equilibrium (max error {1e3 * err:.1f} mrad) {time.time() - t_start + 0.25:.2f} s "
          f"after ENABLE; BG_JOINT_STATE received at {len(states) / 0.25:.0f} Hz")
    js = states[-1][1]
    assert js.num_joints == 18 and js.joint_order_hash == joint_order_hash(cfg.joints)
    np.testing.assert_allclose(q, q_eq, atol=6e-3, err_msg="joints are not at the PD + spring equilibrium")
    assert np.max(np.abs(q - Q_TARGET)) > 0.015  # the spring's pull is visible: this is physics, not an echo
    # measured torque: tau_q = J^T tau_m, with tau_m = K p at rest
    np.testing.assert_allclose(tau, m.joint_torques(SPRING * p_eq), atol=0.08)
    t_ms, ms = chain.tap.last(channels.MOTOR_STATE, bglcm.motor_state_t)
    assert list(ms.name) == [mo.name for mo in cfg.motors] and not any(ms.fault) and all(ms.motor_mode)
    js_at = min(states, key=lambda x: abs(x[0] - t_ms))[1]  # the joint state nearest that motor state
    np.testing.assert_allclose(ms.position, m.motor_positions(np.array(js_at.q)), atol=5e-3)
    # at the equilibrium, like q above: the median over the last 0.25 s, with the joint tolerance
    # carried through the map (a differential motor is the sum of two joints: |dp/dq| row sums of 2)
    recent = chain.tap.get(channels.MOTOR_STATE, bglcm.motor_state_t, since=t_ms - 0.25)
    p_atol = 6e-3 * np.abs(m.J).sum(axis=1)                                  # m.J: dp/dq
    p_err = np.abs(np.median([r.position for _, r in recent], axis=0) - p_eq)
    assert np.all(p_err <= p_atol), f"motors off the equilibrium: error {p_err} rad, tolerance {p_atol} rad"

    # --- SIGKILL the daemon: damping frames within 20 ms of its last command
    chain.sniff()
    time.sleep(0.2)
    t_kill = time.time()
    chain.procs["daemon"].kill()
    chain.procs["daemon"].wait()
    time.sleep(0.4)
    last_cmd = chain.tap.last(channels.JOINT_COMMAND, bglcm.joint_command_t)[1]
    t_last_cmd = last_cmd.utime * 1e-6  # when the daemon published it (CLOCK_REALTIME)
    period = 1.0 / cfg.rate_hz
    from_publish, from_frame, late = [], [], []
    for can_id in (1, 2, 3, 4, 5):  # left leg, bus can0 (one frame per motor per cycle)
        fr = _motor_frames(chain.sniffer.frames, can_id, since=t_kill - 0.3)
        damp = [k for k, (t, d) in enumerate(fr) if _is_damping(d, ranges, cfg.damping_kd)]
        assert damp, f"motor {can_id}: no damping frame after the daemon was killed"
        k_d = damp[0]
        assert k_d > 0 and all(_is_damping(d, ranges, cfg.damping_kd) for _, d in fr[k_d:]), \
            "damping must follow the commands and last"
        assert decode_command(fr[k_d - 1][1], ranges).kp > 0  # before it: the PD command
        # the first frame carrying the daemon's last command (consecutive commands differ on the wire)
        k_c = k_d - 1
        while k_c > 0 and fr[k_c - 1][1] == fr[k_d - 1][1]:
            k_c -= 1
        from_publish.append(fr[k_d][0] - t_last_cmd)
        from_frame.append(fr[k_d][0] - fr[k_c][0])
        # how late the damping cycle ran (this host is shared: a tick can start late)
        late.append(max(0.0, fr[k_d][0] - fr[k_d - 1][0] - period))
    from_publish, from_frame, late = map(np.array, (from_publish, from_frame, late))
    print(f"\ndamping latency after SIGKILL of the daemon (bus can0, 5 motors): from its last published command "
          f"{1e3 * from_publish.min():.2f}-{1e3 * from_publish.max():.2f} ms; from the first frame carrying that "
          f"command {1e3 * from_frame.min():.2f}-{1e3 * from_frame.max():.2f} ms; the damping cycle ran "
          f"{1e3 * late.max():.2f} ms late (limit 20 ms)")
    # the bridge's decision, on its own grid: damping no later than 20 ms after it first sent the last command
    assert np.all(from_frame - late <= 0.020), (from_frame, late)
    # End to end, LCM transport and the scheduling of this shared host on top: typically 15-19 ms;
    # a bridge process that the host does not run for a while adds that while: only a sanity bound.
    assert np.all(from_publish <= 0.020 + LCM_ALLOWANCE_S), (from_publish, late)
    ms = chain.tap.last(channels.MOTOR_STATE, bglcm.motor_state_t)[1]
    assert all(ms.motor_mode) and not any(ms.fault), (  # damping, not a fault: still in motor mode
        chain.stderr("bridge") + chain.stderr("emulator"))

    # --- SIGTERM the bridge: all-zero command, exit motor mode, exit code 0
    t_term = time.time()
    assert chain.stop("bridge") == 0, chain.stderr("bridge")
    time.sleep(0.1)
    for can_id in (1, 2, 3, 4, 5):
        fr = _motor_frames(chain.sniffer.frames, can_id, since=t_term - 0.05)
        assert len(fr) >= 3, f"motor {can_id}: frames after SIGTERM: {fr}"
        assert fr[-1][1] == special_frame(SpecialFrame.EXIT_MOTOR_MODE), f"motor {can_id}: last frame not exit"
        c = decode_command(fr[-2][1], ranges)
        assert abs(c.p_des) <= ranges.lsb("p") and c.kp == 0 and c.kd == 0 and abs(c.t_ff) <= ranges.lsb("t"), \
            f"motor {can_id}: the frame before exit is not the all-zero command: {c}"
    s = chain.summary("bridge")
    assert s["motor_mode_at_exit"] is False and s["exited_motor_mode"] == 1 and s["entered_motor_mode"] == 1
    assert s["commands_accepted"] > 200 and not s["rejects"] and not s["faults"]
    assert s["command_timeout_core_s"] == pytest.approx(0.014)
    assert chain.stop("emulator") == 0
    emu = chain.summary("emulator")
    assert not any(mo["motor_mode"] for mo in emu["motors"].values()), "a motor is still in motor mode"


def test_silent_motor_is_a_fault_on_motor_state(chain: Chain):
    silent = "left_knee_a"  # can0, id 4
    chain.emulator("--silent", silent, "--silent-after", "2.5")
    chain.bridge("--enable")
    chain.sniff()
    names = [mo.name for mo in chain.cfg.motors]
    k = names.index(silent)
    chain.wait_motor_state(lambda ms: all(ms.motor_mode) and not any(ms.fault), 10.0, "motor mode, no fault")
    t_fault, ms = chain.wait_motor_state(lambda ms: any(ms.fault), 10.0, "a fault")
    assert ms.fault[k] and sum(ms.fault) == 1, (f"faults {[n for n, f in zip(names, ms.fault) if f]}\n"
                                               f"bridge:\n{chain.stderr('bridge')}")
    assert ms.error[k] == 0  # silent, not an error code
    replies = [t for t, i, d in chain.sniffer.frames if i == 0 and d[0] == 4]
    last_reply = max(t for t in replies if t < t_fault)
    detect = t_fault - last_reply
    print(f"\nsilent motor {silent}: fault on BG_MOTOR_STATE {1e3 * detect:.1f} ms after its last reply "
          f"(reply_fault_cycles = {chain.cfg.reply_fault_cycles} at {chain.cfg.rate_hz:g} Hz)")
    watchdog = chain.cfg.reply_fault_cycles / chain.cfg.rate_hz
    assert watchdog - 0.004 <= detect < watchdog + 1.0  # + the scheduling of this shared host
    # the joint state is withheld from then on (the knee-ankle pair is unknown)
    time.sleep(0.3)
    late_states = chain.tap.get(channels.JOINT_STATE, bglcm.joint_state_t, since=t_fault + 0.05)
    assert not late_states, f"{len(late_states)} BG_JOINT_STATE published after the fault"
    assert chain.stop("bridge") == 0
    s = chain.summary("bridge")
    assert list(s["faults"]) == [silent] and "no reply" in s["faults"][silent]
    assert s["joint_states_withheld"] > 0
    assert re.search(rf"motor FAULT: \[{silent} \(can0, id 4\)\]: no reply for {REPLY_FAULT_CYCLES} cycles; "
                     "damping every motor",
                     chain.stderr("bridge")), chain.stderr("bridge")


def test_bad_joint_order_hash_is_rejected_and_counted_then_disable_and_calibrate(chain: Chain):
    ranges = chain.cfg.model_table()["tello_leg"]
    chain.emulator()
    chain.bridge("--enable")
    chain.wait_motor_state(lambda ms: all(ms.motor_mode), 10.0, "motor mode")
    chain.sniff()
    t0 = time.time()
    chain.fake_daemon(hash_offset=1)
    t_wait = time.time()  # until ~300 bad commands are out (the daemon starts slowly on a loaded host)
    while len(chain.tap.get(channels.JOINT_COMMAND, bglcm.joint_command_t, since=t0)) < 300 \
            and time.time() - t_wait < 15.0:
        time.sleep(0.1)
    # one wrong-size and one NaN command from the test itself
    bad = bglcm.joint_command_t()
    bad.num_joints, bad.joint_order_hash, bad.mode = 3, joint_order_hash(chain.cfg.joints), 1
    bad.q_des = bad.qd_des = bad.kp = bad.kd = bad.tau_ff = [0.0] * 3
    chain.tap.publish(channels.JOINT_COMMAND, bad)
    nan = bglcm.joint_command_t()
    nan.num_joints, nan.joint_order_hash, nan.mode = 18, joint_order_hash(chain.cfg.joints), 1
    nan.q_des, nan.qd_des, nan.kp, nan.kd, nan.tau_ff = [float("nan")] * 18, [0.0] * 18, [1.0] * 18, [0.1] * 18, \
        [0.0] * 18
    chain.tap.publish(channels.JOINT_COMMAND, nan)
    time.sleep(0.2)
    published = len(chain.tap.get(channels.JOINT_COMMAND, bglcm.joint_command_t, since=t0)) - 2
    chain.procs["daemon"].kill()

    # operator DISABLE: all-zero command, exit frame; the bridge keeps polling
    t_disable = time.time()
    for seq in range(3):
        chain.tap.publish(channels.OPERATOR, _operator(bglcm.operator_t.MOTOR_REQUEST_DISABLE, seq))
        time.sleep(0.05)
    chain.wait_motor_state(lambda ms: not any(ms.motor_mode), 5.0, "motor mode off after DISABLE")
    # operator CALIBRATE, published 5 times in a row: one set-zero frame per motor (request edge)
    t_cal = time.time()
    for seq in range(5):
        chain.tap.publish(channels.OPERATOR, _operator(bglcm.operator_t.MOTOR_REQUEST_CALIBRATE, 10 + seq))
        time.sleep(0.05)
    time.sleep(0.7)  # zero_settle_s = 0.5: nothing is sent meanwhile, then polls again
    assert chain.stop("bridge") == 0
    for can_id in (1, 2, 3, 4, 5):
        fr = _motor_frames(chain.sniffer.frames, can_id, since=t_disable)
        kinds = [special_kind(d) for t, d in fr if t < t_cal]
        assert SpecialFrame.EXIT_MOTOR_MODE in kinds, f"motor {can_id}: no exit frame after DISABLE"
        k = kinds.index(SpecialFrame.EXIT_MOTOR_MODE)
        before = decode_command(fr[k - 1][1], ranges)
        assert before.kp == 0 and before.kd == 0 and abs(before.t_ff) <= ranges.lsb("t")  # the all-zero command
        zeros = [t for t, d in fr if special_kind(d) is SpecialFrame.SET_ZERO]
        assert len(zeros) == 1, f"motor {can_id}: {len(zeros)} set-zero frames for one CALIBRATE request edge"
        gap = min(t for t, d in fr if t > zeros[0]) - zeros[0]
        assert gap >= chain.cfg.zero_settle_s - 0.01, f"motor {can_id}: a frame {gap:.3f} s after set-zero"
    s = chain.summary("bridge")
    assert s["operator_requests"] == {"DISABLE": 3, "CALIBRATE": 1}, s["operator_requests"]
    assert s["commands_accepted"] == 0
    # (this shared host may run the fake daemon well below 500 Hz; LCM may drop a datagram)
    assert published > 20 and s["rejects"]["joint_order_hash"] >= 0.8 * published, (s["rejects"], published)
    assert s["rejects"]["num_joints"] == 1 and s["rejects"]["invalid"] == 1, s["rejects"]
    err = chain.stderr("bridge")
    assert "rejected BG_JOINT_COMMAND (joint_order_hash" in err and "expected" in err
    assert len(re.findall(r"rejected BG_JOINT_COMMAND \(joint_order_hash", err)) <= 5  # rate-limited log
    # nothing the rejected commands asked for ever reached a motor
    for can_id in (1, 2, 3, 4, 5):
        for t, d in _motor_frames(chain.sniffer.frames, can_id, since=t0):
            if special_kind(d) is None:
                assert decode_command(d, ranges).kp == 0.0, f"motor {can_id} got a PD command at {t}"


def test_budget_refusal_exits_2_with_the_message(tmp_path):
    text = TELLO.read_text()
    assert "rate_divider = 2" in text
    over = tmp_path / "motors.toml"
    over.write_text(text.replace("rate_divider = 2", "rate_divider = 1"))  # 8 arm motors at 500 Hz on can2
    r = subprocess.run([PY, "-m", "bgloco.tools.can_bridge_cmd", "--config", str(over), "--interface", "virtual",
                        "--lcm-url", "memq://", "--duration", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stderr
    assert "bus 'can2': 8 motors" in r.stderr and "CANNOT meet 500 Hz" in r.stderr
    assert "2.08 ms" in r.stderr and "Fix: spread these motors over at least 2 buses" in r.stderr
    assert "can0" not in r.stderr.split("refused:")[1]  # only the bus that does not fit is named


def test_cli_registers_can_bridge_subcommand():
    import argparse

    from bgloco.tools import can_bridge_cmd

    parser = argparse.ArgumentParser(prog="bgloco")
    can_bridge_cmd.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["can-bridge", "--interface", "udp_multicast", "--udp-port", "45000", "--enable",
                              "--duration", "2", "--lcm-url", "memq://"])
    assert args.func is can_bridge_cmd.main
    cfg = can_bridge_cmd._config(args)
    assert cfg.interface == "udp_multicast" and cfg.udp_port == 45000 and cfg.enable_at_start
    assert cfg.duration_s == 2.0 and cfg.lcm_url == "memq://"
    assert Path(cfg.motors) == TELLO  # default: robots/tello/motors.toml
    assert not can_bridge_cmd._config(parser.parse_args(["can-bridge"])).enable_at_start  # enable is opt-in


# --------------------------------------------------------------------------------------------
# The same process logic in one process, deterministic: memq:// LCM, a fake clock, and buses
# that hand every frame straight to emulated firmware (no threads, no multicast needed).

PRESET_ARM = PRESETS["AK10-9"]
PRESET_LEG = load_motor_config(TELLO).model_table()["tello_leg"]


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)


class DirectBus:
    """A python-can-like bus whose frames reach emulated motors at once; their replies queue for recv."""

    def __init__(self, motors, clock: FakeClock):
        self.motors = {mo.params.can_id: mo for mo in motors}
        self.clock = clock
        self.replies: list[can.Message] = []
        self.sent: list[tuple[float, int, bytes]] = []

    def send(self, msg, timeout=None):
        data = bytes(msg.data)
        self.sent.append((self.clock.now(), msg.arbitration_id, data))
        mo = self.motors.get(msg.arbitration_id)
        if mo is not None:
            reply = mo.handle_frame(msg.arbitration_id, data, self.clock.now())
            if reply is not None:
                self.replies.append(can.Message(arbitration_id=mo.params.host_id, data=reply, is_extended_id=False))

    def recv(self, timeout=None):
        return self.replies.pop(0) if self.replies else None

    def shutdown(self):
        pass


@pytest.fixture
def inproc():
    from bgloco.messages import connect
    from bgloco.tools.can_bridge.emulated_motor import EmulatedMotor, EmulatedMotorParams
    from bgloco.tools.can_bridge.process import BridgeProcess, CanBridgeProcessConfig

    cfg = load_motor_config(TELLO)
    models = cfg.model_table()
    clock = FakeClock()
    motors = [EmulatedMotor(EmulatedMotorParams(mo.can_id, models[mo.model])) for mo in cfg.motors]
    buses = {b.name: DirectBus([motors[i] for i, mo in enumerate(cfg.motors) if mo.bus == b.name], clock)
             for b in cfg.buses}
    lc = connect("memq://")
    proc = BridgeProcess(CanBridgeProcessConfig(motors=str(TELLO)), lc=lc, buses=buses, clock=clock)
    proc.test_motors, proc.test_buses, proc.test_clock = motors, buses, clock
    yield proc
    proc.close()


def _cycle(proc, n: int = 1):
    for _ in range(n):
        proc.lc.handle_timeout(0)
        proc.tick()
        proc.test_clock.t += proc.period


def _command(cfg, *, hash_offset=0, n=None, q=0.2, kp=KP, nan=False) -> bglcm.joint_command_t:
    n = len(cfg.joints) if n is None else n
    m = bglcm.joint_command_t()
    m.num_joints, m.joint_order_hash, m.mode = n, joint_order_hash(cfg.joints) + hash_offset, 1
    m.q_des = [float("nan") if nan else q] * n
    m.qd_des, m.kp, m.kd, m.tau_ff = [0.0] * n, [kp] * n, [KD] * n, [0.0] * n
    return m


def _publish(proc, channel, msg):
    proc.lc.publish(channel, msg.encode())
    while proc.lc.handle_timeout(0) > 0:
        pass


def test_inprocess_rejects_are_counted_and_never_reach_a_motor(inproc):
    cfg, op = inproc.motor_config, bglcm.operator_t
    _cycle(inproc, 2)
    _publish(inproc, channels.OPERATOR, _operator(op.MOTOR_REQUEST_ENABLE, 0))
    _cycle(inproc, 2)
    assert inproc.bridge.motor_mode
    for bad in (_command(cfg, hash_offset=5), _command(cfg, n=17), _command(cfg, nan=True), _command(cfg, kp=-1.0)):
        _publish(inproc, channels.JOINT_COMMAND, bad)
        _cycle(inproc)
    assert inproc.summary.rejects == {"joint_order_hash": 1, "num_joints": 1, "invalid": 2}
    assert inproc.summary.commands_accepted == 0
    assert {s.last_frame for s in inproc.bridge.motor_status()} == {"damping"}
    _publish(inproc, channels.JOINT_COMMAND, _command(cfg))
    _cycle(inproc)
    assert inproc.summary.commands_accepted == 1
    assert {s.last_frame for s in inproc.bridge.motor_status() if s.bus != "can2"} == {"command"}


def test_inprocess_damping_by_20_ms_on_every_bus(inproc):
    """The derivation of command_timeout_core: no motor runs a command more than 20 ms after it arrived."""
    cfg, op = inproc.motor_config, bglcm.operator_t
    # 20 ms - (slowest bus divider 2 + 1) x 2 ms: the +1 period is for a message that waits in the
    # socket while a tick runs (not visible here: this clock does not move during a tick)
    assert inproc.summary.command_timeout_core_s == pytest.approx(0.014)
    _cycle(inproc, 2)
    _publish(inproc, channels.OPERATOR, _operator(op.MOTOR_REQUEST_ENABLE, 0))
    _cycle(inproc, 2)
    for phase in range(8):  # the command arrives at every phase of the 500 Hz and 250 Hz grids
        for b in inproc.test_buses.values():
            b.sent.clear()
        t_arrival = inproc.test_clock.t
        _publish(inproc, channels.JOINT_COMMAND, _command(cfg))
        inproc.test_clock.t += (phase % 4) * 0.25 * inproc.period  # the next tick comes this much later
        _cycle(inproc, 15 + phase // 4)
        assert inproc.bridge.motor_mode
        for name, bus in inproc.test_buses.items():
            divider = cfg.bus(name).rate_divider
            for can_id in {i for _, i, _ in bus.sent}:
                fr = [(t, d) for t, i, d in bus.sent if i == can_id]
                cmd = [t for t, d in fr if decode_command(d, PRESET_LEG if name != "can2" else PRESET_ARM).kp > 0]
                damp = [t for t, d in fr if t > max(cmd) and _is_damping(
                    d, PRESET_LEG if name != "can2" else PRESET_ARM, cfg.damping_kd)]
                assert cmd and damp, (name, can_id)
                # the motor runs the last command frame until its next frame, one bus period later
                assert max(cmd) + divider * inproc.period <= t_arrival + cfg.command_timeout_s + 1e-9, (name, phase)
                assert damp[0] - t_arrival <= cfg.command_timeout_s + 1e-9


def test_inprocess_enable_refused_while_silent_then_acknowledges_faults(inproc):
    op = bglcm.operator_t
    for mo in inproc.test_motors:
        mo.responsive = False
    _cycle(inproc, 12)  # > reply_fault_cycles (10) on the 500 Hz buses
    assert inproc.summary.faults and not inproc.bridge.motor_mode
    _publish(inproc, channels.OPERATOR, _operator(op.MOTOR_REQUEST_ENABLE, 0))
    assert not inproc.bridge.motor_mode and inproc.summary.refused_requests == 1
    assert "not replying" in inproc.summary.last_refusal
    for mo in inproc.test_motors:
        mo.responsive = True
    _cycle(inproc, 3)
    arm = [mo.name for mo in inproc.motor_config.motors].index("left_elbow")  # AK10-9: replies carry error codes
    inproc.test_motors[arm].error_code = 1  # over-temperature: no motor mode, even on request
    _cycle(inproc, 3)
    _publish(inproc, channels.OPERATOR, _operator(op.MOTOR_REQUEST_ENABLE, 1))
    assert inproc.summary.refused_requests == 2 and "left_elbow (over-temperature)" in inproc.summary.last_refusal
    assert "motor error 1" in inproc.summary.faults["left_elbow"]
    inproc.test_motors[arm].error_code = 0
    _cycle(inproc, 3)
    _publish(inproc, channels.OPERATOR, _operator(op.MOTOR_REQUEST_ENABLE, 2))
    _cycle(inproc, 1)
    assert inproc.bridge.motor_mode and not inproc.summary.faults and inproc.summary.faults_acknowledged
    # the stop sequence: all-zero command, then exit, then the loop may end
    stop = threading.Event()
    stop.set()
    assert not inproc._should_stop(stop, math.inf)
    _cycle(inproc, 1)
    assert {s.last_frame for s in inproc.bridge.motor_status()} == {"zero_command"}
    assert not inproc._should_stop(stop, math.inf)
    _cycle(inproc, 1)
    assert {s.last_frame for s in inproc.bridge.motor_status()} == {"exit"}
    assert inproc._should_stop(stop, math.inf) and not any(mo.motor_mode for mo in inproc.test_motors)


def test_emulated_motor_node_poll_is_bounded():
    """emulator_node serves several buses and a physics step from one loop: one poll must not drain for ever."""
    import uuid

    from bgloco.tools.can_bridge.codec import MotorCommand, encode_command
    from bgloco.tools.can_bridge.emulated_motor import EmulatedMotor, EmulatedMotorNode, EmulatedMotorParams

    channel = f"bounded-{uuid.uuid4().hex[:8]}"
    host = can.Bus(interface="virtual", channel=channel)
    side = can.Bus(interface="virtual", channel=channel)
    try:
        node = EmulatedMotorNode(side, [EmulatedMotor(EmulatedMotorParams(1, PRESET_LEG))])
        data = encode_command(MotorCommand(0.0, 0.0, 0.0, 0.0, 0.0), PRESET_LEG).data
        for _ in range(10):
            host.send(can.Message(arbitration_id=1, data=data, is_extended_id=False))
        assert node.poll(0.0, max_frames=4) == 4
        assert node.poll(0.0) == 6  # unbounded: drains the rest
        replies = 0
        while host.recv(timeout=0.0) is not None:
            replies += 1
        assert replies == 10
    finally:
        host.shutdown()
        side.shutdown()
