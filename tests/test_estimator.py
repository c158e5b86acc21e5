"""State estimator on synthetic data: exact kinematic truth, emulated sensors (the harness's
seeded IMU and encoder models: noise, bias, quantisation), and the plan's contact flags.

Scenarios: standing still on both feet (the brief's check: velocity RMS < 0.03 m/s after
starting 0.36 m/s off), swaying on the left foot with the right foot in the air (the base
moving in all 6 DoF), the same with an IMU site that is offset and rotated from the base,
and the health flags."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from bgloco import robots
from bgloco.daemon.estimator import EstimatorConfig, EstimatorHealth, StateEstimator
from bgloco.daemon.tasks import WbcModel, wbc_model_from_robot
from bgloco.sim_harness.devices import EncoderConfig, Imu, ImuConfig, JointEncoders

ROBOTS = robots.names()
G_W = np.array([0.0, 0.0, -9.81])
DT = 0.002


class Truth:
    """Exact trajectories of a robot whose left foot is fixed to the world (sway) or which
    stands still (stand). Everything from pinocchio kinematics; derivatives by central
    differences (h = 1e-4 s)."""

    def __init__(self, wbc: WbcModel, q_pin_nominal, sway: bool, rng):
        self.wbc, self.model = wbc, wbc.model
        self.data = self.model.createData()
        self.q0 = np.array(q_pin_nominal)
        self.sway = sway
        nj = wbc.nj
        self.amp = rng.uniform(0.05, 0.12, nj) if sway else np.zeros(nj)
        self.freq = rng.uniform(0.3, 0.8, nj)
        self.phase = rng.uniform(0, 2 * np.pi, nj)
        self.foot = wbc.contact_frame_ids[0]          # left toe site (on the left foot body)
        self.T_WF0 = self._T_BF(0.0) if sway else None
        if sway:
            # place the robot so that the left foot starts where the nominal pose has it
            T_WB0 = pin.XYZQUATToSE3(np.r_[self.q0[:3], self.q0[3:7]])
            self.T_WF0 = T_WB0 * self._T_BF(0.0)

    def qj(self, t):
        return self.q0[self.wbc.q_index] + self.amp * np.sin(2 * np.pi * self.freq * t + self.phase) \
            - self.amp * np.sin(self.phase)

    def _T_BF(self, t):
        q = self.q0.copy()
        q[:7] = [0, 0, 0, 0, 0, 0, 1]
        q[self.wbc.q_index] = self.qj(t)
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.SE3(self.data.oMf[self.foot])

    def T_WB(self, t):
        if not self.sway:
            return pin.XYZQUATToSE3(np.r_[self.q0[:3], self.q0[3:7]])
        return self.T_WF0 * self._T_BF(t).inverse()

    def sample(self, t, h=1e-4):
        """q_joints, qd_joints, p_WB, v_WB (world), R_WB, w_B, and the IMU truth (quat_WI
        wxyz, w_I, f_I) at time t, for the IMU site placement T_BI of the model."""
        Tm, T0, Tp = self.T_WB(t - h), self.T_WB(t), self.T_WB(t + h)
        v_WB = (Tp.translation - Tm.translation) / (2 * h)
        w_B = pin.log3(Tm.rotation.T @ Tp.rotation) / (2 * h)
        T_BI = self.model.frames[self.wbc.imu_frame_id].placement
        pI = [(T * T_BI).translation for T in (Tm, T0, Tp)]
        a_WI = (pI[2] - 2 * pI[1] + pI[0]) / h ** 2
        R_WI = T0.rotation @ T_BI.rotation
        f_I = R_WI.T @ (a_WI - G_W)
        w_I = T_BI.rotation.T @ w_B
        qz = pin.Quaternion(R_WI)
        quat_WI = np.array([qz.w, qz.x, qz.y, qz.z])
        qdj = (self.qj(t + h) - self.qj(t - h)) / (2 * h)
        return dict(qj=self.qj(t), qdj=qdj, p_WB=T0.translation.copy(), v_WB=v_WB,
                    R_WB=T0.rotation.copy(), w_B=w_B, quat_WI=quat_WI, w_I=w_I, f_I=f_I)


def run(wbc, truth, contact, seconds, seed, v0_error=(0.3, -0.2, 0.1), config=EstimatorConfig(),
        ground_z=0.0, terrain_z=None):
    rng = np.random.default_rng(seed)
    imu = Imu(ImuConfig(), rng)
    enc = JointEncoders(EncoderConfig(), wbc.nj, rng)
    est = StateEstimator(wbc, config)
    s = truth.sample(0.0)
    m_imu = imu.measure(0.0, s["quat_WI"], s["w_I"], s["f_I"])
    m_enc = enc.measure(0.0, s["qj"], s["qdj"], np.zeros(wbc.nj))
    # the nominal pose has the soles on z = 0 (test_standing_converges checks); another ground_z
    # starts the estimate that far off
    out = est.reset(0.0, m_enc.q, m_enc.qd, m_imu.quat, m_imu.gyro, contact,
                    p_WB_xy=s["p_WB"][:2], ground_z=ground_z, v_WB=s["v_WB"] + np.asarray(v0_error))
    log = []
    for k in range(1, int(round(seconds / DT)) + 1):
        t = k * DT
        s = truth.sample(t)
        m_imu = imu.measure(t, s["quat_WI"], s["w_I"], s["f_I"])
        m_enc = enc.measure(t, s["qj"], s["qdj"], np.zeros(wbc.nj))
        out = est.step(t, m_enc.q, m_enc.qd, m_imu.quat, m_imu.gyro, m_imu.accel, contact, terrain_z)
        log.append((t, out, s))
    return est, log


def rms(log, t_from, key_est, key_true):
    err = np.array([getattr(o, key_est) - s[key_true] for t, o, s in log if t >= t_from])
    return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


def ground_truth_contacts_on_floor(robot):
    """The nominal pose has the soles at z = 0 (checked: the estimator's reset assumes it)."""
    model = robot.pin_model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.array(robot.q_pin_nominal))
    wbc = wbc_model_from_robot(robot)
    return np.array([data.oMf[f].translation[2] for f in wbc.contact_frame_ids])


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    return robots.load(request.param)


