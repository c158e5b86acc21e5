"""The harness process: the emulated robot on LCM, as docs/sim_protocol.md says.

    summary = run(HarnessConfig(robot="tello", course="gap_0.3", seed=1, mode="lockstep"))

Publishes on the control channels exactly what the robot's drivers publish
(BG_IMU, BG_HEIGHTMAP, BG_JOINT_STATE) and ground truth on BG_SIM_TRUTH;
listens to BG_JOINT_COMMAND and BG_SIM_CONTROL. Two time modes:

- lockstep: per control period T, publish IMU, height map (when a new scan is
  delivered), joint state seq n, truth (every `truth_every`-th period: by default every
  5th, 100 Hz, and always the final state; the judge runs every period in-process); wait
  for the command with
  state_seq == n; advance physics by T. Before the first answer the first
  period's messages are re-sent unchanged every `startup_repeat` s (the daemon
  may still be starting); a daemon that then stays silent for
  `lockstep_timeout` s is "daemon lost". Bit-reproducible for a seed (the daemon in
  lockstep loads proxsuite's plain build for that: bgloco.daemon.qp).
- realtime: physics follows the wall clock, devices publish at their own rates
  and latencies, the newest command is held (firmware timeout -> damping).
  Physics starts with the first command (until then the robot hangs at its
  start pose and the devices report it every 10 ms).

Via CAN (`via_can`, `bgloco harness --via-can`): the joints are driven by emulated MIT-mode
motors on python-can buses (can_motors.py) that `bgloco can-bridge` commands; the harness
does not publish BG_JOINT_STATE (the bridge does, from the motor replies) and never applies
BG_JOINT_COMMAND: it listens to it only to release the gantry (physics starts once a valid
command was heard and every motor is in motor mode). In lockstep (the bridge with
--lockstep) period n is: publish IMU / height map / truth; answer the bridge's frames of
cycle n until the bridge's BG_JOINT_STATE seq n is heard (so every frame of that cycle was
answered, at the period's start state: the bridge sends them only once it heard this
period's BG_IMU, seq n); wait for the daemon's command with state_seq == n; advance
physics by T on the motors' held frames. The frames of cycle n carry the daemon's answer
to state n - 1 (the real chain's one-cycle lag; cycle 0's are damping frames). See
docs/sim_protocol.md.

The run ends on the judge's verdict (unless `stop_on_verdict` is false), at
`duration` (the judge's "timeout"), on COMMAND_STOP, SIGINT/SIGTERM, or when
the daemon is lost; the summary is written in every case.
"""

from __future__ import annotations

import json
import os
import select
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from bgloco import messages
from bgloco.daemon import sdnotify
from bgloco.messages import bglcm, channels
from bgloco.sim_harness import courses as courses_mod
from bgloco.sim_harness.can_motors import CanMotorsConfig
from bgloco.sim_harness.courses import Course, CourseGenConfig
from bgloco.sim_harness.devices import DevicesConfig
from bgloco.sim_harness.emulator import Emulator, yaw_of_quat
from bgloco.sim_harness.judge import FAILURE, RUNNING, SUCCESS, JudgeConfig
from bgloco.sim_harness.scene import SceneConfig
from bgloco.sim_harness.video import VideoConfig, check_video_path
from bgloco.sim_harness.wire import CommandCache, Encoders
from bgloco.tools import typed_config


@dataclass(frozen=True)
class PushConfig:
    """A scheduled push on the torso (world frame)."""

    t: float  # s, sim time at which it starts (applied at the next control period)
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N, world frame, at the torso CoM
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N*m, world frame
    duration: float = 0.1  # s


@dataclass(frozen=True)
class OperatorEvent:
    """A scripted operator request (what a person sends on BG_OPERATOR with a joystick).

    The harness publishes it on BG_OPERATOR at sim time `t` (lockstep: before that period's
    sensor messages, so runs stay deterministic; real time: at `t`, then repeated every 0.5 s).
    """

    t: float = 0.0  # s, sim time
    mode: Literal["none", "damp", "stand", "walk", "estop"] = "none"  # mode request
    speed: float = 0.0  # m/s, nominal forward speed for the planner
    yaw_rate: float = 0.0  # rad/s, about world +z
    carry: bool = False  # hands hold a box


_MODE_REQUEST = {"none": 0, "damp": 1, "stand": 2, "walk": 3, "estop": 4}


