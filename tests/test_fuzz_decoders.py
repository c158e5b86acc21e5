"""Fuzz the daemon's LCM decoder paths: its four subscription handlers, called directly.

Random byte strings (random lengths, 0-600 bytes): no exception escapes, every one is
counted as a reject on its channel, nothing is accepted, and the daemon still ticks
(damping: it has no valid state). Mutated valid messages (the right fingerprint, then
random bit flips, truncations and appended bytes, so the decoder gets past the type hash
into the fields): no exception escapes and each is either rejected or accepted as a
message that passes validate() (and, for joint states, has the robot's count and hash).

Sizes: 100 000 random strings per handler and time mode in the default suite (about 2 s
per mode on one core: the decoder rejects a wrong fingerprint in microseconds); 3 000
mutations per handler and mode.
"""

from __future__ import annotations

import random

import numpy as np
import pytest

from bgloco.daemon import app
from bgloco.daemon.controller import RobotFacts, make_controller
from bgloco.messages import bglcm, channels, joint_order_hash, validate

HANDLERS = {
    channels.JOINT_STATE: "_on_joint_state",
    channels.IMU: "_on_imu",
    channels.HEIGHTMAP: "_on_heightmap",
    channels.OPERATOR: "_on_operator",
}


def fake_robot(n: int = 6) -> RobotFacts:
    return RobotFacts(name="fake", joint_names=tuple(f"j{i}" for i in range(n)),
                      q_nominal=np.zeros(n), kp_hold=np.full(n, 40.0), kd_hold=np.full(n, 1.5),
                      kd_damp=np.full(n, 0.8), tau_max=np.full(n, 30.0), q_min=np.full(n, -2.0),
                      q_max=np.full(n, 2.0))


class NullLcm:
    """Enough of lcm.LCM for a Daemon whose handlers are called directly."""

    def __init__(self):
        self.published = 0

    def subscribe(self, channel, handler):
        return channel

    def unsubscribe(self, sub):
        pass

    def publish(self, channel, data):
        self.published += 1


def make_daemon(mode: str):
    robot = fake_robot()
    d = app.Daemon(app.DaemonConfig(robot="fake", mode=mode), robot, make_controller("hold", robot),
                   NullLcm())
    return robot, d


def random_strings(rng: random.Random, n: int):
    for _ in range(n):
        k = rng.choice((rng.randrange(0, 16), rng.randrange(0, 80), rng.randrange(0, 600)))
        yield rng.randbytes(k)


def valid_messages(robot) -> dict[str, bytes]:
    n = robot.num_joints
    js = bglcm.joint_state_t()
    js.utime, js.seq, js.joint_order_hash, js.num_joints = 2000, 1, joint_order_hash(robot.joint_names), n
    js.q, js.qd, js.tau = [0.1] * n, [0.0] * n, [0.0] * n
    imu = bglcm.imu_t()
    imu.quat, imu.gyro, imu.accel = [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0, 0.0, 9.81]
    hm = bglcm.heightmap_t()
    hm.origin, hm.yaw, hm.resolution, hm.num_samples, hm.heights = [0.0, 0.0, 0.6], 0.0, 0.05, 8, [0.0] * 8
    op = bglcm.operator_t()
    op.mode_request = op.MODE_REQUEST_NONE
    return {channels.JOINT_STATE: js.encode(), channels.IMU: imu.encode(),
            channels.HEIGHTMAP: hm.encode(), channels.OPERATOR: op.encode()}


def mutate(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    op = rng.randrange(4)
    if op == 0:                           # flip 1-8 bits after the 8-byte fingerprint
        for _ in range(rng.randrange(1, 9)):
            i = rng.randrange(8, len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == 1:                         # truncate
        b = b[:rng.randrange(8, len(b))]
    elif op == 2:                         # append junk
        b += rng.randbytes(rng.randrange(1, 64))
    else:                                 # overwrite a run with random bytes
        i = rng.randrange(8, len(b))
        j = min(len(b), i + rng.randrange(1, 17))
        b[i:j] = rng.randbytes(j - i)
    return bytes(b)


def fuzz_random(n: int, mode: str):
    rng = random.Random(12345)
    robot, d = make_daemon(mode)
    for channel, name in HANDLERS.items():
        handler = getattr(d, name)
        for data in random_strings(rng, n):
            handler(channel, data)          # must never raise
        assert d.rejects_by_channel[channel] == n, (channel, d.rejects_by_channel)
    assert d.states == 0 and d._state is None and d._imu is None and d._heightmap is None
    assert d.rejects == 4 * n
    d.tick()                                # still runs: damping (no valid state)
    assert d.damping_ticks == 1
    d.publish_status(0)


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_random_bytes_100k_into_every_handler_are_all_rejects(mode):
    fuzz_random(100_000, mode)


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_mutated_valid_messages_are_rejected_or_valid(mode):
    rng = random.Random(777)
    robot, d = make_daemon(mode)
    good = valid_messages(robot)
    types = {channels.JOINT_STATE: bglcm.joint_state_t, channels.IMU: bglcm.imu_t,
             channels.HEIGHTMAP: bglcm.heightmap_t, channels.OPERATOR: bglcm.operator_t}
    n = 3000
    accepted = {c: 0 for c in HANDLERS}
    for channel, name in HANDLERS.items():
        handler = getattr(d, name)
        for _ in range(n):
            data = mutate(rng, good[channel])
            before = d.rejects_by_channel[channel]
            handler(channel, data)
            if d.rejects_by_channel[channel] == before:      # accepted: must be a valid message
                accepted[channel] += 1
                msg = types[channel].decode(data)
                validate(msg)
                if channel == channels.JOINT_STATE:
                    assert msg.num_joints == robot.num_joints
                    assert msg.joint_order_hash == joint_order_hash(robot.joint_names)
            if d._pending:                                   # lockstep: answer it like the loop does
                d._pending = False
                d.loop.tick_now(d.tick)
        assert d.rejects_by_channel[channel] + accepted[channel] == n
        assert d.rejects_by_channel[channel] > 0   # the mutations do reach the checks
    d.tick()