def test_standing_converges(robot):
    """Standing still with noisy sensors, starting 0.36 m/s off: velocity RMS < 0.03 m/s after
    1 s, position error < 2 cm, orientation from the IMU, health OK."""
    z_soles = ground_truth_contacts_on_floor(robot)
    assert np.abs(z_soles).max() < 2e-3
    wbc = wbc_model_from_robot(robot)
    truth = Truth(wbc, robot.q_pin_nominal, sway=False, rng=np.random.default_rng(0))
    est, log = run(wbc, truth, np.ones(4, bool), 4.0, seed=1)
    v_rms = rms(log, 1.0, "v_WB", "v_WB")
    assert v_rms < 0.03, f"{robot.name}: velocity RMS {v_rms:.4f} m/s"
    p_err = max(np.linalg.norm(o.p_WB - s["p_WB"]) for t, o, s in log if t >= 1.0)
    assert p_err < 0.02, f"{robot.name}: position error {p_err:.4f} m"
    t, out, s = log[-1]
    assert pin.log3(out.R_WB.T @ s["R_WB"]).__abs__().max() < 0.02
    assert out.health == EstimatorHealth.OK
    assert np.all(out.cov_diag > 0) and np.all(out.cov_diag[3:] < 0.01)
    # the output's pinocchio state is consistent with its world-frame fields
    np.testing.assert_allclose(out.R_WB @ out.v[:3], out.v_WB, atol=1e-12)
    np.testing.assert_allclose(out.q[:3], out.p_WB)


