"""The CAN bridge core: joint commands → one MIT-mode frame per motor per cycle → joint state.

No LCM here: the `bgloco can-bridge` process wraps this class, turning
BG_JOINT_COMMAND into `JointCommand` (`set_command`), calling `cycle` at the
control rate, and publishing `JointState` (BG_JOINT_STATE) and `motor_status()`
(BG_MOTOR_STATE).

Cycle (see `send_cycle` / `collect_replies`):

* every motor gets exactly one frame per cycle on its bus (buses with a
  `rate_divider` N every N-th cycle), so every motor answers once a cycle;
* not in motor mode: an all-zero command (kp = kd = t = 0) is sent as a poll;
  the firmware ignores commands outside motor mode but answers, so state and
  faults are known before anything is enabled;
* in motor mode, with a fresh `active` JointCommand: the joint PD law and
  feed-forward mapped to the motors (maps.py): where the mapped gains are
  diagonal the motors run the PD themselves; for a differential with
  unmatched gains the host computes the torque from the last measured state
  and sends pure torque (kp = kd = 0);
* in motor mode otherwise — mode "damp", no fresh command for
  `command_timeout_s` (20 ms), any motor fault (with `damp_on_fault`), or a
  pair whose state is unknown — damping frames: kp = 0, kd = damping_kd, t = 0.

Safe sequences, each only on an explicit call, each executed on the next
`send_cycle` call(s), one frame per motor per cycle (a sequence step goes to
every bus on the cycle it runs, whatever the bus's rate divider: a one-off
extra frame, not a periodic load):

* `enter_motor_mode()` — refused unless every motor has replied and none is
  faulted; it drops any command held from before, so the first active frame
  comes from a command received after the request;
* `exit_motor_mode()` — one cycle of all-zero commands, then the exit frame;
* `calibrate_zero()` — only outside motor mode: the set-zero frame, then
  nothing is sent for `zero_settle_s` (the firmware writes flash) and motor
  mode is refused until then.

A motor that misses `reply_fault_cycles` consecutive replies, or replies with
an error code, is faulted; faults latch until `clear_faults()`.

Time: every method takes `now_s` (s, monotonic; default time.monotonic()), so
lockstep tests and harnesses run without wall-clock sleeps.
Threads: `set_command` only swaps one reference and may be called from the
LCM thread; everything else belongs to the control loop's thread.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Literal, Mapping, Sequence

import can
import numpy as np

from .budget import BusLoad, check_bus_budget
from .codec import (
    Clamped,
    FrameError,
    MotorReply,
    RangeTable,
    SpecialFrame,
    decode_reply,
    encode_commands,
    reply_motor_id,
    special_frame,
)
from .config import MotorMapConfig
from .maps import JointActuatorMap

__all__ = ["JointCommand", "JointState", "MotorStatus", "BusStats", "BridgeError", "CanBridge", "open_buses"]

Mode = Literal["damp", "active"]
_TIME_EPS = 1e-9  # s, tolerance on the command timeout comparison


class BridgeError(RuntimeError):
    """A request the bridge refuses in its current state (the message says why)."""


@dataclass(frozen=True)
class JointCommand:
    """Joint-space command, arrays (n,) in the motor config's joint order.

    q_des rad, qd_des rad/s, kp N·m/rad, kd N·m·s/rad, tau_ff N·m (joint side).
    mode "active": tau = kp·(q_des − q) + kd·(qd_des − qd) + tau_ff;
    mode "damp": the bridge sends damping frames whatever the arrays say.
    utime: sender's timestamp (µs), carried for logging; freshness is judged by arrival.
    Raises ValueError for mismatched shapes, non-finite values or an unknown mode.
    """

    q_des: np.ndarray
    qd_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray
    mode: Mode = "active"
    utime: int = 0

    def __post_init__(self) -> None:
        n = None
        for name in ("q_des", "qd_des", "kp", "kd", "tau_ff"):
            a = np.array(getattr(self, name), dtype=float)
            if a.ndim != 1:
                raise ValueError(f"JointCommand.{name} must be 1-D, got shape {a.shape}")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"JointCommand.{name} has {a.shape[0]} values; q_des has {n}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"JointCommand.{name} has non-finite values")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.mode not in ("damp", "active"):
            raise ValueError(f"JointCommand.mode {self.mode!r} is not 'damp' or 'active'")


@dataclass(frozen=True)
class JointState:
    """Joint state from the latest replies, arrays (n,) in the config's joint order.

    q rad, qd rad/s, tau N·m (joint side, from the motors' torque estimates via Jᵀ).
    valid (n,) bool: every motor of the joint's transmission has replied and is not faulted.
    t_s: time of the collect (s, bridge clock); motor_mode: the bridge has entered motor mode;
    faults: names of faulted motors.
    """

    t_s: float
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    valid: np.ndarray
    motor_mode: bool
    faults: tuple[str, ...]


@dataclass(frozen=True)
class MotorStatus:
    """Per-motor raw view (for BG_MOTOR_STATE). Reply values at the motor output shaft."""

    name: str
    bus: str
    can_id: int
    reply: MotorReply | None  # latest decoded reply (None before the first)
    last_reply_s: float | None  # bridge clock (s)
    consecutive_misses: int  # commanded cycles without a reply, in a row
    fault: str  # "" when healthy, else why
    frames_sent: int
    replies: int
    clamped_frames: int  # frames in which at least one field was clamped
    last_clamped: Clamped  # fields clamped in the latest frame
    last_frame: str  # kind of the latest frame: poll, command, host_torque, damping, zero_command, enter, exit, set_zero


@dataclass(frozen=True)
class BusStats:
    """Per-bus counters."""

    bus: str
    frames_sent: int
    send_errors: int  # python-can refused a frame (queue full, bus off)
    frame_errors: int  # malformed replies (FrameError) received
    foreign_frames: int  # frames not addressed to the host id (ignored)
    last_error: str


def open_buses(
    config: MotorMapConfig, *, interface: str | None = None, channel_prefix: str = "", **kwargs
) -> dict[str, can.BusABC]:
    """python-can buses for `config`, keyed by bus name.

    interface: override every bus's interface (e.g. "virtual" in tests;
    "udp_multicast" across processes, which needs the msgpack package); channel_prefix is prepended to each
    channel (keeps test runs apart). Extra kwargs go to can.Bus.
    """
    buses = {}
    try:
        for b in config.buses:
            iface = interface or b.interface
            extra = dict(kwargs)
            if iface not in ("virtual", "udp_multicast"):
                extra.setdefault("bitrate", b.bitrate)
            buses[b.name] = can.Bus(interface=iface, channel=channel_prefix + b.python_can_channel, **extra)
    except Exception:
        for bus in buses.values():
            bus.shutdown()
        raise
    return buses


class CanBridge:
    """Joint commands ⇄ MIT-mode frames over python-can buses (see module docstring)."""

    def __init__(
        self,
        config: MotorMapConfig,
        buses: Mapping[str, can.BusABC],
        *,
        joint_map: JointActuatorMap | None = None,
        clock=time.monotonic,
    ):
        """config: the motor map config; refused (BusBudgetError) when a bus cannot meet its rate.
        buses: a python-can bus per config bus name (not owned: the caller shuts them down).
        """
        self.config = config
        self.bus_loads: tuple[BusLoad, ...] = check_bus_budget(config)
        missing = [b.name for b in config.buses if b.name not in buses]
        if missing:
            raise ValueError(f"no python-can bus given for config bus(es) {missing}")
        self.map = joint_map or JointActuatorMap.from_config(config)
        if self.map.joint_names != config.joints:
            raise ValueError("joint map and config disagree on the joint order")
        self._clock = clock
        models = config.model_table()
        n = len(config.motors)
        self.n = n
        self._bus_names = tuple(b.name for b in config.buses)
        self._buses = [buses[name] for name in self._bus_names]
        self._bus_cfg = list(config.buses)
        self._motor_bus = [self._bus_names.index(m.bus) for m in config.motors]
        self._on_bus = [[i for i in range(n) if self._motor_bus[i] == b] for b in range(len(self._buses))]
        self._id_map = [{config.motors[i].can_id: i for i in ms} for ms in self._on_bus]
        self._ranges = [models[m.model] for m in config.motors]
        self._messages = [
            can.Message(arbitration_id=m.can_id, data=bytes(8), is_extended_id=False) for m in config.motors
        ]
        self._table = RangeTable(self._ranges)
        self._special = {k: special_frame(k) for k in SpecialFrame}
        # measured state (motor space)
        self._p = np.zeros(n)
        self._v = np.zeros(n)
        self._t = np.zeros(n)
        self._has_reply = np.zeros(n, dtype=bool)
        self._reply: list[MotorReply | None] = [None] * n
        self._last_reply_s: list[float | None] = [None] * n
        self._awaiting = np.zeros(n, dtype=bool)
        self._misses = np.zeros(n, dtype=int)
        self._fault = [""] * n
        self._frames_sent = np.zeros(n, dtype=int)
        self._replies = np.zeros(n, dtype=int)
        self._clamped_frames = np.zeros(n, dtype=int)
        self._last_clamped = [Clamped.NONE] * n
        self._last_frame = [""] * n
        nb = len(self._buses)
        self._bus_sent = [0] * nb
        self._bus_send_errors = [0] * nb
        self._bus_frame_errors = [0] * nb
        self._bus_foreign = [0] * nb
        self._bus_last_error = [""] * nb
        # mode machine
        self._motor_mode = False
        self._pending: deque[tuple[str, frozenset[int]]] = deque()
        self._settle_until = -np.inf
        self._command: tuple[JointCommand, float] | None = None
        self._cycle = 0

    # --- requests -----------------------------------------------------------

    @property
    def motor_mode(self) -> bool:
        """True once the enter frames have been sent, until the exit frames are."""
        return self._motor_mode

    def set_command(self, cmd: JointCommand, now_s: float | None = None) -> None:
        """Hold `cmd` as the latest joint command (arrival time = now_s); ValueError if its size is wrong."""
        if cmd.q_des.shape[0] != self.map.n:
            raise ValueError(f"JointCommand has {cmd.q_des.shape[0]} joints; the motor map has {self.map.n}")
        self._command = (cmd, self._now(now_s))

    def enter_motor_mode(self, now_s: float | None = None) -> None:
        """Request motor mode (sent on the next cycle). BridgeError unless all motors reply and none is faulted."""
        now = self._now(now_s)
        if self._motor_mode and not self._pending:
            return
        if self._pending:
            raise BridgeError(f"sequence {[a for a, _ in self._pending]} still in progress")
        if now < self._settle_until:
            raise BridgeError(
                f"set-zero was sent {1e3 * (now - self._settle_until + self.config.zero_settle_s):.0f} ms ago; "
                f"wait zero_settle_s = {self.config.zero_settle_s} s before entering motor mode"
            )
        silent = [self.config.motors[i].name for i in range(self.n) if not self._has_reply[i]]
        faulted = [f"{self.config.motors[i].name} ({self._fault[i]})" for i in range(self.n) if self._fault[i]]
        if silent or faulted:
            raise BridgeError(
                f"refusing motor mode: motors without a reply {silent}, faulted {faulted}; "
                "run cycles until every motor replies, clear faults"
            )
        self._command = None
        self._pending.append(("enter", frozenset(range(self.n))))

    def exit_motor_mode(self) -> None:
        """Request leaving motor mode: one cycle of all-zero commands, then the exit frames."""
        if self._pending and self._pending[0][0] == "enter":
            self._pending.clear()  # never sent: nothing to undo
        if not self._motor_mode:
            return
        if any(a in ("exit_zero", "exit") for a, _ in self._pending):
            return
        everyone = frozenset(range(self.n))
        self._pending.extend([("exit_zero", everyone), ("exit", everyone)])

    def calibrate_zero(self, motors: Sequence[str] | None = None, now_s: float | None = None) -> None:
        """Request set-zero (current position becomes 0) for `motors` (names; None: all).

        Only outside motor mode; afterwards nothing is sent for zero_settle_s.
        Put the robot in its calibration pose first: the map's offsets say
        which joint angles read as motor zero.
        """
        if self._motor_mode or self._pending:
            raise BridgeError("calibrate_zero only outside motor mode with no sequence in progress")
        names = [m.name for m in self.config.motors]
        if motors is None:
            sel = frozenset(range(self.n))
        else:
            unknown = [m for m in motors if m not in names]
            if unknown:
                raise ValueError(f"unknown motor(s) {unknown}")
            sel = frozenset(names.index(m) for m in motors)
        self._pending.append(("zero", sel))

    def sequence_pending(self) -> bool:
        """True while a requested sequence (enter, exit, set-zero) has frames still to send."""
        return bool(self._pending)

    def awaiting_replies(self) -> bool:
        """True while a motor sent a frame since its last reply."""
        return bool(self._awaiting.any())

    def replies_received(self) -> int:
        """Replies received so far, every motor."""
        return int(self._replies.sum())

    def restart_cycle_count(self) -> None:
        """Count cycles from here: a bus with rate divider N is sent on cycles 1, N + 1, 2N + 1, ...
        from the next cycle on (lockstep: the same phase in every run, whatever the start-up took)."""
        self._cycle = 0

    def clear_faults(self) -> None:
        """Forget latched motor faults and miss counts (an explicit operator action)."""
        self._fault = [""] * self.n
        self._misses[:] = 0

    # --- cycle ----------------------------------------------------------------

    def cycle(self, now_s: float | None = None, reply_timeout_s: float | None = None) -> JointState:
        """send_cycle, then collect_replies for up to reply_timeout_s (default: half a period)."""
        now = self._now(now_s)
        self.send_cycle(now)
        if reply_timeout_s is None:
            reply_timeout_s = 0.5 / self.config.rate_hz
        return self.collect_replies(timeout_s=reply_timeout_s, now_s=now)

    def send_cycle(self, now_s: float | None = None) -> int:
        """Send this cycle's frame to every motor due this cycle; returns frames sent."""
        now = self._now(now_s)
        self._cycle += 1
        action, selection = self._pending.popleft() if self._pending else (None, frozenset())
        if action is None and now < self._settle_until:
            return 0  # motors are writing their zero to flash
        if action in (None, "zero", "exit_zero"):
            if action == "exit_zero":  # the all-zero command before leaving motor mode
                x, kinds = np.zeros((5, self.n)), ["zero_command"] * self.n
            else:
                x, kinds = self._normal_arrays(now)
            encoded, clamped_bits = encode_commands(x, self._table)
        sent = 0
        for b, bus in enumerate(self._buses):
            if action is None and (self._cycle - 1) % self._bus_cfg[b].rate_divider:
                continue
            for i in self._on_bus[b]:
                if action == "enter":
                    data, kind, clamped = self._special[SpecialFrame.ENTER_MOTOR_MODE], "enter", Clamped.NONE
                elif action == "exit":
                    data, kind, clamped = self._special[SpecialFrame.EXIT_MOTOR_MODE], "exit", Clamped.NONE
                elif action == "zero" and i in selection:
                    data, kind, clamped = self._special[SpecialFrame.SET_ZERO], "set_zero", Clamped.NONE
                else:
                    data, kind = encoded[i].tobytes(), kinds[i]
                    bits = int(clamped_bits[i])
                    clamped = Clamped(bits) if bits else Clamped.NONE
                sent += self._send(b, i, data, kind, clamped)
        if action == "enter":
            self._motor_mode = True
        elif action == "exit":
            self._motor_mode = False
            self._command = None
        elif action == "zero":
            self._settle_until = now + self.config.zero_settle_s
        return sent

    def collect_replies(self, timeout_s: float = 0.0, now_s: float | None = None) -> JointState:
        """Read replies until every commanded motor has answered or timeout_s (wall clock) passes.

        Malformed frames are counted per bus (BusStats.frame_errors), never raised.
        """
        now = self._now(now_s)
        deadline = time.monotonic() + timeout_s
        while True:
            for b, bus in enumerate(self._buses):
                msg = bus.recv(timeout=0.0)
                while msg is not None:
                    self._on_message(b, msg, now)
                    msg = bus.recv(timeout=0.0)
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._awaiting.any():
                break
            waiting_bus = self._motor_bus[int(np.flatnonzero(self._awaiting)[0])]
            msg = self._buses[waiting_bus].recv(timeout=min(remaining, 2e-4))
            if msg is not None:
                self._on_message(waiting_bus, msg, now)
        return self.joint_state(now)

    # --- views ------------------------------------------------------------------

    def joint_state(self, now_s: float | None = None) -> JointState:
        """Joint state from the latest replies (see JointState)."""
        ok = self._has_reply & np.array([not f for f in self._fault])
        bad_blocks = np.bincount(self.map.motor_block[~ok], minlength=len(self.map.blocks))
        valid = bad_blocks[self.map.joint_block] == 0
        return JointState(
            t_s=self._now(now_s),
            q=self.map.joint_positions(self._p),
            qd=self.map.joint_velocities(self._v),
            tau=self.map.joint_torques(self._t),
            valid=valid,
            motor_mode=self._motor_mode,
            faults=tuple(self.config.motors[i].name for i in range(self.n) if self._fault[i]),
        )

    def motor_status(self) -> tuple[MotorStatus, ...]:
        """One MotorStatus per motor, config motor order."""
        return tuple(
            MotorStatus(
                name=m.name,
                bus=m.bus,
                can_id=m.can_id,
                reply=self._reply[i],
                last_reply_s=self._last_reply_s[i],
                consecutive_misses=int(self._misses[i]),
                fault=self._fault[i],
                frames_sent=int(self._frames_sent[i]),
                replies=int(self._replies[i]),
                clamped_frames=int(self._clamped_frames[i]),
                last_clamped=self._last_clamped[i],
                last_frame=self._last_frame[i],
            )
            for i, m in enumerate(self.config.motors)
        )

    def bus_stats(self) -> tuple[BusStats, ...]:
        return tuple(
            BusStats(
                bus=name,
                frames_sent=self._bus_sent[b],
                send_errors=self._bus_send_errors[b],
                frame_errors=self._bus_frame_errors[b],
                foreign_frames=self._bus_foreign[b],
                last_error=self._bus_last_error[b],
            )
            for b, name in enumerate(self._bus_names)
        )

    # --- internals ----------------------------------------------------------------

    def _now(self, now_s: float | None) -> float:
        return self._clock() if now_s is None else float(now_s)

    def _normal_arrays(self, now: float) -> tuple[np.ndarray, list[str]]:
        """The periodic frame of every motor: rows (p_des, v_des, kp, kd, t_ff) × motors, and its kind.

        Kinds: poll (outside motor mode: all zero), damping, command (motor PD),
        host_torque (kp = kd = 0, torque from the host's PD law).
        """
        x = np.zeros((5, self.n))
        if not self._motor_mode:
            return x, ["poll"] * self.n
        x[3] = self.config.damping_kd  # damping: p = v = kp = t = 0, kd = damping_kd
        damping = ["damping"] * self.n
        if self._command is None:
            return x, damping
        cmd, t_arrived = self._command
        if cmd.mode != "active" or now - t_arrived >= self.config.command_timeout_s - _TIME_EPS:
            return x, damping
        if self.config.damp_on_fault and any(self._fault):
            return x, damping
        m = self.map
        kp, kd, local = m.motor_gains(cmd.kp, cmd.kd)
        x = np.stack([m.motor_positions(cmd.q_des), m.motor_velocities(cmd.qd_des), kp, kd,
                      m.motor_torques(cmd.tau_ff)])
        kinds = ["command"] * self.n
        if local.all():
            return x, kinds
        # Differentials with unmatched gains: the exact joint PD law on the
        # host, from the last measured joint state, sent as pure torque
        # (kp = kd = 0). J is block diagonal, so the dense J⁻ᵀ product is the
        # per-block one.
        q = m.joint_positions(self._p)
        qd = m.joint_velocities(self._v)
        tau_q = cmd.kp * (cmd.q_des - q) + cmd.kd * (cmd.qd_des - qd) + cmd.tau_ff
        host = ~local
        x[4] = np.where(host, m.motor_torques(tau_q), x[4])  # motor_gains already gave kp = kd = 0 there
        # a pair whose measured state is unknown cannot be closed on the host: damp it
        ok = self._has_reply & np.array([not f for f in self._fault])
        unknown = np.bincount(m.motor_block[~ok], minlength=len(m.blocks))[m.motor_block] > 0
        for i in np.flatnonzero(host):
            if unknown[i]:
                x[:, i] = (0.0, 0.0, 0.0, self.config.damping_kd, 0.0)
                kinds[i] = "damping"
            else:
                kinds[i] = "host_torque"
        return x, kinds

    def _send(self, b: int, i: int, data: bytes, kind: str, clamped: Clamped) -> int:
        if self._awaiting[i]:
            self._misses[i] += 1
            if self._misses[i] >= self.config.reply_fault_cycles and not self._fault[i]:
                self._fault[i] = f"no reply for {self._misses[i]} cycles"
        msg = self._messages[i]
        msg.data = bytearray(data)
        msg.dlc = len(data)
        self._last_frame[i] = kind
        self._last_clamped[i] = clamped
        if clamped:
            self._clamped_frames[i] += 1
        try:
            self._buses[b].send(msg, timeout=0.0)
        except can.CanError as exc:
            self._bus_send_errors[b] += 1
            self._bus_last_error[b] = f"send to motor {self.config.motors[i].name}: {exc}"
            self._awaiting[i] = True
            return 0
        self._awaiting[i] = True
        self._frames_sent[i] += 1
        self._bus_sent[b] += 1
        return 1

    def _on_message(self, b: int, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or (
            msg.arbitration_id != self._bus_cfg[b].host_id
        ):
            self._bus_foreign[b] += 1
            return
        try:
            motor_id = reply_motor_id(msg.data)
            i = self._id_map[b].get(motor_id)
            if i is None:
                raise FrameError(f"reply from motor id {motor_id}, which is not configured on bus {self._bus_names[b]!r}")
            reply = decode_reply(msg.data, self._ranges[i], expected_motor_id=motor_id)
        except FrameError as exc:
            self._bus_frame_errors[b] += 1
            self._bus_last_error[b] = str(exc)
            return
        self._p[i], self._v[i], self._t[i] = reply.p, reply.v, reply.t
        self._has_reply[i] = True
        self._reply[i] = reply
        self._last_reply_s[i] = now
        self._awaiting[i] = False
        self._misses[i] = 0
        self._replies[i] += 1
        if reply.error_code and not self._fault[i]:
            self._fault[i] = f"motor error {reply.error_code} ({reply.error_name})"
