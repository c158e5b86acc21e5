"""The bridge over a kernel virtual CAN interface (socketcan vcan0); skipped where there is none.

To run it: `sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0`.
The skip reason (pytest -rs) says why the interface could not be opened.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from bgloco.tools.can_bridge.bridge import CanBridge, JointCommand
from bgloco.tools.can_bridge.codec import PRESETS, MotorCommand, decode_reply, encode_command
from bgloco.tools.can_bridge.config import BusConfig, DifferentialConfig, MotorConfig, MotorMapConfig
from bgloco.tools.can_bridge.emulated_motor import EmulatedMotor, EmulatedMotorNode, EmulatedMotorParams

CHANNEL = "vcan0"


def open_vcan() -> can.BusABC:
    try:
        return can.Bus(interface="socketcan", channel=CHANNEL)
    except Exception as exc:  # no socketcan module, no vcan0, no permission: all mean "skip"
        pytest.skip(f"socketcan channel {CHANNEL!r} cannot be opened on this machine ({type(exc).__name__}: {exc})")


@pytest.fixture
def vcan_pair():
    a = open_vcan()
    b = open_vcan()
    yield a, b
    a.shutdown()
    b.shutdown()


def test_raw_frame_crosses_vcan(vcan_pair):
    host, motor_side = vcan_pair
    data = encode_command(MotorCommand(0.5, 0.0, 10.0, 0.5, 0.0), PRESETS["AK80-9"]).data
    host.send(can.Message(arbitration_id=7, data=data, is_extended_id=False))
    msg = motor_side.recv(timeout=1.0)
    assert msg is not None and msg.arbitration_id == 7 and bytes(msg.data) == data


def test_bridge_round_trip_over_vcan(vcan_pair):
    host, motor_side = vcan_pair
    cfg = MotorMapConfig(
        robot="vcan",
        joints=("yaw", "roll", "pitch"),
        buses=(BusConfig("vcan", channel=CHANNEL),),
        motors=(
            MotorConfig("m1", "vcan", 1, "open_firmware_default", joint="yaw"),
            MotorConfig("m2", "vcan", 2, "open_firmware_default"),
            MotorConfig("m3", "vcan", 3, "open_firmware_default"),
        ),
        differentials=(DifferentialConfig("hip", "hip", ("roll", "pitch"), ("m2", "m3")),),
    )
    bridge = CanBridge(cfg, {"vcan": host})
    motors = [EmulatedMotor(EmulatedMotorParams(i, PRESETS["open_firmware_default"])) for i in (1, 2, 3)]
    node = EmulatedMotorNode(motor_side, motors)
    q = np.array([0.1, 0.2, -0.3])
    p = bridge.map.motor_positions(q)
    t = 0.0
    for k in range(5):
        t += 0.002
        for m, pi in zip(motors, p):
            m.set_measured(pi, 0.0)
        if k == 1:
            bridge.enter_motor_mode(t)
        if k >= 3:
            bridge.set_command(JointCommand(q, np.zeros(3), np.full(3, 20.0), np.zeros(3), np.array([1.0, 2.0, 3.0])), t)
        bridge.send_cycle(t)
        node.poll(t, timeout_s=0.2)
        state = bridge.collect_replies(timeout_s=0.2, now_s=t)
        torques = np.array([m.torque(t) for m in motors])
    np.testing.assert_allclose(state.q, q, atol=1e-3)
    np.testing.assert_allclose(bridge.map.joint_torques(torques), [1.0, 2.0, 3.0], atol=0.1)
    assert state.valid.all() and not state.faults
    assert decode_reply(motors[0].reply(), PRESETS["open_firmware_default"]).motor_id == 1