@pytest.mark.parametrize("imu_offset", [False, True])
def test_single_stance_sway_tracks_velocity(robot, imu_offset):
    """Left foot fixed, right foot in the air, every joint moving: the base moves in 6 DoF
    (about 0.1 m/s). Velocity RMS < 0.03 m/s, CoM velocity RMS < 0.03 m/s. With
    `imu_offset` the IMU site is moved 8 cm and rotated 90 deg about z and 20 deg about x
    in the model that both the truth and the estimator use."""
    model = pin.Model(robot.pin_model)
    if imu_offset:
        fid = model.getFrameId(robot.config.imu_site)
        model.frames[fid].placement = pin.SE3(pin.rpy.rpyToMatrix(0.35, 0.0, np.pi / 2),
                                              np.array([0.05, -0.04, 0.05]))
    cfg = robot.config
    wbc = WbcModel.build(model, joint_names=cfg.joint_names,
                         contact_frames={"left_toe": cfg.feet.left.toe, "left_heel": cfg.feet.left.heel,
                                         "right_toe": cfg.feet.right.toe, "right_heel": cfg.feet.right.heel},
                         base_frame=cfg.torso_body, imu_frame=cfg.imu_site,
                         hand_frames={"left": cfg.hands.left, "right": cfg.hands.right},
                         q_nominal=robot.q_nominal, tau_max=robot.limits.tau_max)
    truth = Truth(wbc, robot.q_pin_nominal, sway=True, rng=np.random.default_rng(2))
    contact = np.array([True, True, False, False])
    est, log = run(wbc, truth, contact, 4.0, seed=3)
    speed = np.sqrt(np.mean([np.sum(s["v_WB"] ** 2) for _, _, s in log]))
    assert speed > 0.03, "the synthetic sway barely moves: the test would be vacuous"
    v_rms = rms(log, 1.0, "v_WB", "v_WB")
    assert v_rms < 0.03, f"{robot.name}: velocity RMS {v_rms:.4f} m/s (true speed {speed:.3f})"
    # CoM velocity from the estimate vs the truth's CoM velocity
    data = model.createData()
    errs = []
    for t, o, s in log:
        if t < 1.0:
            continue
        q = wbc.q_pin(s["p_WB"], np.r_[pin.Quaternion(s["R_WB"]).w, pin.Quaternion(s["R_WB"]).vec()], s["qj"])
        v = wbc.v_pin(s["R_WB"].T @ s["v_WB"], s["w_B"], s["qdj"])
        pin.centerOfMass(model, data, q, v)
        errs.append(o.v_WCoM - data.vcom[0])
        np.testing.assert_allclose(o.w_B, s["w_B"], atol=0.05)
    v_com_rms = float(np.sqrt(np.mean(np.sum(np.array(errs) ** 2, axis=1))))
    assert v_com_rms < 0.03, f"{robot.name}: CoM velocity RMS {v_com_rms:.4f}"


def test_health_flags(robot):
    """No contact for longer than max_no_contact_s -> NO_CONTACT; a bad quaternion is not fused
    (BAD_INPUT, state unchanged); step before reset raises."""
    wbc = wbc_model_from_robot(robot)
    est = StateEstimator(wbc)
    with pytest.raises(RuntimeError):
        est.step(0.0, robot.q_nominal, np.zeros(wbc.nj), [1, 0, 0, 0], np.zeros(3), [0, 0, 9.81],
                 np.ones(4, bool))
    qj, z = robot.q_nominal, np.zeros(wbc.nj)
    est.reset(0.0, qj, z, [1, 0, 0, 0], np.zeros(3), np.ones(4, bool))
    out = est.step(0.002, qj, z, [1, 0, 0, 0], np.zeros(3), [0, 0, 9.81], np.ones(4, bool))
    assert out.health == EstimatorHealth.OK
    bad = est.step(0.004, qj, z, [2, 0, 0, 0], np.zeros(3), [0, 0, 9.81], np.ones(4, bool))
    assert bad.health == EstimatorHealth.BAD_INPUT
    np.testing.assert_array_equal(bad.p_WB, out.p_WB)
    t = 0.004
    for _ in range(600):
        t += 0.002
        out = est.step(t, qj, z, [1, 0, 0, 0], np.zeros(3), np.zeros(3), np.zeros(4, bool))
    assert out.health == EstimatorHealth.NO_CONTACT
    # in the air it is dead reckoning: zero specific force is free fall at g for 1.2 s
    assert abs(out.v_WB[2] + 9.81 * 1.2) < 0.1


