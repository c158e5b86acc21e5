"""Emulated MIT-mode motor firmware (pure Python, no physics engine).

One `EmulatedMotor` behaves like the open / AK firmware as seen from the bus:

* it answers every frame addressed to its CAN id with a reply to the host id
  (also special frames, also in rest mode), unless made silent;
* FF×7 FC enters motor mode, FD leaves it (any state), FE sets the current
  position as zero;
* in motor mode a command frame replaces the held command, decoded from the
  real bytes (so the 16/12-bit quantisation is the firmware's);
* the torque is t = kp·(p_des − p) + kd·(v_des − v) + t_ff with the motor's
  OWN measured p, v (given by the caller every physics step), clamped to the
  model's torque range (or a lower `torque_limit_nm`); zero in rest mode;
* in motor mode, when no frame has arrived for `timeout_s` (≈25 ms) the held
  command is zeroed (kp = kd = t_ff = 0), as the firmware does;
* replies carry p, v and the applied torque, quantised.

Units: motor output shaft (after the actuator's reduction): rad, rad/s, N·m.
`set_measured` takes the raw mechanical shaft angle; the motor reports
p = raw − zero (zero set by the FE frame). Time is the caller's (s), so a
harness in lockstep gets bit-reproducible behaviour; nothing here is random.

Frames of a wrong length (not 8 bytes) addressed to the motor are dropped
without a reply and counted in `rx_dropped` (real firmware reads 8 bytes
whatever arrives; an emulator that guessed would hide host bugs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import can

from .codec import (
    ZERO_COMMAND,
    MotorCommand,
    MotorModelRanges,
    MotorReply,
    SpecialFrame,
    decode_command,
    encode_reply,
    special_kind,
)

__all__ = ["EmulatedMotorParams", "EmulatedMotor", "EmulatedMotorNode"]


@dataclass(frozen=True)
class EmulatedMotorParams:
    """Parameters of one emulated motor (explicit device parameters)."""

    can_id: int  # id the motor listens on (1..255)
    ranges: MotorModelRanges  # encoding ranges of its model
    host_id: int = 0  # id it replies to
    timeout_s: float = 0.025  # motor mode: command zeroed after this long without a frame
    torque_limit_nm: float | None = None  # |t| limit (N·m); None: the model's torque range
    reply_dlc: int = 8  # 6, 7 or 8
    temperature_c: float = 35.0  # reported by AK-family replies (°C)
    bus_voltage_v: float = 24.0  # reported by open-family replies (V)


class EmulatedMotor:
    """The firmware of one motor; feed it frames and measured states, read its torque."""

    def __init__(self, params: EmulatedMotorParams):
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Power-on state: rest mode, zero command, zero offset, nothing measured."""
        self.motor_mode = False
        self.command: MotorCommand = ZERO_COMMAND  # held (decoded, quantised) command
        self.zero_offset = 0.0  # raw angle (rad) that reads as 0
        self.p_raw = 0.0  # rad, raw shaft angle from the caller
        self.v = 0.0  # rad/s
        self.torque_nm = 0.0  # last applied torque (N·m)
        self.last_frame_s: float | None = None
        self.responsive = True  # False: receives but never replies (a dead transceiver)
        self.error_code = 0  # AK error code reported in byte 7
        self.rx_frames = 0
        self.rx_dropped = 0
        self.timeouts = 0

    @property
    def p(self) -> float:
        """Reported position (rad): raw shaft angle minus the zero offset."""
        return self.p_raw - self.zero_offset

    # --- bus side -------------------------------------------------------------

    def handle_frame(self, arbitration_id: int, data: bytes, now_s: float) -> bytes | None:
        """Process one received frame; the reply's data bytes (to host_id) or None.

        None for frames to another id, frames of a wrong length, or a silent motor.
        """
        if arbitration_id != self.params.can_id:
            return None
        data = bytes(data)
        if len(data) != 8:
            self.rx_dropped += 1
            return None
        self.rx_frames += 1
        self._check_timeout(now_s)
        self.last_frame_s = now_s
        kind = special_kind(data)
        if kind is SpecialFrame.ENTER_MOTOR_MODE:
            self.motor_mode = True
            self.command = ZERO_COMMAND
        elif kind is SpecialFrame.EXIT_MOTOR_MODE:
            self.motor_mode = False
            self.command = ZERO_COMMAND
        elif kind is SpecialFrame.SET_ZERO:
            self.zero_offset = self.p_raw
        elif self.motor_mode:
            self.command = decode_command(data, self.params.ranges)
        # (a command in rest mode is ignored, but answered)
        return self.reply() if self.responsive else None

    def reply(self) -> bytes:
        """The reply bytes for the current state."""
        data, _ = encode_reply(
            MotorReply(
                motor_id=self.params.can_id,
                p=self.p,
                v=self.v,
                t=self.torque_nm,
                temperature_c=self.params.temperature_c,
                bus_voltage_v=self.params.bus_voltage_v,
                error_code=self.error_code,
            ),
            self.params.ranges,
            dlc=self.params.reply_dlc,
        )
        return data

    # --- physics side -----------------------------------------------------------

    def set_measured(self, p_raw: float, v: float) -> None:
        """Encoder reading for this physics step: raw output-shaft angle (rad), speed (rad/s)."""
        self.p_raw = float(p_raw)
        self.v = float(v)

    def torque(self, now_s: float) -> float:
        """Output-shaft torque (N·m) the motor applies now, from its held command and measured state."""
        self._check_timeout(now_s)
        if not self.motor_mode:
            self.torque_nm = 0.0
            return 0.0
        c = self.command
        t = c.kp * (c.p_des - self.p) + c.kd * (c.v_des - self.v) + c.t_ff
        r = self.params.ranges
        lo, hi = r.t_min, r.t_max
        if self.params.torque_limit_nm is not None:
            lim = abs(self.params.torque_limit_nm)
            lo, hi = max(lo, -lim), min(hi, lim)
        self.torque_nm = min(max(t, lo), hi)
        return self.torque_nm

    def step(self, p_raw: float, v: float, now_s: float) -> float:
        """set_measured then torque: one physics step."""
        self.set_measured(p_raw, v)
        return self.torque(now_s)

    def _check_timeout(self, now_s: float) -> None:
        if (
            self.motor_mode
            and self.last_frame_s is not None
            and now_s - self.last_frame_s > self.params.timeout_s
            and self.command != ZERO_COMMAND
        ):
            self.command = ZERO_COMMAND
            self.timeouts += 1


