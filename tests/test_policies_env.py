"""The 2D world's step follows Algorithm 1; observation and action coding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bgloco.daemon.gait import BgAction, Gait
from bgloco.policies import to2d
from bgloco.policies.action import decode_action, encode_action
from bgloco.policies.env2d import Env2d, Env2dConfig
from bgloco.policies.observation import HEIGHT_OFFSETS, OBS_DIM, build_observation
from bgloco.sim_harness import courses


class SpySolver:
    """Wraps the fast TO; records calls; can be told to fail."""

    def __init__(self, inner, fail=False):
        self.inner, self.fail, self.calls = inner, fail, []

    def solve(self, problem):
        self.calls.append(problem)
        sol = self.inner.solve(problem)
        return dataclasses.replace(sol, success=False) if self.fail else sol


@pytest.fixture(scope="module")
def fast():
    return to2d.SqpTO()


GAP_COURSE = courses.Course("gap", (courses.Flat(1.0), courses.Gap(0.3), courses.Flat(5.0)))
WALK = BgAction(0.6, 0.2, 0.4, Gait.WALK)


def _env(fast, fail=False, **cfg):
    spy = SpySolver(fast, fail)
    return Env2d(Env2dConfig(**cfg), solver=spy, course=GAP_COURSE), spy


def test_step_into_a_gap_is_done_without_a_to(fast):
    env, spy = _env(fast)
    env.reset(seed=0)
    x_r = env.feet_W[1, 0]
    act = BgAction(1.2, 1.15 - x_r, 1.0, Gait.WALK)  # left foot centre in the gap (1.0-1.3)
    assert decode_action(encode_action(act)).step_x_left == pytest.approx(act.step_x_left)
    obs, r, term, trunc, info = env.step(encode_action(act))
    assert term and not trunc and info["violate"]
    assert r == -10.0 and info["r_fail"] == -10.0
    assert spy.calls == []


def test_foot_across_an_edge_is_a_violation(fast):
    env, _ = _env(fast)
    env.reset(seed=0)
    x_r = env.feet_W[1, 0]
    _, r, term, _, info = env.step(encode_action(BgAction(0.8, 0.2, 1.0 - x_r, Gait.WALK)))
    assert term and info["violate"] and r == -10.0


def test_failed_to_is_done_with_penalty(fast):
    env, spy = _env(fast, fail=True)
    env.reset(seed=0)
    x_before = env.x.copy()
    _, r, term, _, info = env.step(encode_action(WALK))
    assert len(spy.calls) == 1 and term and info["to_failed"] and r == -10.0
    np.testing.assert_array_equal(env.x, x_before)


def test_step_runs_algorithm_1_and_logs_each_reward_term(fast):
    env, spy = _env(fast)
    env.reset(seed=1)
    feet0 = env.feet_W.copy()
    x0 = env.x.copy()
    obs, r, term, trunc, info = env.step(encode_action(WALK))
    assert not term and not trunc and not info["violate"] and not info["to_failed"]
    (p,) = spy.calls
    # contact locations from the action in the stance frame, heights from the terrain
    np.testing.assert_allclose(p.feet_W[0, 1], [feet0[1, 0] + 0.2, 0.0], atol=1e-6)
    np.testing.assert_allclose(p.feet_W[1, 1], [feet0[1, 0] + 0.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(p.feet_W[:, 0], feet0)
    assert p.gait == Gait.WALK
    np.testing.assert_allclose(p.x0, x0)
    np.testing.assert_allclose(p.x_des[:, 3], 0.6, atol=1e-6)  # reference from v_des
    c = env.config
    for k in ("r_vel", "r_opt", "r_gait"):
        assert np.isfinite(info[k])
    assert r == pytest.approx(c.w_vel * info["r_vel"]
                              + info["r_vel"] * (c.w_opt * info["r_opt"] + c.w_gait * info["r_gait"]))
    assert info["r_vel"] == pytest.approx(np.exp(-c.vel_b * (env.x[3] - 1.0) ** 2))
    assert info["r_opt"] == pytest.approx(min(0.1 / (info["to_cost"] / 12), 1.0))
    assert info["r_gait"] == 1.0  # walking on flat ground is the proper gait
    np.testing.assert_allclose(env.feet_W[1], p.feet_W[1, 1])


def test_noise_only_on_the_observation(fast):
    env, spy = _env(fast)
    env.reset(seed=2)
    obs, *_ = env.step(encode_action(WALK))
    sol = fast.solve(spy.calls[0])
    np.testing.assert_allclose(env.x, sol.X[-1], atol=1e-9)  # the true state: no noise
    clean = build_observation(env.x[0:2], env.x[3:5], env.x[2], env.x[5], env.feet_W[1],
                              env.course.height_at)
    assert np.max(np.abs(obs[:6] - clean[:6])) > 1e-4  # the observation is noisy
    np.testing.assert_array_equal(obs[6:], clean[6:])
    quiet, spy2 = _env(fast, obs_noise=(0.0,) * 6)
    quiet.reset(seed=2)
    obs2, *_ = quiet.step(encode_action(WALK))
    np.testing.assert_allclose(obs2, build_observation(quiet.x[0:2], quiet.x[3:5], quiet.x[2],
                                                       quiet.x[5], quiet.feet_W[1],
                                                       quiet.course.height_at), atol=1e-6)


def test_standing_still_earns_nothing_but_moving_on_does(fast):
    env, _ = _env(fast)
    env.reset(seed=0)
    # gated (default): the TO and gait terms count only as much as the velocity term
    assert env.combine(0.0, 1.0, 1.0) == 0.0
    assert env.combine(1.0, 1.0, 1.0) == pytest.approx(2.0 + 0.5 + 0.5)
    plain, _ = _env(fast, gate_by_velocity=False)  # the paper's plain sum
    assert plain.combine(0.0, 1.0, 1.0) == pytest.approx(1.0)


def test_gait_reward_prefers_leap_over_a_gap(fast):
    env, _ = _env(fast)
    env.reset(seed=0)
    assert env.reward_gait(Gait.LEAP, 0.8, 1.5) == 1.0
    assert env.reward_gait(Gait.WALK, 0.8, 1.5) == 0.0
    assert env.reward_gait(Gait.WALK, 2.0, 2.5) == 1.0


def test_build_observation_layout():
    h = lambda xs: np.where(np.asarray(xs) > 1.25, 0.1, 0.0)  # noqa: E731 - a 0.1 m step at x = 1.25
    obs = build_observation([1.1, 0.7], [0.9, -0.1], 0.05, -0.2, [1.0, 0.0], h)
    assert obs.dtype == np.float32 and obs.shape == (OBS_DIM,)
    np.testing.assert_allclose(obs[:6], [0.1, 0.7, 0.05, 0.9, -0.1, -0.2], rtol=1e-6)
    expect = np.where(1.0 + HEIGHT_OFFSETS > 1.25, 0.1 / 0.5, 0.0)
    np.testing.assert_allclose(obs[6:], expect, rtol=1e-6)
    gap = build_observation([0, 0.7], [0, 0], 0, 0, [0, 0.2], lambda xs: np.full_like(xs, -np.inf))
    np.testing.assert_array_equal(gap[6:], -1.0)


def test_action_decoding_and_gait_thresholds():
    assert decode_action([0, 0, 0, -0.9]).gait == Gait.LEAP
    assert decode_action([0, 0, 0, 0.0]).gait == Gait.WALK
    assert decode_action([0, 0, 0, 0.9]).gait == Gait.JUMP
    # the zero action is the steady walk at 0.75 m/s: right foot 0.6 s x 0.75 m/s ahead, left half-way
    z = decode_action([0, 0, 0, 0])
    assert (z.v_des, z.step_x_right, z.step_x_left) == pytest.approx((0.75, 0.45, 0.225))
    a = decode_action([-1, 1, -1, 5])  # clipped
    assert a.v_des == pytest.approx(0.0) and a.step_x_right == pytest.approx(-0.4) and a.gait == Gait.JUMP
    assert a.step_x_left == pytest.approx(0.5 * -0.4 + 0.4)
    # the widest gap (0.35 m) plus a foot (0.15 m) is within reach of both feet
    far = decode_action([1, 1, 1, -1])
    assert far.step_x_right >= 0.5 + 0.35 and far.step_x_left >= 0.5 + 0.35 and far.gait == Gait.LEAP
    act = BgAction(0.9, 0.3, 0.55, Gait.LEAP)
    b = decode_action(encode_action(act))
    assert (b.v_des, b.step_x_left, b.step_x_right, b.gait) == pytest.approx(
        (act.v_des, act.step_x_left, act.step_x_right, act.gait))


def test_reset_is_seeded(fast):
    env, _ = _env(fast)
    o1, _ = env.reset(seed=5)
    o2, _ = env.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)


def test_daemon_side_modules_do_not_import_torch():
    import subprocess
    import sys

    code = ("import sys; import bgloco.policies.runtime, bgloco.policies.observation, "
            "bgloco.policies.action, bgloco.policies.env2d, bgloco.policies.evaluate; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_reaching_the_end_is_a_truncation_with_success(fast):
    flat = courses.Course("flat", (courses.Flat(3.0),))  # no obstacle: the goal is behind the start
    env = Env2d(solver=fast, course=flat)
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(encode_action(WALK))
    assert info["success"] and trunc and not term and r > 0


def _kin_offsets(problem, sol):
    """(n, 2) CoM minus foot centre (x, z) at every knot the TO's kinematic box binds."""
    out = []
    for k, j, h in to2d.gait_plan(problem.gait).kin:
        f = problem.feet_W[j, h]
        out.append((sol.X[k, 0] - f[0], sol.X[k, 1] - f[1]))
    return np.array(out)


