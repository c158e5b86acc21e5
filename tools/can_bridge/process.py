"""The `bgloco can-bridge` process: LCM joint commands ⇄ MIT-mode CAN frames at a fixed rate.

    run(CanBridgeProcessConfig(motors="robots/tello/motors.toml"), stop=event) -> BridgeSummary

Wraps the bridge core (`bridge.CanBridge`) in one thread:

* LCM in: BG_JOINT_COMMAND (`joint_command_t`) is decoded and validated
  (`bgloco.messages.decode`), then checked against the motor config's joint
  order (`num_joints`, `joint_order_hash`); a message that fails is rejected,
  counted per reason (`BridgeSummary.rejects`) and logged (the first of each
  reason at once, then at most once a second). An accepted one becomes the
  bridge's held command, stamped with its arrival time on this process's clock.
  BG_OPERATOR (`operator_t.motor_request`): ENABLE → enter motor mode (only on
  this request, or `--enable` in simulation), DISABLE → one cycle of all-zero
  commands then the exit frame, CALIBRATE → set-zero (outside motor mode; acted
  on once per request edge, so an operator tool that republishes its state
  does not write the flash over and over).
* Fixed-rate loop (`bgloco.daemon.loop.FixedRateLoop`, absolute deadlines
  t_k = t_0 + k·T, T = 1 / rate_hz, measuring its own runtime, jitter and
  overruns): each tick sends one frame per motor due (`send_cycle`), collects
  the replies for up to half a period, publishes BG_JOINT_STATE and, at
  `motor_state_hz` and whenever the set of faulted motors changes,
  BG_MOTOR_STATE. LCM is serviced while the loop waits for its next deadline.
* Stop (the `stop` event: SIGINT/SIGTERM in the CLI, or `duration_s`): the
  safe exit sequence — one cycle of all-zero commands, then the exit-motor-mode
  frame — on the loop's grid, then the buses are shut down.

Command timeout (derivation). The bridge core sends damping frames on the
first cycle at which the held command is at least `command_timeout_core` old,
its age counted from when this process handled the message. A frame sent at
cycle t_k is what the motor runs until the next frame to it, at t_k + D·T
(D = the bus's rate divider). And a message that arrives while a tick runs
waits in the socket until the tick ends, up to one period T when the loop
keeps its rate. For every motor to get damping frames no later than
`command_timeout_s` (20 ms) after the last command arrived, the core is given

    command_timeout_core = command_timeout_s − (D_max + 1) · T

(Tello: 20 ms − 3 · 2 ms = 14 ms: the legs get damping 14–16 ms after the
bridge handled the last command, the 250 Hz arm bus 14–18 ms, leaving the
rest of the 20 ms for the LCM transport and for a late tick).
`BridgeSummary.command_timeout_core_s` says which value ran.

BG_JOINT_STATE is published only on cycles where every joint is valid (every
motor of its transmission has replied and none is faulted): joint_state_t has
no validity field, and a stale angle passed off as fresh is worse than a gap
that the daemon's input-freshness check turns into damping. BG_MOTOR_STATE
(always published) says which motor is silent or faulted, and the log says why.
Faults latch until the process restarts (operator_t has no clear-fault request).

Times: `utime` of both published messages is CLOCK_MONOTONIC in µs
(`time.monotonic()`, shared by every process on the host), the time of the
cycle (joint state) or of the newest reply (motor state).

Lockstep (`lockstep`, `bgloco can-bridge --lockstep`, SIMULATION ONLY: `bgloco sim --via-can
--mode lockstep`): the bridge's clock is simulated time and its cycles follow the daemon
instead of a timer, so a run through the CAN chain is as reproducible as a direct lockstep
run (docs/sim_protocol.md):

* start-up, on the wall clock at sim time 0 (the harness holds physics): poll cycles until
  every motor replies, then motor mode (`enable_at_start` is required); no BG_JOINT_STATE;
* cycle n (sim time n·T): wait for the harness's BG_IMU of period n (seq n: it publishes
  one per period, after stepping) and, for n > 0, the daemon's BG_JOINT_COMMAND with
  state_seq = n − 1; then send the frames (carrying that command: the robot's one-cycle
  lag), wait for every reply (up to `lockstep_timeout_s` of wall time) and publish
  BG_JOINT_STATE with seq n and utime n·T. So the harness answers cycle n's frames at the
  state of period n, and steps physics once it has heard that state and the daemon's answer.
  (Waiting for the IMU matters: the daemon's answer alone does not say that the harness has
  stepped, and LCM's receive thread gives no ordering between the two processes' messages.)
* the exit sequence runs on the wall clock at the last sim time.

Buses: python-can, from motors.toml (socketcan on the robot). `interface`
overrides every bus: "virtual" (one process only), "udp_multicast" (across
processes on one host: bus i of the config is group `udp_group`, UDP port
`udp_port + i`, TTL 0 so nothing leaves the host; give each test run its own
ports), "socketcan" (e.g. vcan). `channel_prefix` is prepended to virtual and
socketcan channel names.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import select
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import can
import numpy as np

from bgloco.daemon import sdnotify
from bgloco.daemon.loop import FixedRateLoop, MonotonicClock
from bgloco.messages import bglcm, channels, connect, joint_order_hash, subscribe
from bgloco.messages.transport import lcm_url
from bgloco.messages.validate import ValidationError, decode
from bgloco.tools.typed_config import to_dict

from .bridge import BridgeError, CanBridge, JointCommand, open_buses
from .budget import check_bus_budget
from .config import MotorMapConfig, load_motor_config

__all__ = [
    "UDP_GROUP", "UDP_PORT", "CanBridgeProcessConfig", "BridgeSummary", "BridgeProcess",
    "open_process_buses", "run", "write_summary",
]

log = logging.getLogger("bgloco.can_bridge")

UDP_GROUP = "239.74.163.2"  # python-can's default IPv4 group for udp_multicast
UDP_PORT = 43113  # python-can's default udp_multicast port; bus i of a config uses UDP_PORT + i
INTERFACES = ("socketcan", "virtual", "udp_multicast")
_LOG_EVERY_S = 1.0  # s, repeated rejects / refusals are logged at most this often
_STOP_CYCLES_MAX = 10  # cycles allowed for the exit sequence after a stop request
_REPLYING_MISSES_MAX = 2  # a motor counts as replying now with at most this many missed replies in a row
_LATE_MESSAGES_MAX = 16  # LCM messages handled past a deadline before the tick runs anyway


@dataclass(frozen=True)
class CanBridgeProcessConfig:
    """What one `bgloco can-bridge` process runs (the CLI flags; written at the start of the log)."""

    motors: str = "robots/tello/motors.toml"  # motor map file (buses, motors, transmissions, rate, timeouts)
    interface: str = ""  # python-can interface for every bus; "" = each bus's own from the motor map
    channel_prefix: str = ""  # prepended to virtual / socketcan channel names (keeps test runs apart)
    udp_group: str = UDP_GROUP  # udp_multicast: IPv4 multicast group of every bus
    udp_port: int = UDP_PORT  # udp_multicast: UDP port of bus 0; bus i uses udp_port + i
    lcm_url: str = ""  # LCM URL; "" = $LCM_DEFAULT_URL, else the bgloco default
    duration_s: float = 0.0  # stop (with the safe exit sequence) after this many seconds; 0 = run until stopped
    enable_at_start: bool = False  # SIMULATION ONLY: enter motor mode as soon as every motor replies
    motor_state_hz: float = 100.0  # BG_MOTOR_STATE rate (Hz, at most the control rate); also sent on fault changes
    reply_timeout_s: float = 0.0  # wait for replies this long each cycle (s); 0 = half a control period
    lockstep: bool = False  # SIMULATION ONLY: cycles on the daemon's answers, in simulated time (module docstring)
    lockstep_timeout_s: float = 5.0  # lockstep: wall time to wait for a command or a cycle's replies before reporting it

    def __post_init__(self) -> None:
        if self.interface and self.interface not in INTERFACES:
            raise ValueError(f"interface {self.interface!r} is not one of {list(INTERFACES)} (or '' for the map's)")
        if not 1 <= self.udp_port <= 65535:
            raise ValueError(f"udp_port {self.udp_port} is not a UDP port")
        if self.duration_s < 0 or not math.isfinite(self.duration_s):
            raise ValueError(f"duration_s {self.duration_s} must be >= 0")
        if not self.motor_state_hz > 0:
            raise ValueError(f"motor_state_hz {self.motor_state_hz} must be > 0")
        if self.reply_timeout_s < 0:
            raise ValueError(f"reply_timeout_s {self.reply_timeout_s} must be >= 0")
        if self.lockstep and not self.enable_at_start:
            raise ValueError("lockstep (--lockstep) needs enable_at_start (--enable): a lockstep simulation "
                             "has no operator to request motor mode")
        if not self.lockstep_timeout_s > 0:
            raise ValueError(f"lockstep_timeout_s {self.lockstep_timeout_s} must be > 0")


@dataclass
class BridgeSummary:
    """What a run did (printed at exit, written as JSON with --summary-json)."""

    robot: str
    lcm_url: str
    interface: str  # effective interface(s)
    rate_hz: float
    command_timeout_s: float  # from the motor map
    command_timeout_core_s: float  # what the bridge core was given (see the module docstring)
    cycles: int = 0
    commands_accepted: int = 0
    rejects: dict[str, int] = field(default_factory=dict)  # reason → count
    last_reject: str = ""
    operator_requests: dict[str, int] = field(default_factory=dict)  # ENABLE / DISABLE / CALIBRATE → count
    refused_requests: int = 0
    last_refusal: str = ""
    joint_states_published: int = 0
    joint_states_withheld: int = 0  # cycles with an invalid joint (silent or faulted motor)
    motor_states_published: int = 0
    entered_motor_mode: int = 0
    exited_motor_mode: int = 0
    motor_mode_at_exit: bool = False
    faults: dict[str, str] = field(default_factory=dict)  # motor → reason (latched, not acknowledged)
    faults_acknowledged: dict[str, str] = field(default_factory=dict)  # cleared by a motor mode request
    bus_stats: list[dict] = field(default_factory=list)
    loop: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    config: dict = field(default_factory=dict)


def open_process_buses(
    motor_config: MotorMapConfig,
    *,
    interface: str = "",
    channel_prefix: str = "",
    udp_group: str = UDP_GROUP,
    udp_port: int = UDP_PORT,
) -> dict[str, can.BusABC]:
    """python-can buses for every bus of `motor_config`, keyed by bus name (see the module docstring).

    udp_multicast: bus i → group `udp_group`, port `udp_port + i`, TTL 0 (host only),
    classic CAN frames. Python-can binds these sockets to the port on every address,
    so buses are kept apart by port, not by group. Other interfaces: `bridge.open_buses`.
    """
    if interface != "udp_multicast":
        return open_buses(motor_config, interface=interface or None, channel_prefix=channel_prefix)
    if channel_prefix:
        raise ValueError("channel_prefix names virtual/socketcan channels; udp_multicast buses are "
                         "told apart by udp_port (bus i on udp_port + i)")
    if udp_port + len(motor_config.buses) - 1 > 65535:
        raise ValueError(f"udp_port {udp_port} + {len(motor_config.buses)} buses exceeds 65535")
    buses: dict[str, can.BusABC] = {}
    try:
        for i, b in enumerate(motor_config.buses):
            buses[b.name] = can.Bus(interface="udp_multicast", channel=udp_group, port=udp_port + i,
                                    hop_limit=0, fd=False)
    except Exception:
        for bus in buses.values():
            bus.shutdown()
        raise
    return buses


def _names(names: list[str], limit: int = 6) -> str:
    """A short list for a log line: up to `limit` names, then a count."""
    if len(names) <= limit:
        return "[" + ", ".join(names) + "]"
    return "[" + ", ".join(names[:limit]) + f", ... ({len(names)} in all)]"


class SimClock:
    """Lockstep: the bridge's clock is simulated time, set by the cycle (`t`, s)."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class _RateLimitedLog:
    """Log the first event of each key at once, later ones at most every _LOG_EVERY_S with a count."""

    def __init__(self):
        self._next: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def __call__(self, key: str, text: str, now: float, level: int = logging.WARNING) -> None:
        if now >= self._next.get(key, -math.inf):
            extra = self._suppressed.pop(key, 0)
            log.log(level, "%s%s", text, f" (+{extra} more since the last report)" if extra else "")
            self._next[key] = now + _LOG_EVERY_S
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1