@dataclass(frozen=True)
class HarnessConfig:
    """Everything a harness run needs (CLI flags map onto the first fields)."""

    robot: str = "tello"  # robots/<name>
    course: str = "flat"  # "random" (validation course from seed), a shipped name, or a .toml/.json file
    seed: int = 0  # seeds the emulated devices and, with course = "random", the course
    mode: Literal["lockstep", "realtime"] = "lockstep"  # time mode (docs/sim_protocol.md)
    duration: float = 30.0  # s of sim time; reaching it without a verdict: goal cross -> failure "timeout", survive -> success
    lcm_url: str = ""  # LCM URL; "" = $LCM_DEFAULT_URL or bgloco.messages.DEFAULT_URL
    summary_json: str = ""  # write the HarnessSummary here as JSON ("" = don't)
    pushes: tuple[PushConfig, ...] = ()  # scheduled pushes
    carry_box_kg: float = 0.0  # > 0: a box of this mass welded between the hands
    operator: tuple[OperatorEvent, ...] = ()  # scripted BG_OPERATOR requests; with carry_box_kg > 0 and none given: carry from t = 0
    goal: Literal["cross", "survive"] = "cross"  # cross: success at the course end; survive: success if no failure until `duration`
    control_period: float = 0.002  # s, T of lockstep (the daemon's 500 Hz tick)
    command_timeout: float = 0.02  # s without a command -> firmware damping (kp = 0, kd = kd_damp)
    lockstep_timeout: float = 5.0  # s (wall) to wait for the command answering a state -> "daemon lost"
    startup_timeout: float = 60.0  # s (wall) to wait for the daemon's first command
    startup_repeat: float = 0.2  # s (wall) between re-sends of the first state before the first answer
    stop_on_verdict: bool = True  # end the run at the judge's success/failure
    truth_every: int = 0  # publish BG_SIM_TRUTH every this many control periods; 0 = auto: lockstep 5 (100 Hz), realtime 1
    scene: SceneConfig = SceneConfig()  # terrain, timestep, start x, payload size
    devices: DevicesConfig = DevicesConfig()  # encoder / IMU / height-map emulation
    judge: JudgeConfig = JudgeConfig()  # failure thresholds
    course_gen: CourseGenConfig = CourseGenConfig()  # size ranges of --course random
    video: str = ""  # write an offscreen video here (.gif; .mp4 needs ffmpeg), "" = none
    video_config: VideoConfig = VideoConfig()  # frame rate, size, camera
    via_can: bool = False  # joints driven by emulated CAN motors (commanded by `bgloco can-bridge`; lockstep: with --lockstep)
    can: CanMotorsConfig = CanMotorsConfig()  # the emulated motors' buses (used with via_can)

    def __post_init__(self):
        if self.duration <= 0 or self.control_period <= 0:
            raise ValueError("duration and control_period must be > 0")
        steps = self.control_period / self.scene.timestep
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise ValueError(f"control_period {self.control_period} s is not a whole number of "
                             f"{self.scene.timestep} s physics steps")
        if not 0.0 <= self.carry_box_kg <= 20.0:
            raise ValueError(f"carry_box_kg = {self.carry_box_kg!r}: must be 0..20 kg (the operator message "
                             "names the box's mass, and the daemon takes 0..20 kg: operator_t.carry_kg)")
        if self.truth_every < 0:
            raise ValueError("truth_every must be >= 1, or 0 (auto)")
        if self.video:
            check_video_path(self.video)
        if self.via_can and self.mode == "lockstep" and self.devices.imu.rate * self.control_period < 1.0 - 1e-9:
            raise ValueError(f"devices.imu.rate = {self.devices.imu.rate:g} Hz: via CAN in lockstep the bridge "
                             f"cycles on each period's BG_IMU, so the IMU needs at least the control rate "
                             f"({1.0 / self.control_period:g} Hz); raise devices.imu.rate")


@dataclass(frozen=True)
class HarnessSummary:
    """What a run gives back (also written as JSON: `to_json`)."""

    robot: str
    course: str  # course name
    seed: int
    mode: str
    success: bool  # the judge's verdict is success
    reason: str  # failure reason ("" on success): judge reasons, "timeout", "daemon lost", "stopped", "interrupted (SIGTERM)", ...
    distance: float  # m, CoM x travelled
    sim_time: float  # s
    wall_time: float  # s, whole run including start-up
    command_timeouts: int  # times the firmware fell back to damping
    realtime_factor: float  # sim time / wall time since physics started
    max_lag: float = 0.0  # s, realtime mode: largest lag of sim time behind the wall clock
    course_length: float = 0.0  # m
    obstacles_passed: int = 0  # obstacles whose far end the CoM passed
    obstacles_total: int = 0
    obstacles: tuple = ()  # per obstacle: {"kind", "x_start", "x_end", "passed"}
    com_x_final: float = 0.0  # m, the CoM's course x at the end (where a failed run stopped)
    damping_time: float = 0.0  # s of sim time spent in timeout damping
    states_published: int = 0  # distinct BG_JOINT_STATE messages (seqs; lockstep: periods)
    periods: int = 0  # control periods of physics run
    cpu_time: float = 0.0  # s, this process's CPU time (all threads) from physics start to the end
    published: dict = field(default_factory=dict)  # channel -> messages sent, re-sent first states included
    commands_accepted: int = 0
    commands_rejected: int = 0  # invalid messages, wrong joint-order hash or joint count
    commands_stale: int = 0  # lockstep: commands answering an older state (e.g. a repeated first state)
    pushes: int = 0
    carry_box_kg: float = 0.0
    video: str = ""  # path of the video written ("" = none)
    video_frames: int = 0
    course_json: str = ""  # the course as run (Course.to_json)
    can: dict = field(default_factory=dict)  # via_can: the emulated motors' counters (CanMotorBus.stats); {} otherwise
    torso: dict = field(default_factory=dict)  # torso height (m, world z of the free joint) and tilt (rad, body z from vertical) over the run
    config: dict = field(default_factory=dict)  # the effective HarnessConfig

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)