def _moving_walk(cfg: Env2dConfig, act: BgAction, v0: float = 0.8):
    """One walk step from v0 on flat ground (CoM over the right foot, left foot 10 cm behind):
    (info, the TO problem, its solution)."""
    env = Env2d(cfg, course=courses.Course("flat", (courses.Flat(8.0),)))
    calls = []
    inner = env.solver.solve
    env.solver.solve = lambda p: calls.append((p, inner(p))) or calls[-1][1]
    env.reset(seed=3)
    env.x[0], env.x[3] = 0.3, v0
    env.feet_W[:, 0] = (0.2, 0.3)
    *_, info = env.step(encode_action(act))
    return (info, *calls[-1])


def test_a_narrower_kinematic_box_is_the_one_the_to_keeps():
    """`kin_x_half` / `kin_z_top` replace the robot's box in the TO (its corners lie beyond the
    leg's reach): a steady 0.8 m/s walk, feasible in the robot's box (the CoM goes 0.219 m from a
    foot), is infeasible in a box of +-0.16 m; a 0.5 m/s walk from 0.5 m/s stays within it."""
    wide = Env2dConfig()
    narrow = Env2dConfig(kin_x_half=0.16, kin_z_top=0.625)
    env = Env2d(narrow)
    assert (env.params.kin_x_lo, env.params.kin_x_hi, env.params.kin_z_hi) == (-0.16, 0.16, 0.625)
    assert env.params.kin_z_lo == Env2d(wide).params.kin_z_lo
    fast_walk = BgAction(0.8, 0.24, 0.48, Gait.WALK)
    info, p, sol = _moving_walk(wide, fast_walk)
    assert not info["to_failed"] and np.abs(_kin_offsets(p, sol)[:, 0]).max() > 0.2
    info, _, _ = _moving_walk(narrow, fast_walk)
    assert info["to_failed"]
    info, p, sol = _moving_walk(narrow, BgAction(0.5, 0.15, 0.3, Gait.WALK), v0=0.5)
    assert not info["to_failed"]
    off = _kin_offsets(p, sol)
    assert np.abs(off[:, 0]).max() <= 0.16 + 1e-6 and off[:, 1].max() <= 0.625 + 1e-6
    # the episode starts inside the narrower box: the left foot within 0.09 m of the right one
    for seed in range(20):
        env.reset(seed=seed)
        assert abs(env.feet_W[0, 0] - env.feet_W[1, 0]) <= 0.09 + 1e-12


