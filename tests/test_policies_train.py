"""Training bookkeeping that needs neither torch nor stable-baselines3 (policies/train.py)."""

from __future__ import annotations

import csv

from bgloco.policies.train import eval_resume_point

HEADER = ["timesteps", "success_rate", "mean_return", "mean_length", "wall_s"]


def _eval_csv(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(HEADER)
        w.writerows(rows)
    return path


def test_a_fresh_run_evaluates_at_the_next_multiple(tmp_path):
    assert eval_resume_point(tmp_path / "eval.csv", 0, 25_000) == (25_000, 0.0)
    assert eval_resume_point(_eval_csv(tmp_path / "e.csv", []), 0, 25_000) == (25_000, 0.0)


def test_a_run_resumed_before_its_last_evaluation_skips_the_rows_it_has(tmp_path):
    """Checkpoint at 399 984 samples, last row at 400 008 (the run was stopped after it): the
    resumed run's first evaluation is 425 000 (not 400 000 again), its wall time goes on."""
    p = _eval_csv(tmp_path / "eval.csv", [(375_000, 0.0, -3.0, 4.0, 2500.0), (400_008, 0.02, -1.2, 4.8, 2710.2)])
    assert eval_resume_point(p, 399_984, 25_000) == (425_000, 2710.2)
    # resumed past the last row (the CSV is older than the checkpoint): the next multiple
    assert eval_resume_point(p, 410_000, 25_000) == (425_000, 2710.2)
    assert eval_resume_point(p, 430_000, 25_000) == (450_000, 2710.2)


def test_the_nominal_speed_reaches_every_training_env():
    """`--v-nominal` sets the velocity reward of the envs the workers build: its peak moves there,
    and b scales as 1 / v_nominal^2, so standing still earns the same small part of the reward
    (exp(-4)) at 0.5 m/s as at 1 m/s."""
    import math

    import numpy as np
    import pytest

    pytest.importorskip("stable_baselines3")
    from bgloco.policies.train import TrainConfig, env_config, make_vec_env

    assert env_config(TrainConfig()).vel_b == 4.0
    env = make_vec_env(2, 1, 0, "dummy", env_config(TrainConfig(v_nominal=0.5)))
    try:
        for e in env.envs:
            inner = e.unwrapped
            assert inner.config.v_nominal == 0.5 and inner.config.vel_b == 16.0
            x = np.zeros(6)
            assert math.isclose(inner.reward_vel(x), math.exp(-4.0))
            x[3] = 0.5
            assert inner.reward_vel(x) == 1.0
    finally:
        env.close()
    assert env_config(TrainConfig(v_nominal=0.5, vel_b=3.0)).vel_b == 3.0


def test_train_refuses_a_nominal_speed_the_policy_cannot_command(capsys):
    from bgloco.tools import cli

    for bad in ("0", "-0.5", "2.0"):
        assert cli.main(["train", "--steps", "24", "--v-nominal", bad]) == 2
        err = capsys.readouterr().err
        assert "--v-nominal" in err and "v_des range" in err


def test_train_refuses_a_kinematic_box_without_room(capsys):
    """--kin-x-half / --kin-z-top are checked before the training extra (CI has no torch)."""
    from bgloco.tools import cli

    for flag, bad in (("--kin-x-half", "0"), ("--kin-x-half", "-0.1"), ("--kin-z-top", "0.3"),
                      ("--kin-reach", "0"), ("--kin-reach", "-0.4")):
        assert cli.main(["train", "--steps", "24", flag, bad]) == 2
        assert flag in capsys.readouterr().err


def test_the_kinematic_box_reaches_the_env_config():
    from bgloco.policies.train import TrainConfig, env_config

    cfg = env_config(TrainConfig(kin_x_half=0.16, kin_z_top=0.625, kin_reach=0.46))
    assert (cfg.kin_x_half, cfg.kin_z_top, cfg.kin_reach) == (0.16, 0.625, 0.46)
    assert env_config(TrainConfig()).kin_x_half is None
