"""Lockstep runs repeat bit for bit: proxsuite's build per process (bgloco.daemon.qp)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np
import pytest

from bgloco.daemon import qp
from bgloco.tools import daemon_cmd, typed_config

from test_mpc import make_mpc, perturbed_state, solve, walking_schedule


def _plans(n_solves: int = 4):
    """f_W of `n_solves` MPC solves in a row (a cold start, then warm ones) from a fresh ConvexMpc."""
    mpc = make_mpc()
    sch = walking_schedule(n=3)
    out = []
    for k in range(n_solves):
        out.append(solve(mpc, sch, 0.03 * k, perturbed_state((0.4 + 0.02 * k, 0.05, 0.0))).f_W.copy())
    return np.concatenate([f.reshape(-1) for f in out])


def test_the_suite_runs_with_the_plain_build():
    # conftest asks for it: without it the determinism test below measures nothing
    assert os.environ.get(qp.BUILD_ENV) == "plain"
    assert qp.BUILD == qp.PLAIN
    assert qp.lockstep_warning() is None


def test_mpc_plans_repeat_bit_for_bit_whatever_the_heap():
    """The same solves from fresh solver objects, with the heap moved between them (numpy arrays and
    proxsuite solvers of other sizes kept alive), give the same bits. The AVX2 build failed this:
    2 distinct answers in 60 solves of one QP, and 12 distinct plans in 20 runs of seven solves."""
    rng = np.random.default_rng(0)
    keep = []
    first = _plans()
    for trial in range(12):
        keep.append(np.empty(int(rng.integers(1, 4000))))
        keep.append(qp.proxqp.dense.QP(int(rng.integers(3, 60)), 0, int(rng.integers(0, 40)), True))
        again = _plans()
        assert again.tobytes() == first.tobytes(), (
            f"trial {trial}: plans differ by up to {np.abs(again - first).max():.3g} N")


def _build_in_subprocess(value: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != qp.BUILD_ENV}
    if value is not None:
        env[qp.BUILD_ENV] = value
    return subprocess.run([sys.executable, "-c", "from bgloco.daemon import qp; print(qp.BUILD)"],
                          env=env, capture_output=True, text=True, timeout=120)


def test_the_variable_chooses_the_build_and_a_bad_value_is_named():
    plain = _build_in_subprocess("plain")
    assert plain.returncode == 0, plain.stderr
    assert plain.stdout.strip() == qp.PLAIN
    auto = _build_in_subprocess(None)
    assert auto.returncode == 0, auto.stderr
    assert auto.stdout.strip().startswith("proxsuite_pywrap")     # proxsuite's own choice for this CPU
    bad = _build_in_subprocess("avx9")
    assert bad.returncode != 0
    assert "BGLOCO_PROXSUITE_BUILD" in bad.stderr and "'avx9'" in bad.stderr and "'plain'" in bad.stderr


def _args(mode=None, config=None):
    return argparse.Namespace(mode=mode, config=config, robot=None, controller=None, lcm_url=None,
                              duration=None, rt_priority=None, cpus=None, lock_memory=False, cpu_latency_us=None)


def test_the_daemon_asks_for_the_plain_build_in_lockstep(tmp_path):
    """`bgloco daemon` takes the plain build when its config's mode (the --mode flag, else the
    config file's `mode`) is lockstep, read by the daemon's own config loader, before proxsuite
    loads (importing the daemon's modules does not load it); a bad file is the loader's error."""
    lockstep = lambda a: daemon_cmd._config(a).mode == "lockstep"     # noqa: E731 - what main() tests
    assert lockstep(_args("lockstep"))
    assert not lockstep(_args("realtime"))
    assert not lockstep(_args())                                      # the default mode: real time
    cfg = tmp_path / "d.toml"
    cfg.write_text('mode = "lockstep"\n')
    assert lockstep(_args(config=str(cfg)))
    assert not lockstep(_args("realtime", str(cfg)))                  # the flag wins
    cfg.write_text("mode = [broken\n")
    with pytest.raises(typed_config.ConfigError):                     # main() reports it, exit 2
        daemon_cmd._config(_args(config=str(cfg)))
    out = subprocess.run([sys.executable, "-c", "import sys, bgloco.tools.cli, bgloco.daemon.app; "
                          "print('proxsuite' in sys.modules)"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr


def test_a_lockstep_daemon_without_the_plain_build_says_so():
    out = subprocess.run([sys.executable, "-c", "from bgloco.daemon import qp; print(qp.lockstep_warning())"],
                         env={**os.environ, qp.BUILD_ENV: "auto"}, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    if out.stdout.strip() == "None":
        pytest.skip("this CPU has no AVX2: proxsuite's own choice is the plain build")
    assert "may not repeat bit for bit" in out.stdout and "BGLOCO_PROXSUITE_BUILD=plain" in out.stdout


def _lockstep_daemon_stderr(env_value: str | None, private_lcm_url: str) -> str:
    """stderr of `bgloco daemon --mode lockstep` started with $BGLOCO_PROXSUITE_BUILD = env_value
    (None: unset), stopped with SIGINT once it is up (it waits for a harness that never comes)."""
    import signal
    import time

    env = {k: v for k, v in os.environ.items() if k != qp.BUILD_ENV}
    if env_value is not None:
        env[qp.BUILD_ENV] = env_value
    proc = subprocess.Popen([sys.executable, "-m", "bgloco.tools.cli", "daemon", "--robot", "tello", "--mode",
                             "lockstep", "--controller", "stand", "--lcm-url", private_lcm_url, "--quiet"],
                            env=env, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(6.0)                          # imports, the robot models, the loop's start
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return err


def test_bgloco_daemon_in_lockstep_takes_the_plain_build_by_itself(private_lcm_url):
    err = _lockstep_daemon_stderr(None, private_lcm_url)
    assert "may not repeat bit for bit" not in err, err
    auto = _lockstep_daemon_stderr("auto", private_lcm_url)
    if qp.BUILD == qp.PLAIN and "proxsuite build" not in auto and "avx" not in _build_in_subprocess(None).stdout:
        pytest.skip("this CPU has no AVX2: proxsuite's own choice is the plain build")
    assert "may not repeat bit for bit" in auto, auto
