"""CAN bus budget: can every bus carry one command + one reply per motor per cycle?

Each motor costs `frames_per_motor` (2: command + reply) frames a cycle of
about `bits_per_frame` (≈130) bit-times each, counting bit stuffing and
interframe space for an 8-byte classic frame. A bus commanded at rate f
(control rate / its rate divider) needs

    t_needed = n_motors · 2 · bits_per_frame / bitrate    (s)

of the period 1/f; it may use `max_bus_load` of it. At 1 Mbit/s a motor costs
0.26 ms, so 10 motors need 2.6 ms, more than the 2 ms of 500 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .config import MotorMapConfig

__all__ = ["BusLoad", "BusBudgetError", "bus_load", "bus_loads", "check_bus_budget"]

FRAMES_PER_MOTOR = 2  # one command, one reply


class BusBudgetError(ValueError):
    """A bus layout cannot meet its rate; the message names bus, motors, times and the fix."""


@dataclass(frozen=True)
class BusLoad:
    """Time one bus needs per cycle against the time it has."""

    bus: str
    n_motors: int
    rate_hz: float  # rate this bus is commanded at (Hz)
    bitrate: int  # bit/s
    needed_s: float  # bus time per cycle (s)
    available_s: float  # max_bus_load · period (s)
    period_s: float  # 1 / rate_hz (s)
    max_motors: int  # motors this bus could carry at this rate
    max_rate_hz: float  # highest rate these motors could run at on this bus

    @property
    def ok(self) -> bool:
        return self.needed_s <= self.available_s

    @property
    def load(self) -> float:
        """needed / period (1.0 = the bus is busy the whole period)."""
        return self.needed_s / self.period_s

    def message(self) -> str:
        """One line saying whether this bus fits, and the fix if it does not."""
        head = (
            f"bus {self.bus!r}: {self.n_motors} motors × {FRAMES_PER_MOTOR} frames at "
            f"{self.bitrate / 1000:g} kbit/s need {self.needed_s * 1e3:.2f} ms per cycle; "
            f"at {self.rate_hz:g} Hz the period is {self.period_s * 1e3:.2f} ms, of which "
            f"{self.available_s * 1e3:.2f} ms may be used ({self.load:.0%} load)"
        )
        if self.ok:
            return head + ": fits"
        buses = math.ceil(self.n_motors / max(self.max_motors, 1)) if self.max_motors else self.n_motors
        return (
            head
            + f": CANNOT meet {self.rate_hz:g} Hz. Fix: spread these motors over at least {buses} buses "
            f"(at most {self.max_motors} per bus at this rate), or lower this bus's rate to at most "
            f"{self.max_rate_hz:.0f} Hz"
        )


def bus_load(
    bus: str,
    n_motors: int,
    rate_hz: float,
    *,
    bitrate: int = 1_000_000,
    bits_per_frame: int = 130,
    max_bus_load: float = 1.0,
) -> BusLoad:
    """Budget of one bus carrying `n_motors` motors at `rate_hz`."""
    per_motor_s = FRAMES_PER_MOTOR * bits_per_frame / bitrate
    period = 1.0 / rate_hz
    available = max_bus_load * period
    return BusLoad(
        bus=bus,
        n_motors=n_motors,
        rate_hz=rate_hz,
        bitrate=bitrate,
        needed_s=n_motors * per_motor_s,
        available_s=available,
        period_s=period,
        max_motors=int(available / per_motor_s + 1e-9),
        max_rate_hz=(max_bus_load / (n_motors * per_motor_s)) if n_motors else math.inf,
    )


def bus_loads(config: MotorMapConfig) -> tuple[BusLoad, ...]:
    """The budget of every bus of `config` (buses in config order)."""
    return tuple(
        bus_load(
            b.name,
            len(config.motors_on(b.name)),
            config.rate_hz / b.rate_divider,
            bitrate=b.bitrate,
            bits_per_frame=config.bits_per_frame,
            max_bus_load=config.max_bus_load,
        )
        for b in config.buses
    )


def check_bus_budget(config: MotorMapConfig) -> tuple[BusLoad, ...]:
    """The loads of all buses; BusBudgetError listing every bus that cannot meet its rate."""
    loads = bus_loads(config)
    bad = [b for b in loads if not b.ok]
    if bad:
        raise BusBudgetError(
            f"robot {config.robot!r}: CAN layout cannot meet its rate:\n" + "\n".join("  " + b.message() for b in bad)
        )
    return loads
