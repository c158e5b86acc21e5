"""The harness driven through the CAN motor-driver layer (`--via-can`).

In one process (no multicast, fast): MuJoCo joints driven by the emulated motor firmware
(sim_harness/can_motors.py) that the bridge core (tools/can_bridge/bridge.py) commands over
python-can `virtual` buses, on sim time: replies report the true joint state quantised,
torques map by Jᵀ through the differentials, the firmware clamps and times out, and a PD
hold through CAN stands Tello up.

Across processes (`bgloco sim --via-can`: daemon → LCM → `bgloco can-bridge` →
udp_multicast CAN → harness), in lockstep (the bridge with --lockstep; not slow): two runs
with one seed give byte-identical joint states, IMU, commands, motor states and truth; and
the done-when comparison (`bgloco sim --robot tello --via-can --controller stand --duration 5`
vs the same run without --via-can, both lockstep): torso height averaged over the last
second within 1 cm of the direct run's, tilt (torso z axis from vertical) < 0.05 rad after
the first 0.5 s, no fall. Marked slow, the same in real time (2 s; and 5 s against the
direct real-time run).
Each run has its own LCM URL and CAN group/ports (random, ttl 0). Skipped where the host has
no multicast route. Figures (the harness summary's `torso`, CPU, real-time factor) are
printed: run with -s. Real time on a loaded shared host is noisy: the daemon damps the ticks
whose inputs are stale, and the CAN chain costs the host about twice the CPU of a direct run.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bgloco.messages import channels

ROOT = Path(__file__).resolve().parents[1]

Z_TOL = 0.01  # m, torso height vs the direct run (mean over the last second)
TILT_MAX = 0.05  # rad, after the first 0.5 s


# ----------------------------------------------------------------------------- in one process
@pytest.fixture(scope="module")
def tello():
    from bgloco import robots

    return robots.load("tello")


class InProcessChain:
    """Emulator + CanMotorBus on virtual buses + the bridge core, all on sim time."""

    def __init__(self, robot):
        from bgloco.sim_harness import courses
        from bgloco.sim_harness.can_motors import CanMotorBus, CanMotorsConfig
        from bgloco.sim_harness.emulator import Emulator
        from bgloco.tools.can_bridge import load_motor_config
        from bgloco.tools.can_bridge.bridge import CanBridge
        from bgloco.tools.can_bridge.process import open_process_buses

        prefix = f"via_can_{time.time_ns()}_{random.randrange(1 << 30)}_"
        self.motors = CanMotorBus("tello", robot.joint_names, CanMotorsConfig(interface="virtual", channel_prefix=prefix))
        self.emu = Emulator(robot, courses.resolve("flat", 0, courses.CourseGenConfig()), motors=self.motors)
        self.mc = load_motor_config(self.motors.path)
        self.host_buses = open_process_buses(self.mc, interface="virtual", channel_prefix=prefix)
        self.bridge = CanBridge(self.mc, self.host_buses, clock=lambda: self.emu.t)
        self.robot = robot

    def exchange(self):
        """One bridge cycle answered at once (no physics)."""
        t = self.emu.t
        self.bridge.send_cycle(t)
        self.motors.serve(t)
        return self.bridge.collect_replies(0.0, t)

    def q(self):
        return self.emu.data.qpos[self.emu._qi].copy()

    def close(self):
        self.motors.close()
        for b in self.host_buses.values():
            b.shutdown()


@pytest.fixture
def chain(tello):
    c = InProcessChain(tello)
    yield c
    c.close()


def test_replies_report_the_true_joint_state_quantised(chain):
    st = chain.exchange()
    assert st.valid.all() and not st.motor_mode
    # 16-bit p over ±12.5 rad: 0.38 mrad per count at the motor; a joint mixes two motors
    lsb = 25.0 / 65535
    assert np.max(np.abs(st.q - chain.q())) <= 2 * lsb
    assert chain.motors.in_motor_mode() == 0
    chain.bridge.enter_motor_mode(chain.emu.t)
    chain.exchange()
    assert chain.motors.in_motor_mode() == len(chain.mc.motors)


def test_motor_torques_map_to_joints_by_J_transpose_with_the_firmware_clamp(chain):
    from bgloco.tools.can_bridge.bridge import JointCommand

    chain.exchange()
    chain.bridge.enter_motor_mode(chain.emu.t)
    chain.exchange()
    m = chain.motors.map
    n = m.n
    tau_q = np.zeros(n)
    j = {name: i for i, name in enumerate(chain.robot.joint_names)}
    tau_q[j["left_hip_roll"]], tau_q[j["left_hip_pitch"]] = 3.0, 10.0  # hip differential
    tau_q[j["right_knee"]], tau_q[j["right_ankle_pitch"]] = 20.0, -4.0  # knee-ankle differential
    tau_q[j["left_elbow"]] = 2.0  # direct drive
    z = np.zeros(n)
    chain.bridge.set_command(JointCommand(chain.q(), z, z, z, tau_q), chain.emu.t)
    chain.exchange()
    e = chain.emu
    got = chain.motors.torques(e.data.qpos[e._qi], e.data.qvel[e._vi], e.t)
    # pure torque: tau_q = Jᵀ J⁻ᵀ tau_q up to the 12-bit torque quantum of each motor (48/4095 N·m)
    assert np.allclose(got, tau_q, atol=2 * 48.0 / 4095 * 2)
    assert got[j["left_hip_roll"]] == pytest.approx(3.0, abs=0.05)
    # a joint torque beyond what the pair can give is clamped per motor (24 N·m each)
    big = np.zeros(n)
    big[j["left_knee"]] = 45.0
    big[j["left_ankle_pitch"]] = 10.0  # motors want (45 ∓ 10)/2 = 17.5 and 27.5 → 27.5 clamps to 24
    chain.bridge.set_command(JointCommand(chain.q(), z, z, z, big), chain.emu.t)
    chain.exchange()
    got = chain.motors.torques(e.data.qpos[e._qi], e.data.qvel[e._vi], e.t)
    i_a, i_b = (chain.motors.names.index(x) for x in ("left_knee_a", "left_knee_b"))
    assert chain.motors.tau_p[i_b] == pytest.approx(24.0, abs=0.02)
    assert chain.motors.tau_p[i_a] == pytest.approx(17.5, abs=0.05)
    assert got[j["left_knee"]] == pytest.approx(17.5 + 24.0, abs=0.1)
    assert got[j["left_ankle_pitch"]] == pytest.approx(24.0 - 17.5, abs=0.1)
    # the firmware's own clamp: a motor PD asking 100 N·m/rad × 0.5 rad = 50 N·m gives 24
    q_des = chain.q()
    q_des[j["left_hip_yaw"]] += 0.5
    kp = np.zeros(n)
    kp[j["left_hip_yaw"]] = 100.0
    chain.bridge.set_command(JointCommand(q_des, z, kp, z, z), chain.emu.t)
    chain.exchange()
    got = chain.motors.torques(e.data.qpos[e._qi], e.data.qvel[e._vi], e.t)
    assert got[j["left_hip_yaw"]] == pytest.approx(24.0)


def test_pd_hold_through_can_stands_and_the_firmware_times_out(chain):
    """Tello's hold gains (unmatched on the differentials: host torque) at 500 Hz through CAN,
    physics at 2 kHz: it stands; then no frames: every motor zeroes its command 25 ms later."""
    from bgloco.tools.can_bridge.bridge import JointCommand

    r = chain.robot
    n = len(r.joint_names)
    q_nom = np.asarray(r.q_nominal, dtype=float)
    chain.exchange()
    chain.bridge.enter_motor_mode(chain.emu.t)
    chain.exchange()
    cmd = JointCommand(q_nom, np.zeros(n), np.asarray(r.limits.kp, float), np.asarray(r.limits.kd, float), np.zeros(n))
    e = chain.emu
    steps = 4000  # 2 s
    for k in range(steps):
        if k % 4 == 0:
            chain.bridge.set_command(cmd, e.t)
            chain.bridge.send_cycle(e.t)
        e.advance(1)  # serves the frames, then the firmware law at this step
        if k % 4 == 0:
            state = chain.bridge.collect_replies(0.0, e.t)
    z = float(e.data.qpos[2])
    print(f"\nPD hold via CAN (in process): torso z {z:.4f} m, max |q - q_nominal| "
          f"{np.max(np.abs(chain.q() - q_nom)):.4f} rad, frames {chain.motors.frames_handled}")
    from bgloco.sim_harness.judge import RUNNING

    assert e.judge_update().status == RUNNING
    assert z > 0.6 * r.config.base_height_nominal
    assert np.max(np.abs(chain.q() - q_nom)) < 0.1
    assert np.max(np.abs(state.q - chain.q())) < 0.01  # the bridge's view (one cycle old, quantised)
    assert chain.motors.timeouts == 0
    kinds = {s.last_frame for s in chain.bridge.motor_status()}
    assert kinds == {"command", "host_torque"}
    # no more frames: after the 25 ms firmware timeout every motor's command is zeroed
    e.advance(int(round(0.03 / e.dt)))
    assert chain.motors.timeouts == len(chain.mc.motors)
    assert np.all(chain.motors.tau_p == 0.0)


def test_lockstep_via_can_configs_name_what_they_need():
    """Lockstep through CAN: the bridge cycles on each period's BG_IMU (the IMU must run at the
    control rate at least) and needs --enable (no operator in a lockstep simulation)."""
    from bgloco.sim_harness.devices import DevicesConfig, ImuConfig
    from bgloco.sim_harness.harness import HarnessConfig
    from bgloco.tools.can_bridge.process import CanBridgeProcessConfig

    assert HarnessConfig(via_can=True, mode="lockstep").can.interface == "udp_multicast"
    HarnessConfig(via_can=True, mode="lockstep", devices=DevicesConfig(imu=ImuConfig(rate=500.0)))
    with pytest.raises(ValueError, match="devices.imu.rate = 250 Hz"):
        HarnessConfig(via_can=True, mode="lockstep", devices=DevicesConfig(imu=ImuConfig(rate=250.0)))
    HarnessConfig(via_can=True, mode="realtime", devices=DevicesConfig(imu=ImuConfig(rate=250.0)))
    with pytest.raises(ValueError, match="--enable"):
        CanBridgeProcessConfig(lockstep=True)
    assert CanBridgeProcessConfig(lockstep=True, enable_at_start=True).lockstep


# ----------------------------------------------------------------------------- across processes
def _multicast_or_skip() -> None:
    import can
    import lcm

    port = random.SystemRandom().randint(20000, 59990)
    try:
        lcm.LCM(f"udpm://239.255.76.67:{port + 7}?ttl=0")
        bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", port=port, hop_limit=0, fd=False)
        bus.shutdown()
    except Exception as exc:  # no multicast route / msgpack: no cross-process chain here
        pytest.skip(f"udp multicast unavailable on this host ({type(exc).__name__}: {exc})")


def _sim(tmp_path: Path, name: str, duration: float, *extra: str, log: bool = False, timeout: float = 240,
         mode: str = "realtime"):
    out = tmp_path / f"{name}.json"
    cmd = [sys.executable, "-m", "bgloco.tools.sim_cmd", "--robot", "tello", "--mode", mode,
           "--controller", "stand", "--duration", str(duration), "--summary-json", str(out), "--quiet", *extra]
    if log:
        cmd += ["--log", str(tmp_path / f"{name}.lcmlog")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(out.read_text())


def _figures(summary: dict) -> dict:
    h = summary["harness"]
    d = summary["daemon"]
    return {**h["torso"], "success": summary["success"], "reason": summary["reason"],
            "realtime_factor": h["realtime_factor"], "max_lag": h["max_lag"],
            "command_timeouts": h["command_timeouts"], "daemon_damping_ticks": d["damping_ticks"],
            "daemon_ticks": d["ticks"], "cpu_s": summary["cpu_s"], "wall_s": summary["wall_time_s"]}


def _check_chain(s: dict) -> None:
    """The run really went daemon → LCM → can-bridge → CAN → emulated motors → bridge → LCM."""
    h, b = s["harness"], s["can_bridge"]
    assert h["config"]["via_can"] is True
    assert channels.JOINT_STATE not in h["published"]  # the harness publishes no joint state
    assert h["published"][channels.IMU] > 0 and h["published"][channels.SIM_TRUTH] > 0
    assert b["entered_motor_mode"] == 1 and b["commands_accepted"] > 0 and not b["rejects"]
    assert b["joint_states_published"] > 0 and b["motor_mode_at_exit"] is False  # safe exit sequence ran
    assert h["can"]["motors_in_motor_mode"] == 18 and h["can"]["frames_handled"] > 1000
    assert s["daemon"]["rejects"] == 0 and s["daemon"]["commands"] > 0
    rows = (s.get("log_check") or {}).get("channels")
    if rows:
        assert rows[channels.JOINT_STATE]["logged"] == b["joint_states_published"]


def _check_standing(name: str, f: dict) -> None:
    assert f["success"], f"{name}: fell: {f}"
    assert f["tilt_max_after_0.5s"] < TILT_MAX, f"{name}: tilt {f['tilt_max_after_0.5s']:.3f} rad: {f}"


def _stands_like_the_direct_run(tmp_path: Path, mode: str) -> dict:
    """5 s of the stand controller directly and through CAN in `mode`: the chain ran, both stand,
    torso height (mean of the last second) within Z_TOL of each other; the via-CAN figures."""
    _multicast_or_skip()
    direct = _sim(tmp_path, "direct", 5.0, mode=mode)
    can_s = _sim(tmp_path, "via_can", 5.0, "--via-can", mode=mode)
    fd, fc = _figures(direct), _figures(can_s)
    print(f"\ndirect : {fd}\nvia-can: {fc}\nbridge loop: {can_s['can_bridge']['loop']}")
    _check_chain(can_s)
    _check_standing("direct", fd)
    _check_standing("via-can", fc)
    assert abs(fc["z_mean_last_1s"] - fd["z_mean_last_1s"]) < Z_TOL, (fd, fc)
    return fc


@pytest.mark.slow  # three real-time processes need ~1.5 cores: on a loaded 2-core host it sways past the limits
def test_sim_via_can_stands(tmp_path):
    """2 s of `bgloco sim --via-can` (with a log): the chain runs and the stand controller stands."""
    _multicast_or_skip()
    s = _sim(tmp_path, "via_can", 2.0, "--via-can", log=True)
    f = _figures(s)
    print(f"\nvia-can 2 s: {f}\nbridge loop: {s['can_bridge']['loop']}")
    _check_chain(s)
    assert s["log_check"]["complete"], s["log_check"]
    _check_standing("via-can", f)


@pytest.mark.slow
def test_sim_via_can_stands_like_the_direct_run_5s(tmp_path):
    """The done-when: `bgloco sim --robot tello --via-can --mode realtime --controller stand --duration 5`
    stands like the direct run: torso height (mean over the last second) within 1 cm, tilt < 0.05 rad."""
    _stands_like_the_direct_run(tmp_path, "realtime")


# ----------------------------------------------------------------------------- lockstep through CAN
REPRODUCED = (channels.JOINT_STATE, channels.IMU, channels.JOINT_COMMAND, channels.SIM_TRUTH,
              channels.HEIGHTMAP, channels.ESTIMATE)
"""Channels whose bytes a lockstep run reproduces (BG_STATUS and BG_WBC carry wall-clock runtimes;
BG_MOTOR_STATE is compared from the first cycle at a sim time > 0 on: before that, the bridge's
start-up cycles run on the wall clock)."""


def _log_messages(path: Path) -> dict[str, list[bytes]]:
    """channel -> messages in log order, a re-sent message (same bytes as the one before: the
    harness repeats period 0 until it is answered) kept once."""
    import lcm

    out: dict[str, list[bytes]] = {}
    for ev in lcm.EventLog(str(path), "r"):
        msgs = out.setdefault(ev.channel, [])
        if not msgs or msgs[-1] != bytes(ev.data):
            msgs.append(bytes(ev.data))
    return out


def _motor_states_after_start(msgs: list[bytes]) -> list[tuple]:
    from bgloco.messages import bglcm

    out = []
    for data in msgs:
        m = bglcm.motor_state_t.decode(data)
        if m.utime > 0:
            out.append((m.utime, tuple(m.position), tuple(m.velocity), tuple(m.torque), tuple(m.fault),
                        tuple(m.motor_mode), tuple(m.error)))
    return out


def test_lockstep_via_can_is_reproducible(tmp_path):
    """Two lockstep runs through the CAN chain with one seed: byte-identical messages (the bridge's
    joint states from the motor replies included), and the chain really ran."""
    _multicast_or_skip()
    runs = [_sim(tmp_path, f"run{i}", 1.0, "--via-can", "--seed", "3", log=True, mode="lockstep")
            for i in range(2)]
    for s in runs:
        _check_chain(s)
        assert s["log_check"]["complete"], s["log_check"]
        b = s["can_bridge"]
        assert b["loop"]["mode"] == "lockstep" and b["loop"]["lockstep_cycles"] >= 500, b["loop"]
        assert b["joint_states_withheld"] == 0 and not b["faults"]
        assert s["harness"]["periods"] == 500 and s["harness"]["command_timeouts"] == 0
    a, b = (_log_messages(tmp_path / f"run{i}.lcmlog") for i in range(2))
    for ch in REPRODUCED:
        assert len(a[ch]) > 0, ch
        assert a[ch] == b[ch], f"{ch}: {len(a[ch])} vs {len(b[ch])} messages, not byte-identical"
    ms_a, ms_b = (_motor_states_after_start(x[channels.MOTOR_STATE]) for x in (a, b))
    assert len(ms_a) >= 90 and ms_a == ms_b
    assert len(a[channels.JOINT_STATE]) == 500  # one per period, seq 0..499
    # the joint state is the motors' (quantised) replies: it is not the harness's encoder emulation
    assert runs[0]["harness"]["published"].get(channels.JOINT_STATE) is None


def test_lockstep_via_can_stands_like_the_direct_run_5s(tmp_path):
    """The done-when, in lockstep (reproducible on any host): `bgloco sim --robot tello --via-can
    --controller stand --duration 5` stands like the direct run: torso height (mean over the last
    second) within 1 cm, tilt < 0.05 rad after 0.5 s, no fall."""
    fc = _stands_like_the_direct_run(tmp_path, "lockstep")
    assert fc["daemon_damping_ticks"] <= 1 and fc["command_timeouts"] == 0, fc


@pytest.mark.slow  # two 12 s walks, the one through CAN at ~0.15x real time on a 2-core host
def test_lockstep_via_can_walks_like_the_direct_run(tmp_path):
    """Tello walks 12 s at 0.5 m/s (MPC + WBIC, scripted planner) through the CAN chain as far as
    directly, within 0.15 m, with no fall (the run ends at the 12 s timeout on the 7.5 m course)."""
    _multicast_or_skip()
    walk = ("--controller", "walk", "--speed", "0.5", "--course", "flat")
    direct = _sim(tmp_path, "direct", 12.0, *walk, mode="lockstep", timeout=600)
    can_s = _sim(tmp_path, "via_can", 12.0, "--via-can", *walk, mode="lockstep", timeout=900)
    dd, dc = direct["harness"]["distance"], can_s["harness"]["distance"]
    print(f"\ndirect {dd:.3f} m ({direct['reason']}), via CAN {dc:.3f} m ({can_s['reason']})")
    _check_chain(can_s)
    assert direct["reason"] == "timeout" and can_s["reason"] == "timeout", (direct["reason"], can_s["reason"])
    assert dd > 4.5 and abs(dc - dd) < 0.15


def test_lockstep_harness_refuses_a_bridge_not_in_lockstep(tello):
    """A harness in lockstep via CAN fed a joint state that is not its period's (a bridge on its
    real-time timer: its own seq and wall-clock utime) stops at once and says why."""
    import threading

    import lcm

    from bgloco.messages import bglcm, joint_order_hash
    from bgloco.sim_harness import harness
    from bgloco.sim_harness.can_motors import CanMotorsConfig

    lc = lcm.LCM("memq://")
    prefix = f"via_can_ls_{time.time_ns()}_"
    cfg = harness.HarnessConfig(robot="tello", mode="lockstep", duration=1.0, via_can=True, startup_timeout=10.0,
                                can=CanMotorsConfig(interface="virtual", channel_prefix=prefix))
    h = harness.Harness(cfg, lc=lc)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("s", h.run()), daemon=True)
    th.start()
    js = bglcm.joint_state_t()
    js.num_joints = tello.n_joints
    js.joint_order_hash = joint_order_hash(tello.joint_names)
    js.q = js.qd = js.tau = [0.0] * tello.n_joints
    js.seq, js.utime = 0, 1_234_567_890           # seq 0, but a wall-clock time: not period 0's
    deadline = time.monotonic() + 20.0
    while "s" not in out and time.monotonic() < deadline:
        lc.publish(channels.JOINT_STATE, js.encode())
        th.join(0.2)
    assert "s" in out, "the harness did not stop"
    assert out["s"].reason == "can-bridge not in lockstep" and out["s"].periods == 0, out["s"]