class EmulatedMotorNode:
    """The emulated motors on one python-can bus: reads frames, answers them.

    `poll(now_s)` drains the bus's receive queue (non-blocking), hands each
    frame to the motor with its id and sends the replies. With python-can's
    `virtual` interface the bridge and the motors can share one process.
    """

    def __init__(self, bus: can.BusABC, motors: Iterable[EmulatedMotor]):
        self.bus = bus
        self.motors = {m.params.can_id: m for m in motors}
        # one reply message per motor, reused (python-can's send packs or copies it at once)
        self._reply_msgs = {
            i: can.Message(arbitration_id=m.params.host_id, data=bytes(8), is_extended_id=False)
            for i, m in self.motors.items()
        }

    def poll(self, now_s: float, *, timeout_s: float = 0.0, max_frames: int | None = None) -> int:
        """Handle every frame waiting (the first may be waited for up to timeout_s); returns frames handled.

        max_frames bounds the frames read in this call (None: drain the queue). A caller
        serving several buses, or stepping physics between polls, passes a bound: a queue
        that refills as fast as it is read (a host starved of CPU) would otherwise keep
        one call here for ever and starve the other buses and the physics.
        """
        n = 0
        read = 1
        msg = self.bus.recv(timeout=timeout_s)
        while msg is not None:
            if not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id):
                motor = self.motors.get(msg.arbitration_id)
                if motor is not None:
                    n += 1
                    data = motor.handle_frame(msg.arbitration_id, bytes(msg.data), now_s)
                    if data is not None:
                        reply = self._reply_msgs[msg.arbitration_id]
                        reply.data = bytearray(data)
                        reply.dlc = len(data)
                        self.bus.send(reply)
            if max_frames is not None and read >= max_frames:
                break
            msg = self.bus.recv(timeout=0.0)
            read += 1
        return n
