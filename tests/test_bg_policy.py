"""The daemon's BG-policy planner sees what the 2D world shows the policy (same bytes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bgloco.daemon.bg_policy import BgPolicyPlanner, policy_observation
from bgloco.daemon.footholds import HeightMapLine
from bgloco.daemon.gait import BgAction, Gait
from bgloco.policies.action import encode_action
from bgloco.policies.env2d import Env2d, Env2dConfig
from bgloco.sim_harness import courses


def _quiet_env(seed: int, course_seed: int) -> Env2d:
    env = Env2d(Env2dConfig(obs_noise=(0.0,) * 6))
    env.reset(seed=seed, options={"course": courses.generate(course_seed, purpose="validation")})
    return env


def _line_for(env: Env2d, yaw: float, y0: float, res: float = 0.05, n: int = 60) -> HeightMapLine:
    """A BG_HEIGHTMAP line along `yaw` whose samples lie on the stance foot + k res (k = 0..n-1),
    read from the env's course (world x of the 2D course = distance along the line)."""
    x_r = env.feet_W[1, 0]
    c, s = math.cos(yaw), math.sin(yaw)
    heights = env.course.height_at(x_r + res * np.arange(n))
    origin = np.array([x_r * c - y0 * s, x_r * s + y0 * c])  # the stance foot's (x_r, y0) in H, rotated
    return HeightMapLine(origin, yaw, res, heights), origin, (c, s)


def _daemon_obs(env: Env2d, yaw: float, y0: float):
    line, origin, (c, s) = _line_for(env, yaw, y0)
    x_r = env.feet_W[1, 0]

    def world(x_h, z):  # a point at distance x_h along the heading through the stance foot
        d = x_h - x_r
        return np.array([origin[0] + d * c, origin[1] + d * s, z])

    x = env.x
    p_WC = world(x[0], x[1])
    v_WC = np.array([x[3] * c, x[3] * s, x[4]])
    stance = world(env.feet_W[1, 0], env.feet_W[1, 1])
    return policy_observation(p_WC, v_WC, x[2], x[5], stance, line)


@pytest.mark.parametrize("course_seed", [3, 7, 11])
def test_env_and_daemon_observations_are_the_same_bytes(course_seed):
    env = _quiet_env(seed=course_seed, course_seed=course_seed)
    for k in range(4):  # walk a few steps so the state, the stance foot and the terrain ahead vary
        obs_env = env._observe()
        obs_daemon = _daemon_obs(env, yaw=0.0, y0=0.0)
        assert obs_daemon.dtype == obs_env.dtype == np.float32
        assert obs_daemon.tobytes() == obs_env.tobytes(), f"step {k}: {obs_env} != {obs_daemon}"
        _, _, term, trunc, _ = env.step(encode_action(BgAction(0.5, 0.15, 0.3, Gait.WALK)))
        if term or trunc:
            break


def test_daemon_observation_is_the_same_along_any_heading():
    env = _quiet_env(seed=5, course_seed=5)
    ref = env._observe()
    for yaw, y0 in ((0.7, -1.2), (-2.5, 3.0), (math.pi, 0.4)):
        o = _daemon_obs(env, yaw, y0)
        np.testing.assert_allclose(o, ref, atol=1e-6)  # rotation rounding only
        np.testing.assert_array_equal(o[6:], ref[6:])  # the terrain samples exactly


def test_terrain_ahead_reaches_the_observation():
    # a 0.3 m gap 0.4 m ahead of the stance foot reads -1 in the samples over it
    course = courses.Course("g", (courses.Flat(0.7), courses.Gap(0.3), courses.Flat(3.0)))
    env = Env2d(Env2dConfig(obs_noise=(0.0,) * 6), course=course)
    env.reset(seed=0)
    x_r = env.feet_W[1, 0]
    obs = _daemon_obs(env, 0.3, 0.0)
    ahead = x_r + 0.05 * np.arange(1, 21)
    in_gap = (ahead > 0.7 + 1e-9) & (ahead < 1.0 - 1e-9)
    assert in_gap.any()
    np.testing.assert_array_equal(obs[6:][in_gap], -1.0)
    np.testing.assert_array_equal(obs[6:][ahead < 0.7 - 1e-9], 0.0)


def test_planner_without_a_policy_file_says_what_to_do(tmp_path):
    with pytest.raises(FileNotFoundError, match="bgloco train"):
        BgPolicyPlanner(tmp_path / "missing.onnx")


