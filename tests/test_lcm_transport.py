"""LCM transport: the connection helper and a two-process exchange on the default URL."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid

import pytest

from bgloco import messages
from bgloco.messages import transport

CHILD = r"""
import sys
from bgloco import messages
lc = messages.connect(messages.DEFAULT_URL)
ping, pong = sys.argv[1], sys.argv[2]
def handle(channel, data):
    msg = messages.decode(messages.bglcm.joint_state_t, data)
    msg.seq += 1000
    lc.publish(pong, msg.encode())
    sys.exit(0)
lc.subscribe(ping, handle)
print("ready", flush=True)
while True:
    lc.handle_timeout(10000)
"""


def _default_lcm_or_skip():
    try:
        return messages.connect(messages.DEFAULT_URL)
    except transport.LcmUnavailable as exc:
        print(f"SKIP reason: {exc}")
        pytest.skip(f"no multicast route on this host: {exc}")


def test_connect_error_names_the_multicast_fix(monkeypatch):
    def boom(url):
        raise RuntimeError("LCM self test failed!!")

    monkeypatch.setattr(transport.lcm, "LCM", boom)
    with pytest.raises(transport.LcmUnavailable) as err:
        transport.connect("udpm://239.255.76.67:7667?ttl=0")
    assert "ip route add 224.0.0.0/4 dev lo" in str(err.value)
    assert "udpm://239.255.76.67:7667?ttl=0" in str(err.value)


def test_url_from_environment(monkeypatch):
    monkeypatch.setenv("LCM_DEFAULT_URL", "memq://")
    assert transport.lcm_url() == "memq://"
    monkeypatch.delenv("LCM_DEFAULT_URL")
    assert transport.lcm_url() == messages.DEFAULT_URL == "udpm://239.255.76.67:7667?ttl=0"


def test_two_processes_exchange_a_message_on_the_default_url():
    lc = _default_lcm_or_skip()
    tag = uuid.uuid4().hex[:8]
    ping, pong = f"BG_TEST_PING_{tag}", f"BG_TEST_PONG_{tag}"  # unique: others may share the group
    env = dict(os.environ)
    env.pop("LCM_DEFAULT_URL", None)
    child = subprocess.Popen([sys.executable, "-c", CHILD, ping, pong], env=env,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        got = []
        lc.subscribe(pong, lambda ch, data: got.append(messages.decode(messages.bglcm.joint_state_t, data)))
        msg = messages.bglcm.joint_state_t()
        msg.utime, msg.seq, msg.num_joints = 123, 7, 2
        msg.q, msg.qd, msg.tau = [0.1, -0.2], [1.0, 2.0], [3.0, 4.0]
        msg.joint_order_hash = messages.joint_order_hash(["a", "b"])
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            lc.publish(ping, msg.encode())
            lc.handle_timeout(100)
        assert got, "no reply from the other process within 10 s"
        assert got[0].seq == 1007 and list(got[0].q) == [0.1, -0.2] and got[0].utime == 123
        assert child.wait(timeout=10) == 0
    finally:
        if child.poll() is None:
            child.kill()