class _Stop(Exception):
    """Ends the run (the reason is in Harness.stop_reason)."""


class _Reset(Exception):
    """A COMMAND_RESET was handled while waiting for a command: start the period over."""


def _log(msg: str) -> None:
    print(f"bgloco harness: {msg}", file=sys.stderr, flush=True)


_CAN_DRAIN_MAX = 4
"""Via CAN, real time: LCM messages handled (each wait also answering the CAN frames waiting)
before physics steps again. Unbounded, a host so loaded that one round takes longer than the
commands' 2 ms period would keep the loop here and never step physics."""

TRUTH_EVERY_LOCKSTEP = 5
"""Default (truth_every = 0) BG_SIM_TRUTH decimation in lockstep: every 5th period (100 Hz of
sim time), plus the final state at the verdict / the end. The judge still runs every period
in-process; truth is for logs and evaluation, and each datagram costs every listener a wake-up."""


def _truth_every(config) -> int:
    if config.truth_every:
        return config.truth_every
    return TRUTH_EVERY_LOCKSTEP if config.mode == "lockstep" else 1


class TorsoStats:
    """Running torso figures for the summary (height z, tilt from cos tilt = 1 - 2 (qx^2 + qy^2)),
    in constant memory: a soak of hours adds one sample per control period, so only the
    extremes and the last second are kept, never the series."""

    def __init__(self, period: float):
        from collections import deque

        self.n = 0
        self.z_min, self.z_max = np.inf, -np.inf
        self.tilt_max = self.tilt_max_settled = -np.inf
        self.last = (0.0, 0.0, 0.0)
        self._window = deque(maxlen=int(round(1.0 / period)) + 1)   # (t, z) over the last second

    def add(self, t: float, z: float, cos_tilt: float) -> None:
        tilt = float(np.arccos(min(max(cos_tilt, -1.0), 1.0)))
        self.n += 1
        self.z_min, self.z_max = min(self.z_min, z), max(self.z_max, z)
        self.tilt_max = max(self.tilt_max, tilt)
        if t > 0.5:
            self.tilt_max_settled = max(self.tilt_max_settled, tilt)
        self.last = (t, z, tilt)
        self._window.append((t, z))

    def summary(self, z_start: float) -> dict:
        if not self.n:
            return {}
        t_end, z_end, tilt_end = self.last
        z_last = [z for t, z in self._window if t >= t_end - 1.0]
        return {"z_start": float(z_start), "z_final": z_end, "z_mean_last_1s": float(np.mean(z_last)),
                "z_min": float(self.z_min), "z_max": float(self.z_max), "tilt_final": tilt_end,
                "tilt_max": float(self.tilt_max),
                "tilt_max_after_0.5s": float(self.tilt_max_settled) if self.tilt_max_settled > -np.inf else 0.0,
                "samples": int(self.n)}


