"""systemd: every unit passes `systemd-analyze verify`; the daemon and the harness speak sd_notify.

verify: each unit is copied to a temporary folder with its ExecStart program
(/opt/bgloco/venv/bin/bgloco, which does not exist on a build machine, and verify checks
that the program is executable) replaced by this venv's `bgloco`, and EnvironmentFile=
pointed at the repository's systemd/bgloco.env. Nothing else is changed. `--man=no` stops
verify from looking up man pages for Documentation=; the user `bgloco` need not exist
(verify does not resolve User=). verify exits 0 on some warnings (an unknown key is
"ignoring"), so any line on its output that names one of our units fails the test too.
Skipped where systemd-analyze is absent.

notify: a fake NOTIFY_SOCKET (an AF_UNIX datagram socket bound by the test) with
WATCHDOG_USEC set; a real `bgloco daemon` (real time, no harness: it ticks, damping) must
send READY=1 and then WATCHDOG=1 at about WATCHDOG_USEC / 2; a stall injected in the loop
(the daemon's test hook) must stop the pings for as long as it lasts.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
UNITS = sorted((REPO / "systemd").glob("*.service"))
VENV_BGLOCO = Path(sys.executable).with_name("bgloco")
INSTALLED = "/opt/bgloco/venv/bin/bgloco"


def private_url() -> str:
    from bgloco.tools.sim_cmd import private_url as url
    return url()


def test_the_three_units_and_the_env_file_exist():
    names = {u.name for u in UNITS}
    assert names == {"bgloco-daemon.service", "bgloco-can-bridge.service", "bgloco-harness.service"}
    env = dict(line.split("=", 1) for line in (REPO / "systemd/bgloco.env").read_text().splitlines()
               if line and not line.startswith("#"))
    assert {"LCM_DEFAULT_URL", "BGLOCO_ROBOT", "BGLOCO_HOME"} <= set(env)
    assert env["LCM_DEFAULT_URL"].endswith("ttl=0")
    for unit in UNITS:
        text = unit.read_text()
        for key in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "User=bgloco",
                    "LimitRTPRIO=", "LimitMEMLOCK=", "EnvironmentFile=/etc/bgloco/bgloco.env",
                    f"ExecStart={INSTALLED} "):
            assert key in text, f"{unit.name}: no {key}"
    assert "ExecStart=/opt/bgloco/venv/bin/bgloco can-bridge --robot ${BGLOCO_ROBOT}" in \
        (REPO / "systemd/bgloco-can-bridge.service").read_text()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_unit_passes_systemd_analyze_verify(unit, tmp_path):
    assert VENV_BGLOCO.is_file(), f"no console script {VENV_BGLOCO}"
    text = unit.read_text()
    assert INSTALLED in text
    copy = tmp_path / unit.name
    copy.write_text(text.replace(INSTALLED, str(VENV_BGLOCO)).replace(
        "EnvironmentFile=/etc/bgloco/bgloco.env", f"EnvironmentFile={REPO / 'systemd/bgloco.env'}"))
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(copy)], capture_output=True,
                       text=True, timeout=60, env=dict(os.environ, SYSTEMD_LOG_LEVEL="notice"))
    out = r.stdout + r.stderr
    ours = [line for line in out.splitlines() if unit.name in line or str(copy) in line]
    assert r.returncode == 0 and not ours, out


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_verify_would_catch_a_broken_unit(tmp_path):
    """The check above can fail: a misspelt key and a missing program are reported."""
    text = (REPO / "systemd/bgloco-daemon.service").read_text().replace("Type=notify", "Type=notfy")
    copy = tmp_path / "bgloco-daemon.service"
    copy.write_text(text)  # program path left at /opt/bgloco/... (absent here)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(copy)], capture_output=True,
                       text=True, timeout=60)
    out = r.stdout + r.stderr
    assert "notfy" in out
    if not Path(INSTALLED).exists():
        assert r.returncode != 0 and "not executable" in out


class FakeSystemd:
    """An AF_UNIX datagram socket standing in for systemd's notify socket."""

    def __init__(self, path: Path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.received: list[tuple[float, str]] = []   # (monotonic time, datagram)

    def pump(self, until: float) -> None:
        while time.monotonic() < until:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            self.received.append((time.monotonic(), data.decode()))

    def times(self, key: str) -> list[float]:
        return [t for t, d in self.received if key in d.split("\n")]

    def close(self):
        self.sock.close()


def _env(sock_path: Path, watchdog_usec: int | None) -> dict:
    env = dict(os.environ, NOTIFY_SOCKET=str(sock_path), LCM_DEFAULT_URL=private_url())
    env.pop("WATCHDOG_PID", None)
    if watchdog_usec:
        env["WATCHDOG_USEC"] = str(watchdog_usec)
    return env


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_daemon_sends_ready_then_watchdog_from_the_loop_and_stops_while_stalled(tmp_path):
    fake = FakeSystemd(tmp_path / "notify.sock")
    config = tmp_path / "daemon.toml"
    # TEST HOOK: one tick at t = 1.5 s sleeps 0.8 s (the loop is hung for that long)
    config.write_text("debug_stall_at_s = 1.5\ndebug_stall_s = 0.8\n")
    summary = tmp_path / "daemon.json"
    proc = subprocess.Popen([str(VENV_BGLOCO), "daemon", "--mode", "realtime", "--config", str(config),
                             "--duration", "3.0", "--summary-json", str(summary)],
                            env=_env(fake.path, 100_000), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 40   # the daemon ends itself after 3 s of loop time
        while proc.poll() is None and time.monotonic() < deadline:
            fake.pump(time.monotonic() + 0.2)
        fake.pump(time.monotonic() + 0.2)
        out = proc.communicate(timeout=20)[0]
    finally:
        _stop(proc)
        fake.close()
    assert proc.returncode == 0, out
    ready, pings = fake.times("READY=1"), fake.times("WATCHDOG=1")
    assert len(ready) == 1, fake.received
    assert pings and ready[0] <= pings[0], fake.received
    # 3 s at one ping per 50 ms (WATCHDOG_USEC / 2), less the 0.8 s stall: about 44
    assert 25 <= len(pings) <= 70, len(pings)
    gaps = sorted(b - a for a, b in zip(pings, pings[1:]))
    assert gaps[-1] >= 0.7, gaps[-5:]          # no ping while the loop was stalled
    assert gaps[-2] < 0.4, gaps[-5:]           # and regular pings otherwise
    assert fake.times("STOPPING=1"), fake.received
    assert any("STATUS=bgloco daemon" in d for _t, d in fake.received)


def _run_under_fake_systemd(tmp_path, args, watchdog_usec):
    """Run `bgloco ARGS` with a fake NOTIFY_SOCKET until it exits; (FakeSystemd, returncode, output)."""
    fake = FakeSystemd(tmp_path / "notify.sock")
    proc = subprocess.Popen([str(VENV_BGLOCO), *args], env=_env(fake.path, watchdog_usec),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < deadline:
            fake.pump(time.monotonic() + 0.2)
        fake.pump(time.monotonic() + 0.2)
        out = proc.communicate(timeout=20)[0]
    finally:
        _stop(proc)
        fake.close()
    return fake, proc.returncode, out


def test_daemon_without_watchdog_usec_sends_ready_but_no_pings(tmp_path):
    fake, rc, out = _run_under_fake_systemd(
        tmp_path, ["daemon", "--mode", "realtime", "--duration", "1.0", "--quiet"], None)
    assert rc == 0, out
    assert len(fake.times("READY=1")) == 1 and not fake.times("WATCHDOG=1"), fake.received


def test_harness_sends_ready_when_it_publishes(tmp_path):
    fake = FakeSystemd(tmp_path / "notify.sock")
    env = _env(fake.path, 1_000_000)
    url = env["LCM_DEFAULT_URL"]
    import lcm

    lc = lcm.LCM(url)
    first_state: list[float] = []
    lc.subscribe("BG_JOINT_STATE", lambda _c, _d: first_state.append(time.monotonic()))
    # lockstep with no daemon: it publishes its first period and re-sends it every 0.2 s
    proc = subprocess.Popen([str(VENV_BGLOCO), "harness", "--mode", "lockstep", "--duration", "1",
                             "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not (fake.times("READY=1") and fake.times("WATCHDOG=1")):
            fake.pump(time.monotonic() + 0.1)
            lc.handle_timeout(0)
            if proc.poll() is not None:
                break
        while lc.handle_timeout(50) > 0:
            pass
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out = proc.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0]
        fake.close()
    ready = fake.times("READY=1")
    assert len(ready) == 1, (fake.received, out)
    assert first_state, out
    # READY=1 goes out with the first publish, not before the harness is up
    assert abs(ready[0] - first_state[0]) < 0.5
    assert fake.times("WATCHDOG=1"), fake.received


def test_can_bridge_sends_ready_and_watchdog_from_its_cycle(tmp_path):
    fake, rc, out = _run_under_fake_systemd(
        tmp_path, ["can-bridge", "--interface", "virtual", "--channel-prefix", "sd-", "--lcm-url", "memq://",
                   "--duration", "1.0"], 100_000)
    assert rc == 0, out
    ready, pings = fake.times("READY=1"), fake.times("WATCHDOG=1")
    assert len(ready) == 1 and len(pings) >= 5, fake.received
