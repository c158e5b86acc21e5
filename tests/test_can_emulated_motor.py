"""Emulated MIT-mode firmware: modes, zeroing, control law on quantised bytes, timeout, clamp."""

from __future__ import annotations

import pytest

from bgloco.tools.can_bridge.codec import (
    PRESETS,
    MotorCommand,
    SpecialFrame,
    decode_command,
    decode_reply,
    encode_command,
    special_frame,
)
from bgloco.tools.can_bridge.emulated_motor import EmulatedMotor, EmulatedMotorParams

R = PRESETS["AK80-9"]
ID = 3


def motor(**kw) -> EmulatedMotor:
    return EmulatedMotor(EmulatedMotorParams(can_id=ID, ranges=R, **kw))


def cmd_bytes(p, v, kp, kd, t) -> bytes:
    return encode_command(MotorCommand(p, v, kp, kd, t), R).data


def test_replies_to_every_frame_in_any_state_and_ignores_other_ids():
    m = motor()
    m.set_measured(1.0, -2.0)
    assert m.handle_frame(ID + 1, cmd_bytes(0, 0, 0, 0, 0), 0.0) is None
    for data in (cmd_bytes(0, 0, 0, 0, 0), special_frame(SpecialFrame.ENTER_MOTOR_MODE),
                 special_frame(SpecialFrame.EXIT_MOTOR_MODE)):
        rep = decode_reply(m.handle_frame(ID, data, 0.0), R, expected_motor_id=ID)
        assert abs(rep.p - 1.0) <= R.lsb("p") and abs(rep.v + 2.0) <= R.lsb("v")
    assert m.handle_frame(ID, bytes(6), 0.0) is None and m.rx_dropped == 1


def test_rest_mode_ignores_commands_motor_mode_applies_them():
    m = motor()
    m.set_measured(0.0, 0.0)
    m.handle_frame(ID, cmd_bytes(0, 0, 0, 0, 5.0), 0.0)
    assert m.torque(0.001) == 0.0
    m.handle_frame(ID, special_frame(SpecialFrame.ENTER_MOTOR_MODE), 0.002)
    assert m.motor_mode and m.torque(0.002) == 0.0  # entering holds a zero command
    m.handle_frame(ID, cmd_bytes(0, 0, 0, 0, 5.0), 0.003)
    assert m.torque(0.003) == pytest.approx(decode_command(cmd_bytes(0, 0, 0, 0, 5.0), R).t_ff)
    m.handle_frame(ID, special_frame(SpecialFrame.EXIT_MOTOR_MODE), 0.004)
    assert not m.motor_mode and m.torque(0.004) == 0.0


def test_control_law_uses_decoded_bytes_and_own_measurement():
    m = motor()
    m.handle_frame(ID, special_frame(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
    data = cmd_bytes(0.5, 1.0, 40.0, 0.7, -1.2)
    m.handle_frame(ID, data, 0.0)
    c = decode_command(data, R)  # what the firmware really holds (quantised)
    assert c.kp != 40.0  # quantisation is visible: 40 is not on the 12-bit grid
    p, v = 0.31, -0.4
    t = m.step(p, v, 0.001)
    assert t == pytest.approx(c.kp * (c.p_des - p) + c.kd * (c.v_des - v) + c.t_ff, abs=1e-12)
    rep = decode_reply(m.reply(), R)
    assert abs(rep.t - t) <= R.lsb("t")


def test_zeroing_sets_current_position_as_zero():
    m = motor()
    m.set_measured(2.0, 0.0)
    m.handle_frame(ID, special_frame(SpecialFrame.SET_ZERO), 0.0)
    m.set_measured(2.25, 0.0)
    rep = decode_reply(m.reply(), R)
    assert abs(rep.p - 0.25) <= R.lsb("p")
    m.handle_frame(ID, special_frame(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
    m.handle_frame(ID, cmd_bytes(0.0, 0, 10.0, 0, 0), 0.0)  # hold the new zero
    c = decode_command(cmd_bytes(0.0, 0, 10.0, 0, 0), R)
    assert m.torque(0.0) == pytest.approx(c.kp * (c.p_des - 0.25) + c.kd * c.v_des + c.t_ff, abs=1e-12)


def test_command_timeout_zeroes_the_command():
    m = motor()
    m.handle_frame(ID, special_frame(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
    m.handle_frame(ID, cmd_bytes(0, 0, 0, 0, 3.0), 0.010)
    m.set_measured(0.0, 0.0)
    assert m.torque(0.030) != 0.0  # 20 ms since the frame: still held
    assert m.torque(0.0351) == 0.0  # > 25 ms: zeroed
    assert m.timeouts == 1
    assert m.motor_mode  # firmware stays in motor mode, with a zero command


def test_torque_clamp():
    m = motor(torque_limit_nm=5.0)
    m.handle_frame(ID, special_frame(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
    m.handle_frame(ID, cmd_bytes(3.0, 0, 400.0, 0, 0), 0.0)
    assert m.step(0.0, 0.0, 0.0) == 5.0
    assert m.step(6.0, 0.0, 0.0) == -5.0
    m2 = motor()
    m2.handle_frame(ID, special_frame(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
    m2.handle_frame(ID, cmd_bytes(3.0, 0, 400.0, 0, 0), 0.0)
    assert m2.step(0.0, 0.0, 0.0) == R.t_max


def test_silent_and_error_code():
    m = motor()
    m.error_code = 1
    assert decode_reply(m.handle_frame(ID, cmd_bytes(0, 0, 0, 0, 0), 0.0), R).error_name == "over-temperature"
    m.responsive = False
    assert m.handle_frame(ID, cmd_bytes(0, 0, 0, 0, 0), 0.0) is None


@pytest.mark.parametrize("dlc", [6, 7, 8])
def test_reply_lengths(dlc):
    m = EmulatedMotor(EmulatedMotorParams(can_id=9, ranges=PRESETS["open_firmware_default"], reply_dlc=dlc))
    data = m.handle_frame(9, cmd_bytes(0, 0, 0, 0, 0), 0.0)
    assert len(data) == dlc
    rep = decode_reply(data, PRESETS["open_firmware_default"], expected_motor_id=9)
    assert (rep.bus_voltage_v is not None) == (dlc >= 7)