def test_a_kinematic_box_without_room_is_refused():
    with pytest.raises(ValueError, match="kin_x_half"):
        Env2d(Env2dConfig(kin_x_half=0.0))
    with pytest.raises(ValueError, match="kin_reach 0.0"):
        Env2d(Env2dConfig(kin_reach=0.0))
    assert Env2d(Env2dConfig(kin_reach=0.46)).params.reach_radius == 0.46
    with pytest.raises(ValueError, match="kin_z_top 0.3"):
        Env2d(Env2dConfig(kin_z_top=0.3))


def test_eval2d_scores_a_policy_in_the_box_it_was_trained_in(tmp_path):
    """`bgloco eval2d` reads the policy's metadata: a policy trained with a narrower box is scored in
    that box, one without the entry (the shipped policy) in the robot's."""
    import json

    from bgloco.policies.evaluate import SHIPPED_MODEL, world_of

    onnx = tmp_path / "p.onnx"
    onnx.write_bytes(b"")
    onnx.with_suffix(".json").write_text(json.dumps({"training": {"kin_x_half": 0.16, "kin_z_top": 0.625,
                                                                  "kin_reach": 0.46}}))
    w = world_of(onnx)
    assert (w.kin_x_half, w.kin_z_top, w.kin_reach) == (0.16, 0.625, 0.46)
    assert Env2d(w).params.kin_x_hi == 0.16
    w = world_of(SHIPPED_MODEL)
    assert (w.kin_x_half, w.kin_z_top, w.kin_reach) == (None, None, None)
    assert world_of(tmp_path / "no_metadata.onnx") == Env2dConfig()
