"""MIT-mode motor CAN frames: command, reply and special frames.

Wire format: ../shared/reference/can-protocol.md (classic CAN, 11-bit ids).
All quantities here are in *actuator space at the motor output shaft*: the
angle, speed and torque after the actuator's internal reduction (for a 6:1
quasi-direct-drive actuator, the shaft that carries the load), in the motor's
own zeroed encoder frame. Units: rad, rad/s, N·m, N·m/rad, N·m·s/rad.

Quantisation (the firmware's, reproduced exactly):

    float → unsigned:  u = int((x − min) · (2^n − 1) / (max − min))   (truncation)
    unsigned → float:  x = u · (max − min) / (2^n − 1) + min

p has n = 16 bits, v, kp, kd and t have n = 12. The firmware does not clamp,
so every value is clamped to its range here before packing, and the caller is
told which fields were clamped (`Clamped` flags).

Every malformed frame handed to a decoder raises `FrameError` (a ValueError)
with a message naming the problem; decoders raise nothing else.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Literal, NamedTuple, Sequence

import numpy as np

__all__ = [
    "FrameError",
    "Clamped",
    "SpecialFrame",
    "MotorModelRanges",
    "PRESETS",
    "open_firmware_ranges",
    "preset",
    "MotorCommand",
    "ZERO_COMMAND",
    "MotorReply",
    "PackedCommand",
    "ERROR_CODES",
    "special_frame",
    "special_kind",
    "float_to_uint",
    "uint_to_float",
    "encode_command",
    "RangeTable",
    "encode_commands",
    "decode_command",
    "encode_reply",
    "reply_motor_id",
    "decode_reply",
    "COMMAND_DLC",
    "REPLY_DLCS",
]

COMMAND_DLC = 8
"""Command frames are always 8 bytes."""
REPLY_DLCS = (6, 7, 8)
"""Accepted reply lengths: older firmware 6; open firmware adds bus voltage (7); AK adds error (8)."""

P_BITS = 16
V_BITS = KP_BITS = KD_BITS = T_BITS = 12


class FrameError(ValueError):
    """A CAN frame is malformed for what the decoder expected.

    Raised by every decoder in this package for: wrong length, wrong motor id,
    a special frame where a command/reply was expected, data that is not bytes.
    The message names the problem. No decoder raises any other exception.
    """


class Clamped(enum.IntFlag):
    """Which fields of a frame were clamped to their range before packing."""

    NONE = 0
    P = 1
    V = 2
    KP = 4
    KD = 8
    T = 16


class SpecialFrame(enum.IntEnum):
    """Last byte of the special frames FF FF FF FF FF FF FF xx."""

    ENTER_MOTOR_MODE = 0xFC
    EXIT_MOTOR_MODE = 0xFD
    SET_ZERO = 0xFE


ERROR_CODES = {
    0: "none",
    1: "over-temperature",
    2: "over-current",
    3: "over-voltage",
    4: "under-voltage",
    5: "encoder",
    6: "phase unbalance",
}
"""AK-motor error codes in reply byte 7 (others are reported as 'unknown error N')."""


@dataclass(frozen=True)
class MotorModelRanges:
    """Encoding ranges of one motor model (configuration, not constants).

    All at the motor output shaft (after the actuator's internal reduction).
    `family` says how reply bytes 6-7 read: "ak" = temperature (°C) and error
    code; "open" = bus voltage (8 bits over 0-40 V), byte 7 unused.
    """

    name: str  # preset / model name, e.g. "AK80-9"
    p_min: float = -12.5  # rad
    p_max: float = 12.5  # rad
    v_min: float = -65.0  # rad/s
    v_max: float = 65.0  # rad/s
    kp_min: float = 0.0  # N·m/rad
    kp_max: float = 500.0  # N·m/rad
    kd_min: float = 0.0  # N·m·s/rad
    kd_max: float = 5.0  # N·m·s/rad
    t_min: float = -18.0  # N·m
    t_max: float = 18.0  # N·m
    family: Literal["open", "ak"] = "open"  # meaning of reply bytes 6 and 7

    def __post_init__(self) -> None:
        for field in ("p", "v", "kp", "kd", "t"):
            lo, hi = getattr(self, f"{field}_min"), getattr(self, f"{field}_max")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(
                    f"motor model {self.name!r}: {field} range [{lo}, {hi}] must be finite with min < max"
                )
        if self.family not in ("open", "ak"):
            raise ValueError(f"motor model {self.name!r}: family {self.family!r} is not 'open' or 'ak'")

    def lsb(self, field: str) -> float:
        """One quantisation step of `field` ("p", "v", "kp", "kd", "t") in its unit."""
        bits = P_BITS if field == "p" else V_BITS
        return (getattr(self, f"{field}_max") - getattr(self, f"{field}_min")) / ((1 << bits) - 1)


def open_firmware_ranges(
    i_max_a: float, kt_nm_per_a: float, gear_ratio: float, *, name: str = "open_firmware"
) -> MotorModelRanges:
    """Open (mini-cheetah) firmware ranges: ±12.5 rad, ±65 rad/s, kp 0-500, kd 0-5, T = ±I_max·KT·GR.

    i_max_a: phase current limit (A); kt_nm_per_a: motor torque constant at the
    rotor (N·m/A); gear_ratio: actuator reduction (output turns per rotor turn⁻¹).
    """
    t = i_max_a * kt_nm_per_a * gear_ratio
    return MotorModelRanges(name=name, t_min=-t, t_max=t, family="open")


# The protocol document's table. The open-firmware torque range depends on the
# actuator (I_max·KT·GR); the default below is a mini-cheetah-class 6:1
# actuator: I_max = 40 A, KT = 0.075 N·m/A, GR = 6 → ±18 N·m (an estimate).
PRESETS: dict[str, MotorModelRanges] = {
    "open_firmware_default": open_firmware_ranges(40.0, 0.075, 6.0, name="open_firmware_default"),
    "AK80-9": MotorModelRanges("AK80-9", v_min=-50.0, v_max=50.0, t_min=-18.0, t_max=18.0, family="ak"),
    "AK10-9": MotorModelRanges("AK10-9", v_min=-50.0, v_max=50.0, t_min=-65.0, t_max=65.0, family="ak"),
    "AK60-6": MotorModelRanges("AK60-6", v_min=-50.0, v_max=50.0, t_min=-15.0, t_max=15.0, family="ak"),
    "AK70-10": MotorModelRanges("AK70-10", v_min=-50.0, v_max=50.0, t_min=-25.0, t_max=25.0, family="ak"),
    "AK80-6": MotorModelRanges("AK80-6", v_min=-76.0, v_max=76.0, t_min=-12.0, t_max=12.0, family="ak"),
    "AK80-64": MotorModelRanges("AK80-64", v_min=-8.0, v_max=8.0, t_min=-144.0, t_max=144.0, family="ak"),
}


def preset(name: str) -> MotorModelRanges:
    """The named preset; ValueError listing the known names otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown motor model {name!r}; presets are {sorted(PRESETS)}") from None


@dataclass(frozen=True)
class MotorCommand:
    """One MIT-mode command, motor output shaft, zeroed motor frame.

    The motor applies t = kp·(p_des − p) + kd·(v_des − v) + t_ff.
    """

    p_des: float  # rad
    v_des: float  # rad/s
    kp: float  # N·m/rad
    kd: float  # N·m·s/rad
    t_ff: float  # N·m


ZERO_COMMAND = MotorCommand(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class MotorReply:
    """One decoded reply, motor output shaft, zeroed motor frame.

    p: rad, v: rad/s, t: N·m (the motor's torque estimate from its current).
    temperature_c / error_code: AK motors with 7/8-byte replies, else None.
    bus_voltage_v: open firmware with a 7/8-byte reply, else None.
    dlc: the reply's length (6, 7 or 8).
    """

    motor_id: int
    p: float
    v: float
    t: float
    temperature_c: float | None = None
    bus_voltage_v: float | None = None
    error_code: int | None = None
    dlc: int = 8

    @property
    def error_name(self) -> str:
        """Human name of `error_code` ("none" when absent or 0)."""
        if not self.error_code:
            return "none"
        return ERROR_CODES.get(self.error_code, f"unknown error {self.error_code}")


class PackedCommand(NamedTuple):
    data: bytes  # 8 bytes, ready for a CAN frame to the motor's id
    clamped: Clamped  # fields clamped before packing (Clamped.NONE if none)


# --- scalar quantisation ----------------------------------------------------


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Quantise x (already inside [x_min, x_max]) to an unsigned `bits`-bit integer.

    u = int((x − min)·(2^n − 1)/(max − min)), truncation as in the firmware;
    the result is kept inside [0, 2^n − 1] against floating-point round-off.
    """
    top = (1 << bits) - 1
    u = int((x - x_min) * top / (x_max - x_min))
    return 0 if u < 0 else top if u > top else u


def uint_to_float(u: int, x_min: float, x_max: float, bits: int) -> float:
    """x = u·(max − min)/(2^n − 1) + min."""
    return u * (x_max - x_min) / ((1 << bits) - 1) + x_min


def _clamp(x: float, lo: float, hi: float, name: str) -> tuple[float, bool]:
    if not math.isfinite(x):
        raise ValueError(f"{name} = {x!r} is not finite; refusing to pack it")
    if x < lo:
        return lo, True
    if x > hi:
        return hi, True
    return x, False


# --- special frames ---------------------------------------------------------

_SPECIAL_PREFIX = b"\xff" * 7


def special_frame(kind: SpecialFrame) -> bytes:
    """The 8 data bytes of a special frame (FF×7 then FC/FD/FE)."""
    return _SPECIAL_PREFIX + bytes([SpecialFrame(kind).value])


def special_kind(data: bytes | bytearray | memoryview) -> SpecialFrame | None:
    """Which special frame `data` is, or None for any other data."""
    if len(data) == 8 and bytes(data[:7]) == _SPECIAL_PREFIX and data[7] in (0xFC, 0xFD, 0xFE):
        return SpecialFrame(data[7])
    return None


def _as_bytes(data: object, what: str) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    raise FrameError(f"{what}: data must be bytes, got {type(data).__name__}")


# --- command frames ---------------------------------------------------------


def encode_command(cmd: MotorCommand, ranges: MotorModelRanges) -> PackedCommand:
    """Pack a command into 8 bytes; every field is clamped to `ranges` first.

    Raises ValueError (not FrameError: this is not a decode) when a field is
    not finite, because no clamp makes NaN safe.
    """
    r = ranges
    p, cp = _clamp(cmd.p_des, r.p_min, r.p_max, "p_des")
    v, cv = _clamp(cmd.v_des, r.v_min, r.v_max, "v_des")
    kp, ckp = _clamp(cmd.kp, r.kp_min, r.kp_max, "kp")
    kd, ckd = _clamp(cmd.kd, r.kd_min, r.kd_max, "kd")
    t, ct = _clamp(cmd.t_ff, r.t_min, r.t_max, "t_ff")
    bits = cp | cv << 1 | ckp << 2 | ckd << 3 | ct << 4  # Clamped's bit values
    flags = Clamped(bits) if bits else Clamped.NONE

    p_u = float_to_uint(p, r.p_min, r.p_max, P_BITS)
    v_u = float_to_uint(v, r.v_min, r.v_max, V_BITS)
    kp_u = float_to_uint(kp, r.kp_min, r.kp_max, KP_BITS)
    kd_u = float_to_uint(kd, r.kd_min, r.kd_max, KD_BITS)
    t_u = float_to_uint(t, r.t_min, r.t_max, T_BITS)
    data = bytes(
        (
            p_u >> 8,
            p_u & 0xFF,
            v_u >> 4,
            ((v_u & 0xF) << 4) | (kp_u >> 8),
            kp_u & 0xFF,
            kd_u >> 4,
            ((kd_u & 0xF) << 4) | (t_u >> 8),
            t_u & 0xFF,
        )
    )
    return PackedCommand(data, flags)


class RangeTable:
    """Per-motor ranges as arrays, for `encode_commands` (built once, at start)."""

    def __init__(self, ranges: Sequence[MotorModelRanges]):
        self.ranges = tuple(ranges)
        self.lo = np.array([[getattr(r, f + "_min") for r in ranges] for f in ("p", "v", "kp", "kd", "t")])
        self.hi = np.array([[getattr(r, f + "_max") for r in ranges] for f in ("p", "v", "kp", "kd", "t")])
        self.top = np.array([[(1 << P_BITS) - 1], [(1 << V_BITS) - 1], [(1 << KP_BITS) - 1],
                             [(1 << KD_BITS) - 1], [(1 << T_BITS) - 1]], dtype=float)
        self.span = self.hi - self.lo


def encode_commands(x: np.ndarray, table: RangeTable) -> tuple[np.ndarray, np.ndarray]:
    """Batch `encode_command`: x (5, n) rows p_des, v_des, kp, kd, t_ff per motor → bytes.

    Returns (data (n, 8) uint8, clamped (n,) int of `Clamped` bits). Same
    arithmetic as the scalar path (same float64 operations in the same order),
    so the bytes are identical; ValueError on a non-finite value.
    """
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):
        raise ValueError("command has non-finite values; refusing to pack it")
    xc = np.minimum(np.maximum(x, table.lo), table.hi)
    clamped = ((xc != x) * np.array([[1], [2], [4], [8], [16]])).sum(axis=0)
    u = ((xc - table.lo) * table.top / table.span).astype(np.int64)
    u = np.minimum(np.maximum(u, 0), table.top.astype(np.int64))
    p_u, v_u, kp_u, kd_u, t_u = u
    data = np.empty((x.shape[1], 8), dtype=np.uint8)
    data[:, 0] = p_u >> 8
    data[:, 1] = p_u & 0xFF
    data[:, 2] = v_u >> 4
    data[:, 3] = ((v_u & 0xF) << 4) | (kp_u >> 8)
    data[:, 4] = kp_u & 0xFF
    data[:, 5] = kd_u >> 4
    data[:, 6] = ((kd_u & 0xF) << 4) | (t_u >> 8)
    data[:, 7] = t_u & 0xFF
    return data, clamped


def decode_command(data: bytes | bytearray | memoryview, ranges: MotorModelRanges) -> MotorCommand:
    """Unpack an 8-byte command frame (what the motor firmware does).

    FrameError on a length other than 8 or on a special frame.
    """
    d = _as_bytes(data, "command frame")
    if len(d) != COMMAND_DLC:
        raise FrameError(f"command frame has {len(d)} bytes; expected {COMMAND_DLC}")
    kind = special_kind(d)
    if kind is not None:
        raise FrameError(f"special frame ({kind.name.lower()}) where a command was expected")
    r = ranges
    p_u = (d[0] << 8) | d[1]
    v_u = (d[2] << 4) | (d[3] >> 4)
    kp_u = ((d[3] & 0xF) << 8) | d[4]
    kd_u = (d[5] << 4) | (d[6] >> 4)
    t_u = ((d[6] & 0xF) << 8) | d[7]
    return MotorCommand(
        p_des=uint_to_float(p_u, r.p_min, r.p_max, P_BITS),
        v_des=uint_to_float(v_u, r.v_min, r.v_max, V_BITS),
        kp=uint_to_float(kp_u, r.kp_min, r.kp_max, KP_BITS),
        kd=uint_to_float(kd_u, r.kd_min, r.kd_max, KD_BITS),
        t_ff=uint_to_float(t_u, r.t_min, r.t_max, T_BITS),
    )


# --- reply frames -----------------------------------------------------------


def encode_reply(reply: MotorReply, ranges: MotorModelRanges, *, dlc: int = 8) -> tuple[bytes, Clamped]:
    """Pack a reply (what the motor firmware sends); p, v, t clamped to `ranges`.

    Byte 6: temperature in °C (family "ak", 0-255) or bus voltage over 0-40 V
    (family "open"); byte 7: error code (family "ak"), 0 for "open".
    """
    if dlc not in REPLY_DLCS:
        raise ValueError(f"reply length {dlc} is not one of {REPLY_DLCS}")
    if not 0 <= reply.motor_id <= 0xFF:
        raise ValueError(f"motor id {reply.motor_id} does not fit the reply's 8-bit id byte")
    r = ranges
    p, cp = _clamp(reply.p, r.p_min, r.p_max, "p")
    v, cv = _clamp(reply.v, r.v_min, r.v_max, "v")
    t, ct = _clamp(reply.t, r.t_min, r.t_max, "t")
    bits = cp | cv << 1 | ct << 4  # Clamped's bit values (P, V, T); one flag object per reply (the
    flags = Clamped(bits) if bits else Clamped.NONE  # emulated firmware sends thousands a second)
    p_u = float_to_uint(p, r.p_min, r.p_max, P_BITS)
    v_u = float_to_uint(v, r.v_min, r.v_max, V_BITS)
    t_u = float_to_uint(t, r.t_min, r.t_max, T_BITS)
    out = [reply.motor_id, p_u >> 8, p_u & 0xFF, v_u >> 4, ((v_u & 0xF) << 4) | (t_u >> 8), t_u & 0xFF]
    if dlc >= 7:
        if r.family == "ak":
            out.append(int(min(max(reply.temperature_c or 0.0, 0.0), 255.0)))
        else:
            volts = min(max(reply.bus_voltage_v or 0.0, 0.0), 40.0)
            out.append(float_to_uint(volts, 0.0, 40.0, 8))
    if dlc == 8:
        code = reply.error_code or 0
        out.append(min(max(int(code), 0), 0xFF) if r.family == "ak" else 0)
    return bytes(out), flags


def reply_motor_id(data: bytes | bytearray | memoryview) -> int:
    """The motor id of a reply frame (byte 0), after checking length and that it is no special frame."""
    d = _as_bytes(data, "reply frame")
    if len(d) not in REPLY_DLCS:
        raise FrameError(f"reply frame has {len(d)} bytes; expected 6, 7 or 8")
    kind = special_kind(d)
    if kind is not None:
        raise FrameError(f"special frame ({kind.name.lower()}) where a reply was expected")
    return d[0]


def decode_reply(
    data: bytes | bytearray | memoryview,
    ranges: MotorModelRanges,
    *,
    expected_motor_id: int | None = None,
) -> MotorReply:
    """Unpack a 6-, 7- or 8-byte reply.

    FrameError when: the data is not bytes; the length is not 6, 7 or 8; the
    data is a special frame; byte 0 is not `expected_motor_id` (when given).
    """
    d = _as_bytes(data, "reply frame")
    motor_id = reply_motor_id(d)
    if expected_motor_id is not None and motor_id != expected_motor_id:
        raise FrameError(f"reply from motor id {motor_id}; expected motor id {expected_motor_id}")
    r = ranges
    p_u = (d[1] << 8) | d[2]
    v_u = (d[3] << 4) | (d[4] >> 4)
    t_u = ((d[4] & 0xF) << 8) | d[5]
    temperature = voltage = error = None
    if len(d) >= 7:
        if r.family == "ak":
            temperature = float(d[6])
        else:
            voltage = uint_to_float(d[6], 0.0, 40.0, 8)
    if len(d) == 8 and r.family == "ak":
        error = d[7]
    return MotorReply(
        motor_id=motor_id,
        p=uint_to_float(p_u, r.p_min, r.p_max, P_BITS),
        v=uint_to_float(v_u, r.v_min, r.v_max, V_BITS),
        t=uint_to_float(t_u, r.t_min, r.t_max, T_BITS),
        temperature_c=temperature,
        bus_voltage_v=voltage,
        error_code=error,
        dlc=len(d),
    )

