"""The daemon's CPU latency limit (daemon/realtime.py, `--cpu-latency-us`): the kernel's PM QoS
request is a 32-bit number of microseconds written to /dev/cpu_dma_latency and in force while the
file stays open. Tested against a plain file standing in for the device (the real one is root's
and changes the whole machine), and through the daemon's flag, config and the benches' requests."""

from __future__ import annotations

import os
import re
import struct
from pathlib import Path

import pytest

from bgloco.daemon import realtime

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def device(tmp_path, monkeypatch):
    """A plain file in place of /dev/cpu_dma_latency; no request is left held after the test."""
    path = tmp_path / "cpu_dma_latency"
    path.write_bytes(b"")
    monkeypatch.setattr(realtime, "CPU_LATENCY_DEVICE", str(path))
    yield path
    realtime.release_cpu_latency()


def _open_fds_to(path: Path) -> int:
    n = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            n += os.readlink(f"/proc/self/fd/{fd}") == str(path)
        except OSError:
            pass
    return n


def test_the_request_is_an_s32_of_microseconds_held_open_until_released(device):
    line = realtime.request_cpu_latency(0)
    assert line == f"CPU latency limit 0 us ({device}): granted"
    assert device.read_bytes() == struct.pack("i", 0) and len(device.read_bytes()) == 4
    assert realtime.cpu_latency_held() and _open_fds_to(device) == 1
    # a newer request replaces the one held: one open file, the new value written
    realtime.request_cpu_latency(50)
    assert _open_fds_to(device) == 1 and device.read_bytes()[-4:] == struct.pack("i", 50)
    realtime.release_cpu_latency()
    assert not realtime.cpu_latency_held() and _open_fds_to(device) == 0
    realtime.release_cpu_latency()            # releasing twice is harmless


def test_apply_reports_a_refused_or_missing_device_and_runs_on(device, monkeypatch, tmp_path):
    monkeypatch.setattr(realtime, "CPU_LATENCY_DEVICE", str(tmp_path / "absent"))
    lines = realtime.apply(realtime.RealtimeConfig(cpu_latency_us=0))
    assert len(lines) == 1 and "NOT available" in lines[0] and not realtime.cpu_latency_held()

    def refuse(*_a, **_k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(realtime, "CPU_LATENCY_DEVICE", str(device))
    monkeypatch.setattr(os, "open", refuse)
    lines = realtime.apply(realtime.RealtimeConfig(cpu_latency_us=0))
    assert len(lines) == 1 and "NOT permitted" in lines[0] and "99-bgloco-cpu-latency.rules" in lines[0]
    assert not realtime.cpu_latency_held()


def test_off_by_default_and_bad_values_name_the_field():
    assert realtime.RealtimeConfig().cpu_latency_us == -1
    assert realtime.apply(realtime.RealtimeConfig()) == []
    for bad in (-2, realtime.CPU_LATENCY_MAX_US + 1):
        with pytest.raises(ValueError, match=rf"realtime.cpu_latency_us = {bad}: must be -1"):
            realtime.RealtimeConfig(cpu_latency_us=bad)


def test_daemon_flag_and_config_table_set_it(tmp_path):
    from bgloco.tools import daemon_cmd

    p = __import__("argparse").ArgumentParser()
    daemon_cmd.add_arguments(p)
    assert daemon_cmd._config(p.parse_args(["--cpu-latency-us", "0"])).realtime.cpu_latency_us == 0
    assert daemon_cmd._config(p.parse_args([])).realtime.cpu_latency_us == -1
    cfg = tmp_path / "daemon.toml"
    cfg.write_text("[realtime]\ncpu_latency_us = 10\n")
    assert daemon_cmd._config(p.parse_args(["--config", str(cfg)])).realtime.cpu_latency_us == 10
    cfg.write_text("[realtime]\ncpu_latency_us = -5\n")
    with pytest.raises(ValueError, match="cpu_latency_us = -5"):
        daemon_cmd._config(p.parse_args(["--config", str(cfg)]))


def test_daemon_holds_the_request_for_its_loop_only(device):
    import lcm

    from bgloco import robots
    from bgloco.daemon import app
    from bgloco.daemon.controller import make_controller, robot_facts_from_robot

    robot = robot_facts_from_robot(robots.load("tello"))
    config = app.DaemonConfig(robot="tello", mode="realtime", duration_s=0.02,
                              realtime=realtime.RealtimeConfig(cpu_latency_us=0))
    d = app.Daemon(config, robot, make_controller("hold", robot), lcm.LCM("memq://"))
    d.run()
    assert f"CPU latency limit 0 us ({device}): granted" in d.summary().realtime
    assert device.read_bytes() == struct.pack("i", 0)
    assert not realtime.cpu_latency_held()


def test_bench_requests_end_with_the_block(device):
    from bgloco.tools.benchmarks import RealtimeRequests

    with pytest.raises(ValueError, match="--cpu-latency-us -3"):
        RealtimeRequests(cpu_latency_us=-3)
    with pytest.raises(ValueError, match="--cpu-latency-us 2000000001"):
        RealtimeRequests(cpu_latency_us=realtime.CPU_LATENCY_MAX_US + 1)
    with RealtimeRequests(cpu_latency_us=0) as lines:
        assert lines == [f"CPU latency limit 0 us ({device}): granted"] and realtime.cpu_latency_held()
    assert not realtime.cpu_latency_held()


def test_systemd_unit_passes_the_env_files_latency_and_ships_the_udev_rule():
    unit = (REPO / "systemd/bgloco-daemon.service").read_text()
    env = dict(line.split("=", 1) for line in (REPO / "systemd/bgloco.env").read_text().splitlines()
               if line and not line.startswith("#"))
    exec_start = next(line for line in unit.splitlines() if line.startswith("ExecStart="))
    assert "--cpu-latency-us ${BGLOCO_CPU_LATENCY_US}" in exec_start
    assert set(re.findall(r"\$\{(\w+)\}", exec_start)) <= set(env), "ExecStart uses a variable bgloco.env lacks"
    assert int(env["BGLOCO_CPU_LATENCY_US"]) == 0
    rule = (REPO / "systemd/99-bgloco-cpu-latency.rules").read_text()
    assert re.search(r'^KERNEL=="cpu_dma_latency".*GROUP="bgloco".*MODE="0660"', rule, re.M)
