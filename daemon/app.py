"""The daemon: LCM in, one controller tick per period, LCM out; `run(config) -> DaemonSummary`.

    BG_JOINT_STATE, BG_IMU, BG_HEIGHTMAP, BG_OPERATOR
        │ bgloco.messages.decode (validate every message; rejects counted)
        ▼
    newest valid messages ──▶ SafetyChecker.pre_check ──▶ Controller.step ──▶ post_check
        │                         │ cannot run                                 │ veto
        │                         ▼                                            ▼
        │                  damping_command (the one damping path) ◀────────────┘
        ▼
    BG_JOINT_COMMAND (every tick, state_seq = seq of the joint state used), BG_STATUS (50 Hz)

Time modes (docs/sim_protocol.md):
- realtime: a 500 Hz `FixedRateLoop` on the monotonic clock; LCM is serviced while the
  loop waits for its next deadline; each tick uses the newest messages (zero-order hold).
  No new joint state or IMU for `safety.stale_ticks` (3) ticks, or one older than
  `safety.state_timeout_s` (receive time), means damping (bgloco.daemon.safety); when the
  inputs come back within `resume_ticks` the controller goes on without a reset (any other
  fault, a veto or a longer dropout resets it before its next tick). The walk
  controller's MPC solves in its worker process ($BGLOCO_WALK_MPC defaults to "process"
  here), so a solve never runs inside a tick.
- lockstep: no timer; one tick per received BG_JOINT_STATE, answered with
  state_seq = its seq and utime = its utime. A joint state that fails validation is still
  answered (with damping) when its seq can be read and is the one the harness is waiting
  for (the next seq, or 0 for a new harness), so the harness never waits on a reject; a
  rejected state with any other seq is only counted (it cannot be the harness's, and
  answering it would disturb the controller). No joint state for `lockstep_idle_s` (wall)
  means the harness is gone: the controller stops (BG_STATUS: DAMP, STALE_STATE) and the
  next state restarts it from its reset.
  A re-sent state (same seq and utime as the last one answered: the harness repeats its
  first state until it hears an answer) gets the same answer again, byte for byte, without
  a tick, so the messages of a lockstep run do not depend on process start-up timing.
  BG_STATUS goes out every 1/status_hz of simulated time.

Validation: every message goes through `bgloco.messages.decode` (decode + validate).
Joint states must also have the robot's joint count and joint-order hash.
Every rejected message is counted per channel (BG_STATUS.rejects is the total).

systemd (daemon/sdnotify.py): READY=1 after the first tick (lockstep: or once the loop
waits for its first state), WATCHDOG=1 from inside the tick at half of $WATCHDOG_USEC, so
a hung tick stops the pings and systemd's WatchdogSec= kills the daemon. In lockstep the
idle branch of the loop (no state for `lockstep_idle_s`) pings too: waiting for a harness
is not a hang. Real-time set-up (daemon/realtime.py: SCHED_FIFO, CPU affinity, mlockall, CPU latency)
comes from `DaemonConfig.realtime`; each request's outcome is printed on stderr (and
what to change when it was not permitted) and kept in the summary.

Test hook: `debug_stall_at_s` >= 0 makes ONE tick at that time (lockstep: state time;
real time: since the loop started) sleep `debug_stall_s` inside the tick, to check that
an overrun is counted and the robot keeps standing (tests/test_faults.py). Off by default;
never set it on a robot.

The daemon never subscribes to BG_SIM_TRUTH.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import os
import select
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from bgloco.messages import bglcm, channels, decode, joint_order_hash
from bgloco.messages.transport import connect, lcm_url, subscribe
from bgloco.messages.validate import ValidationError
from bgloco.tools.typed_config import to_dict

from . import qp
from .controller import (Controller, ControllerInputs, ControllerMode, HeightMap,
                         ModeRequest, OperatorRequest, RobotFacts, make_controller,
                         robot_facts_from_robot)
from .loop import Clock, FixedRateLoop, MonotonicClock
from .monitor import MonitorPublisher
from .realtime import RealtimeConfig
from .realtime import apply as apply_realtime
from .realtime import release_cpu_latency
from .safety import Fault, KinematicBox, SafetyChecker, SafetyConfig, fault_names
from .sdnotify import Heartbeat, Notifier

LATE_DRAIN = 16
"""Real time: most messages a late tick takes before it runs (a burst never delays it further)."""

SUBSCRIBED = (channels.JOINT_STATE, channels.IMU, channels.HEIGHTMAP, channels.OPERATOR)
"""The channels the daemon listens to (exact names; never BG_SIM_TRUTH)."""


@dataclass(frozen=True)
class RatesConfig:
    """Loop rates."""

    tick_hz: float = 500.0      # controller tick rate in real time (lockstep: one tick per joint state), Hz
    status_hz: float = 50.0     # BG_STATUS publish rate, Hz (lockstep: in simulated time)
    monitor_hz: float = 100.0   # BG_ESTIMATE / BG_WBC publish rate, Hz (lockstep: in simulated time); plans and policy queries go out as they come


@dataclass(frozen=True)
class DaemonConfig:
    """Everything `run` needs; loaded with bgloco.tools.typed_config or built from CLI flags."""

    robot: str = "tello"                                   # robot name (folder under robots/)
    mode: Literal["lockstep", "realtime"] = "realtime"     # time mode (docs/sim_protocol.md)
    controller: str = "hold"                               # controller name (bgloco.daemon.controller.CONTROLLERS)
    lcm_url: str = ""                                      # LCM URL; "" = $LCM_DEFAULT_URL or the default
    duration_s: float = 0.0                                # stop after this long, s (lockstep: simulated time); 0 = until stopped
    rates: RatesConfig = field(default_factory=RatesConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)  # SCHED_FIFO / affinity / mlockall / CPU latency
    lockstep_idle_s: float = 0.5                           # lockstep: no joint state for this long (wall) -> harness gone, s
    resume_ticks: int = 10                                 # a controller damped by stale inputs alone (STALE_STATE,
                                                           # OVERRUN) for at most this many ticks goes on without a
                                                           # reset (10: 20 ms, the firmware's command timeout); any
                                                           # other fault, a veto or a longer dropout resets it; 0: always
    debug_stall_at_s: float = -1.0                         # TEST HOOK: one tick at this time sleeps debug_stall_s; < 0 = off
    debug_stall_s: float = 0.010                           # TEST HOOK: length of that stall, s

    def __post_init__(self):
        if self.rates.tick_hz <= 0 or self.rates.status_hz <= 0 or self.rates.monitor_hz <= 0:
            raise ValueError(f"rates must be > 0 (got {self.rates})")
        if self.duration_s < 0:
            raise ValueError(f"duration_s = {self.duration_s}: must be >= 0")
        if self.lockstep_idle_s <= 0 or self.debug_stall_s < 0:
            raise ValueError("lockstep_idle_s must be > 0 and debug_stall_s >= 0")
        if self.resume_ticks < 0:
            raise ValueError(f"resume_ticks = {self.resume_ticks}: must be >= 0 (0: reset after every damped tick)")


@dataclass(frozen=True)
class DaemonSummary:
    """What one daemon run did (times in s)."""

    robot: str
    mode: str
    controller: str
    lcm_url: str
    ticks: int                         # ticks run
    commands: int                      # BG_JOINT_COMMAND messages published
    status_published: int              # BG_STATUS messages published
    repeated_answers: int              # lockstep: re-sent joint states answered with the same bytes
    controller_ticks: int              # ticks where the controller's command left
    damping_ticks: int                 # ticks that sent the damping command
    states: int                        # valid joint states received
    tick_runtime_p50_s: float
    tick_runtime_p99_s: float
    tick_runtime_max_s: float
    tick_jitter_max_s: float           # largest |start - scheduled start| (real time; 0 in lockstep)
    overruns: int                      # ticks whose runtime exceeded the period
    missed_deadlines: int              # real-time deadlines dropped after overruns
    rejects: int                       # messages rejected by validation
    rejects_by_channel: dict[str, int]
    last_reject: str                   # the last reject's reason ("" if none)
    vetoes: int                        # controller commands replaced by damping after the post-check
    last_veto: str                     # why the last veto happened ("" if none)
    falls: int                         # times a fall was detected (tilt beyond the limit)
    estops: int                        # E-stop requests received
    stale_ticks: int                   # ticks damped because the joint state or IMU was stale
    resumes: int                       # controller runs continued (no reset) after a short stale-input dropout
    inputs_lost: int                   # lockstep: times no joint state came for lockstep_idle_s
    stalls_injected: int               # TEST HOOK debug_stall_at_s: stalls injected (0 or 1)
    realtime: list[str]                # outcome of each real-time request (daemon/realtime.py)
    systemd_notify: bool               # $NOTIFY_SOCKET was set
    watchdog_pings: int                # WATCHDOG=1 sent
    faults_seen: list[str]             # every fault that was active at some tick
    sim_time_s: float                  # time span of the joint states answered (their utime)
    wall_time_s: float
    cpu_time_s: float                  # this process's CPU time during run() (no start-up)
    monitoring: dict[str, int]         # messages published per monitoring channel (monitor.py)
    monitoring_errors: int             # monitoring messages that failed to encode (the command went out)
    config: dict                       # effective DaemonConfig

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=False)


class Daemon:
    """One daemon instance: subscriptions, latest messages, the loop, the safety layer.

    Built once (all buffers allocated here); `run` drives it in the configured time mode.
    """

    def __init__(self, config: DaemonConfig, robot: RobotFacts, controller: Controller, lc,
                 clock: Clock | None = None, kinematic_box: KinematicBox | None = None,
                 notifier: Notifier | None = None):
        self.config = config
        self.robot = robot
        self.controller = controller
        self.lc = lc
        self.clock: Clock = clock or MonotonicClock()
        self.lockstep = config.mode == "lockstep"
        self.loop = FixedRateLoop(1.0 / config.rates.tick_hz, self.clock)
        self.safety = SafetyChecker(robot, config.safety, kinematic_box)
        # systemd: READY=1 after the first tick, WATCHDOG=1 from the tick (no-ops outside systemd)
        self.heartbeat = Heartbeat(notifier if notifier is not None else Notifier({}),
                                   ready_status=f"bgloco daemon: {config.mode}, controller {controller.name}")
        self.hash = joint_order_hash(robot.joint_names)
        n = robot.num_joints
        self._n = n
        # newest valid messages and their receive times (daemon clock, s)
        self._state: bglcm.joint_state_t | None = None
        self._state_rx: float | None = None
        self._imu: bglcm.imu_t | None = None
        self._imu_rx: float | None = None
        self._heightmap: HeightMap | None = None
        self._operator = OperatorRequest()
        # ticks in a row without a new joint state / IMU (stale check in both time modes)
        self._state_new = False
        self._imu_new = False
        self._state_idle = 0
        self._imu_idle = 0
        self.stale_ticks = 0
        self.resumes = 0                 # dropouts the controller went on through (resume_ticks)
        self._dropout = 0                # consecutive damped ticks of the current stale-input dropout
        self.inputs_lost = 0
        self._stall_pending = config.debug_stall_at_s >= 0
        self.stalls_injected = 0
        self.realtime_report: list[str] = []
        self._t_loop0: float | None = None
        # the joint state the next lockstep tick answers
        self._pending = False
        self._answer_seq = -1
        self._answer_utime = 0
        self._answer_rejected = False
        self._last_answer = (-1, -1)          # (seq, utime) of the last state answered
        self._last_cmd_bytes: bytes | None = None
        # counters (fields, not statics)
        self.states = 0
        self.commands = 0
        self.controller_ticks = 0
        self.damping_ticks = 0
        self.repeated_answers = 0          # lockstep: re-sent states answered again (same bytes)
        self.rejects_by_channel = {c: 0 for c in SUBSCRIBED}
        self.last_reject = ""
        self.faults = Fault.NONE
        self.faults_seen = Fault.NONE
        self.message = ""
        self._controller_running = False
        self._first_utime: int | None = None
        self._last_utime: int | None = None
        self._status_seq = 0
        self._next_status = -math.inf
        self._status_period = 1.0 / config.rates.status_hz
        self.monitor = MonitorPublisher(lc, config.rates.monitor_hz)
        # BG_JOINT_COMMAND bytes, packed directly (fingerprint, utime, seq, state_seq,
        # joint_order_hash, mode, num_joints, then the (5, n) rows as big-endian doubles): the
        # bytes of joint_command_t.encode() exactly (tests/test_daemon_loop.py checks it),
        # without building the message and packing 5 n floats one by one every tick
        self._cmd_head = struct.Struct(">8sqqqqbi")
        self._cmd_fp = bglcm.joint_command_t._get_packed_fingerprint()
        self._status = bglcm.status_t()
        self._status.controller = controller.name
        self._status.period = self.loop.period
        self._subs = [
            subscribe(lc, channels.JOINT_STATE, self._on_joint_state),
            subscribe(lc, channels.IMU, self._on_imu),
            subscribe(lc, channels.HEIGHTMAP, self._on_heightmap),
            subscribe(lc, channels.OPERATOR, self._on_operator),
        ]
        self._t_start_wall = time.monotonic()
        self._cpu_start = time.process_time()

    # ------------------------------------------------------------------ receive
    @property
    def rejects(self) -> int:
        return sum(self.rejects_by_channel.values())

    def _reject(self, channel: str, reason: str) -> None:
        self.rejects_by_channel[channel] += 1
        self.last_reject = f"{channel}: {reason}"
        self.message = f"rejected {self.last_reject}"

    def _on_joint_state(self, channel: str, data: bytes) -> None:
        try:
            msg = decode(bglcm.joint_state_t, data)
            if msg.num_joints != self._n:
                raise ValidationError(f"joint_state_t.num_joints = {msg.num_joints}, robot "
                                      f"{self.robot.name} has {self._n}")
            if msg.joint_order_hash != self.hash:
                raise ValidationError(f"joint_state_t.joint_order_hash = {msg.joint_order_hash}, "
                                      f"expected {self.hash} (joint order of {self.robot.name})")
        except ValidationError as exc:
            self._reject(channel, str(exc))
            if self.lockstep:
                self._answer_rejected_state(data)
            return
        if (self.lockstep and msg.seq == self._last_answer[0] and msg.utime == self._last_answer[1]
                and self._last_cmd_bytes is not None):
            # The harness re-sends a state until it hears the answer (its first one, at start):
            # repeat the same answer, byte for byte, without a new tick, so a lockstep run's
            # messages do not depend on how fast the processes came up.
            self.lc.publish(channels.JOINT_COMMAND, self._last_cmd_bytes)
            self.repeated_answers += 1
            return
        self._state = msg
        self._state_rx = self.clock.now()
        self._state_new = True
        self.states += 1
        if self.lockstep:
            self._pending = True
            self._answer_seq = msg.seq
            self._answer_utime = msg.utime
            self._answer_rejected = False

    def _answer_rejected_state(self, data: bytes) -> None:
        """Lockstep: answer a rejected joint state with damping if its seq can be read and is
        the one the harness waits for (the next seq, or 0: a new harness)."""
        try:
            raw = bglcm.joint_state_t.decode(data)
            seq, utime = int(raw.seq), int(raw.utime)
        except Exception:  # undecodable: nothing to answer
            return
        if seq != self._last_answer[0] + 1 and seq != 0:
            return  # not the harness's next state: counted as a reject, nothing else
        self._pending = True
        self._answer_seq = seq
        self._answer_utime = utime
        self._answer_rejected = True

    def _on_imu(self, channel: str, data: bytes) -> None:
        try:
            msg = decode(bglcm.imu_t, data)
        except ValidationError as exc:
            self._reject(channel, str(exc))
            return
        self._imu = msg
        self._imu_rx = self.clock.now()
        self._imu_new = True

    def _on_heightmap(self, channel: str, data: bytes) -> None:
        try:
            msg = decode(bglcm.heightmap_t, data)
        except ValidationError as exc:
            self._reject(channel, str(exc))
            return
        self._heightmap = HeightMap(utime=msg.utime, origin=msg.origin, yaw=msg.yaw,
                                    resolution=msg.resolution, heights=msg.heights)

    def _on_operator(self, channel: str, data: bytes) -> None:
        try:
            msg = decode(bglcm.operator_t, data)
        except ValidationError as exc:
            self._reject(channel, str(exc))
            return
        request = ModeRequest(msg.mode_request)
        self._operator = OperatorRequest(mode_request=request, nominal_speed=msg.nominal_speed,
                                         yaw_rate=msg.yaw_rate, carry=bool(msg.carry),
                                         carry_kg=float(msg.carry_kg))
        self.safety.operator_request(request)
        if request != ModeRequest.NONE:
            self.message = f"operator requested {request.name}"

    # ------------------------------------------------------------------ tick
    def _inputs(self) -> ControllerInputs:
        s, imu = self._state, self._imu
        joints = np.array((s.q, s.qd, s.tau))            # (3, n): one conversion, then views
        joints.flags.writeable = False
        sensors = np.array((*imu.quat, *imu.gyro, *imu.accel))   # (10,)
        sensors.flags.writeable = False
        return ControllerInputs(t=s.utime * 1e-6, state_seq=s.seq, q=joints[0], qd=joints[1],
                                tau=joints[2], imu_quat=sensors[0:4], imu_gyro=sensors[4:7],
                                imu_accel=sensors[7:10], heightmap=self._heightmap,
                                operator=self._operator)

    def tick(self) -> None:
        """One control tick: checks, controller or damping, publish (and BG_STATUS when due)."""
        now = self.clock.now()
        if self.lockstep:
            seq, utime, rejected = self._answer_seq, self._answer_utime, self._answer_rejected
        else:
            rejected = False
            if self._state is not None:
                seq, utime = self._state.seq, self._state.utime
            else:
                seq, utime = -1, int(now * 1e6)
        # ticks in a row without a new joint state / IMU (this tick included)
        self._state_idle = 0 if self._state_new else self._state_idle + 1
        self._imu_idle = 0 if self._imu_new else self._imu_idle + 1
        self._state_new = self._imu_new = False
        imu_quat = self._imu.quat if self._imu is not None else (1.0, 0.0, 0.0, 0.0)
        faults = self.safety.pre_check(now, self._state_rx, self._imu_rx, imu_quat,
                                       check_age=not self.lockstep,
                                       state_idle_ticks=self._state_idle,
                                       imu_idle_ticks=self._imu_idle)
        if rejected:
            faults |= Fault.STALE_STATE
        # (`faults and`: flag arithmetic on an IntFlag costs a microsecond; most ticks have none)
        if faults and faults & Fault.STALE_STATE and self._state_rx is not None:
            self.stale_ticks += 1
        if self._stall_pending:
            self._maybe_stall(utime * 1e-6 if self.lockstep else now - (self._t_loop0 or now))
        cmd = None
        # a controller with `step_command` and `after_command` (Controller's docstring) has its
        # tick split around the command's publication
        ctl = self.controller
        after = getattr(ctl, "after_command", None) if hasattr(ctl, "step_command") else None
        if faults == Fault.NONE and not self.safety.damp_requested:
            try:
                inputs = self._inputs()
                if not self._controller_running:
                    self.controller.reset(inputs)
                    self._controller_running = True
                    self.message = f"controller {self.controller.name} started"
                elif self._dropout:
                    self.resumes += 1
                    self.message = f"controller {self.controller.name} resumed after {self._dropout} damped ticks"
                self._dropout = 0
                cmd = ctl.step_command(inputs) if after is not None else ctl.step(inputs)
                why = self.safety.post_check(cmd, getattr(self.controller, "foot_targets", None))
            except Exception as exc:  # a controller bug must end in damping, not a dead daemon
                why = f"controller {self.controller.name} raised {type(exc).__name__}: {exc}"
            if why:
                cmd = self.safety.veto(why)
                faults |= Fault.LIMIT
                if self.message != f"veto: {why}":  # once per new reason, not every tick
                    print(f"bgloco daemon: t = {utime * 1e-6:.3f} s: command vetoed, damping: {why}",
                          file=sys.stderr)
                self.message = f"veto: {why}"
                self._controller_running = False
            else:
                self.controller_ticks += 1
        if cmd is None:
            cmd = self.safety.damping
            if self._controller_running:
                self.message = ("damping: " + fault_names(faults)) if faults else "damping: operator request"
            # a short dropout of the inputs alone (the robot's state is a few ticks old: a preempted
            # bus or harness) damps these ticks but does not restart the controller: a reset starts a
            # new gait from a standstill (and a cold MPC solve) under a moving robot. Anything else,
            # or a dropout past resume_ticks, resets it when the inputs are good again.
            self._dropout += 1
            if not (self._controller_running and faults and faults & ~(Fault.STALE_STATE | Fault.OVERRUN) == 0
                    and self._dropout <= self.config.resume_ticks):
                self._controller_running = False
                self._dropout = 0
        if cmd is self.safety.damping:
            self.damping_ticks += 1
        self._publish_command(cmd, seq, utime)
        if self._controller_running and cmd is not self.safety.damping:   # after the command: lockstep waits on it
            self.monitor.after_tick(utime * 1e-6 if self.lockstep else now, utime, self.controller)
            if after is not None:
                # the controller's work its command does not wait for (the walk controller's plan
                # work in real time): after the command is out, so not in its latency
                try:
                    after()
                except Exception as exc:  # as after a vetoed command: reset before the next one
                    why = (f"controller {self.controller.name} raised {type(exc).__name__} after its "
                           f"command: {exc}")
                    print(f"bgloco daemon: t = {utime * 1e-6:.3f} s: {why}", file=sys.stderr)
                    self.message = why
                    self._controller_running = False
        self.heartbeat.beat()   # READY=1 after the first tick; WATCHDOG=1 only while ticks happen
        if self.loop.last_overran:
            faults |= Fault.OVERRUN
        self.faults = faults
        if faults:
            self.faults_seen |= faults
        if seq >= 0:
            if self._first_utime is None:
                self._first_utime = utime
            self._last_utime = utime
        t_status = utime * 1e-6 if self.lockstep else now
        if t_status >= self._next_status:
            self.publish_status(utime if self.lockstep else int(now * 1e6))
            self._next_status = (t_status + self._status_period
                                 if self._next_status == -math.inf
                                 else max(self._next_status + self._status_period, t_status))

    def _maybe_stall(self, t: float) -> None:
        """TEST HOOK (DaemonConfig.debug_stall_at_s): sleep once inside a tick."""
        if t < self.config.debug_stall_at_s:
            return
        self._stall_pending = False
        self.stalls_injected += 1
        print(f"bgloco daemon: TEST HOOK debug_stall_at_s: stalling one tick for "
              f"{self.config.debug_stall_s * 1e3:.1f} ms at t = {t:.3f} s", file=sys.stderr, flush=True)
        time.sleep(self.config.debug_stall_s)

    def encode_command(self, cmd, seq: int, utime: int) -> bytes:
        """The BG_JOINT_COMMAND bytes of `cmd` answering state `seq` (= joint_command_t.encode()
        with seq = the commands sent so far)."""
        head = self._cmd_head.pack(self._cmd_fp, utime, self.commands, seq, self.hash, int(cmd.mode), self._n)
        return head + cmd.rows.astype(">f8").tobytes()

    def _publish_command(self, cmd, seq: int, utime: int) -> None:
        data = self.encode_command(cmd, seq, utime)
        self.lc.publish(channels.JOINT_COMMAND, data)
        self.commands += 1
        self._last_cmd_bytes = data
        self._last_answer = (seq, utime)

    def status_mode(self) -> ControllerMode:
        if self.safety.estop_latched:
            return ControllerMode.ESTOP
        if self._state is None:
            return ControllerMode.INIT
        if not self._controller_running or self._dropout:      # (a short dropout damps too)
            return ControllerMode.DAMP
        return self.controller.mode

    def publish_status(self, utime: int) -> None:
        s = self._status
        loop = self.loop
        s.utime = utime
        s.seq = self._status_seq
        s.mode = int(self.status_mode())
        s.tick = loop.ticks
        s.last_runtime = loop.last_runtime
        s.max_runtime = loop.max_runtime
        s.jitter = loop.max_jitter
        s.overruns = loop.overruns
        # a controller with a state estimator reports its health (status_t.ESTIMATOR_HEALTH_*)
        s.estimator_health = int(getattr(self.controller, "estimator_health",
                                         bglcm.status_t.ESTIMATOR_HEALTH_OK))
        s.faults = int(self.faults)
        s.rejects = self.rejects
        s.message = self.message
        self.lc.publish(channels.STATUS, s.encode())
        self._status_seq += 1

    # ------------------------------------------------------------------ run
    def _wait_until(self, deadline: float, stop: threading.Event) -> None:
        """Real time: handle LCM messages until the clock reaches `deadline`. A tick that starts
        late (after an overrun) still first takes the messages already waiting (at most
        LATE_DRAIN of them), so it runs on the newest joint state and IMU, not on the previous
        tick's (three such ticks in a row would count as stale inputs and damp the robot)."""
        fd = self.lc.fileno()
        clock = self.clock
        late = 0
        while not stop.is_set():
            dt = deadline - clock.now()
            if dt <= 0:
                if late >= LATE_DRAIN:
                    return
                late += 1
            readable, _, _ = select.select([fd], [], [], max(dt, 0.0))
            if readable:
                self.lc.handle()
            elif dt <= 0:
                return

    def run(self, stop: threading.Event | None = None) -> DaemonSummary:
        """Run until `stop` is set or the configured duration is over; return the summary."""
        stop = stop or threading.Event()
        self._t_start_wall = time.monotonic()
        self._cpu_start = time.process_time()
        self.prepare_controller()
        self.apply_realtime()
        if self.lockstep:
            warning = qp.lockstep_warning()
            if warning:
                print(f"bgloco daemon: {warning}", file=sys.stderr, flush=True)
        # What is built by now (robot models, controllers, buffers) lives for the whole run: out of
        # the cyclic collector's generations (gc.freeze), a full collection during a tick scans only
        # the objects made since, not the start-up heap (~12 ms for Tello's, a certain overrun).
        # Safe: frozen objects are merely never scanned (cyclic garbage among them, if any, stays);
        # the collector itself stays on, as the loop's handlers (LCM, monitor, logs) are not known
        # to be free of reference cycles. Undone when the loop ends, however (several daemons in one
        # process: tests).
        gc.freeze()
        try:
            self._run_loop(stop)
        finally:
            gc.unfreeze()
            if self.config.realtime.cpu_latency_us >= 0:
                release_cpu_latency()      # the PM QoS request lasts the loop (several daemons in one process)
        return self.summary()

    def _run_loop(self, stop: threading.Event) -> None:
        """The lockstep or real-time loop of `run` (until `stop` or the configured duration)."""
        duration = self.config.duration_s
        self._t_loop0 = self.clock.now()
        self.publish_status(0 if self.lockstep else int(self.clock.now() * 1e6))  # "I am up"
        if self.lockstep:
            idle_s = self.config.lockstep_idle_s
            last_state = time.monotonic()
            idle_status_at = last_state + idle_s
            while not stop.is_set():
                try:
                    got = self.lc.handle_timeout(50)
                except OSError:  # interrupted by a signal
                    continue
                if self._pending:
                    self._pending = False
                    self.loop.tick_now(self.tick)
                    last_state = time.monotonic()
                    idle_status_at = last_state + idle_s
                    if duration and self._answer_utime * 1e-6 >= duration:
                        break
                elif got <= 0 and time.monotonic() >= idle_status_at:
                    self._lockstep_idle(time.monotonic() - last_state)
                    idle_status_at = time.monotonic() + idle_s
        else:
            t_end = self.clock.now() + duration if duration else math.inf

            def should_stop() -> bool:
                return stop.is_set() or self.clock.now() >= t_end

            self.loop.run_realtime(self.tick, should_stop,
                                   lambda t: self._wait_until(min(t, t_end), stop))

    def _lockstep_idle(self, idle_for: float) -> None:
        """Lockstep, no joint state for lockstep_idle_s: the harness is gone (or not there yet).
        Stop the controller (the next state restarts it from reset), say so on BG_STATUS
        (2 Hz), and tell systemd we are alive: this is the loop itself running."""
        if self._state is not None and (self._controller_running or not self.faults & Fault.STALE_STATE):
            self.inputs_lost += 1
            self._controller_running = False
            self.message = f"no joint state for {idle_for:.1f} s: controller stopped (harness gone?)"
            print(f"bgloco daemon: {self.message}", file=sys.stderr, flush=True)
        if self._state is not None:
            self.faults = Fault.STALE_STATE | (Fault.ESTOP if self.safety.estop_latched else Fault.NONE)
            self.faults_seen |= self.faults
        self.heartbeat.beat()
        self.publish_status(self._last_utime or 0)

    def prepare_controller(self) -> None:
        """Before the loop: let the controller finish its start-up (`prepare()`, if it has one: the
        walk controller waits for its MPC worker process), so that no tick waits on it."""
        prepare = getattr(self.controller, "prepare", None)
        if prepare is not None:
            waited = prepare()
            if waited >= 0.05:
                print(f"bgloco daemon: controller {self.controller.name} ready after {waited:.2f} s",
                      file=sys.stderr, flush=True)

    def apply_realtime(self) -> list[str]:
        """Ask for SCHED_FIFO / affinity / mlockall / a CPU latency limit (config.realtime); print each outcome."""
        if not self.realtime_report:
            self.realtime_report = apply_realtime(self.config.realtime)
            for line in self.realtime_report:
                print(f"bgloco daemon: realtime: {line}", file=sys.stderr, flush=True)
            refused = [x for x in self.realtime_report if "NOT" in x or "failed" in x]
            if refused:
                self.message = "realtime request refused: " + "; ".join(refused)
        return self.realtime_report

    def summary(self) -> DaemonSummary:
        st = self.loop.stats()
        span = 0.0
        if self._first_utime is not None:
            span = (self._last_utime - self._first_utime) * 1e-6
        return DaemonSummary(
            robot=self.robot.name, mode=self.config.mode, controller=self.controller.name,
            lcm_url=lcm_url(self.config.lcm_url or None), ticks=st.ticks, commands=self.commands,
            status_published=self._status_seq, repeated_answers=self.repeated_answers,
            controller_ticks=self.controller_ticks, damping_ticks=self.damping_ticks,
            states=self.states, tick_runtime_p50_s=st.runtime_p50,
            tick_runtime_p99_s=st.runtime_p99, tick_runtime_max_s=st.max_runtime,
            tick_jitter_max_s=st.max_jitter, overruns=st.overruns,
            missed_deadlines=st.missed_deadlines, rejects=self.rejects,
            rejects_by_channel=dict(self.rejects_by_channel), last_reject=self.last_reject,
            vetoes=self.safety.vetoes, last_veto=self.safety.last_veto, falls=self.safety.falls,
            estops=self.safety.estops, stale_ticks=self.stale_ticks, resumes=self.resumes,
            inputs_lost=self.inputs_lost,
            stalls_injected=self.stalls_injected, realtime=list(self.realtime_report),
            systemd_notify=self.heartbeat.enabled, watchdog_pings=self.heartbeat.watchdogs,
            faults_seen=fault_names(self.faults_seen).split(",") if self.faults_seen else [],
            sim_time_s=span, wall_time_s=time.monotonic() - self._t_start_wall,
            cpu_time_s=time.process_time() - self._cpu_start,
            monitoring=self.monitor.published, monitoring_errors=self.monitor.errors,
            config=to_dict(self.config))

    def close(self) -> None:
        for sub in self._subs:
            try:
                self.lc.unsubscribe(sub)
            except Exception:
                pass
        self._subs = []


