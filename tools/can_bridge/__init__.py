"""CAN motor-driver layer for MIT-mode actuators (Tello-style hardware).

Its own package beside the daemon: `bgloco.daemon` never imports this (nor
python-can). Modules:

* `codec`          MIT-mode command / reply / special frames, per-model ranges
* `config`         typed motors.toml schema (buses, motors, differentials)
* `maps`           joint ⇄ actuator maps (direct drive, linear differentials)
* `budget`         CAN bus time budget per control cycle
* `emulated_motor` emulated motor firmware for tests and the sim harness
* `bridge`         the bridge core: JointCommand → frames → JointState

Motor angles everywhere in this package are at the actuator's output shaft,
after its internal reduction (Tello: after the 6:1), in the motor's zeroed
frame. See maps.py for the gains-mapping choice.
"""

from .budget import BusBudgetError, BusLoad, bus_load, bus_loads, check_bus_budget
from .codec import (
    PRESETS,
    Clamped,
    FrameError,
    MotorCommand,
    MotorModelRanges,
    MotorReply,
    SpecialFrame,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    special_frame,
)
from .config import BusConfig, DifferentialConfig, MotorConfig, MotorMapConfig, load_motor_config
from .maps import JointActuatorMap

__all__ = [
    "BusBudgetError", "BusLoad", "bus_load", "bus_loads", "check_bus_budget",
    "PRESETS", "Clamped", "FrameError", "MotorCommand", "MotorModelRanges", "MotorReply", "SpecialFrame",
    "decode_command", "decode_reply", "encode_command", "encode_reply", "special_frame",
    "BusConfig", "DifferentialConfig", "MotorConfig", "MotorMapConfig", "load_motor_config",
    "JointActuatorMap",
]
