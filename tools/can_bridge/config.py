"""Typed configuration of the CAN motor-driver layer (robots/<name>/motors.toml).

Loaded with `bgloco.tools.typed_config` (unknown keys rejected, errors name the
field). Cross-references are checked when the config is built: every bus a
motor names exists, every model is a preset or defined in `models`, CAN ids are
unique per bus, every joint of `joints` is driven by exactly one transmission.

Convention for motor angles (the one this whole package uses): a motor angle
p is the angle of the actuator's *output shaft, after its internal reduction*
(for Tello's 6:1 actuators, after the 6:1), in the motor's zeroed encoder
frame. That is where the MIT-mode ranges (±12.5 rad) apply. `gear` in a direct
drive is any further transmission between that shaft and the joint (a belt,
say); it is 1 on Tello.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from bgloco.tools import typed_config
from bgloco.tools.typed_config import ConfigError

from .codec import PRESETS, MotorModelRanges

__all__ = [
    "BusConfig",
    "MotorConfig",
    "DifferentialConfig",
    "MotorMapConfig",
    "load_motor_config",
    "ConfigError",
]


@dataclass(frozen=True)
class BusConfig:
    """One CAN bus (one python-can channel)."""

    name: str  # logical name that motors refer to, e.g. "can0"
    interface: str = "socketcan"  # python-can interface for the real robot
    channel: str = ""  # python-can channel; empty: same as `name`
    bitrate: int = 1_000_000  # bit/s (classic CAN, MIT mode runs at 1 Mbit/s)
    host_id: int = 0  # CAN id the motors reply to
    rate_divider: int = 1  # this bus is commanded every N-th control cycle (rate = rate_hz / N)

    def __post_init__(self) -> None:
        if self.bitrate <= 0:
            raise ValueError(f"bus {self.name!r}: bitrate {self.bitrate} must be > 0")
        if not 0 <= self.host_id <= 0x7FF:
            raise ValueError(f"bus {self.name!r}: host_id {self.host_id} is not an 11-bit id")
        if self.rate_divider < 1:
            raise ValueError(f"bus {self.name!r}: rate_divider {self.rate_divider} must be >= 1")

    @property
    def python_can_channel(self) -> str:
        return self.channel or self.name


@dataclass(frozen=True)
class MotorConfig:
    """One motor: where it is on the bus, its model, and (direct drive) its joint.

    Direct drive (`joint` set): p = sign·gear·(q − offset_rad).
    Member of a differential (`joint` empty): named in one `differentials`
    entry; `sign` still applies (p_reported = sign·p_model), gear/offset not used.
    """

    name: str  # unique motor name
    bus: str  # name of a BusConfig
    can_id: int  # 1..255 (the reply names the motor in one byte)
    model: str  # a preset of codec.PRESETS or a name from MotorMapConfig.models
    joint: str = ""  # direct drive: the joint it drives; empty for a differential member
    gear: float = 1.0  # direct drive: output-shaft rad per joint rad beyond the actuator (>0)
    sign: int = 1  # +1 / −1: motor positive direction vs the model's
    offset_rad: float = 0.0  # direct drive: joint angle (rad) at which the motor reads 0

    def __post_init__(self) -> None:
        if not 1 <= self.can_id <= 0xFF:
            raise ValueError(f"motor {self.name!r}: can_id {self.can_id} must be in 1..255")
        if self.sign not in (1, -1):
            raise ValueError(f"motor {self.name!r}: sign {self.sign} must be +1 or -1")
        if not self.gear > 0:
            raise ValueError(f"motor {self.name!r}: gear {self.gear} must be > 0")


@dataclass(frozen=True)
class DifferentialConfig:
    """A two-motor differential, first-order (linear) model of robots.md.

    kind "hip":        joints = (roll, pitch), motors = (a, b):
                       p_a = (q_pitch − o_pitch) + (q_roll − o_roll)
                       p_b = (q_pitch − o_pitch) − (q_roll − o_roll)
    kind "knee_ankle": joints = (knee, ankle), motors = (a, b):
                       p_a = (q_knee − o_knee) − k·(q_ankle − o_ankle)
                       p_b = (q_knee − o_knee) + k·(q_ankle − o_ankle)
    (o = offsets_rad: joint angles at which both motors read 0.) The real
    ankle is a four-bar function of (p_b − p_a)/2; k is its slope at the
    calibration pose, so the model is exact to first order only.
    """

    name: str  # e.g. "left_hip"
    kind: Literal["hip", "knee_ankle"]
    joints: tuple[str, str]  # hip: (roll, pitch); knee_ankle: (knee, ankle)
    motors: tuple[str, str]  # (a, b) as in the equations above
    k: float = 1.0  # knee_ankle: ankle ratio (rad of (p_b − p_a)/2 per rad of ankle)
    offsets_rad: tuple[float, float] = (0.0, 0.0)  # joint angles (rad) where both motors read 0

    def __post_init__(self) -> None:
        if self.kind == "knee_ankle" and not self.k > 0:
            raise ValueError(f"differential {self.name!r}: k {self.k} must be > 0")
        if self.joints[0] == self.joints[1] or self.motors[0] == self.motors[1]:
            raise ValueError(f"differential {self.name!r}: needs two distinct joints and two distinct motors")


@dataclass(frozen=True)
class MotorMapConfig:
    """Motors, buses and joint⇄actuator transmissions of one robot, plus bridge timing."""

    robot: str  # robot name (matches robots/<name>/)
    joints: tuple[str, ...]  # joint order of JointCommand / JointState arrays
    buses: tuple[BusConfig, ...]
    motors: tuple[MotorConfig, ...]
    differentials: tuple[DifferentialConfig, ...] = ()
    models: tuple[MotorModelRanges, ...] = ()  # extra motor models beyond codec.PRESETS
    rate_hz: float = 500.0  # control cycle rate (Hz): one command frame per motor per cycle
    bits_per_frame: int = 130  # bit-times of one 8-byte frame with stuffing and interframe space
    max_bus_load: float = 0.9  # fraction of each bus's cycle period that its frames may use
    command_timeout_s: float = 0.020  # no fresh JointCommand for this long → damping frames
    damping_kd: float = 1.0  # N·m·s/rad at the motor output shaft, used by damping frames
    reply_fault_cycles: int = 10  # consecutive commanded cycles without a reply → motor fault
    zero_settle_s: float = 0.5  # wait after set-zero before motor mode may be entered
    damp_on_fault: bool = True  # any motor fault → damping frames to every motor

    def __post_init__(self) -> None:
        def dupes(names):
            seen, out = set(), []
            for n in names:
                if n in seen:
                    out.append(n)
                seen.add(n)
            return out

        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz {self.rate_hz} must be > 0")
        if not 0 < self.max_bus_load <= 1:
            raise ValueError(f"max_bus_load {self.max_bus_load} must be in (0, 1]")
        if self.bits_per_frame <= 0 or self.reply_fault_cycles < 1:
            raise ValueError("bits_per_frame and reply_fault_cycles must be >= 1")
        if not self.command_timeout_s > 0 or self.damping_kd < 0 or self.zero_settle_s < 0:
            raise ValueError("command_timeout_s must be > 0, damping_kd and zero_settle_s >= 0")
        for what, names in (
            ("joint", self.joints),
            ("bus", [b.name for b in self.buses]),
            ("motor", [m.name for m in self.motors]),
            ("differential", [d.name for d in self.differentials]),
            ("model", [m.name for m in self.models]),
        ):
            if dupes(names):
                raise ValueError(f"duplicate {what} name(s) {dupes(names)}")
        bus_names = {b.name: b for b in self.buses}
        models = self.model_table()
        ids_per_bus: dict[str, list[int]] = {}
        for m in self.motors:
            if m.bus not in bus_names:
                raise ValueError(f"motor {m.name!r}: bus {m.bus!r} is not one of {sorted(bus_names)}")
            if m.model not in models:
                raise ValueError(f"motor {m.name!r}: model {m.model!r} is not one of {sorted(models)}")
            if m.can_id == bus_names[m.bus].host_id:
                raise ValueError(f"motor {m.name!r}: can_id {m.can_id} is the host id of bus {m.bus!r}")
            ids_per_bus.setdefault(m.bus, []).append(m.can_id)
        for bus, ids in ids_per_bus.items():
            if dupes(ids):
                raise ValueError(f"bus {bus!r}: CAN id(s) {dupes(ids)} used by more than one motor")

        motor_by_name = {m.name: m for m in self.motors}
        drivers: dict[str, list[str]] = {j: [] for j in self.joints}
        members: dict[str, str] = {}
        for d in self.differentials:
            for mname in d.motors:
                if mname not in motor_by_name:
                    raise ValueError(f"differential {d.name!r}: motor {mname!r} is not defined")
                if motor_by_name[mname].joint:
                    raise ValueError(
                        f"differential {d.name!r}: motor {mname!r} is a direct drive of {motor_by_name[mname].joint!r}"
                    )
                if mname in members:
                    raise ValueError(f"motor {mname!r} is in differentials {members[mname]!r} and {d.name!r}")
                members[mname] = d.name
            for j in d.joints:
                if j not in drivers:
                    raise ValueError(f"differential {d.name!r}: joint {j!r} is not in joints")
                drivers[j].append(f"differential {d.name}")
        for m in self.motors:
            if m.joint:
                if m.joint not in drivers:
                    raise ValueError(f"motor {m.name!r}: joint {m.joint!r} is not in joints")
                drivers[m.joint].append(f"motor {m.name}")
            elif m.name not in members:
                raise ValueError(f"motor {m.name!r} drives no joint (no `joint` and in no differential)")
        for j, by in drivers.items():
            if len(by) != 1:
                raise ValueError(f"joint {j!r} must be driven exactly once; driven by {by or 'nothing'}")

    def model_table(self) -> dict[str, MotorModelRanges]:
        """Presets plus this config's own models (own models win on a name clash)."""
        table = dict(PRESETS)
        table.update({m.name: m for m in self.models})
        return table

    def bus(self, name: str) -> BusConfig:
        return next(b for b in self.buses if b.name == name)

    def motors_on(self, bus_name: str) -> tuple[MotorConfig, ...]:
        return tuple(m for m in self.motors if m.bus == bus_name)


def load_motor_config(file: str | Path) -> MotorMapConfig:
    """Load and check a motors.toml; ConfigError naming the file and field otherwise."""
    return typed_config.load(MotorMapConfig, file)