def test_gyro_bias_is_removed_and_standing_position_does_not_drift():
    """Tello standing still for 20 s with the emulated IMU's constant gyro bias (a few
    mrad/s). The bias, estimated against the IMU's own quaternion, is within 0.5 mrad/s of the
    truth after 10 s; the velocity has no offset left (|mean error| < 0.5 mm/s over the last
    10 s; the bias alone gives r x b_g, 1.5 to 2.6 mm/s here over Tello's 0.68 m legs); the
    base position drifts < 0.04 mm/s (a line fit over the last 10 s; without the bias
    estimate 0.08 to 0.1 mm/s, the rate the 12-minute closed-loop stand showed)."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    truth = Truth(wbc, robot.q_pin_nominal, sway=False, rng=np.random.default_rng(0))
    est, log = run(wbc, truth, np.ones(4, bool), 20.0, seed=5, v0_error=(0.0, 0.0, 0.0))
    imu_bias = Imu(ImuConfig(), np.random.default_rng(5)).gyro_bias   # what run() drew
    late = [(t, o, s) for t, o, s in log if t >= 10.0]
    b_err = max(np.abs(o.gyro_bias_I - imu_bias).max() for _, o, _ in late)
    assert np.abs(imu_bias).max() > 1e-3, "the drawn bias is too small for the test to mean anything"
    assert b_err < 5e-4, f"gyro bias error {b_err * 1e3:.2f} mrad/s (bias {imu_bias * 1e3} mrad/s)"
    v_mean = np.mean([o.v_WB - s["v_WB"] for _, o, s in late], axis=0)
    assert np.abs(v_mean[:2]).max() < 5e-4, f"velocity offset {v_mean * 1e3} mm/s"
    t = np.array([t for t, _, _ in late])
    e = np.array([o.p_WB[:2] - s["p_WB"][:2] for _, o, s in late])
    rate = np.abs([np.polyfit(t, e[:, i], 1)[0] for i in range(2)]).max()
    assert rate < 4e-5, f"position drift {rate * 1e3:.3f} mm/s"


def test_gyro_bias_estimate_off_keeps_the_raw_rate():
    """gyro_bias_init = 0 turns the estimate off: w_B is the rotated raw gyro."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    from bgloco.daemon.estimator import EstimatorConfig
    est = StateEstimator(wbc, EstimatorConfig(gyro_bias_init=0.0))
    qj, z = robot.q_nominal, np.zeros(wbc.nj)
    gyro = np.array([0.01, -0.02, 0.03])
    est.reset(0.0, qj, z, [1, 0, 0, 0], gyro, np.ones(4, bool))
    out = est.step(0.002, qj, z, [1, 0, 0, 0], gyro, [0, 0, 9.81], np.ones(4, bool))
    np.testing.assert_allclose(out.w_B, est.R_BI @ gyro, atol=1e-15)
    np.testing.assert_array_equal(out.gyro_bias_I, 0.0)


def test_gyro_bias_skips_a_repeated_imu_sample():
    """A tick that reuses the previous IMU message (same quaternion: a stale sample) leaves
    the gyro-bias estimate untouched; a fresh sample moves it."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    est = StateEstimator(wbc)
    qj, z = robot.q_nominal, np.zeros(wbc.nj)
    gyro = np.array([0.004, -0.003, 0.002])
    est.reset(0.0, qj, z, [1, 0, 0, 0], gyro, np.ones(4, bool))
    quat = pin.Quaternion(pin.exp3(np.array([1e-5, 0.0, 0.0])))
    q1 = [quat.w, quat.x, quat.y, quat.z]
    b1 = est.step(0.002, qj, z, q1, gyro, [0, 0, 9.81], np.ones(4, bool)).gyro_bias_I
    assert np.abs(b1).max() > 0
    b2 = est.step(0.004, qj, z, q1, gyro, [0, 0, 9.81], np.ones(4, bool)).gyro_bias_I
    np.testing.assert_array_equal(b2, b1)
    b3 = est.step(0.006, qj, z, [1, 0, 0, 0], gyro, [0, 0, 9.81], np.ones(4, bool)).gyro_bias_I
    assert np.abs(b3 - b1).max() > 0


def test_contact_speed_weighting_discounts_a_point_that_is_not_still():
    """`contact_speed_scale`: a contact point flagged down while it moves (a foot still landing,
    here the swinging right foot flagged in contact during the sway) corrupts the unweighted
    velocity rows; weighted by 1 / (1 + (s_k / scale)^2) (s_k: the point's world speed under the
    prior), the estimate keeps its accuracy, and with truthful flags the weighting costs nothing."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    truth = Truth(wbc, robot.q_pin_nominal, sway=True, rng=np.random.default_rng(2))
    lying = np.ones(4, bool)                       # the right foot swings but is flagged down
    honest = np.array([True, True, False, False])
    figures = {}
    for scale in (0.0, 0.05):
        for name, contact in (("lying", lying), ("honest", honest)):
            _, log = run(wbc, truth, contact, 4.0, seed=3, config=EstimatorConfig(contact_speed_scale=scale))
            figures[scale, name] = rms(log, 1.0, "v_WB", "v_WB")
    assert figures[0.0, "lying"] > 0.05, f"the false contact barely matters: the test would be vacuous {figures}"
    assert figures[0.05, "lying"] < 0.4 * figures[0.0, "lying"] and figures[0.05, "lying"] < 0.03, figures
    assert figures[0.05, "honest"] < 0.03 and figures[0.05, "honest"] < 1.1 * figures[0.0, "honest"], figures


