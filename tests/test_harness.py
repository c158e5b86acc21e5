"""MuJoCo harness: devices, scene, firmware, judge, lockstep/real-time runs over LCM.

LCM runs use their own udpm port per test (other engineers' tests share the
machine): udpm://239.255.76.67:<random>?ttl=0.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from bgloco import messages, robots
from bgloco.messages import bglcm, channels
from bgloco.sim_harness import courses as C
from bgloco.sim_harness import devices as dev
from bgloco.sim_harness import harness
from bgloco.sim_harness.emulator import Emulator
from bgloco.sim_harness.hold_responder import HoldResponder
from bgloco.sim_harness.judge import FAILURE, RUNNING, SUCCESS, JudgeConfig
from bgloco.sim_harness.scene import SceneConfig, build_scene
from bgloco.tools import harness_cmd

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tello():
    return robots.load("tello")


def _url() -> str:
    from bgloco.tools.sim_cmd import private_url
    return private_url()


def _hold(robot, kp_scale=1.0, mode=bglcm.joint_command_t.MODE_ACTIVE):
    n = len(robot.joint_names)
    c = bglcm.joint_command_t()
    c.joint_order_hash = messages.joint_order_hash(robot.joint_names)
    c.mode, c.num_joints = mode, n
    c.q_des = [float(x) for x in robot.q_nominal]
    c.qd_des, c.tau_ff = [0.0] * n, [0.0] * n
    c.kp = [float(x) * kp_scale for x in robot.limits.kp]
    c.kd = [float(x) for x in robot.limits.kd]
    return c


# ----------------------------------------------------------------------------- devices


def test_encoder_noise_and_quantisation_match_parameters():
    cfg = dev.EncoderConfig(bits=14, q_noise=0.002, qd_noise=0.05, qd_resolution=0.0, tau_noise=0.3, tau_resolution=0.0)
    enc = dev.JointEncoders(cfg, 4, np.random.default_rng(1))
    q = np.array([0.1, -0.7, 1.3, 2.9])
    qd = np.array([0.0, 1.0, -2.0, 5.0])
    tau = np.array([1.0, -3.0, 0.0, 10.0])
    samples = [enc.measure(0.0, q, qd, tau) for _ in range(4000)]
    Q = np.array([s.q for s in samples])
    QD = np.array([s.qd for s in samples])
    TAU = np.array([s.tau for s in samples])
    res = 2 * np.pi / 2**14
    np.testing.assert_allclose(Q / res, np.round(Q / res), atol=1e-6)  # whole counts
    for X, true, sigma in ((Q, q, 0.002), (QD, qd, 0.05), (TAU, tau, 0.3)):
        np.testing.assert_allclose(X.mean(axis=0), true, atol=4 * sigma / np.sqrt(len(X)) + res)
        np.testing.assert_allclose(X.std(axis=0), sigma, rtol=0.06)
    # quantisation only: error within half a count, and deterministic
    enc0 = dev.JointEncoders(dev.EncoderConfig(bits=16, q_noise=0.0), 4, np.random.default_rng(2))
    s = enc0.measure(0.0, q, qd, tau)
    assert np.abs(s.q - q).max() <= 0.5 * 2 * np.pi / 2**16 + 1e-15
    assert not np.array_equal(s.q, q)


def test_imu_noise_and_bias_statistics():
    cfg = dev.ImuConfig(quat_noise=0.01, gyro_noise=0.02, gyro_bias=0.0, accel_noise=0.1, accel_bias=0.0)
    imu = dev.Imu(cfg, np.random.default_rng(3))
    angle = 0.7
    q_true = np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])
    w = np.array([0.1, -0.2, 0.3])
    f = np.array([0.5, 0.0, 9.81])
    S = [imu.measure(0.0, q_true, w, f) for _ in range(4000)]
    err = np.array([dev.quat_error(s.quat, q_true) for s in S])
    np.testing.assert_allclose(err.std(axis=0), 0.01, rtol=0.06)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=0.001)
    assert all(abs(np.linalg.norm(s.quat) - 1) < 1e-12 and s.quat[0] >= 0 for s in S)
    G = np.array([s.gyro for s in S])
    A = np.array([s.accel for s in S])
    np.testing.assert_allclose(G.mean(axis=0), w, atol=0.002)
    np.testing.assert_allclose(G.std(axis=0), 0.02, rtol=0.06)
    np.testing.assert_allclose(A.mean(axis=0), f, atol=0.01)
    np.testing.assert_allclose(A.std(axis=0), 0.1, rtol=0.06)
    # biases: constant within a reset, N(0, bias std) across resets
    cfg_b = dev.ImuConfig(gyro_noise=0.0, accel_noise=0.0, gyro_bias=0.01, accel_bias=0.2)
    imu_b = dev.Imu(cfg_b, np.random.default_rng(4))
    a1 = imu_b.measure(0.0, q_true, w, f).accel
    a2 = imu_b.measure(0.001, q_true, w, f).accel
    np.testing.assert_array_equal(a1, a2)
    biases = []
    for seed in range(2000):
        imu_b.reset(np.random.default_rng(seed))
        biases.append(imu_b.measure(0.0, q_true, w, f).accel - f)
    np.testing.assert_allclose(np.std(biases, axis=0), 0.2, rtol=0.08)


def test_height_scanner_reads_course_geometry_along_heading():
    course = C.Course("probe", (C.Flat(1.0), C.Gap(0.3), C.Flat(0.5), C.PlatformUp(0.15), C.Flat(2.0)))
    cfg = dev.HeightMapConfig(num_samples=30, resolution=0.05, offset=0.0, noise=0.004)
    sc = dev.HeightScanner(cfg, np.random.default_rng(5))
    for yaw in (0.0, 0.4):
        s = sc.measure(0.0, course, np.array([0.9, 0.2, 0.6]), yaw, 0.7)
        xs = 0.9 + 0.05 * np.arange(30) * np.cos(yaw)
        err = s.heights - course.height_at(xs)
        assert np.abs(err).max() < 5 * 0.004
        assert s.origin[0] == pytest.approx(0.9) and s.origin[2] == 0.7 and s.yaw == yaw
    # noise statistics
    E = np.array([sc.measure(0, course, np.array([0.9, 0, 0]), 0.0, 0.7).heights for _ in range(500)])
    E -= course.height_at(0.9 + 0.05 * np.arange(30))
    assert E.std() == pytest.approx(0.004, rel=0.05)


def test_sample_clock_schedule_and_lazy_sampling_equivalence():
    clk = dev.SampleClock("imu", 1000.0, 0.0015, 0.0005)
    assert clk.period_steps == 2 and clk.latency_steps == 3
    with pytest.raises(ValueError, match="does not divide"):
        dev.SampleClock("x", 300.0, 0.0, 0.0005)
    with pytest.raises(ValueError, match="whole number"):
        dev.SampleClock("x", 1000.0, 0.0003, 0.0005)
    # what a reader every 4 steps sees is the same with and without skipping unneeded samples
    for lat in (0.0, 0.0005, 0.0015, 0.025):
        full, lazy = dev.SampleClock("a", 1000.0, lat, 0.0005), dev.SampleClock("b", 1000.0, lat, 0.0005)
        seen_full, seen_lazy = [], []
        for k in range(400):
            if full.due(k):
                full.push(k, k)
            if lazy.due(k) and lazy.needed(k, 4):
                lazy.push(k, k)
            if k % 4 == 0:
                seen_full.append(full.deliver(k))
                seen_lazy.append(lazy.deliver(k))
        assert seen_full == seen_lazy and any(s is not None for s in seen_full)


# ----------------------------------------------------------------------------- scene + emulator


def test_scene_terrain_has_real_holes_and_sensors(tello):
    course = C.resolve("gap_0.3")
    s = build_scene(tello, course)
    m = s.model
    assert m.opt.timestep == 0.0005
    tops = sorted((m.geom_pos[g, 0] - m.geom_size[g, 0], m.geom_pos[g, 0] + m.geom_size[g, 0],
                   m.geom_pos[g, 2] + m.geom_size[g, 2]) for g in np.flatnonzero(s.terrain_geom))
    assert [round(t[2], 9) for t in tops] == [0.0, -1.0, 0.0]
    assert tops[1][0] == pytest.approx(1.5) and tops[1][1] == pytest.approx(1.8)
    assert (s.foot_geom > 0).sum() >= 2 and set(np.unique(s.foot_geom)) == {0, 1, 2}
    np.testing.assert_allclose(m.actuator_forcerange[s.actuator_idx, 1], tello.limits.tau_max)


@pytest.mark.parametrize("name", ["tello", "mit_humanoid", "digit"])
@pytest.mark.parametrize("depth", [0.002, 0.02, 0.04])
def test_a_foot_deep_in_a_terrain_box_keeps_its_toe_and_heel_contacts(name, depth):
    """The terrain is boxes. A hard landing can put a sole several centimetres into one; the foot must
    still be held at its toe and its heel (MuJoCo's capsule-box collision gave only the shallower end
    once a capsule's axis was inside the box, and the deeper end fell through the floor)."""
    r = robots.load(name)
    s = build_scene(r, C.resolve("flat"))
    m, d = s.model, mujoco.MjData(s.model)
    d.qpos[:] = s.qpos_start
    d.qpos[2] -= depth
    mujoco.mj_forward(m, d)
    for side in (1, 2):
        xs = [c.pos[0] for c in d.contact[:d.ncon]
              if s.foot_geom[c.geom1] == side or s.foot_geom[c.geom2] == side]
        toe, heel = (d.site_xpos[s.foot_sites[2 * (side - 1) + k]][0] for k in (0, 1))
        assert xs, (name, side, depth, "no contact")
        assert max(xs) == pytest.approx(toe, abs=0.015) and min(xs) == pytest.approx(heel, abs=0.015), \
            (name, side, depth, toe, heel, xs)


@pytest.mark.parametrize("name", ["tello", "mit_humanoid", "digit"])
def test_every_robot_builds_and_steps(name):
    r = robots.load(name)
    e = Emulator(r, C.resolve("platform_0.15"), seed=0, take_every=4)
    cmd = _hold(r)
    for _ in range(50):
        e.apply_command(cmd)
        e.advance(4)
    d = e.take()
    assert np.isfinite(e.data.qpos).all() and d.encoders is not None and d.imu is not None
    assert len(d.encoders.q) == len(r.joint_names)
    # still near the standing pose after 0.1 s: the IMU reads about +g, mostly along the torso z
    assert np.linalg.norm(d.imu.accel) == pytest.approx(9.81, abs=3.0) and d.imu.accel[2] > 6.0
    assert e.data.qpos[2] > 0.8 * r.config.base_height_nominal
    # standing on both feet is no failure: only foot geoms touch, and both do
    v = e.judge_update()
    assert (v.status, v.reason) == (RUNNING, "")
    assert e.judge.last_contacts == (True, True, -1)


def test_emulator_height_map_matches_known_geometry(tello):
    noise = 0.003
    dc = dev.DevicesConfig(heightmap=dev.HeightMapConfig(noise=noise, latency=0.0))
    for name, start in (("gap_0.3", 1.0), ("platform_0.15", 1.0), ("stairs_5x0.1", 1.2)):
        course = C.resolve(name)
        e = Emulator(tello, course, seed=1, devices_config=dc, scene_config=SceneConfig(start_x=start))
        hm = e.take().heightmap
        com = e.com()[0]
        xs = com[0] + 0.05 * np.arange(30)
        assert hm.origin[0] == pytest.approx(com[0])
        assert np.abs(hm.heights - course.height_at(xs)).max() < 5 * noise
        assert hm.heights.min() < (-0.9 if name == "gap_0.3" else 1)
        if name == "platform_0.15":
            assert np.isclose(hm.heights, 0.15, atol=5 * noise).sum() >= 5
        if name == "stairs_5x0.1":
            for h in (0.1, 0.2, 0.3):
                assert np.isclose(hm.heights, h, atol=5 * noise).any()


def test_odometry_frame_scans_are_placed_with_the_estimate(tello):
    """devices.heightmap.frame = "odometry": after `note_estimate` (an estimate 10 cm ahead, 5 cm
    left, 2 cm high and turned 0.1 rad from the truth at its time), each scan is the world-frame
    scan carried by that rigid motion: its first sample 10/5 cm off and turned about the CoM, its
    heading +0.1 rad, its heights +2 cm. In the world frame, or before any estimate, the scan is
    the course's as it is."""
    course = C.resolve("gap_0.3")
    dc = dev.DevicesConfig(heightmap=dev.HeightMapConfig(noise=0.0, latency=0.0))
    odo = dataclasses.replace(dc, heightmap=dataclasses.replace(dc.heightmap, frame="odometry"))
    world = Emulator(tello, course, seed=1, devices_config=dc, scene_config=SceneConfig(start_x=1.0))
    e = Emulator(tello, course, seed=1, devices_config=odo, scene_config=SceneConfig(start_x=1.0))
    ref = world.take().heightmap
    first = e.take().heightmap                    # no estimate yet: the world frame
    np.testing.assert_array_equal(first.origin, ref.origin)
    np.testing.assert_array_equal(first.heights, ref.heights)
    assert not world.note_estimate(0.0, np.zeros(3), 0.0)      # world frame: estimates are ignored
    com, yaw = e.com()[0], e.torso_yaw()
    off, dyaw = np.array([0.10, 0.05, 0.02]), 0.1
    assert e.note_estimate(e.t, com + off, yaw + dyaw)
    assert not e.note_estimate(e.t + 1.0, com, yaw)            # no truth recorded then: not taken
    for emu in (world, e):
        emu.advance(int(round(0.1 / emu.dt)))
    ref, hm = world.take().heightmap, e.take().heightmap
    c_now = world.com()[0]
    np.testing.assert_allclose(e.com()[0], c_now)               # the same physics, the same robot
    r = ref.origin[:2] - com[:2]            # the scan's first sample from the CoM of the estimate's time
    rot = np.array([[np.cos(dyaw), -np.sin(dyaw)], [np.sin(dyaw), np.cos(dyaw)]])
    np.testing.assert_allclose(hm.origin[:2], com[:2] + off[:2] + rot @ r, atol=1e-12)
    assert hm.origin[2] == pytest.approx(ref.origin[2] + off[2])
    assert hm.yaw == pytest.approx(ref.yaw + dyaw)
    np.testing.assert_allclose(hm.heights, ref.heights + off[2], atol=1e-12)
    with pytest.raises(ValueError, match="frame"):
        dev.HeightMapConfig(frame="map")


def test_firmware_law_and_torque_clamp(tello):
    e = Emulator(tello, C.resolve("flat"), seed=0)
    n = e.n
    cmd = _hold(tello)
    rng = np.random.default_rng(0)
    cmd.q_des = list(np.array(tello.q_nominal) + 0.05 * rng.standard_normal(n))
    cmd.qd_des = list(0.1 * rng.standard_normal(n))
    cmd.tau_ff = list(rng.standard_normal(n))
    assert e.apply_command(cmd)
    q, qd = e.data.qpos[e.scene.joint_qpos_idx].copy(), e.data.qvel[e.scene.joint_dof_idx].copy()
    want = np.array(cmd.kp) * (np.array(cmd.q_des) - q) + np.array(cmd.kd) * (np.array(cmd.qd_des) - qd) + np.array(cmd.tau_ff)
    want = np.clip(want, -tello.limits.tau_max, tello.limits.tau_max)
    np.testing.assert_allclose(e.joint_torque(), want, atol=1e-9)
    mujoco.mj_step(e.model, e.data)  # force computed at the pre-step state
    np.testing.assert_allclose(e.data.actuator_force[e.scene.actuator_idx], want, atol=1e-9)
    # a huge gain saturates at the actuator limit
    big = _hold(tello, kp_scale=1e4)
    big.q_des = list(np.array(tello.q_nominal) + 0.5)
    e.apply_command(big)
    mujoco.mj_step(e.model, e.data)
    np.testing.assert_allclose(np.abs(e.data.actuator_force[e.scene.actuator_idx]), tello.limits.tau_max)
    # wrong joint-order hash: rejected, counted, not applied
    bad = _hold(tello)
    bad.joint_order_hash += 1
    assert not e.apply_command(bad) and e.reject_reasons == {"joint_order_hash": 1}


def test_command_timeout_leads_to_damping(tello):
    e = Emulator(tello, C.resolve("flat"), seed=0, command_timeout=0.02)
    e.apply_command(_hold(tello))
    e.advance(40)  # 20 ms: not yet
    assert not e.timed_out and e.command_timeouts == 0
    e.advance(1)  # 20.5 ms without a command
    assert e.timed_out and e.command_timeouts == 1
    a = e.scene.actuator_idx
    np.testing.assert_array_equal(e.model.actuator_gainprm[a, 0], 0.0)
    np.testing.assert_array_equal(e.model.actuator_biasprm[a, 1], 0.0)
    np.testing.assert_allclose(-e.model.actuator_biasprm[a, 2], tello.limits.kd_damp)
    np.testing.assert_allclose(e.joint_torque(), np.clip(-tello.limits.kd_damp * e.data.qvel[e.scene.joint_dof_idx],
                                                        -tello.limits.tau_max, tello.limits.tau_max))
    e.advance(100)
    assert e.command_timeouts == 1 and e.damping_steps == 100
    e.apply_command(_hold(tello))  # a command ends the damping; the next lapse counts again
    assert not e.timed_out
    e.advance(60)
    assert e.command_timeouts == 2


def test_body_dropped_over_a_gap_falls_through_and_judge_catches_it(tello):
    course = C.Course("wide_gap", (C.Flat(1.5), C.Gap(0.8, 1.0), C.Flat(2.0)))
    e = Emulator(tello, course, seed=0)
    d = e.data
    d.qpos[0] = 1.9  # over the middle of the gap, at the standing height above its rim
    mujoco.mj_forward(e.model, d)
    assert e.judge_update().status == RUNNING
    e.apply_command(_hold(tello))
    verdicts = []
    for _ in range(300):  # 0.6 s
        e.apply_command(_hold(tello))
        e.advance(4)
        verdicts.append(e.judge_update())
    assert d.qpos[2] < -0.3  # the torso is well below the rim (z = 0): it fell into the hole
    v = e.judge.verdict
    assert v.status == FAILURE and v.reason in ("foot in gap", "torso too low")
    assert verdicts[0].status == RUNNING


def test_judge_rules(tello):
    course = C.resolve("gap_0.3")
    e = Emulator(tello, course, seed=0, judge_config=JudgeConfig(torso_min_fraction=0.0))
    d, m = e.data, e.model

    def place(x, dz, quat=(1, 0, 0, 0)):
        e.reset(seed=0)
        d.qpos[0] = x
        d.qpos[2] += dz
        d.qpos[3:7] = quat
        mujoco.mj_forward(m, d)
        return e.judge_update()

    assert place(0.0, 0.0).status == RUNNING
    # both feet inside the gap (1.5..1.8), 6 cm below the rim: a foot in the gap
    v = place(1.64, -0.06)
    assert (v.status, v.reason) == (FAILURE, "foot in gap")
    # lying on its back: the torso touches the ground
    v = place(0.0, 0.03 - tello.config.base_height_nominal, quat=(np.cos(np.pi / 4), 0, -np.sin(np.pi / 4), 0))
    assert v.status == FAILURE and v.reason.startswith("body touched terrain: ")
    assert "foot" not in v.reason
    # torso too low (default thresholds)
    e2 = Emulator(tello, course, seed=0)
    e2.data.qpos[2] = 0.2
    mujoco.mj_forward(e2.model, e2.data)
    assert e2.judge_update().reason == "torso too low"
    # success: the CoM past the end
    e2.reset(seed=0)
    e2.data.qpos[0] = course.length + 0.05
    mujoco.mj_forward(e2.model, e2.data)
    v = e2.judge_update()
    assert v.status == SUCCESS and v.distance == pytest.approx(course.length + 0.05, abs=0.05)
    assert e2.judge.timeout(9.0).status == SUCCESS  # a verdict stays


def test_push_gives_the_expected_impulse(tello):
    e = Emulator(tello, C.resolve("flat"), seed=0)
    e.data.qpos[2] += 2.0  # in the air: no ground forces
    mujoco.mj_forward(e.model, e.data)
    mass = e.model.body_subtreemass[e.scene.torso_body]
    v0 = e.com()[1].copy()
    e.push(np.array([200.0, 0, 0, 0, 0, 0]), 0.05)
    e.advance(100)  # 50 ms: the whole push
    e.advance(1)  # sensors of the last step
    dv = e.com()[1] - v0
    assert dv[0] == pytest.approx(200.0 * 0.05 / mass, rel=0.02)
    assert np.all(e.data.xfrc_applied == 0)


def test_carry_box_is_welded_between_the_hands(tello):
    e = Emulator(tello, C.resolve("flat"), seed=0, carry_box_kg=2.0)
    m, d = e.model, e.data
    assert m.body_mass[e.scene.carry_box_body] == pytest.approx(2.0)
    hands = [m.site(tello.config.hands.left).id, m.site(tello.config.hands.right).id]
    rel0 = [d.xpos[e.scene.carry_box_body] - d.site_xpos[h] for h in hands]
    for _ in range(100):
        e.apply_command(_hold(tello))
        e.advance(4)
    rel = [d.xpos[e.scene.carry_box_body] - d.site_xpos[h] for h in hands]
    for a, b in zip(rel0, rel):
        assert np.linalg.norm(a - b) < 0.01


# ----------------------------------------------------------------------------- over LCM


def _run_with_responder(config, *, silent_after=None, answer_limit=None, controls=()):
    """Run the harness in this thread with a HoldResponder (own LCM object) in another."""
    lc = messages.connect(config.lcm_url)
    resp = HoldResponder(robots.load(config.robot), lc, record=True)
    resp.answer_limit = answer_limit
    stop = threading.Event()
    th = threading.Thread(target=resp.spin, args=(stop, 0.01), daemon=True)
    th.start()
    timers = []
    if silent_after is not None:
        timers.append(threading.Timer(silent_after, lambda: setattr(resp, "silent", True)))
    for delay, msg in controls:
        timers.append(threading.Timer(delay, lambda m=msg: lc.publish(channels.SIM_CONTROL, m.encode())))
    for t in timers:
        t.start()
    try:
        summary = harness.run(config)
        time.sleep(0.3)  # let the responder hear the last messages
    finally:
        for t in timers:
            t.cancel()
        stop.set()
        th.join(2)
        resp.close()
    return summary, resp


def _by_seq(recorded):
    """channel -> {seq: bytes} (a re-sent first state is the same bytes with the same seq)."""
    types = {channels.JOINT_STATE: bglcm.joint_state_t, channels.IMU: bglcm.imu_t,
             channels.HEIGHTMAP: bglcm.heightmap_t, channels.SIM_TRUTH: bglcm.sim_truth_t}
    out = {ch: {} for ch in types}
    for ch, data in recorded:
        seq = types[ch].decode(data).seq
        assert out[ch].setdefault(seq, data) == data
    return out


def test_harness_places_scans_with_the_estimate_it_hears():
    """--perception-frame odometry: the harness decodes BG_ESTIMATE (its time base, the quaternion's
    heading) into the emulator's odometry frame; the world frame does not subscribe to it."""
    cfg = harness.HarnessConfig(robot="tello", course="gap_0.3", seed=1, lcm_url="memq://")
    odo = dataclasses.replace(cfg, devices=dataclasses.replace(
        cfg.devices, heightmap=dataclasses.replace(cfg.devices.heightmap, frame="odometry", noise=0.0)))
    h = harness.Harness(odo)
    com, yaw = h.emu.com()[0], h.emu.torso_yaw()
    msg = bglcm.estimate_t()
    msg.utime = h.emu.utime()
    msg.p_WCoM = (com + np.array([0.07, 0.0, 0.0])).tolist()
    half = 0.5 * (yaw + 0.2)
    msg.quat_WB = [float(np.cos(half)), 0.0, 0.0, float(np.sin(half))]
    h.lc.publish(channels.ESTIMATE, msg.encode())
    h.lc.handle_timeout(100)
    assert h.estimates_heard == 1
    c_t, yaw_t, c_e, yaw_e = h.emu._odom
    np.testing.assert_allclose(c_e - c_t, [0.07, 0.0, 0.0], atol=1e-12)
    assert yaw_e - yaw_t == pytest.approx(0.2, abs=1e-9)
    w = harness.Harness(cfg)
    w.lc.publish(channels.ESTIMATE, msg.encode())
    w.lc.handle_timeout(50)
    assert w.estimates_heard == 0 and w.emu._odom is None


def test_lockstep_runs_are_byte_identical_for_a_seed(tmp_path):
    runs, runs_raw = [], []
    for seed in (5, 5, 6):
        cfg = harness.HarnessConfig(robot="tello", course="gap_0.3", seed=seed, mode="lockstep", duration=0.3,
                                    lcm_url=_url(), summary_json=str(tmp_path / f"s{len(runs)}.json"),
                                    pushes=(harness.PushConfig(t=0.1, force=(20.0, 0, 0), duration=0.05),))
        summary, resp = _run_with_responder(cfg)
        assert summary.sim_time == pytest.approx(0.3) and summary.reason == "timeout"
        assert summary.states_published == 150 and summary.commands_accepted == 150
        assert summary.command_timeouts == 0 and summary.pushes == 1
        heard = {ch: sum(1 for c, _ in resp.recorded if c == ch) for ch in summary.published}
        assert summary.published == heard  # every message sent was heard, re-sends included
        assert json.loads((tmp_path / f"s{len(runs)}.json").read_text())["states_published"] == 150
        runs.append(_by_seq(resp.recorded))
        runs_raw.append(resp.recorded)
    a, b, c = runs
    # 40 Hz scans with 25 ms latency: the t = 0 scan at once, then those of 25..250 ms by t = 298 ms
    assert len(a[channels.JOINT_STATE]) == 150 and len(a[channels.HEIGHTMAP]) == 11
    hm0 = bglcm.heightmap_t.decode(a[channels.HEIGHTMAP][0])
    hm1 = bglcm.heightmap_t.decode(a[channels.HEIGHTMAP][1])
    assert (hm0.utime, hm1.utime) == (0, 25000)
    for ch in a:
        assert a[ch] == b[ch], ch
    assert a[channels.JOINT_STATE] != c[channels.JOINT_STATE]
    assert a[channels.IMU] != c[channels.IMU]
    # protocol order within a period: IMU, height map (when due), joint state, truth (lockstep
    # default: every 5th period, 100 Hz, and the final state at the end)
    order = [ch for ch, _ in runs_raw[0][:4]]
    assert order == [channels.IMU, channels.HEIGHTMAP, channels.JOINT_STATE, channels.SIM_TRUTH]
    periods = [ch for ch, _ in runs_raw[0][4:] if ch != channels.HEIGHTMAP]
    assert periods[:10] == [channels.IMU, channels.JOINT_STATE] * 4 + [channels.IMU, channels.JOINT_STATE]
    assert periods[10] == channels.SIM_TRUTH
    truth = [bglcm.sim_truth_t.decode(a[channels.SIM_TRUTH][k]) for k in sorted(a[channels.SIM_TRUTH])]
    assert [m.utime for m in truth] == [10000 * k for k in range(30)] + [300000]
    assert truth[-1].judge == truth[-1].JUDGE_FAILURE and truth[-1].reason == "timeout"
    # lockstep stamps: sim time
    js = [bglcm.joint_state_t.decode(a[channels.JOINT_STATE][k]) for k in sorted(a[channels.JOINT_STATE])]
    assert [m.utime for m in js] == [2000 * k for k in range(150)]


def test_truth_every_publishes_each_period_when_asked():
    cfg = harness.HarnessConfig(robot="tello", course="flat", seed=1, mode="lockstep", duration=0.05,
                                lcm_url=_url(), truth_every=1)
    summary, resp = _run_with_responder(cfg)
    heard = [ch for ch, _ in resp.recorded if ch != channels.HEIGHTMAP]
    assert heard[3:9] == [channels.IMU, channels.JOINT_STATE, channels.SIM_TRUTH] * 2
    assert summary.published[channels.SIM_TRUTH] >= 26  # 25 periods + the final state (+ re-sends)
    assert summary.periods == 25 and summary.cpu_time > 0
    with pytest.raises(ValueError):
        harness.HarnessConfig(truth_every=-1)


def test_scripted_operator_and_survive_goal():
    """Operator requests go out on BG_OPERATOR in step with sim time, before that period's
    sensors; with goal "survive" reaching the duration undisturbed is a success."""
    cfg = harness.HarnessConfig(
        robot="tello", course="flat", seed=1, mode="lockstep", duration=0.1, lcm_url=_url(), goal="survive",
        operator=(harness.OperatorEvent(t=0.0, mode="walk", speed=0.5, yaw_rate=0.2),
                  harness.OperatorEvent(t=0.05, mode="stand", carry=True)))
    summary, resp = _run_with_responder(cfg)
    assert summary.success and summary.reason == ""
    ops = [(i, bglcm.operator_t.decode(d)) for i, (ch, d) in enumerate(resp.recorded) if ch == channels.OPERATOR]
    first, last = ops[0][1], ops[-1][1]
    assert (first.mode_request, first.nominal_speed, first.yaw_rate, first.carry) == (
        first.MODE_REQUEST_WALK, 0.5, 0.2, False)
    assert (last.mode_request, last.carry, last.utime) == (last.MODE_REQUEST_STAND, True, 50000)
    assert first.carry_kg == last.carry_kg == 0.0              # no box in this harness: not modelled
    # the second request precedes the IMU of the period at t = 50 ms
    i = ops[-1][0]
    assert resp.recorded[i + 1][0] == channels.IMU
    assert bglcm.imu_t.decode(resp.recorded[i + 1][1]).utime == 50000
    # without goal "survive" the same run is the failure "timeout"
    cfg2 = dataclasses.replace(cfg, goal="cross", lcm_url=_url())
    summary2, _ = _run_with_responder(cfg2)
    assert not summary2.success and summary2.reason == "timeout"


@pytest.mark.parametrize("kg", [-1.0, 20.5])
def test_carry_box_outside_what_the_operator_message_takes_is_refused(kg):
    with pytest.raises(ValueError, match="carry_box_kg .*0..20 kg"):
        harness.HarnessConfig(robot="tello", course="flat", carry_box_kg=kg)


def test_carry_box_implies_the_carry_request():
    cfg = harness.HarnessConfig(robot="tello", course="flat", seed=1, mode="lockstep", duration=0.02,
                                lcm_url=_url(), carry_box_kg=2.0)
    _, resp = _run_with_responder(cfg)
    ops = [bglcm.operator_t.decode(d) for ch, d in resp.recorded if ch == channels.OPERATOR]
    assert ops and all(o.carry and o.carry_kg == 2.0 for o in ops)   # the operator names the box's mass


def test_fast_encoders_match_the_generated_encode():
    from bgloco.sim_harness.wire import Encoders

    rng = np.random.default_rng(0)
    enc = Encoders()
    for trial in range(20):
        n = int(rng.integers(1, 40))
        utime, seq, h = (int(x) for x in rng.integers(-2**62, 2**62, 3))
        q, qd, tau = rng.normal(size=(3, n)) * 10.0 ** rng.integers(-8, 8)
        m = bglcm.joint_state_t()
        m.utime, m.seq, m.joint_order_hash, m.num_joints = utime, seq, h, n
        m.q, m.qd, m.tau = q.tolist(), qd.tolist(), tau.tolist()
        assert enc.joint_state(utime, seq, h, q, qd, tau) == m.encode()
        quat, gyro, accel = rng.normal(size=4), rng.normal(size=3), rng.normal(size=3)
        m = bglcm.imu_t()
        m.utime, m.seq, m.quat, m.gyro, m.accel = utime, seq, quat.tolist(), gyro.tolist(), accel.tolist()
        assert enc.imu(utime, seq, quat, gyro, accel) == m.encode()
        origin, heights = rng.normal(size=3), rng.normal(size=n)
        yaw, res = float(rng.normal()), float(rng.uniform(0.01, 0.1))
        m = bglcm.heightmap_t()
        m.utime, m.seq, m.origin, m.yaw, m.resolution = utime, seq, origin.tolist(), yaw, res
        m.num_samples, m.heights = n, heights.tolist()
        assert enc.heightmap(utime, seq, origin, yaw, res, heights) == m.encode()
        qpos, qvel = rng.normal(size=n + 1), rng.normal(size=n)
        p, v = rng.normal(size=3), rng.normal(size=3)
        left, right = bool(trial % 2), bool(trial % 3)
        reason = ["", "timeout", "body touched terrain: left_shin", "f\u00fc\u00df"][trial % 4]
        m = bglcm.sim_truth_t()
        m.utime, m.seq, m.nq, m.nv = utime, seq, n + 1, n
        m.qpos, m.qvel, m.p_WCoM, m.v_WCoM = qpos.tolist(), qvel.tolist(), p.tolist(), v.tolist()
        m.foot_contact, m.judge, m.reason, m.distance = [left, right], trial % 3, reason, float(yaw)
        assert enc.truth(utime, seq, qpos, qvel, p, v, left, right, trial % 3, reason, float(yaw)) == m.encode()


def test_command_cache_validates_like_decode(tello):
    from bgloco.sim_harness.wire import CommandCache

    cache = CommandCache()
    c = _hold(tello)
    for k in range(3):
        c.utime, c.seq, c.state_seq = 2000 * k, k, k - 1
        cmd, key = cache.decode(c.encode())
        assert (cmd.utime, cmd.seq, cmd.state_seq) == (2000 * k, k, k - 1)
        assert list(cmd.kp) == c.kp and list(cmd.q_des) == c.q_des and cmd.mode == c.mode
    assert cache.hits == 2
    bad = _hold(tello)
    bad.kp = [-1.0] + bad.kp[1:]
    for _ in range(2):  # an invalid message is never remembered as valid
        with pytest.raises(messages.ValidationError):
            cache.decode(bad.encode())
    c.kd = [float("nan")] + c.kd[1:]
    with pytest.raises(messages.ValidationError):
        cache.decode(c.encode())
    # the emulator skips rewriting gains only for the law in force
    e = Emulator(tello, C.resolve("flat"), seed=0, take_every=4)
    good = _hold(tello)
    cmd, key = CommandCache().decode(good.encode())
    assert e.apply_command(cmd, key)
    gain = e.model.actuator_gainprm[e._ai, 0].copy()
    e._set_damping()  # a timeout replaces the law: the same command must set the gains again
    assert e.apply_command(cmd, key)
    np.testing.assert_array_equal(e.model.actuator_gainprm[e._ai, 0], gain)


def test_realtime_command_timeout_damps_and_is_counted():
    cfg = harness.HarnessConfig(robot="tello", course="flat", seed=0, mode="realtime", duration=0.6,
                                lcm_url=_url(), stop_on_verdict=False)
    summary, resp = _run_with_responder(cfg, answer_limit=300)  # 0.3 s of answers to 1 kHz states
    assert summary.mode == "realtime" and summary.sim_time == pytest.approx(0.6, abs=0.01)
    assert summary.command_timeouts >= 1 and summary.commands_accepted == 300
    # silent from about t = 0.3 s; damping 20 ms later, until the end at 0.6 s (a loaded machine
    # may have delayed some answers by more than 20 ms before: more, shorter damping periods)
    assert 0.15 < summary.damping_time < 0.3
    assert 0.5 < summary.realtime_factor < 1.5 and 0.0 <= summary.max_lag < 0.3


def test_stop_and_push_over_sim_control():
    push = bglcm.sim_control_t()
    push.command, push.push, push.duration = push.COMMAND_PUSH, [30.0, 0, 0, 0, 0, 0], 0.05
    stop = bglcm.sim_control_t()
    stop.command = stop.COMMAND_STOP
    cfg = harness.HarnessConfig(robot="tello", course="flat", seed=0, duration=100.0, lcm_url=_url(),
                                stop_on_verdict=False)
    summary, _ = _run_with_responder(cfg, controls=((1.0, push), (2.0, stop)))
    assert summary.reason == "stopped" and not summary.success
    assert summary.pushes == 1 and 0 < summary.sim_time < 100


def test_reset_over_sim_control_loads_the_new_course():
    reset = bglcm.sim_control_t()
    reset.command, reset.course, reset.seed = reset.COMMAND_RESET, C.resolve("platform_0.15").to_json(), 9
    stop = bglcm.sim_control_t()
    stop.command = stop.COMMAND_STOP
    cfg = harness.HarnessConfig(robot="tello", course="flat", seed=0, duration=100.0, lcm_url=_url(),
                                stop_on_verdict=False)
    summary, resp = _run_with_responder(cfg, controls=((0.8, reset), (1.6, stop)))
    assert summary.course == "platform_0.15" and summary.obstacles_total == 2
    assert summary.reason == "stopped"
    # sim time restarted at the reset: the states' utime went back to 0 once, seq kept counting
    js = [bglcm.joint_state_t.decode(d) for ch, d in resp.recorded if ch == channels.JOINT_STATE]
    seqs = [m.seq for m in js]
    assert seqs == sorted(seqs)
    drops = [b.utime for a, b in zip(js, js[1:]) if b.utime < a.utime]
    assert drops == [0]


def test_daemon_lost_in_lockstep():
    cfg = harness.HarnessConfig(robot="tello", course="flat", seed=0, duration=10.0, lcm_url=_url(),
                                lockstep_timeout=0.3, stop_on_verdict=False)
    summary, resp = _run_with_responder(cfg, answer_limit=200)
    assert summary.reason == "daemon lost" and summary.sim_time == pytest.approx(0.4)
    assert not summary.success and summary.commands_accepted == 200


def test_cli_flags_and_sigterm_writes_summary(tmp_path):
    import argparse

    p = argparse.ArgumentParser()
    harness_cmd.register(p.add_subparsers())
    args = p.parse_args(["harness", "--robot", "tello", "--course", "random", "--seed", "3", "--mode", "realtime",
                         "--duration", "5", "--summary-json", "x.json", "--carry-box", "1.5",
                         "--push", "t=2,force=1:2:3,duration=0.1", "--push", "t=3,force=0:0:0,torque=0:0:1"])
    cfg = harness_cmd.config_from_args(args)
    assert (cfg.course, cfg.seed, cfg.mode, cfg.duration, cfg.carry_box_kg) == ("random", 3, "realtime", 5.0, 1.5)
    assert cfg.pushes[0] == harness.PushConfig(t=2.0, force=(1.0, 2.0, 3.0), duration=0.1)
    assert cfg.pushes[1].torque == (0.0, 0.0, 1.0)
    assert callable(args.func)
    with pytest.raises(ValueError, match="force"):
        harness_cmd.parse_push("t=1,force=1:2")
    # a harness process with no daemon, stopped by SIGTERM while it waits: the summary is written
    summary = tmp_path / "s.json"
    code = ("import argparse,sys; from bgloco.tools import harness_cmd as h; p=argparse.ArgumentParser();"
            "h.register(p.add_subparsers()); a=p.parse_args(sys.argv[1:]); sys.exit(a.func(a))")
    env = dict(os.environ, LCM_DEFAULT_URL=_url())
    proc = subprocess.Popen([sys.executable, "-c", code, "harness", "--course", "gap_0.3", "--quiet",
                             "--summary-json", str(summary)], env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 30
    line = ""
    while "robot tello" not in line and time.time() < deadline:
        line = proc.stderr.readline()
    proc.send_signal(signal.SIGTERM)
    try:
        assert proc.wait(20) == 0
    finally:
        proc.stderr.close()
    out = json.loads(summary.read_text())
    assert out["reason"] == "interrupted (SIGTERM)" and out["success"] is False
    assert out["course"] == "gap_0.3" and out["config"]["course"] == "gap_0.3"


def test_config_file_and_flags(tmp_path):
    import argparse

    f = tmp_path / "h.toml"
    f.write_text(
        'course = "gap_0.3"\nduration = 7\n[scene]\nstart_x = 0.3\n[devices.heightmap]\nnoise = 0.0\n'
        '[[pushes]]\nt = 1.0\nforce = [0, 20, 0]\n'
    )
    p = argparse.ArgumentParser()
    harness_cmd.register(p.add_subparsers())
    cfg = harness_cmd.config_from_args(p.parse_args(["harness", "--config", str(f), "--seed", "2"]))
    assert (cfg.course, cfg.duration, cfg.seed, cfg.scene.start_x) == ("gap_0.3", 7.0, 2, 0.3)
    assert cfg.devices.heightmap.noise == 0.0 and cfg.pushes[0].force == (0.0, 20.0, 0.0)
    f.write_text("[scene]\nstart = 1\n")
    with pytest.raises(ValueError, match=r"scene: unknown key.*start"):
        harness_cmd.config_from_args(p.parse_args(["harness", "--config", str(f)]))
    with pytest.raises(ValueError, match="control_period"):
        harness.HarnessConfig(control_period=0.0013)


def test_video_is_written_offscreen(tmp_path):
    out = tmp_path / "run.gif"
    code = (
        "import sys, threading; from bgloco import robots, messages;"
        "from bgloco.sim_harness import harness; from bgloco.sim_harness.hold_responder import HoldResponder;"
        "url = sys.argv[1]; r = HoldResponder(robots.load('tello'), messages.connect(url)); e = threading.Event();"
        "threading.Thread(target=r.spin, args=(e, 0.01), daemon=True).start();"
        "s = harness.run(harness.HarnessConfig(course='gap_0.3', duration=0.2, lcm_url=url, video=sys.argv[2]));"
        "e.set(); print(s.video_frames)"
    )
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    res = subprocess.run([sys.executable, "-c", code, _url(), str(out)], env=env, capture_output=True, text=True,
                         timeout=120)
    if res.returncode != 0 and "offscreen rendering failed" in res.stderr:
        pytest.skip("no offscreen OpenGL here")
    assert res.returncode == 0, res.stderr
    from PIL import Image

    with Image.open(out) as im:
        assert im.n_frames == int(res.stdout.split()[-1]) == 7 and im.size == (640, 480)
    with pytest.raises(ValueError, match="ffmpeg|gif"):
        if __import__("shutil").which("ffmpeg"):
            raise ValueError("ffmpeg present: .mp4 accepted")
        harness.HarnessConfig(video=str(tmp_path / "x.mp4"))


def test_noise_stream_draws_the_numbers_of_one_call_per_draw():
    """Devices draw their white noise in blocks (dev.NormalStream): the same numbers, in the
    same order and scaled the same, as one rng.standard_normal(shape) per sample."""
    scale = np.array([[0.1], [2.0], [0.5]])
    s = dev.NormalStream(np.random.default_rng(7), (3, 3), scale, block=16)
    ref = np.random.default_rng(7)
    for _ in range(40):  # across block boundaries
        np.testing.assert_array_equal(s.next(), scale * ref.standard_normal((3, 3)))


def test_torso_stats_match_the_series_in_constant_memory():
    """The summary's torso figures, kept as running values (a soak adds one sample per period):
    the same numbers as computed from the whole series, with only ~1 s of samples held."""
    from bgloco.sim_harness.harness import TorsoStats

    rng = np.random.default_rng(4)
    n, dt = 5000, 0.002
    t = dt * np.arange(1, n + 1)
    z = 0.6 + 0.05 * rng.standard_normal(n)
    c = np.cos(0.2 * rng.random(n))
    st = TorsoStats(dt)
    for ti, zi, ci in zip(t, z, c):
        st.add(float(ti), float(zi), float(ci))
    got = st.summary(0.61)
    tilt = np.arccos(c)
    assert got["samples"] == n and got["z_start"] == 0.61
    assert got["z_final"] == z[-1] and got["z_min"] == z.min() and got["z_max"] == z.max()
    assert got["z_mean_last_1s"] == pytest.approx(z[t >= t[-1] - 1.0].mean(), abs=1e-12)
    assert got["tilt_max"] == pytest.approx(tilt.max()) and got["tilt_final"] == pytest.approx(tilt[-1])
    assert got["tilt_max_after_0.5s"] == pytest.approx(tilt[t > 0.5].max())
    assert len(st._window) <= int(1.0 / dt) + 1
    assert TorsoStats(dt).summary(0.6) == {}
