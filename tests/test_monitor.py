"""The daemon's monitoring channels (daemon/monitor.py): BG_ESTIMATE and BG_WBC at their rate,
BG_MPC_PLAN per new plan, BG_POLICY per planner query, each carrying the controller's own
values; and the BG-policy planning the walk controller's actions."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bgloco import robots
from bgloco.daemon.controller import ControllerInputs, OperatorRequest, robot_facts_from_robot
from bgloco.daemon.gait import Gait
from bgloco.daemon.monitor import MonitorPublisher
from bgloco.daemon.walk import WalkController, walk_config_from_env
from bgloco.messages import bglcm
from bgloco.messages import channels as ch
from bgloco.messages.validate import validate
from bgloco.sim_harness.courses import resolve
from bgloco.sim_harness.emulator import Emulator

sys.path.insert(0, str(Path(__file__).parent))
from test_walk import run_walking  # noqa: E402


class FakeLcm:
    def __init__(self):
        self.sent: list[tuple[str, bytes]] = []

    def publish(self, channel, data):
        self.sent.append((channel, bytes(data)))

    def decoded(self, channel):
        cls = ch.CHANNELS[channel].type
        return [cls.decode(d) for c, d in self.sent if c == channel]


@pytest.fixture(scope="module")
def tello():
    return robots.load("tello")


def _walk_controller(robot):
    """A walk controller after reset and a few ticks on Tello's first emulated sensor sample."""
    emu = Emulator(robot, resolve("flat"), seed=0, take_every=4)
    d = emu.take()
    enc, imu = d.encoders, d.imu
    ctrl = WalkController(robot_facts_from_robot(robot), robot, None)

    def inputs(t):
        return ControllerInputs(t=t, state_seq=0, q=enc.q, qd=enc.qd, tau=enc.tau, imu_quat=imu.quat,
                                imu_gyro=imu.gyro, imu_accel=imu.accel, heightmap=None,
                                operator=OperatorRequest(nominal_speed=0.5))
    ctrl.reset(inputs(enc.t))
    return ctrl, inputs, enc.t


def test_monitor_publishes_the_controllers_values_at_their_rates(tello):
    ctrl, inputs, t0 = _walk_controller(tello)
    lc = FakeLcm()
    mon = MonitorPublisher(lc, rate_hz=100.0)
    try:
        plans, n_ticks = [], 56                        # ticks 0..55 at 500 Hz: 12 estimates at 100 Hz, the last on tick 55
        for k in range(n_ticks):
            t = t0 + 0.002 * k
            ctrl.step(inputs(t))
            if not plans or ctrl.plan is not plans[-1]:   # (objects, not ids: a freed plan's id is reused)
                plans.append(ctrl.plan)
            mon.after_tick(t, int(round(t * 1e6)), ctrl)
    finally:
        ctrl.close()
    assert mon.errors == 0
    est, wbc = lc.decoded(ch.ESTIMATE), lc.decoded(ch.WBC)
    assert len(est) == len(wbc) == 12
    assert [m.seq for m in est] == list(range(12))
    assert np.diff([m.utime for m in est]).tolist() == [10_000] * 11
    for channel in (ch.ESTIMATE, ch.WBC, ch.MPC_PLAN, ch.POLICY):
        for m in lc.decoded(channel):
            validate(m)                                   # what the daemon sends passes its own checks
    last = ctrl.last_estimate                             # the newest message holds the newest estimate
    e = est[-1]
    np.testing.assert_array_equal(e.p_WCoM, last.p_WCoM)
    np.testing.assert_array_equal(e.v_WCoM, last.v_WCoM)
    np.testing.assert_array_equal(e.quat_WB, last.quat_WB)
    assert list(e.contact) == [bool(c) for c in last.contact]
    w = wbc[-1]
    assert list(w.task_names) == list(ctrl.last_wbic.task_names)
    np.testing.assert_array_equal(w.tau, ctrl.last_wbic.tau)
    np.testing.assert_array_equal(np.array(w.f_W), ctrl.last_wbic.f_W)

    # one plan message per new plan, the plan's knots exactly
    got = lc.decoded(ch.MPC_PLAN)
    assert len(got) == len(plans) >= 2                    # reset's plan and re-solves every mpc_period
    p, plan = got[-1], ctrl.plan
    assert p.num_knots == plan.t_knots.size and p.utime == int(round(plan.t0 * 1e6))
    np.testing.assert_allclose(p.t_knot, plan.t_knots - plan.t_knots[0], atol=1e-12)
    np.testing.assert_array_equal(np.array(p.p_WCoM), plan.p_WC)
    np.testing.assert_array_equal(np.array(p.f_W)[:-1], plan.f_W)
    assert not np.any(np.array(p.f_W)[-1]) and not np.any(np.array(p.contact)[-1])
    np.testing.assert_array_equal(np.array(p.contact)[:-1], plan.contact)
    assert p.status == bglcm.mpc_plan_t.STATUS_SOLVED

    # one BG_POLICY per planner query: the queued actions are the newest queries' answers (a
    # re-plan drops the actions that have not started and asks again)
    pol = lc.decoded(ch.POLICY)
    actions = [a for _, a in ctrl.actions]
    assert len(pol) >= len(actions) >= 1
    assert [m.seq for m in pol] == list(range(len(pol)))
    asked = [(m.v_des, m.step_x_left, m.step_x_right, m.gait) for m in pol]
    for a in actions:                                     # (a re-plan keeps the action that has started)
        assert (a.v_des, a.step_x_left, a.step_x_right, int(a.gait)) in asked
    for m in pol:
        assert m.planner == "scripted" and m.num_obs == 0 and m.gait == int(Gait.WALK)


