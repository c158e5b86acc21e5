"""`bgloco --help` lists only sub-commands that work: each one listed has a smoke run here."""

from __future__ import annotations

import argparse
import os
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
    "train": lambda tmp: ["train", "--steps", "24", "--n-envs", "2", "--n-procs", "1",
                          "--eval-freq", "1000000", "--out", str(tmp / "train")],
    "export": lambda tmp: ["export", _tiny_model(tmp), "--out", str(tmp / "p.onnx")],
    "eval2d": lambda tmp: ["eval2d", "--model", _tiny_onnx(tmp), "--episodes", "2",
                           "--json", str(tmp / "e.json")],
    "eval-adapt": lambda tmp: ["eval-adapt", "--distances", "1.5", "--plot", str(tmp / "a.png"),
                               "--json", str(tmp / "a.json")],
    "eval": lambda tmp: ["eval", "--courses", "1", "--min-speed", "100", "--slack", "0.3",
                         "--json", str(tmp / "ev.json")],
    "eval-compare": lambda tmp: ["eval-compare", "--base", _eval_json(tmp / "a.json", True),
                                 "--new", _eval_json(tmp / "b.json", False), "--json", str(tmp / "c.json")],
    "bench": lambda tmp: ["bench", "mpc", "--solves", "20", "--json", str(tmp / "b.json")],
}


_TRAINED: dict[str, str] = {}


def _eval_json(path, success: bool) -> str:
    """A one-run `bgloco eval --json` result (for eval-compare's smoke run)."""
    import json
    path.write_text(json.dumps({"benchmark": "eval_courses", "robot": "tello", "course": "gap_0.3",
                                "planner": "scripted", "runs": [{"seed": 0, "success": success}]}))
    return str(path)


def _has_torch() -> bool:
    import importlib.util
    return importlib.util.find_spec("torch") is not None and importlib.util.find_spec("stable_baselines3") is not None


def _tiny_model(tmp) -> str:
    """A 24-sample SAC model (made once per test session), for the export/eval2d smoke runs."""
    if "zip" not in _TRAINED:
        out = tmp / "tiny_train"
        assert cli.main(["train", "--steps", "24", "--n-envs", "2", "--n-procs", "1",
                         "--eval-freq", "1000000", "--out", str(out)]) == 0
        _TRAINED["zip"] = str(out / "last_model.zip")
    return _TRAINED["zip"]


def _tiny_onnx(tmp) -> str:
    if "onnx" not in _TRAINED:
        path = tmp / "tiny.onnx"
        assert cli.main(["export", _tiny_model(tmp), "--out", str(path)]) == 0
        _TRAINED["onnx"] = str(path)
    return _TRAINED["onnx"]


def _private_url() -> str:
    from bgloco.tools.sim_cmd import private_url
    return private_url()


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
    if name in ("train", "export", "eval2d") and not _has_torch():
        if name == "train":  # without the training extra: a clear error, exit 2
            assert cli.main(SMOKE[name](tmp_path)) == 2
        pytest.skip("the training extra (torch, stable-baselines3) is not installed: make train-deps")
    environ_before = _bgloco_environ()
    assert cli.main(SMOKE[name](tmp_path)) == 0
    # a command run inside a process leaves bgloco's variables as it found them (the real-time
    # daemon had left $BGLOCO_WALK_MPC = "process": later in-process lockstep walks then ran their
    # MPC in a worker process, out of step with simulated time). Libraries set their own on import.
    assert _bgloco_environ() == environ_before


def _bgloco_environ() -> dict:
    return {k: v for k, v in os.environ.items() if k.startswith("BGLOCO_")}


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


def test_bench_mpc_times_the_kinematic_box_against_the_plain_mpc_in_one_process(tmp_path, capsys):
    import json

    from bgloco.tools import cli

    out = tmp_path / "b.json"
    assert cli.main(["bench", "mpc", "--solves", "20", "--kin-x-half", "0.2", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["kin_box"]["kin_x_half"] == 0.2 and d["kin_box"]["n_solves"] == d["n_solves"] == 19
    assert d["kin_box_ratio"]["median_ms"] == d["kin_box"]["median_ms"] / d["median_ms"]
    assert "machine" in d
    assert cli.main(["bench", "mpc", "--solves", "20", "--kin-x-half", "0"]) == 2
    assert "--kin-x-half" in capsys.readouterr().err


def test_eval_refuses_harness_args_the_harness_would_refuse(tmp_path):
    """`bgloco eval --harness-args` is parsed as `bgloco harness` parses it before any run: a bad
    value names the flag and its choices, exit 2, and no JSON is written."""
    out = tmp_path / "e.json"
    for bad, words in (("--perception-frame map", ("--perception-frame", "'world'")),
                       ("--bogus 1", ("--bogus",))):
        r = subprocess.run([sys.executable, "-m", "bgloco.tools.cli", "eval", "--courses", "1",
                            "--harness-args", bad, "--json", str(out)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert all(w in r.stderr for w in words), r.stderr
        assert not out.exists()
    from bgloco.tools.eval_cmd import _check_harness_args
    _check_harness_args(("--perception-frame", "odometry"))       # a good one passes