class BridgeProcess:
    """One bridge process: the LCM side, the bridge core and the fixed-rate loop (single thread).

    `lc`, `buses` and `clock` may be injected (in-process tests: memq:// and virtual
    buses); otherwise they are created from `config`. Buses created here are shut
    down by `close()`; injected ones belong to the caller.
    BusBudgetError (a ValueError) when the layout cannot meet its rate: nothing is opened then.
    """

    def __init__(self, config: CanBridgeProcessConfig, *, motor_config: MotorMapConfig | None = None,
                 lc=None, buses: Mapping[str, can.BusABC] | None = None, clock=None):
        self.config = config
        mc = motor_config or load_motor_config(config.motors)
        check_bus_budget(mc)  # refuse before opening anything
        self.motor_config = mc
        self.period = 1.0 / mc.rate_hz
        d_max = max(b.rate_divider for b in mc.buses)
        core_timeout = mc.command_timeout_s - (d_max + 1) * self.period
        if core_timeout <= 0:
            raise ValueError(
                f"command_timeout_s = {mc.command_timeout_s} s leaves nothing once the slowest bus's period and "
                f"one control period ({d_max + 1} × {self.period * 1e3:.2f} ms) are taken off: the motors would run "
                "a command older than the timeout; raise command_timeout_s or the rate"
            )
        self.clock = clock or (SimClock() if config.lockstep else MonotonicClock())
        self._own_buses = buses is None
        self.buses = dict(buses) if buses is not None else open_process_buses(
            mc, interface=config.interface, channel_prefix=config.channel_prefix,
            udp_group=config.udp_group, udp_port=config.udp_port)
        try:
            self.bridge = CanBridge(dataclasses.replace(mc, command_timeout_s=core_timeout), self.buses,
                                    clock=self.clock.now)
            self.lc = lc if lc is not None else connect(config.lcm_url or None)
        except Exception:
            self._close_buses()
            raise
        self.loop = FixedRateLoop(self.period, self.clock)
        # systemd (Type=notify): READY=1 at the first cycle, WATCHDOG=1 from the cycle itself
        self._beat = sdnotify.heartbeat("bgloco can-bridge cycling")
        self.n = len(mc.joints)
        self.hash = joint_order_hash(mc.joints)
        self._reply_timeout = config.reply_timeout_s or 0.5 * self.period
        self._motor_state_period = max(1.0 / config.motor_state_hz, self.period)
        self._next_motor_state = -math.inf
        self._log = _RateLimitedLog()
        ifaces = "(injected)" if buses is not None else (
            config.interface or ",".join(sorted({b.interface for b in mc.buses})))
        url = "(injected)" if lc is not None else lcm_url(config.lcm_url or None)
        self.summary = BridgeSummary(robot=mc.robot, lcm_url=url, interface=ifaces,
                                     rate_hz=mc.rate_hz, command_timeout_s=mc.command_timeout_s,
                                     command_timeout_core_s=core_timeout, config=to_dict(config))
        # preallocated outgoing messages (STYLE 5)
        self._js = bglcm.joint_state_t()
        self._js.joint_order_hash = self.hash
        self._js.num_joints = self.n
        self._js_seq = 0
        bus_index = {b.name: i for i, b in enumerate(mc.buses)}
        self._ms = bglcm.motor_state_t()
        self._ms.num_motors = len(mc.motors)
        self._ms.name = [m.name for m in mc.motors]
        self._ms.bus = [bus_index[m.bus] for m in mc.motors]
        self._ms.can_id = [m.can_id for m in mc.motors]
        self._ms_seq = 0
        self._last_faults: tuple[str, ...] = ()
        self._last_motor_request = bglcm.operator_t.MOTOR_REQUEST_NONE
        self._enable_pending = config.enable_at_start
        self._stopping = False
        self._stop_cycle0 = 0
        self._was_motor_mode = False
        self._publish_state = not config.lockstep  # lockstep: not during the start-up cycles
        self._cmd_state_seq = -1  # the newest command's state_seq (lockstep waits on it)
        self._imu_seq = -1  # lockstep: the newest BG_IMU seq heard (the harness's period)
        self._subs = [
            subscribe(self.lc, channels.JOINT_COMMAND, self._on_joint_command),
            subscribe(self.lc, channels.OPERATOR, self._on_operator),
        ]
        if config.lockstep:
            self._subs.append(subscribe(self.lc, channels.IMU, self._on_imu))

    # ------------------------------------------------------------------ LCM in
    def _reject(self, reason: str, text: str) -> None:
        s = self.summary
        s.rejects[reason] = s.rejects.get(reason, 0) + 1
        s.last_reject = f"{reason}: {text}"
        self._log(f"reject:{reason}", f"rejected BG_JOINT_COMMAND ({reason}, {s.rejects[reason]} so far): {text}",
                  self.clock.now())

    def _on_joint_command(self, channel: str, data: bytes) -> None:
        try:
            msg = decode(bglcm.joint_command_t, data)
        except ValidationError as exc:
            self._reject("invalid", str(exc))
            return
        if msg.num_joints != self.n:
            self._reject("num_joints", f"num_joints = {msg.num_joints}, the motor map of "
                         f"{self.motor_config.robot!r} has {self.n} joints")
            return
        if msg.joint_order_hash != self.hash:
            self._reject("joint_order_hash", f"joint_order_hash = {msg.joint_order_hash}, expected {self.hash} "
                         f"(joint order of {self.config.motors})")
            return
        self._cmd_state_seq = max(self._cmd_state_seq, int(msg.state_seq))
        mode = "active" if msg.mode == bglcm.joint_command_t.MODE_ACTIVE else "damp"
        try:
            cmd = JointCommand(np.asarray(msg.q_des), np.asarray(msg.qd_des), np.asarray(msg.kp),
                               np.asarray(msg.kd), np.asarray(msg.tau_ff), mode=mode, utime=msg.utime)
            self.bridge.set_command(cmd, self.clock.now())
        except ValueError as exc:  # validate() already checks this; kept so nothing raises into LCM
            self._reject("invalid", str(exc))
            return
        self.summary.commands_accepted += 1

    def _on_imu(self, channel: str, data: bytes) -> None:
        """Lockstep: BG_IMU seq n says the harness is at period n (its physics stepped)."""
        try:
            msg = decode(bglcm.imu_t, data)
        except ValidationError as exc:
            self._log("imu_invalid", f"ignored BG_IMU: {exc}", self.clock.now())
            return
        self._imu_seq = max(self._imu_seq, int(msg.seq))

    def _refuse(self, what: str, why: str) -> None:
        self.summary.refused_requests += 1
        self.summary.last_refusal = f"{what}: {why}"
        self._log(f"refuse:{what}", f"refused {what}: {why}", self.clock.now())

    def _on_operator(self, channel: str, data: bytes) -> None:
        op = bglcm.operator_t
        try:
            msg = decode(op, data)
        except ValidationError as exc:
            self._log("operator_invalid", f"ignored BG_OPERATOR: {exc}", self.clock.now())
            return
        req, previous = msg.motor_request, self._last_motor_request
        self._last_motor_request = req
        names = {op.MOTOR_REQUEST_ENABLE: "ENABLE", op.MOTOR_REQUEST_DISABLE: "DISABLE",
                 op.MOTOR_REQUEST_CALIBRATE: "CALIBRATE"}
        if req not in names:
            return
        name = names[req]
        if req == op.MOTOR_REQUEST_CALIBRATE and previous == req:
            return  # one set-zero per request edge
        self.summary.operator_requests[name] = self.summary.operator_requests.get(name, 0) + 1
        now = self.clock.now()
        if self._stopping and req != op.MOTOR_REQUEST_DISABLE:
            self._refuse(name, "the bridge is stopping")
            return
        try:
            if req == op.MOTOR_REQUEST_ENABLE:
                if not self.bridge.motor_mode:
                    self._enter_motor_mode(now)
                    log.info("operator ENABLE: entering motor mode")
            elif req == op.MOTOR_REQUEST_DISABLE:
                self._enable_pending = False
                if self.bridge.motor_mode:
                    log.info("operator DISABLE: all-zero command, then exit motor mode")
                self.bridge.exit_motor_mode()
            else:
                self.bridge.calibrate_zero(now_s=now)
                log.warning("operator CALIBRATE: set-zero sent to every motor (current pose becomes motor zero)")
        except (BridgeError, ValueError) as exc:
            self._refuse(name, str(exc))

    def _enter_motor_mode(self, now: float) -> None:
        """Enter motor mode on a request: every motor must be replying now, without an error code.

        The request is also the operator's acknowledgement of latched faults: when every
        motor replies again (e.g. the bridge was started before the motor power), the
        faults are cleared first. A motor silent for more than _REPLYING_MISSES_MAX cycles
        or reporting an error code refuses the request (BridgeError, names them).
        """
        bridge = self.bridge
        if bridge.motor_mode:
            return
        statuses = bridge.motor_status()
        silent = [s.name for s in statuses if s.reply is None or s.consecutive_misses > _REPLYING_MISSES_MAX]
        errors = [f"{s.name} ({s.reply.error_name})" for s in statuses if s.reply is not None and s.reply.error_code]
        if silent or errors:
            raise BridgeError(f"refusing motor mode: not replying {_names(silent)}, error codes {_names(errors)}")
        faulted = [f"{s.name} ({s.fault})" for s in statuses if s.fault]
        if faulted:
            log.warning("motor mode request acknowledges the latched faults of %s: every motor replies now",
                        _names(faulted))
            bridge.clear_faults()
            self._last_faults = ()
            self.summary.faults_acknowledged.update(self.summary.faults)
            self.summary.faults.clear()
        bridge.enter_motor_mode(now)

    def _wait_until(self, deadline: float, clock=None) -> None:
        """Service LCM until `clock` (default the bridge's) reaches `deadline` (never returns early:
        the exit sequence is on the grid).

        Messages already waiting are handled even when the deadline has passed (a loop that
        runs late must still hear its commands), at most _LATE_MESSAGES_MAX of them then.
        """
        fd = self.lc.fileno()
        now = (clock or self.clock).now
        late = 0
        while True:
            dt = deadline - now()
            readable, _, _ = select.select([fd], [], [], max(dt, 0.0))
            if readable:
                self.lc.handle()
                if dt <= 0:
                    late += 1
                    if late >= _LATE_MESSAGES_MAX:
                        return
            elif dt <= 0:
                return

    # ------------------------------------------------------------------ tick
    def tick(self) -> None:
        """One control cycle: frames out, replies in, BG_JOINT_STATE / BG_MOTOR_STATE out."""
        self._beat()
        bridge = self.bridge
        now = self.clock.now()
        if self._enable_pending and not bridge.motor_mode:
            try:
                self._enter_motor_mode(now)
                self._enable_pending = False
                log.info("--enable (simulation only): every motor replies, entering motor mode")
            except BridgeError as exc:
                self._log("enable", f"--enable: waiting to enter motor mode: {exc}", now, logging.INFO)
        bridge.send_cycle(now)
        if self.config.lockstep and self._publish_state:
            state = self._collect_lockstep(now)
        else:
            state = bridge.collect_replies(timeout_s=self._reply_timeout, now_s=now)
        self.summary.cycles += 1
        if bridge.motor_mode != self._was_motor_mode:
            if bridge.motor_mode:
                self.summary.entered_motor_mode += 1
            else:
                self.summary.exited_motor_mode += 1
                log.info("motor mode exited")
            self._was_motor_mode = bridge.motor_mode
        if state.valid.all() and self._publish_state:
            js = self._js
            js.utime = int(round(now * 1e6))
            js.seq = self._js_seq
            js.q = state.q.tolist()
            js.qd = state.qd.tolist()
            js.tau = state.tau.tolist()
            self.lc.publish(channels.JOINT_STATE, js.encode())
            self._js_seq += 1
            self.summary.joint_states_published += 1
        elif self._publish_state:
            self.summary.joint_states_withheld += 1
            if self.config.lockstep:
                log.error("lockstep cycle %d: joint state withheld (a motor is silent or faulted: %s); the "
                          "harness waits for it and reports the run lost", self._js_seq, _names(list(state.faults)))
        if state.faults != self._last_faults or now >= self._next_motor_state:
            statuses = bridge.motor_status()
            if state.faults != self._last_faults:
                new = [st for st in statuses if st.fault and st.name not in self.summary.faults]
                for st in new:
                    self.summary.faults[st.name] = st.fault
                if new:
                    reasons = sorted({st.fault for st in new})
                    log.log(logging.ERROR if bridge.motor_mode else logging.WARNING, "motor FAULT: %s: %s%s",
                            _names([f"{st.name} ({st.bus}, id {st.can_id})" for st in new]), "; ".join(reasons),
                            "; damping every motor" if self.motor_config.damp_on_fault and bridge.motor_mode
                            else " (not in motor mode; a motor mode request acknowledges it once every motor replies)")
                self._last_faults = state.faults
            self._publish_motor_state(statuses)
            self._next_motor_state = (now + self._motor_state_period if self._next_motor_state == -math.inf
                                      else max(self._next_motor_state + self._motor_state_period, now))

    def _publish_motor_state(self, statuses) -> None:
        ms = self._ms
        newest = max((s.last_reply_s for s in statuses if s.last_reply_s is not None), default=self.clock.now())
        ms.utime = int(newest * 1e6)
        ms.seq = self._ms_seq
        mm = self.bridge.motor_mode
        ms.position = [s.reply.p if s.reply else 0.0 for s in statuses]
        ms.velocity = [s.reply.v if s.reply else 0.0 for s in statuses]
        ms.torque = [s.reply.t if s.reply else 0.0 for s in statuses]
        ms.temperature = [s.reply.temperature_c if s.reply and s.reply.temperature_c is not None else -1.0
                          for s in statuses]
        ms.error = [int(s.reply.error_code or 0) if s.reply else 0 for s in statuses]
        ms.fault = [bool(s.fault) for s in statuses]
        ms.motor_mode = [mm] * len(statuses)
        self.lc.publish(channels.MOTOR_STATE, ms.encode())
        self._ms_seq += 1
        self.summary.motor_states_published += 1

    # ------------------------------------------------------------------ run
    def _should_stop(self, stop: threading.Event, t_end: float) -> bool:
        if not self._stopping and (stop.is_set() or self.clock.now() >= t_end):
            self._stopping = True
            self._stop_cycle0 = self.summary.cycles
            self._enable_pending = False
            if self.bridge.motor_mode:
                log.info("stopping: all-zero command, then exit motor mode")
            self.bridge.exit_motor_mode()
        if not self._stopping:
            return False
        if not self.bridge.motor_mode:
            return True
        if self.summary.cycles - self._stop_cycle0 > _STOP_CYCLES_MAX:
            log.error("stopping: the exit sequence did not complete in %d cycles; stopping anyway", _STOP_CYCLES_MAX)
            return True
        return False

    def run(self, stop: threading.Event | None = None) -> BridgeSummary:
        """Run the loop until `stop` is set or `duration_s` is over, then the exit sequence; the summary."""
        stop = stop or threading.Event()
        t_wall = time.monotonic()
        t_end = self.clock.now() + self.config.duration_s if self.config.duration_s else math.inf
        log.info("can-bridge %s: %d motors on %d buses (%s) at %g Hz, LCM %s; command timeout %g ms "
                 "(core %g ms); bus loads: %s", self.motor_config.robot, len(self.motor_config.motors),
                 len(self.buses), self.summary.interface, self.motor_config.rate_hz, self.summary.lcm_url,
                 1e3 * self.summary.command_timeout_s, 1e3 * self.summary.command_timeout_core_s,
                 ", ".join(f"{b.bus} {b.load:.0%}" for b in self.bridge.bus_loads))
        log.info("effective config: %s", json.dumps(self.summary.config, sort_keys=True))
        if self.config.lockstep:
            self._run_lockstep(stop)
        else:
            self.loop.run_realtime(self.tick, lambda: self._should_stop(stop, t_end), self._wait_until)
        s = self.summary
        s.motor_mode_at_exit = self.bridge.motor_mode
        s.wall_time_s = time.monotonic() - t_wall
        s.loop = self._lockstep_stats if self.config.lockstep else dataclasses.asdict(self.loop.stats())
        s.bus_stats = [dataclasses.asdict(b) for b in self.bridge.bus_stats()]
        for st in self.bridge.motor_status():
            if st.fault:
                s.faults.setdefault(st.name, st.fault)
        return s

    def _run_lockstep(self, stop: threading.Event) -> None:
        """Lockstep (module docstring): start-up on the wall clock, then one cycle per daemon answer."""
        wall = MonotonicClock()
        self._wall, self._over = wall, lambda: stop.is_set()
        period = self.period
        t_end_wall = wall.now() + self.config.duration_s if self.config.duration_s else math.inf
        stats = self._lockstep_stats = {"mode": "lockstep", "startup_cycles": 0, "lockstep_cycles": 0,
                                        "exit_cycles": 0, "period_waits_over_timeout": 0}

        def over() -> bool:
            return stop.is_set() or wall.now() >= t_end_wall

        def wall_cycles(done, key: str) -> None:  # cycles at the control rate on the wall clock, sim time frozen
            deadline = wall.now()
            while not done():
                self.tick()
                stats[key] += 1
                deadline += period
                self._wait_until(deadline, wall)  # the wall clock: sim time is frozen here

        # start-up: poll until every motor replies, then motor mode (tick: --enable)
        wall_cycles(lambda: over() or (self.bridge.motor_mode and not self.bridge.sequence_pending()),
                    "startup_cycles")
        if not over():
            self._settle_replies(wall, over)
            log.info("lockstep: motor mode after %d start-up cycles; cycling on the daemon's answers",
                     stats["startup_cycles"])
            self.bridge.restart_cycle_count()  # the slower buses' phase: the same in every run
            self._next_motor_state = -math.inf  # BG_MOTOR_STATE's schedule too (from sim time 0)
            self._publish_state = True
            n = 0
            while not over():
                if not self._await_period(n, over, wall):
                    break
                self.clock.t = n * period
                self.tick()
                stats["lockstep_cycles"] += 1
                n += 1
        self._publish_state = False
        # the exit sequence (all-zero command, exit frame), on the wall clock at the last sim time
        wall_cycles(lambda: self._should_stop(stop, -math.inf), "exit_cycles")

    def _collect_lockstep(self, now: float):
        """Lockstep: every reply of this cycle (a stop request is heard within 50 ms); a cycle whose
        replies take longer than lockstep_timeout_s is logged and returns what came."""
        bridge, wall = self.bridge, self._wall
        t0 = wall.now()
        while True:
            state = bridge.collect_replies(timeout_s=0.05, now_s=now)
            if not bridge.awaiting_replies() or self._over():
                return state
            if wall.now() - t0 > self.config.lockstep_timeout_s:
                silent = [st.name for st in bridge.motor_status() if st.consecutive_misses or st.reply is None]
                log.error("lockstep cycle %d: no reply after %g s from %s", self._js_seq,
                          self.config.lockstep_timeout_s, _names(silent))
                return state

    def _settle_replies(self, wall: MonotonicClock, over, quiet_s: float = 0.1) -> None:
        """Before the first lockstep cycle: take in the start-up cycles' late replies until none came
        for `quiet_s`, so that no reply of a start-up frame is read as one of a lockstep cycle."""
        bridge = self.bridge
        t_stop = wall.now() + self.config.lockstep_timeout_s
        seen = bridge.replies_received()
        quiet_until = wall.now() + quiet_s
        while wall.now() < quiet_until and wall.now() < t_stop and not over():
            bridge.collect_replies(timeout_s=0.01)
            if not bridge.awaiting_replies():
                time.sleep(0.002)  # (collect_replies returns at once when no reply is awaited)
            if bridge.replies_received() != seen:
                seen = bridge.replies_received()
                quiet_until = wall.now() + quiet_s

    def _await_period(self, n: int, over, wall: MonotonicClock) -> bool:
        """Lockstep: service LCM until the harness's BG_IMU seq n and (n > 0) the daemon's command
        answering state n − 1 were handled (True), or `over()` (False); a wait past
        lockstep_timeout_s is logged and counted."""
        fd = self.lc.fileno()
        t0 = wall.now()
        warned = False
        while self._imu_seq < n or self._cmd_state_seq < n - 1:
            if over():
                return False
            if select.select([fd], [], [], 0.01)[0]:
                self.lc.handle()
            elif not warned and wall.now() - t0 > self.config.lockstep_timeout_s:
                warned = True
                self._lockstep_stats["period_waits_over_timeout"] += 1
                log.error("lockstep cycle %d: after %g s still waiting for %s", n, self.config.lockstep_timeout_s,
                          "the daemon's BG_JOINT_COMMAND answering state %d (is it running with --mode lockstep?)"
                          % (n - 1) if self._cmd_state_seq < n - 1 else
                          "the harness's BG_IMU seq %d (is it running with --via-can --mode lockstep?)" % n)
        return True

    def _close_buses(self) -> None:
        if self._own_buses:
            for bus in self.buses.values():
                try:
                    bus.shutdown()
                except Exception:  # shutting down: nothing more to do about it
                    pass

    def close(self) -> None:
        """Unsubscribe from LCM and shut down the buses opened here."""
        for sub in self._subs:
            try:
                self.lc.unsubscribe(sub)
            except Exception:
                pass
        self._subs = []
        self._close_buses()


def run(config: CanBridgeProcessConfig, *, stop: threading.Event | None = None, lc=None,
        buses: Mapping[str, can.BusABC] | None = None, clock=None) -> BridgeSummary:
    """Run one bridge process described by `config` until `stop` is set (or its duration ends).

    Raises BusBudgetError (a ValueError, nothing opened) for a layout that cannot meet its
    rate, ConfigError for a bad motor map, LcmUnavailable when LCM cannot be created.
    """
    proc = BridgeProcess(config, lc=lc, buses=buses, clock=clock)
    try:
        return proc.run(stop)
    finally:
        proc.close()


def write_summary(summary: BridgeSummary, file: str | Path) -> None:
    path = Path(file)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(dataclasses.asdict(summary), indent=2, sort_keys=True) + "\n")