def test_monitor_counts_an_encoding_error_and_never_raises(capsys):
    class Broken:
        last_estimate = object()                          # no fields: encoding fails
        last_wbic = None
        plan = None

    lc = FakeLcm()
    mon = MonitorPublisher(lc)
    mon.after_tick(0.0, 0, Broken())
    mon.after_tick(0.01, 10_000, Broken())
    assert mon.errors == 2 and lc.sent == []
    assert capsys.readouterr().err.count("monitoring message not published") == 1
    with pytest.raises(ValueError, match="rate_hz"):
        MonitorPublisher(lc, rate_hz=0.0)


def test_bg_policy_plans_the_walk_and_logs_its_observations(tello):
    """The shipped BG-policy as the walk controller's planner (Tello, flat ground, 0.5 s): every
    queued action is the policy's answer to the observation logged with it, built from the MPC's
    prediction and the height map (26 float32)."""
    cfg = replace(walk_config_from_env(tello.dir), planner="bg_policy")
    log = run_walking("tello", 0.5, config=cfg)
    ctrl = log["ctrl"]
    assert ctrl.planner.name == "bg_policy"
    queries = ctrl.take_planner_queries()
    assert len(queries) >= 2 and all(q.planner == "bg_policy" for q in queries)
    asked = [q.action for q in queries]
    assert all(a in asked for _, a in ctrl.actions) and ctrl.actions[-1][1] == asked[-1]
    from bgloco.policies.action import decode_action

    for q in queries:
        assert q.observation.shape == (26,) and q.observation.dtype == np.float32
        assert np.isfinite(q.observation).all()
        assert decode_action(ctrl.planner.policy.act(q.observation)) == q.action
        assert abs(q.observation[0]) < 0.5 and 0.4 < q.observation[1] < 0.8   # CoM over the stance foot, at height
        np.testing.assert_allclose(q.observation[6:], 0.0, atol=0.05)        # flat ground ahead (noisy scan)


def test_unknown_planner_names_the_known_ones(tello):
    with pytest.raises(ValueError, match="bg_policy"):
        WalkController(robot_facts_from_robot(tello), tello,
                       replace(walk_config_from_env(tello.dir), planner="nope"))