MODE_ENVIRON = {"realtime": {"BGLOCO_WALK_MPC": "process"}}
"""Settings a time mode implies for the controllers, as environment variables (read when they are
built): in real time the walk controller's MPC solves in its worker process, never inside the tick
(daemon/mpc_worker.py)."""


def controller_environment(mode: str, environ=os.environ) -> None:
    """Set `mode`'s MODE_ENVIRON in `environ`; a variable already set wins (an explicit
    $BGLOCO_WALK_MPC: walk_config_from_env)."""
    for k, v in MODE_ENVIRON.get(mode, {}).items():
        environ.setdefault(k, v)


def run(config: DaemonConfig, *, stop: threading.Event | None = None,
        robot: RobotFacts | None = None, lc=None, clock: Clock | None = None) -> DaemonSummary:
    """Run the daemon described by `config` until `stop` is set (or its duration ends).

    `robot` defaults to the facts of `bgloco.robots.load(config.robot)` (whose kinematic box
    the foot-target check uses); `lc` to a new LCM on config.lcm_url. Under systemd
    ($NOTIFY_SOCKET) it sends READY=1 / WATCHDOG=1 / STOPPING=1.
    """
    box = None
    if robot is None:
        from bgloco import robots  # the loader builds the MuJoCo and pinocchio models

        model = robots.load(config.robot)
        robot = robot_facts_from_robot(model)
        kb = model.config.kinematic_box
        box = KinematicBox(x_nominal=kb.x_nominal, x_half=kb.x_half, z_min=kb.z_min, z_max=kb.z_max)
    # one BLAS thread: the tick's matrices are small (OpenBLAS's second thread only spins, taking
    # the core the MPC worker or, in simulation, the harness runs on: the lockstep MPC took 3x
    # longer beside a second course's processes)
    from bgloco.daemon.realtime import limit_blas_threads
    limit_blas_threads(1)
    # The mode's settings for the controllers hold while this daemon builds them and are taken back
    # after it: a real-time daemon run inside another process (a test) left $BGLOCO_WALK_MPC =
    # "process" behind, and every lockstep walk built there afterwards solved its MPC in a worker
    # process, out of step with simulated time.
    environ_before = {k: os.environ.get(k) for settings in MODE_ENVIRON.values() for k in settings}
    controller_environment(config.mode)
    try:
        controller = make_controller(config.controller, robot)
    finally:
        for k, v in environ_before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    lc = lc or connect(config.lcm_url or None)
    notifier = Notifier()
    daemon = Daemon(config, robot, controller, lc, clock=clock, kinematic_box=box, notifier=notifier)
    try:
        return daemon.run(stop)
    finally:
        notifier.stopping()
        notifier.close()
        daemon.close()


def write_summary(summary: DaemonSummary, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(summary.to_json() + "\n")
    tmp.replace(path)