class Harness:
    """One harness run over LCM (use `run(config)`)."""

    def __init__(self, config: HarnessConfig, *, stop_event: threading.Event | None = None, lc=None):
        from bgloco import robots  # heavy (pinocchio): imported when a harness is made

        self.config = config
        self.stop_event = stop_event or threading.Event()
        self.stop_reason = ""
        self.robot = robots.load(config.robot)
        self.course = courses_mod.resolve(config.course, config.seed, config.course_gen)
        self.period_steps = int(round(config.control_period / config.scene.timestep))
        self.can_bus = None
        if config.via_can:
            from bgloco.sim_harness.can_motors import CanMotorBus

            self.can_bus = CanMotorBus(self.robot.name, self.robot.joint_names, config.can)
        self._can_fds = self.can_bus.fileno_list() if self.can_bus is not None else []
        self._can_poll = self.can_bus is not None and not self._can_fds  # buses without a descriptor: poll
        self.emu = Emulator(
            self.robot, self.course, seed=config.seed, scene_config=config.scene,
            devices_config=config.devices, judge_config=config.judge,
            command_timeout=config.command_timeout, carry_box_kg=config.carry_box_kg,
            take_every=self.period_steps if config.mode == "lockstep" else None,
            motors=self.can_bus,
        )
        self._given_lc = lc is not None
        self.lc = lc if lc is not None else messages.connect(config.lcm_url or None)
        self._subs = [
            messages.subscribe(self.lc, channels.JOINT_COMMAND, self._on_command),
            messages.subscribe(self.lc, channels.SIM_CONTROL, self._on_control),
        ]
        self._can_lockstep = self.can_bus is not None and config.mode == "lockstep"
        self._bridge_state_seq = -1  # via CAN, lockstep: seq of the newest BG_JOINT_STATE heard from the bridge
        self._bridge_state_utime = -1  # ... and its utime
        if self._can_lockstep:
            self._subs.append(messages.subscribe(self.lc, channels.JOINT_STATE, self._on_bridge_state))
        if config.devices.heightmap.frame == "odometry":
            # the emulated perception places its scans with the daemon's own estimate
            self._subs.append(messages.subscribe(self.lc, channels.ESTIMATE, self._on_estimate))
        self.estimates_heard = 0
        self.truth_every = _truth_every(config)
        self._enc = Encoders()  # byte-exact fast encoders of the outgoing messages
        self._commands = CommandCache()  # decode + validate, cached for a repeated command
        self._cpu0: float | None = None  # process CPU time at physics start
        self.seq = {"js": 0, "imu": 0, "hm": 0, "truth": 0}
        self._last_enc = None
        self._pending_cmd = None  # lockstep: newest valid command not yet applied
        self._controls: list = []  # sim_control_t waiting to be handled
        self._pushes_due = sorted(config.pushes, key=lambda p: p.t)
        self._operator_due = self._operator_script(config)
        self._operator_last: bytes | None = None
        self._operator_seq = 0
        self._operator_sent_wall = 0.0
        self.pushes_applied = 0
        self.commands_stale = 0
        self.messages_rejected = 0
        self.periods = 0
        self._utime0 = 0  # realtime: monotonic microseconds at physics start
        self.physics_started: float | None = None
        self.paused = False
        self._timeouts_logged = 0
        self.max_lag = 0.0  # realtime: largest lag of sim time behind the wall clock, s
        self.published: dict[str, int] = {}  # channel -> messages sent, re-sends included
        self._torso = TorsoStats(self.config.control_period)  # the summary's `torso` figures, in constant memory
        self._torso_z0 = float(self.emu.data.qpos[self.emu._free_qadr + 2])
        # systemd (Type=notify): READY=1 with the first publish, WATCHDOG=1 while publishing; no-op otherwise
        self._beat = sdnotify.heartbeat("bgloco harness publishing")
        self.video = None
        if config.video:
            from bgloco.sim_harness.video import VideoRecorder

            self.video = VideoRecorder(self.emu.model, config.video, self.emu.scene.torso_body, config.video_config)

    # ------------------------------------------------------------------ LCM handlers

    def _on_command(self, channel, data):
        try:
            cmd, key = self._commands.decode(data)
        except messages.ValidationError as exc:
            self.messages_rejected += 1
            _log(f"rejected {channel}: {exc}")
            return
        if self.can_bus is not None:
            self.emu.note_command(cmd)  # via CAN: heard (gantry release, counters), never applied
        if self.config.mode == "lockstep":
            self._pending_cmd = (cmd, key)
        elif self.can_bus is None and self.emu.apply_command(cmd, key) and self.physics_started is None:
            self._physics_start()

    def _decode_or_reject(self, lcm_type, channel, data):
        """The decoded message, or None (counted in messages_rejected and logged) when it is invalid."""
        try:
            return messages.decode(lcm_type, data)
        except messages.ValidationError as exc:
            self.messages_rejected += 1
            _log(f"rejected {channel}: {exc}")
            return None

    def _on_estimate(self, channel, data):
        """BG_ESTIMATE: the odometry frame of the height-map scans (devices.heightmap.frame)."""
        msg = self._decode_or_reject(bglcm.estimate_t, channel, data)
        if msg is None:
            return
        us = int(msg.utime) if self.config.mode == "lockstep" else int(msg.utime) - self._utime0
        if self.emu.note_estimate(us * 1e-6, msg.p_WCoM, yaw_of_quat(*msg.quat_WB)):
            self.estimates_heard += 1

    def _on_bridge_state(self, channel, data):
        """Via CAN, lockstep: the bridge's joint state for cycle n says every frame of cycle n was answered."""
        msg = self._decode_or_reject(bglcm.joint_state_t, channel, data)
        if msg is None:
            return
        if int(msg.seq) > self._bridge_state_seq:
            self._bridge_state_seq, self._bridge_state_utime = int(msg.seq), int(msg.utime)

    def _physics_start(self):
        self.physics_started = time.perf_counter()
        self._cpu0 = time.process_time()

    def _on_control(self, channel, data):
        try:
            self._controls.append(messages.decode(bglcm.sim_control_t, data))
        except messages.ValidationError as exc:
            self.messages_rejected += 1
            _log(f"rejected {channel}: {exc}")

    def _handle_controls(self) -> bool:
        """Act on queued sim-control messages; True if a reset happened."""
        did_reset = False
        C = bglcm.sim_control_t
        while self._controls:
            c = self._controls.pop(0)
            if c.command == C.COMMAND_STOP:
                self._stop("stopped")
            elif c.command == C.COMMAND_PUSH:
                self.emu.push(np.array(c.push), c.duration)
                self.pushes_applied += 1
                _log(f"push {list(c.push)} for {c.duration} s at t = {self.emu.t:.3f} s")
            elif c.command == C.COMMAND_RESET:
                course = Course.from_json(c.course) if c.course else None
                self.emu.reset(course, c.seed)
                self._torso = TorsoStats(self.config.control_period)  # the summary's torso figures: since the reset
                if course is not None:
                    self.course = course
                self._pushes_due = sorted(self.config.pushes, key=lambda p: p.t)
                self._last_enc = None
                did_reset = True
                _log(f"reset: course {self.course.name}, seed {c.seed}")
            elif c.command == C.COMMAND_PAUSE:
                self.paused = True
            elif c.command == C.COMMAND_RESUME:
                self.paused = False
        return did_reset

    def _stop(self, reason: str):
        if not self.stop_reason:
            self.stop_reason = reason
        raise _Stop(reason)

    def _check_stop(self):
        if self.stop_event.is_set():
            self._stop(self.stop_reason or "stopped")

    # ------------------------------------------------------------------ publishing

    def _publish(self, channel: str, data: bytes) -> None:
        self.lc.publish(channel, data)
        self.published[channel] = self.published.get(channel, 0) + 1
        self._beat()

    def _utime(self, t_sim: float) -> int:
        us = int(round(t_sim * 1e6))
        return us if self.config.mode == "lockstep" else self._utime0 + us

    def _publish_deliveries(self, d, *, joint_state: bool, send: bool = True) -> list[tuple[str, bytes]]:
        """Encode (and with `send` publish) IMU, height map, joint state in protocol order;
        returns the (channel, bytes) list."""
        out = []
        enc_ = self._enc
        if d.imu is not None:
            s = d.imu
            out.append((channels.IMU, enc_.imu(self._utime(s.t), self.seq["imu"], s.quat, s.gyro, s.accel)))
            self.seq["imu"] += 1
        if d.heightmap is not None:
            s = d.heightmap
            out.append((channels.HEIGHTMAP, enc_.heightmap(
                self._utime(s.t), self.seq["hm"], s.origin, s.yaw, s.resolution, s.heights)))
            self.seq["hm"] += 1
        if d.encoders is not None:
            self._last_enc = d.encoders
        if self.can_bus is None and (d.encoders is not None or joint_state) and self._last_enc is not None:
            s = self._last_enc
            out.append((channels.JOINT_STATE, enc_.joint_state(
                self._utime(s.t), self.seq["js"], self.emu.joint_hash, s.q, s.qd, s.tau)))
            self.seq["js"] += 1
        if send:
            for ch, data in out:
                self._publish(ch, data)
        return out

    _JUDGE = {RUNNING: bglcm.sim_truth_t.JUDGE_RUNNING, SUCCESS: bglcm.sim_truth_t.JUDGE_SUCCESS,
              FAILURE: bglcm.sim_truth_t.JUDGE_FAILURE}

    def _truth_bytes(self) -> bytes:
        e = self.emu
        d = e.data
        v = e.judge.verdict
        p, vel = e.com()
        left, right, _ = e.judge.last_contacts
        data = self._enc.truth(self._utime(e.t), self.seq["truth"], d.qpos, d.qvel, p, vel, left, right,
                               self._JUDGE[v.status], v.reason, float(v.distance))
        self.seq["truth"] += 1
        return data

    def _publish_truth(self) -> bytes:
        data = self._truth_bytes()
        self._publish(channels.SIM_TRUTH, data)
        return data

    # ------------------------------------------------------------------ per period

    def _record(self):
        if self.video is not None:
            if self.video.model is not self.emu.model:  # a reset changed the course
                self.video.set_model(self.emu.model, self.emu.scene.torso_body)
            self.video.maybe_record(self.emu.t, self.emu.data)

    @staticmethod
    def _operator_script(config) -> list:
        events = list(config.operator)
        if not events and config.carry_box_kg > 0:
            events = [OperatorEvent(t=0.0, carry=True)]
        return sorted(events, key=lambda e: e.t)

    def _operator_bytes(self, ev: OperatorEvent) -> bytes:
        msg = bglcm.operator_t()
        msg.utime, msg.seq = self._utime(self.emu.t), self._operator_seq
        self._operator_seq += 1
        msg.mode_request = _MODE_REQUEST[ev.mode]
        msg.motor_request = msg.MOTOR_REQUEST_NONE
        msg.nominal_speed, msg.yaw_rate, msg.carry = float(ev.speed), float(ev.yaw_rate), bool(ev.carry)
        # the operator knows the box the harness put between the hands
        msg.carry_kg = float(self.config.carry_box_kg) if ev.carry else 0.0
        return msg.encode()

    def _due_operator(self) -> list[tuple[str, bytes]]:
        """BG_OPERATOR messages due now (scripted operator), in time order."""
        out = []
        while self._operator_due and self.emu.t + 1e-12 >= self._operator_due[0].t:
            ev = self._operator_due.pop(0)
            self._operator_last = self._operator_bytes(ev)
            out.append((channels.OPERATOR, self._operator_last))
            _log(f"operator: mode {ev.mode}, speed {ev.speed} m/s, yaw rate {ev.yaw_rate} rad/s, "
                 f"carry {ev.carry} at t = {self.emu.t:.3f} s")
        return out

    def _start_pushes(self):
        while self._pushes_due and self.emu.t + 1e-12 >= self._pushes_due[0].t:
            p = self._pushes_due.pop(0)
            self.emu.push(np.array([*p.force, *p.torque]), p.duration)
            self.pushes_applied += 1
            _log(f"push force {p.force} torque {p.torque} for {p.duration} s at t = {self.emu.t:.3f} s")

    def _track_torso(self):
        """Per period: sim time, torso height and tilt for the summary's `torso` figures."""
        q = self.emu.data.qpos
        a = self.emu._free_qadr
        x, y = q[a + 4], q[a + 5]
        self._torso.add(self.emu.t, float(q[a + 2]), 1.0 - 2.0 * (x * x + y * y))

    def _torso_summary(self) -> dict:
        return self._torso.summary(self._torso_z0)

    def _judge(self):
        """Judge after a period; raise _Stop on a verdict (if configured) or at the duration."""
        self._track_torso()
        if self.emu.command_timeouts != self._timeouts_logged:
            self._timeouts_logged = self.emu.command_timeouts
            _log(f"no command for {self.config.command_timeout * 1e3:.0f} ms at t = {self.emu.t:.3f} s: "
                 f"firmware damping (kp = 0, kd = kd_damp); {self._timeouts_logged} timeout(s) so far")
        v = self.emu.judge_update()
        if self.emu.t >= self.config.duration - 1e-9:  # the duration ends every run, verdict or not
            v = self.emu.judge.timeout(self.emu.t, survived_is_success=self.config.goal == "survive")
            self._publish_truth()
            self._stop("duration")
        if v.status != RUNNING and self.config.stop_on_verdict:
            self._publish_truth()
            self._stop("verdict")

    # ------------------------------------------------------------------ lockstep

    def _wait(self, timeout: float) -> bool:
        """Handle LCM for up to `timeout` s of wall time; True if something was handled.

        Via CAN it also wakes for CAN frames and answers them (at the current sim time);
        the return value still says only whether LCM was handled."""
        fd = self.lc.fileno()
        if self.can_bus is None:
            r, _, _ = select.select([fd], [], [], max(timeout, 0.0))
            if r:
                self.lc.handle()
                return True
            return False
        if self._can_poll:  # (virtual buses: no descriptor to wait on)
            self.can_bus.serve(self.emu.t)
            timeout = min(timeout, 2.5e-4)
        r, _, _ = select.select([fd, *self._can_fds], [], [], max(timeout, 0.0))
        handled = False
        if r:
            if fd in r:
                self.lc.handle()
                handled = True
            if len(r) > handled:
                self.can_bus.serve(self.emu.t)
        return handled

    def _await(self, done, first_msgs: list | None, poll_s: float, on_lost=None) -> None:
        """Lockstep wait: handle LCM (and via CAN the frames) until `done()`; until the first answer
        re-send `first_msgs` every `startup_repeat` s; past the startup / lockstep timeout, call
        `on_lost(limit)` (a log line) and stop the run as "daemon lost"."""
        cfg = self.config
        start = time.perf_counter()
        limit = cfg.startup_timeout if first_msgs is not None else cfg.lockstep_timeout
        next_repeat = start + cfg.startup_repeat
        while True:
            self._check_stop()
            if self._controls and self._handle_controls():
                raise _Reset()
            if done():
                return
            now = time.perf_counter()
            if now - start > limit:
                if on_lost is not None:
                    on_lost(limit)
                self._stop("daemon lost")
            if first_msgs is not None and now >= next_repeat:
                for ch, data in first_msgs:
                    self._publish(ch, data)
                next_repeat = now + cfg.startup_repeat
            self._wait(min(poll_s, max(1e-4, next_repeat - now)) if first_msgs is not None else poll_s)

    def _await_command(self, seq: int, first_msgs: list | None) -> None:
        """Block until the command answering state `seq` arrived (lockstep step 3)."""

        def accepted() -> bool:
            pending = self._pending_cmd
            if pending is None:
                return False
            self._pending_cmd = None
            c, key = pending
            if c.state_seq != seq:
                self.commands_stale += 1
                return False
            if not (self._can_lockstep or self.emu.apply_command(c, key)):
                _log(f"command rejected: {self.emu.reject_reasons}")
                return False
            if self.paused:
                self._paused_wait()
            return True

        self._await(accepted, first_msgs, 0.05)

    def _await_bridge_state(self, seq: int, first_msgs: list | None) -> None:
        """Via CAN, lockstep: answer the bridge's frames until its BG_JOINT_STATE `seq` was heard.

        The bridge sends the frames of cycle seq only after this period's BG_IMU (seq `seq`),
        so every frame answered here is answered at this period's state."""

        def heard() -> bool:
            if self._bridge_state_seq < seq:
                return False
            expect = self._utime(self.emu.t)
            if (self._bridge_state_seq, self._bridge_state_utime) != (seq, expect):
                _log(f"via CAN, lockstep: the bridge's BG_JOINT_STATE is seq {self._bridge_state_seq}, utime "
                     f"{self._bridge_state_utime} us where period {seq} (utime {expect} us) was expected: "
                     "the bridge is not in lockstep (run `bgloco can-bridge` with --lockstep --enable, as "
                     "`bgloco sim --via-can --mode lockstep` does)")
                self._stop("can-bridge not in lockstep")
            return True

        def lost(limit: float) -> None:
            bus = self.can_bus
            _log(f"via CAN, lockstep: no BG_JOINT_STATE seq {seq} from the bridge in {limit:g} s "
                 f"({bus.in_motor_mode()}/{len(bus.motors)} motors in motor mode, {bus.frames_handled} "
                 f"frames handled; is `bgloco can-bridge --lockstep --enable --udp-port {self.config.can.udp_port}` "
                 "running?)")

        self._await(heard, first_msgs, 0.01, lost)

    def _paused_wait(self):
        while self.paused:
            self._check_stop()
            self._wait(0.05)
            if self._controls:
                self._handle_controls()

    def _run_lockstep(self):
        first = True
        while True:
            self._start_pushes()
            # encode everything first and send it back to back: the daemon, woken by the first
            # message, then finds the whole period's messages queued (fewer wake-ups)
            sent = self._due_operator()
            sent += self._publish_deliveries(self.emu.take(), joint_state=True, send=False)
            n = self.seq["js"] - 1
            if self.periods % self.truth_every == 0:
                sent.append((channels.SIM_TRUTH, self._truth_bytes()))
            if self._can_lockstep:
                n = self.periods  # the bridge's state seq for this period (its cycle count)
            for ch, data in sent:
                self._publish(ch, data)
            try:
                if self._can_lockstep:
                    self._await_bridge_state(n, sent if first else None)
                self._await_command(n, sent if first else None)
            except _Reset:
                if self._can_lockstep:
                    self._stop("reset: a COMMAND_RESET has no lockstep through CAN (the bridge's cycle count "
                               "is the period count)")
                first = True
                continue
            if first:
                first = False
                self._physics_start()
                _log("first command: physics running")
            self.emu.advance(self.period_steps, serve_can=not self._can_lockstep)
            self.periods += 1
            self._record()
            self._judge()

    # ------------------------------------------------------------------ real time

    def _gantry_can(self, start: float) -> None:
        """Via CAN: hang on the gantry, answering the bridge's frames, until a joint command was
        heard and every motor is in motor mode (the bridge's --enable); the devices (no joint
        state: the bridge publishes it) report the start pose every 10 ms."""
        cfg, bus = self.config, self.can_bus
        n_motors = len(bus.motors)
        next_pub = time.perf_counter() + 0.01
        said = False
        while True:
            self._check_stop()
            if self._controls:
                self._handle_controls()
            heard = self.emu.commands_accepted > 0
            in_mode = bus.in_motor_mode()
            if heard and in_mode == n_motors:
                self._physics_start()
                return
            now = time.perf_counter()
            if heard and not said:
                _log(f"first command heard; waiting for every motor in motor mode ({in_mode}/{n_motors})")
                said = True
            if now - start > cfg.startup_timeout:
                _log(f"via CAN: after {cfg.startup_timeout:g} s: command heard {heard}, {in_mode}/{n_motors} "
                     f"motors in motor mode, {bus.frames_handled} frames handled (is `bgloco can-bridge "
                     f"--interface udp_multicast --udp-port {cfg.can.udp_port} --enable` running?)")
                self._stop("daemon lost")
            if now >= next_pub:
                self._utime0 = int(time.monotonic() * 1e6)
                self._publish_deliveries(self.emu.take(), joint_state=True)
                next_pub = now + 0.01
            self._wait(max(0.0, min(0.01, next_pub - now)))

    def _run_realtime(self):
        cfg = self.config
        per = self.period_steps
        dt = self.emu.dt
        chunk = max(1, int(round(0.001 / dt)))
        start = time.perf_counter()
        d0 = self.emu.take()
        self._utime0 = int(time.monotonic() * 1e6)
        self._publish_deliveries(d0, joint_state=True)
        if self.can_bus is not None:
            self._gantry_can(start)
        while self.physics_started is None:  # hang on the gantry until the first command
            self._check_stop()
            if self._controls:
                self._handle_controls()
            if time.perf_counter() - start > cfg.startup_timeout:
                self._stop("daemon lost")
            if not self._wait(0.01) and self.physics_started is None:
                self._utime0 = int(time.monotonic() * 1e6)
                self._publish_deliveries(self.emu.take(), joint_state=True)
        _log("first command: physics running")
        t_phys = self.physics_started
        self._utime0 = int(time.monotonic() * 1e6) - self.emu.utime()
        step0 = self.emu.step

        def on_step(emu):
            self._publish_deliveries(emu.take(), joint_state=False)
            if emu.step % per == 0:
                self.periods += 1
                self._record()
                self._start_pushes()
                for ch, data in self._due_operator():
                    self._publish(ch, data)
                    self._operator_sent_wall = time.perf_counter()
                if self._operator_last is not None and time.perf_counter() - self._operator_sent_wall > 0.5:
                    self._publish(channels.OPERATOR, self._operator_last)  # a joystick repeats itself
                    self._operator_sent_wall = time.perf_counter()
                self._judge()
                if self.periods % self.truth_every == 0:
                    self._publish_truth()

        paused_at = None
        drain = None if self.can_bus is None else _CAN_DRAIN_MAX
        while True:
            self._check_stop()
            if drain is None:
                while self._wait(0.0):
                    pass
            else:  # via CAN each wait also answers frames: bounded, or a busy host never steps physics
                for _ in range(drain):
                    if not self._wait(0.0):
                        break
            if self._controls:
                if self._handle_controls():
                    step0 = self.emu.step
                    t_phys = time.perf_counter()
                    self._utime0 = int(time.monotonic() * 1e6)
            if self.paused:
                paused_at = paused_at or time.perf_counter()
                self._wait(0.01)
                continue
            if paused_at is not None:
                t_phys += time.perf_counter() - paused_at
                paused_at = None
            target = step0 + int((time.perf_counter() - t_phys) / dt)
            self.max_lag = max(self.max_lag, (target - self.emu.step) * dt)
            if target > self.emu.step:
                # at most 1 ms per chunk (and never across a period boundary), so a new command
                # is applied within about 1 ms of its arrival
                self.emu.advance(min(target - self.emu.step, chunk, per - self.emu.step % per), on_step)
            else:
                self._wait(dt * 0.5)

    # ------------------------------------------------------------------ run

    def run(self) -> HarnessSummary:
        cfg = self.config
        wall0 = time.perf_counter()
        where = "a given LCM object" if self._given_lc else messages.transport.lcm_url(cfg.lcm_url or None)
        _log(f"robot {self.robot.name}, course {self.course.name} ({self.course.length:.2f} m, "
             f"{len(self.course.obstacles)} obstacles), seed {cfg.seed}, mode {cfg.mode}, LCM {where}, "
             f"truth every {self.truth_every} period(s)")
        self.error = None
        try:
            if cfg.mode == "lockstep":
                self._run_lockstep()
            else:
                self._run_realtime()
        except _Stop:
            pass
        except Exception as exc:  # a bug or a broken transport: still give a summary, then re-raise
            self.error = exc
            self.stop_reason = f"harness error: {type(exc).__name__}: {exc}"
        finally:
            for s in self._subs:
                try:
                    self.lc.unsubscribe(s)
                except Exception:  # noqa: BLE001 - best effort on teardown
                    pass
            if self.can_bus is not None:
                self.can_bus.close()
            if self.video is not None:
                self.video.close()
                _log(f"video: {self.video.num_frames} frames -> {self.video.path}")
        wall = time.perf_counter() - wall0
        return self._summary(wall)

    def _summary(self, wall: float) -> HarnessSummary:
        e, cfg = self.emu, self.config
        v = e.judge.verdict
        if self.stop_reason == "daemon lost":
            v = e.judge.fail(e.t, "daemon lost")
        elif v.status == RUNNING:
            reason = self.stop_reason if self.stop_reason not in ("", "verdict", "duration") else "stopped"
            v = e.judge.fail(e.t, reason)
        phys_wall = time.perf_counter() - self.physics_started if self.physics_started else 0.0
        cpu = time.process_time() - self._cpu0 if self._cpu0 is not None else 0.0
        com_x = float(e.com()[0][0])
        obstacles = tuple(
            {"kind": o.kind, "x_start": o.x_start, "x_end": o.x_end, "passed": bool(com_x > o.x_end)}
            for o in self.course.obstacles
        )
        return HarnessSummary(
            robot=self.robot.name, course=self.course.name, seed=cfg.seed, mode=cfg.mode,
            success=v.status == SUCCESS, reason=v.reason, distance=float(v.distance),
            sim_time=e.t, wall_time=wall,
            # via CAN: firmware timeouts of the motor that had the most (each motor counts its own)
            command_timeouts=(e.command_timeouts if self.can_bus is None
                              else max((m.timeouts for m in self.can_bus.motors), default=0)),
            realtime_factor=(e.t / phys_wall) if phys_wall > 0 else 0.0, max_lag=self.max_lag,
            course_length=self.course.length,
            obstacles_passed=sum(o["passed"] for o in obstacles), obstacles_total=len(obstacles),
            obstacles=obstacles, com_x_final=com_x, damping_time=e.damping_steps * e.dt,
            states_published=self.seq["js"], periods=self.periods, cpu_time=cpu,
            published=dict(self.published), commands_accepted=e.commands_accepted,
            commands_rejected=e.commands_rejected + self.messages_rejected,
            commands_stale=self.commands_stale,
            pushes=self.pushes_applied, carry_box_kg=cfg.carry_box_kg,
            video=str(self.video.path) if self.video else "", video_frames=self.video.num_frames if self.video else 0,
            course_json=self.course.to_json(), config=typed_config.to_dict(cfg),
            can=self.can_bus.stats() if self.can_bus is not None else {}, torso=self._torso_summary(),
        )



