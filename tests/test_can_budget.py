"""CAN bus budget: 10 motors on one bus at 500 Hz is refused, the shipped Tello layout fits."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from bgloco.tools.can_bridge import BusBudgetError, bus_load, bus_loads, check_bus_budget, load_motor_config
from bgloco.tools.can_bridge.config import BusConfig, MotorConfig, MotorMapConfig

TELLO = Path(__file__).resolve().parents[1] / "robots" / "tello" / "motors.toml"


def one_bus(n: int, rate_hz: float = 500.0) -> MotorMapConfig:
    joints = tuple(f"j{i}" for i in range(n))
    return MotorMapConfig(
        robot="crowded",
        joints=joints,
        buses=(BusConfig("can0"),),
        motors=tuple(MotorConfig(f"m{i}", "can0", i + 1, "AK80-9", joint=f"j{i}") for i in range(n)),
        rate_hz=rate_hz,
        max_bus_load=1.0,
    )


def test_arithmetic():
    b = bus_load("x", 10, 500.0, bitrate=1_000_000, bits_per_frame=130)
    assert b.needed_s == pytest.approx(10 * 2 * 130e-6)
    assert b.period_s == pytest.approx(2e-3)
    assert not b.ok and b.max_motors == 7
    assert b.max_rate_hz == pytest.approx(1 / 2.6e-3)
    assert bus_load("x", 7, 500.0).ok


def test_ten_motors_on_one_bus_at_500hz_refused_with_message():
    with pytest.raises(BusBudgetError) as err:
        check_bus_budget(one_bus(10))
    msg = str(err.value)
    for needle in ("'can0'", "10 motors", "2.60 ms", "2.00 ms", "500 Hz", "at least 2 buses", "at most 385 Hz"):
        assert needle in msg, (needle, msg)


def test_lower_rate_or_fewer_motors_accepted():
    check_bus_budget(one_bus(10, rate_hz=350.0))
    check_bus_budget(one_bus(7))


def test_shipped_tello_config_accepted():
    cfg = load_motor_config(TELLO)
    loads = check_bus_budget(cfg)
    assert [b.bus for b in loads] == ["can0", "can1", "can2"]
    assert all(b.ok for b in loads)
    assert loads[0].rate_hz == 500.0 and loads[1].rate_hz == 500.0


def test_tello_arms_on_one_bus_at_full_rate_would_be_refused():
    """The arm bus's rate divider is what makes 8 motors fit; without it the check says so."""
    cfg = load_motor_config(TELLO)
    buses = tuple(dataclasses.replace(b, rate_divider=1) for b in cfg.buses)
    with pytest.raises(BusBudgetError, match="'can2': 8 motors"):
        check_bus_budget(dataclasses.replace(cfg, buses=buses))
    assert [b.ok for b in bus_loads(dataclasses.replace(cfg, buses=buses))] == [True, True, False]