def test_the_robot_configs_height_shift_reaches_the_policy_observation():
    """robots/<name>/config.toml [policy] obs_height_shift is added to the observed CoM height (the
    seed paper: -0.25 m for Digit) and to nothing else; the walk controller builds Digit's planner
    with it, Tello's with none."""
    from bgloco import robots
    from bgloco.daemon.footholds import HeightMapLine
    from bgloco.daemon.planner import PlannerObs
    from bgloco.daemon.schedule import Foothold
    from bgloco.daemon.walk import make_planner

    line = HeightMapLine(np.zeros(2), 0.0, 0.05, np.zeros(60))
    obs = PlannerObs(t=0.3, p_WC=np.array([0.05, 0.0, 0.95]), v_WC=np.array([0.3, 0.0, 0.0]), yaw=0.0,
                     stance_left=Foothold([0.0, 0.15, 0.0], 0.0), stance_right=Foothold([0.0, -0.15, 0.0], 0.0),
                     v_nominal=0.5, pitch=0.02, pitch_rate=-0.1)
    plain, shifted = BgPolicyPlanner(), BgPolicyPlanner(height_shift=-0.25)
    a, b = plain.plan(obs, line), shifted.plan(obs, line)
    o0, o1 = plain.last_observation, shifted.last_observation
    assert o1[1] == pytest.approx(o0[1] - 0.25, abs=1e-6)
    np.testing.assert_array_equal(np.delete(o1, 1), np.delete(o0, 1))
    assert a != b          # the policy answers a shorter robot differently
    for name, shift in (("digit", -0.25), ("tello", 0.0)):
        cfg = robots.load(name).config
        assert make_planner("bg_policy", 0.1, 0.1, None, cfg.policy.obs_height_shift).height_shift == shift
    from bgloco.daemon.controller import robot_facts_from_robot
    from bgloco.daemon.walk import WalkConfig, WalkController

    digit = robots.load("digit")
    ctrl = WalkController(robot_facts_from_robot(digit), digit, WalkConfig(planner="bg_policy"))
    assert ctrl.planner.height_shift == -0.25
    with pytest.raises(ValueError, match="obs_height_shift"):
        BgPolicyPlanner(height_shift=float("nan"))


def test_the_walk_under_the_policy_takes_the_robot_configs_adjustments(tmp_path, monkeypatch):
    """robots/tello/config.toml [policy]: while the BG-policy plans, the walk goes 6 cm below standing
    and the MPC keeps the CoM within the policy's 2D kinematic box (from its metadata); the scripted
    planner's walk keeps its own settings."""
    import json

    from bgloco import robots
    from bgloco.daemon.bg_policy import SHIPPED_POLICY, policy_box_half
    from bgloco.daemon.controller import robot_facts_from_robot
    from bgloco.daemon.walk import WalkConfig, WalkController

    tello = robots.load("tello")
    box = json.loads(SHIPPED_POLICY.with_suffix(".json").read_text())["srbd"]["kin_x_hi"]
    ctrl = WalkController(robot_facts_from_robot(tello), tello, WalkConfig(planner="bg_policy"))
    assert ctrl.config.com_height_drop == 0.06 and ctrl.config.mpc.kin_x_half == box
    base = WalkController(robot_facts_from_robot(tello), tello, WalkConfig(planner="scripted"))
    assert base.config.com_height_drop == WalkConfig().com_height_drop and base.config.mpc.kin_x_half == 0.0
    assert base.com_height - ctrl.com_height == pytest.approx(0.06 - WalkConfig().com_height_drop)
    # the box of a policy trained in a narrower one is that one; a metadata without a box is an error
    meta = tmp_path / "p.json"
    meta.write_text(json.dumps({"srbd": {"kin_x_lo": -0.2, "kin_x_hi": 0.2}, "training": {"kin_x_half": 0.16}}))
    assert policy_box_half(tmp_path / "p.onnx") == 0.16
    meta.write_text(json.dumps({"srbd": {"kin_x_lo": -0.1, "kin_x_hi": 0.2}}))
    with pytest.raises(ValueError, match="symmetric"):
        policy_box_half(tmp_path / "p.onnx")
    with pytest.raises(ValueError, match="no readable metadata"):
        policy_box_half(tmp_path / "none.onnx")
