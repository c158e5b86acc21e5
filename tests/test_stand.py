"""Standing controller: the force distribution, the Controller protocol, and closed-loop
standing in MuJoCo (the harness's in-process Emulator) from ESTIMATED state.

The closed loop hands the controller only what the emulated devices deliver (encoders, IMU),
exactly what the daemon gets on BG_JOINT_STATE / BG_IMU; ground truth (MuJoCo's qpos/qvel)
is read by the test only to judge the result."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from bgloco import robots
from bgloco.daemon.controller import Controller, ControllerInputs, OperatorRequest, robot_facts_from_robot
from bgloco.daemon.stand import ForceDistribution, StandController
from bgloco.daemon.wbic import QP_STATUS_SOLVED, WbicConfig
from bgloco.messages import bglcm, joint_order_hash
from bgloco.sim_harness import judge as judge_mod
from bgloco.sim_harness.courses import resolve
from bgloco.sim_harness.emulator import Emulator


def _skew(p):
    return np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])


def test_force_distribution_realises_wrench_and_respects_friction():
    """Feasible wrench: G f = w (and the fast path equals proxsuite's answer); a wrench asking
    for more tangential force than friction allows: every force stays in the inner pyramid."""
    cfg = WbicConfig(friction_mu=0.6, fz_max=400.0)
    dist = ForceDistribution(4, cfg, 1.0, 10.0, 1e-8)
    pts = np.array([[0.1, 0.126, 0.0], [-0.05, 0.126, 0.0], [0.1, -0.126, 0.0], [-0.05, -0.126, 0.0]])
    com = np.array([0.02, 0.0, 0.6])
    w = np.array([5.0, -3.0, 180.0, 0.5, -1.0, 0.3])
    f = dist.solve(pts, com, w)
    assert not dist.used_qp
    G = np.hstack([np.vstack([np.eye(3), _skew(p - com)]) for p in pts])
    np.testing.assert_allclose(G @ f.reshape(-1), w, atol=1e-4)
    # the same problem through proxsuite (forced by a constraint that the fast path violates)
    f_qp = dist.solve(pts, com, np.array([150.0, 0.0, 180.0, 0.0, 0.0, 0.0]))
    assert dist.used_qp
    mu = cfg.friction_mu / np.sqrt(2)
    assert np.all(f_qp[:, 2] >= -1e-6) and np.all(f_qp[:, 2] <= cfg.fz_max + 1e-6)
    assert np.all(np.abs(f_qp[:, :2]) <= mu * f_qp[:, 2:3] + 1e-5)
    # without torque weight the optimum pushes as hard as friction allows
    dist_f = ForceDistribution(4, cfg, 1.0, 1e-8, 1e-8)
    f_lim = dist_f.solve(pts, com, np.array([150.0, 0.0, 180.0, 0.0, 0.0, 0.0]))
    assert dist_f.used_qp
    # least squares onto the cone edge fx = mu fz: the projection of (150, 180) onto that ray
    fz_star = (180.0 + mu * 150.0) / (1.0 + mu * mu)
    np.testing.assert_allclose(f_lim[:, 2].sum(), fz_star, rtol=1e-3)
    np.testing.assert_allclose(f_lim[:, 0].sum(), mu * fz_star, rtol=1e-3)


def _robot_and_controller(name):
    robot = robots.load(name)
    return robot, StandController(robot_facts_from_robot(robot), robot)


def test_stand_controller_is_a_controller():
    robot, ctrl = _robot_and_controller("tello")
    assert isinstance(ctrl, Controller)
    assert ctrl.name == "stand"


def run_standing(name, seconds, *, push=None, pushes=(), carry=False, carry_box_kg=0.0, seed=0):
    """Closed loop at 500 Hz on the Emulator (0.5 ms physics). Returns a dict of logs.

    push: (t s, force_x N, duration s); pushes: more of them, (t, force_W (3,) N, duration);
    carry_box_kg > 0 welds a box of that mass between the hands (the harness's --carry-box)."""
    robot, ctrl = _robot_and_controller(name)
    emu = Emulator(robot, resolve("flat"), seed=seed, take_every=4, carry_box_kg=carry_box_kg)
    schedule = {int(round(t / 0.002)): np.r_[f, 0.0, 0.0, 0.0] for t, f, _ in pushes}
    durations = {int(round(t / 0.002)): d for t, _, d in pushes}
    msg = bglcm.joint_command_t()
    msg.joint_order_hash = joint_order_hash(robot.joint_names)
    msg.num_joints = robot.n_joints
    enc = imu = None
    op = OperatorRequest(carry=carry)

    def inputs():
        nonlocal enc, imu
        d = emu.take()
        enc, imu = d.encoders or enc, d.imu or imu
        return ControllerInputs(t=enc.t, state_seq=0, q=enc.q, qd=enc.qd, tau=enc.tau, imu_quat=imu.quat,
                                imu_gyro=imu.gyro, imu_accel=imu.accel, operator=op)

    ctrl.reset(inputs())
    log = {"z": [], "tilt": [], "xy": [], "v_err": [], "qp": [], "verdict": None, "hand_err": []}
    p0 = emu.data.qpos[:2].copy()
    z0 = float(emu.data.qpos[2])
    n = int(round(seconds / 0.002))
    for k in range(n):
        if push is not None and k == int(round(push[0] / 0.002)):
            emu.push(np.r_[push[1], 0.0, 0.0, 0.0, 0.0, 0.0], push[2])
        if k in schedule:
            emu.push(schedule[k], durations[k])
        cmd = ctrl.step(inputs())
        msg.seq, msg.mode = k, int(cmd.mode)
        msg.q_des, msg.qd_des = cmd.q_des.tolist(), cmd.qd_des.tolist()
        msg.kp, msg.kd, msg.tau_ff = cmd.kp.tolist(), cmd.kd.tolist(), cmd.tau_ff.tolist()
        assert emu.apply_command(bglcm.joint_command_t.decode(msg.encode()))
        emu.advance(4)
        # --- evaluation only (ground truth) ---
        qpos, qvel = emu.data.qpos, emu.data.qvel
        R = pin.Quaternion(qpos[3], qpos[4], qpos[5], qpos[6]).toRotationMatrix()
        log["z"].append(qpos[2] - z0)
        log["tilt"].append(np.arccos(np.clip(R[2, 2], -1, 1)))
        log["xy"].append(np.linalg.norm(qpos[:2] - p0))
        log["v_err"].append(np.linalg.norm(ctrl.last_estimate.v_WB - qvel[:3]))
        log["qp"].append(ctrl.last_wbic.qp_status)
        if carry:
            names = list(ctrl.last_wbic.task_names)
            log["hand_err"].append(max(ctrl.last_wbic.task_errors[names.index("hand_left")],
                                       ctrl.last_wbic.task_errors[names.index("hand_right")]))
        v = emu.judge_update()
        if v.status == judge_mod.FAILURE:
            log["verdict"] = v
            break
    log["ctrl"] = ctrl
    return log


def _check_standing(name, log, seconds, xy_max=0.05, tilt_max=0.05):
    assert log["verdict"] is None, f"{name}: {log['verdict']}"
    assert len(log["z"]) == int(round(seconds / 0.002))
    assert max(abs(z) for z in log["z"]) < 0.03, f"{name}: height moved {max(abs(z) for z in log['z']):.3f} m"
    assert max(log["tilt"]) < tilt_max, f"{name}: tilt {max(log['tilt']):.3f} rad"
    assert max(log["xy"]) < xy_max, f"{name}: drifted {max(log['xy']):.3f} m"
    v_rms = float(np.sqrt(np.mean(np.square(log["v_err"][250:]))))
    assert v_rms < 0.03, f"{name}: estimator velocity RMS {v_rms:.3f} m/s in closed loop"
    assert np.mean(np.array(log["qp"]) == QP_STATUS_SOLVED) > 0.99


def test_tello_stands_10s_in_mujoco_from_estimated_state():
    """Tello, 10 s, flat ground, emulated sensor noise and bias: no fall, torso within 3 cm in
    height, tilt < 0.05 rad, drift < 5 cm; closed-loop estimator velocity RMS < 0.03 m/s."""
    log = run_standing("tello", 10.0)
    _check_standing("tello", log, 10.0)


def test_tello_recovers_from_a_push():
    """A 25 N forward push on the torso for 0.2 s (0.28 m/s at 18 kg): still standing."""
    log = run_standing("tello", 3.0, push=(0.5, 25.0, 0.2))
    _check_standing("tello", log, 3.0, xy_max=0.10, tilt_max=0.15)


def test_targets_are_anchored_to_the_estimated_feet():
    """Shifting the whole estimate (base, CoM, contact points) by a common d, the estimator's
    unobservable position error, shifts the CoM target by d: the CoM error and the desired
    wrench are unchanged. Turning the whole estimate about z (an IMU yaw drift) turns the
    orientation target with it."""
    import dataclasses

    robot, ctrl = _robot_and_controller("tello")
    nj = robot.n_joints
    inp = ControllerInputs(t=0.0, state_seq=0, q=np.array(robot.q_nominal), qd=np.zeros(nj),
                           tau=np.zeros(nj), imu_quat=np.array([1.0, 0.0, 0.0, 0.0]),
                           imu_gyro=np.zeros(3), imu_accel=np.array([0.0, 0.0, 9.81]))
    ctrl.reset(inp)
    est = ctrl.last_estimate
    d = np.array([0.31, -0.17, 0.05])
    shifted = dataclasses.replace(est, p_WB=est.p_WB + d, p_WCoM=est.p_WCoM + d,
                                  p_W_contacts=est.p_W_contacts + d)
    for t in (0.4, 5.0):                      # during the ramp and after it
        a, b = ctrl.targets(est, t, False), ctrl.targets(shifted, t, False)
        np.testing.assert_allclose(b.p_WCoM_des - a.p_WCoM_des, d, atol=1e-12)
        np.testing.assert_allclose(b.R_WB_des, a.R_WB_des, atol=1e-12)
        np.testing.assert_allclose(ctrl.desired_wrench(shifted, b), ctrl.desired_wrench(est, a), atol=1e-9)
    # after the ramp: CoM over the middle of the contact points at the nominal height above them
    a = ctrl.targets(est, 5.0, False)
    np.testing.assert_allclose(a.p_WCoM_des, est.p_W_contacts.mean(axis=0) + [0.0, 0.0, ctrl.com_height],
                               atol=1e-12)
    yaw = 0.3
    Rz = pin.rpy.rpyToMatrix(0.0, 0.0, yaw)
    turned = dataclasses.replace(est, R_WB=Rz @ est.R_WB, p_W_contacts=est.p_W_contacts @ Rz.T)
    np.testing.assert_allclose(ctrl.targets(turned, 5.0, False).R_WB_des, Rz @ a.R_WB_des, atol=1e-12)


@pytest.mark.slow
def test_tello_stands_300s_without_drift():
    """Tello stands 300 s (the 12-minute soak fell at 777 s with the CoM 8 cm off the feet):
    the torso drifts less than 1 cm horizontally (before the feet-anchored targets and the
    gyro-bias estimate: 3.3 cm by 300 s, growing 0.1 mm/s)."""
    log = run_standing("tello", 300.0)
    _check_standing("tello", log, 300.0, xy_max=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mit_humanoid", "digit"])
def test_other_robots_stand_10s(name):
    log = run_standing(name, 10.0)
    _check_standing(name, log, 10.0)


def _four_pushes(robot_name, fraction=0.15, duration=0.1):
    """Four torso pushes of `fraction` of the body weight for `duration` s: +x, -y, -x, +y."""
    w = fraction * 9.81 * sum(i.mass for i in robots.load(robot_name).pin_model.inertias)
    dirs = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    return tuple((1.5 + 2.2 * i, w * np.array(d), duration) for i, d in enumerate(dirs))


@pytest.mark.parametrize("name", ["tello", pytest.param("mit_humanoid", marks=pytest.mark.slow),
                                  pytest.param("digit", marks=pytest.mark.slow)])
def test_stands_10s_through_four_pushes(name):
    """10 s with four pushes of 15 % of the body weight for 0.1 s each (+x, -y, -x, +y; the
    README's `bgloco sim --push` figures):
    no fall, tilt < 0.15 rad, drift < 10 cm, estimator velocity RMS < 0.03 m/s."""
    log = run_standing(name, 10.0, pushes=_four_pushes(name))
    _check_standing(name, log, 10.0, xy_max=0.10, tilt_max=0.15)


def test_tello_holds_a_2kg_box():
    """Tello, carry flag on and a 2 kg box welded between the hands, 10 s: stands (the CoM and
    force distribution see the box only as a disturbance)."""
    log = run_standing("tello", 10.0, carry=True, carry_box_kg=2.0)
    _check_standing("tello", log, 10.0)


@pytest.mark.slow
def test_carry_hands_hold_body_frame_targets():
    """Operator carry flag on: the hand tasks hold both hands at their nominal body-frame
    position (within 2 cm after 1 s) without disturbing the stand."""
    log = run_standing("mit_humanoid", 3.0, carry=True)
    _check_standing("mit_humanoid", log, 3.0)
    assert max(log["hand_err"][500:]) < 0.02


def test_bench_tick_writes_json(tmp_path):
    """Smoke test of tools/bench_tick (structure only: timings are never asserted in tests)."""
    import json

    from bgloco.tools.bench_tick import STAGES, bench_tick

    out = tmp_path / "bench.json"
    res = bench_tick("tello", n_ticks=60, json_out=out, warmup=20)
    data = json.loads(out.read_text())
    assert data["tello"]["n_ticks"] == 60 == res["n_ticks"]
    for clock in ("wall", "cpu"):
        for s in STAGES:
            st = data["tello"][clock][s]
            assert st["n"] == 60 and 0 < st["median_ms"] <= st["p99_ms"] <= st["max_ms"]
    assert data["tello"]["last_wbic_qp_status"] == QP_STATUS_SOLVED
    assert res["period_ms"] == 0.0 and res["realtime"] == []
    assert data["tello"]["blas_one_thread"] is True       # numpy's OpenBLAS on one thread, as the daemon
    # paced on the daemon's 2 ms period: 80 ticks take at least 79 periods
    import time
    t0 = time.perf_counter()
    paced = bench_tick("tello", n_ticks=60, warmup=20, paced=True)
    assert paced["period_ms"] == 2.0 and time.perf_counter() - t0 >= 79 * 0.002
    with pytest.raises(ValueError, match="rt-priority 100"):
        bench_tick("tello", n_ticks=10, warmup=5, rt_priority=100)


def test_realtime_requests_give_the_scheduler_back():
    """tools.benchmarks.RealtimeRequests (the benches' --rt-priority / --lock-memory): a bad priority
    is refused when made; nothing asked, nothing applied; a granted SCHED_FIFO lasts the block only."""
    import os

    from bgloco.tools.benchmarks import RealtimeRequests

    with pytest.raises(ValueError, match="--rt-priority 100: must be 0"):
        RealtimeRequests(100)
    with RealtimeRequests(0) as lines:
        assert lines == []
    with RealtimeRequests(10) as lines:
        assert len(lines) == 1 and "SCHED_FIFO priority 10" in lines[0]
        if "granted" in lines[0]:
            assert os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_FIFO
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