def test_landing_speed_max_holds_a_landing_foot_that_still_moves_off_the_filter():
    """`landing_speed_max`: after a flight (no contact flag for >= landing_flight_min), a point
    flagged down whose world speed under the prior exceeds the limit is not yet used (no velocity
    row, not reported in contact) during `landing_window`, so a foot flagged down while it still
    reaches down (here the right knee flexing at 8 rad/s on a robot standing still) does not pull
    the velocity estimate; once the window is over the flagged points are used again. With the
    option off the same input drags the estimate off."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    qj, still = np.array(robot.q_nominal, float), np.zeros(wbc.nj)
    moving = still.copy()
    moving[wbc.joint_names.index("right_knee")] = 8.0
    quat, gyro, acc = [1, 0, 0, 0], np.zeros(3), np.array([0.0, 0.0, 9.81])
    both, none = np.ones(4, bool), np.zeros(4, bool)

    def landing(config):
        est = StateEstimator(wbc, config)
        est.reset(0.0, qj, still, quat, gyro, both)
        t, outs = 0.0, {}
        for name, t_end, contact, qd in (("stand", 0.5, both, still), ("flight", 0.7, none, still),
                                         ("landing", 0.8, both, moving), ("settle", 1.4, both, still)):
            while t < t_end - 1e-9:
                t += DT
                out = est.step(t, qj, qd, quat, gyro, acc, contact)
                outs.setdefault(name, []).append(out)
        return outs

    on = landing(EstimatorConfig(landing_speed_max=0.3, landing_window=0.3))
    off = landing(EstimatorConfig())
    speed = lambda outs: max(float(np.linalg.norm(o.v_WB)) for o in outs["landing"])  # noqa: E731
    assert speed(off) > 0.3, f"the moving foot barely matters: the test would be vacuous ({speed(off):.3f})"
    assert speed(on) < 0.05, speed(on)
    assert all(o.contact.tolist() == [True, True, False, False] for o in on["landing"])
    assert all(o.contact.all() for o in off["landing"])
    # the window (0.3 s from the first flag at 0.702 s) is over: all flagged points are used again
    late = [o for o in on["settle"] if o.t > 1.01]
    assert late and all(o.contact.all() for o in late)
    assert float(np.linalg.norm(on["settle"][-1].v_WB)) < 0.02


def test_landing_still_lets_a_stopped_foot_correct_a_prior_that_is_off():
    """`landing_still_dv`: the speed test of `landing_speed_max` trusts the prior. After a flight
    whose accelerometer integration went 0.5 m/s wrong along x (here a false 2.5 m/s^2 over 0.2 s of
    free fall, both legs swinging), feet that stand still read 0.5 m/s under the prior and are kept
    out for the whole window: nothing corrects the estimate. The stillness test needs no prior (a
    point's world-velocity change over 20 ms, from the kinematics and the accelerometer): a foot is
    used 20 ms after it stopped and the estimate comes back, while a foot that still moves (the right
    knee flexing at 8 rad/s) stays out until it stops."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    qj, still = np.array(robot.q_nominal, float), np.zeros(wbc.nj)
    moving = still.copy()
    moving[wbc.joint_names.index("right_knee")] = 8.0
    swinging = still.copy()                       # in the flight both legs swing
    swinging[wbc.joint_names.index("left_knee")] = swinging[wbc.joint_names.index("right_knee")] = 3.0
    quat, gyro = [1, 0, 0, 0], np.zeros(3)
    acc, acc_wrong = np.array([0.0, 0.0, 9.81]), np.array([2.5, 0.0, 0.0])   # flight: free fall
    both, none = np.ones(4, bool), np.zeros(4, bool)

    def landing(config, qd_landing):
        est = StateEstimator(wbc, config)
        est.reset(0.0, qj, still, quat, gyro, both)
        t, outs, q = 0.0, {}, qj.copy()
        for name, t_end, contact, qd, a in (("stand", 0.5, both, still, acc), ("flight", 0.7, none, swinging, acc_wrong),
                                            ("landing", 0.8, both, qd_landing, acc), ("settle", 0.9, both, still, acc)):
            while t < t_end - 1e-9:
                t += DT
                q = q + qd * DT
                outs.setdefault(name, []).append(est.step(t, q, qd, quat, gyro, a, contact))
        return outs

    speed_only = landing(EstimatorConfig(landing_speed_max=0.3, landing_window=0.3), still)
    vx = lambda outs, name: outs[name][-1].v_WB[0]  # noqa: E731
    assert vx(speed_only, "flight") > 0.45, "the flight did not put the prior off: the test would be vacuous"
    # the speed test alone: standing feet not used in the landing or after it (the window is 0.3 s)
    assert not any(o.contact.any() for o in speed_only["landing"] + speed_only["settle"])
    assert vx(speed_only, "settle") > 0.45
    cfg = EstimatorConfig(landing_speed_max=0.3, landing_window=0.3, landing_still_dv=0.1)
    for qd_landing in (still, moving):
        out = landing(cfg, qd_landing)
        left = [bool(o.contact[:2].all()) for o in out["landing"]]
        assert not any(left[:9]) and all(left[11:]), left       # used from 20 ms after it stopped
        assert abs(vx(out, "landing")) < 0.05
        right = [bool(o.contact[2:].any()) for o in out["landing"]]
        if qd_landing is moving:
            assert not any(right), right                         # still moving: kept out
            assert all(o.contact.all() for o in out["settle"] if o.t > 0.825)
        else:
            assert right == left
        assert float(np.linalg.norm(out["settle"][-1].v_WB)) < 0.03


def test_terrain_height_rows_tie_the_base_height_to_the_map():
    """`terrain_z_noise`: a point in contact with a terrain height given measures its own z. Standing
    on the floor (z = 0) with the estimate started 5 cm high, the leg kinematics alone keep the
    offset (nothing else measures height); with the floor's height under the points the estimate
    comes down to the truth within 2 s. NaN heights and points not in contact are not used: all
    NaN gives the option-off estimate (to rounding: the filter has 4 more, empty, rows)."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    truth = Truth(wbc, robot.q_pin_nominal, sway=False, rng=np.random.default_rng(0))
    both = np.ones(4, bool)
    on = EstimatorConfig(terrain_z_noise=0.02)

    def z_error(config, terrain_z, contact=both):
        _, log = run(wbc, truth, contact, 2.0, seed=1, config=config, ground_z=0.05, terrain_z=terrain_z)
        return log, abs(float(log[-1][1].p_WB[2] - log[-1][2]["p_WB"][2]))

    _, off = z_error(EstimatorConfig(), np.zeros(4))
    assert off > 0.045, f"the offset went away without the terrain rows: the test would be vacuous ({off:.4f})"
    _, tied = z_error(on, np.zeros(4))
    assert tied < 0.005, tied
    # two points given (the left foot's): still tied
    _, half = z_error(on, np.array([0.0, 0.0, np.nan, np.nan]))
    assert half < 0.01, half
    # no height known, or heights only for points not in contact: nothing changes
    log_nan, _ = z_error(on, np.full(4, np.nan))
    log_off, _ = z_error(EstimatorConfig(), None)
    np.testing.assert_allclose(np.array([o.p_WB for _, o, _ in log_nan]), np.array([o.p_WB for _, o, _ in log_off]),
                               rtol=0, atol=1e-9)
    left = np.array([True, True, False, False])
    log_swing, _ = z_error(on, np.array([np.nan, np.nan, 0.0, 0.0]), contact=left)
    log_swing_off, _ = z_error(EstimatorConfig(), None, contact=left)
    np.testing.assert_allclose(np.array([o.p_WB for _, o, _ in log_swing]),
                               np.array([o.p_WB for _, o, _ in log_swing_off]), rtol=0, atol=1e-9)
