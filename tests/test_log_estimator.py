"""`bgloco log estimator`: the state estimator replayed on a `bgloco sim` log (lockstep, the
daemon's estimates logged every tick): with the controller's own settings the replay gives the
daemon's estimate back exactly; other settings give other estimates, scored against the truth;
bad input is refused with a message that names it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bgloco.tools import log_estimator


@pytest.fixture(scope="module")
def stand_log(tmp_path_factory):
    """1.5 s of the stand controller with a push at 1 s, BG_ESTIMATE at the tick rate."""
    d = tmp_path_factory.mktemp("est_log")
    cfg = d / "daemon.toml"
    cfg.write_text("[rates]\nmonitor_hz = 500.0\n")
    log = d / "stand.lcmlog"
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.sim_cmd", "--robot", "tello", "--controller", "stand",
                        "--duration", "1.5", "--push", "t=1,force=30:0:0,duration=0.1", "--daemon-args",
                        f"--config {cfg}", "--log", str(log), "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return log


def test_replay_with_the_daemons_settings_gives_its_estimate_back(stand_log, tmp_path):
    noisy = tmp_path / "kv.toml"
    noisy.write_text("kin_velocity_noise = 0.5\n")        # 10x the default: trusts the kinematics less
    base = log_estimator.baseline_config("tello", "stand")
    rep = log_estimator.replay(stand_log, {"kv": log_estimator.load_config(noisy, base)})
    assert rep["robot"] == "tello" and rep["controller"] == "stand"
    assert rep["contact_exact"] and rep["ticks"] == 750 and rep["truth_samples"] > 100
    b, kv = rep["replays"]
    assert b["name"] == "baseline" and b["logged_samples"] == 750
    assert b["max_dp_vs_logged"] < 1e-12 and b["max_dv_vs_logged"] < 1e-12, b
    assert b["vel_rms"] < 0.03 and abs(b["z_drift"]) < 0.01, b
    # another setting is another estimate (not a copy of the log), scored against the truth
    assert kv["config"]["kin_velocity_noise"] == 0.5 and kv["max_dv_vs_logged"] > 1e-3, kv
    assert kv["vel_rms"] > b["vel_rms"], (b, kv)
    text = log_estimator.format_report(rep)
    assert "exact" in text and "baseline" in text and "kv" in text


def test_cli_writes_json_and_names_bad_input(stand_log, tmp_path):
    out = tmp_path / "rep.json"
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "estimator", str(stand_log), "--json", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    import json

    rep = json.loads(out.read_text())
    assert rep["replays"][0]["name"] == "baseline" and "machine" in rep
    bad = tmp_path / "bad.toml"
    bad.write_text("kin_velocity_nosie = 0.5\n")
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "estimator", str(stand_log), "--config", str(bad)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "kin_velocity_nosie" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "estimator", str(tmp_path / "none.lcmlog")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no log file" in r.stderr


def test_a_log_without_estimates_is_refused(tmp_path):
    import lcm

    from bgloco.messages import bglcm, channels

    path = tmp_path / "bare.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    imu = bglcm.imu_t()
    imu.quat = [1.0, 0.0, 0.0, 0.0]
    log.write_event(0, channels.IMU, imu.encode())
    log.close()
    with pytest.raises(ValueError, match="no BG_JOINT_STATE"):
        log_estimator.replay(path)