def write_summary(summary: HarnessSummary, path: str | os.PathLike) -> None:
    """Write the summary JSON atomically (a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(summary.to_json())
    os.replace(tmp, path)


def run(config: HarnessConfig, *, stop_event: threading.Event | None = None, lc=None) -> HarnessSummary:
    """Run the harness until its end (see the module docstring); writes `config.summary_json`.

    In the main thread SIGINT and SIGTERM stop the run cleanly (the summary is
    still written). `stop_event` stops it from another thread; `lc` is an
    LCM object to use instead of `messages.connect(config.lcm_url)`.
    """
    harness = Harness(config, stop_event=stop_event, lc=lc)
    old = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum, _frame):
            harness.stop_reason = harness.stop_reason or f"interrupted ({signal.Signals(signum).name})"
            harness.stop_event.set()
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        summary = harness.run()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    if config.summary_json:
        write_summary(summary, config.summary_json)
    if harness.error is not None:
        raise harness.error
    _log(f"{'SUCCESS' if summary.success else 'FAILURE'}"
         f"{': ' + summary.reason if summary.reason else ''}; distance {summary.distance:.2f} m, "
         f"sim {summary.sim_time:.3f} s, wall {summary.wall_time:.2f} s, "
         f"real-time factor {summary.realtime_factor:.1f}, command timeouts {summary.command_timeouts}")
    return summary


__all__ = ["HarnessConfig", "PushConfig", "HarnessSummary", "Harness", "run", "write_summary"]

