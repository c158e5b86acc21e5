"""`bgloco --help` lists only sub-commands that work: each one listed has a smoke run here."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from bgloco.tools import cli


def registered_commands() -> list[str]:
    parser = cli.build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return sorted(action.choices)
    return []


# Each registered sub-command must appear here with a quick invocation that exercises it
# for real (its own suite tests it further). A command registered without one fails.
SMOKE = {
    "spy": lambda tmp: ["spy", "--build-only", "--out-dir", str(tmp)],
    "robots": lambda tmp: ["robots", "show", "tello"],
    "harness": lambda tmp: ["harness", "--robot", "tello", "--course", "stairs_5x0.1", "--print-config"],
    "daemon": lambda tmp: ["daemon", "--robot", "tello", "--mode", "realtime", "--duration", "0.2",
                           "--lcm-url", _private_url(), "--quiet"],
    "sim": lambda tmp: ["sim", "--robot", "tello", "--course", "flat", "--duration", "0.5",
                        "--log", str(tmp / "s.lcmlog"), "--summary-json", str(tmp / "s.json"), "--quiet"],
    "log": lambda tmp: ["log", "summary", _tiny_log(tmp)],
    "can-bridge": lambda tmp: ["can-bridge", "--interface", "virtual", "--channel-prefix", "smoke-",
                               "--lcm-url", "memq://", "--duration", "0.2"],
    "bench": lambda tmp: ["bench", "mpc", "--solves", "20", "--json", str(tmp / "b.json")],
}


def _private_url() -> str:
    import random
    return f"udpm://239.255.76.67:{random.randint(20000, 60000)}?ttl=0"


def _tiny_log(tmp) -> str:
    import lcm
    path = str(tmp / "tiny.lcmlog")
    log = lcm.EventLog(path, "w", overwrite=True)
    for i in range(10):
        log.write_event(i * 1000, "BG_TEST", b"x" * 10)
    log.close()
    return path


def test_every_registered_command_has_a_smoke_run():
    assert registered_commands() == sorted(SMOKE)


@pytest.mark.parametrize("name", sorted(SMOKE))
def test_help_of_each_command(name):
    out = subprocess.run([sys.executable, "-m", "bgloco.tools.cli", name, "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "usage:" in out.stdout


@pytest.mark.parametrize("name", sorted(SMOKE))
def test_smoke_run_of_each_command(name, tmp_path):
    if name == "spy":
        import shutil
        if shutil.which("javac") is None:
            pytest.skip("javac not installed")
    assert cli.main(SMOKE[name](tmp_path)) == 0


def test_top_level_help_lists_the_registered_commands():
    out = subprocess.run([sys.executable, "-m", "bgloco.tools.cli", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0
    for name in registered_commands():
        assert name in out.stdout


def test_unknown_command_is_an_error():
    with pytest.raises(SystemExit) as err:
        cli.main(["no-such-command"])
    assert err.value.code == 2
