"""State estimator: IMU orientation and rate, and a linear Kalman filter for base position and
velocity fusing the accelerometer with the leg kinematics of the points in contact.

Orientation and angular rate come from the IMU (BG_IMU), moved from the IMU site I to the base
B with the site's placement in the model (the site may be offset and rotated):

    R_WB = R_WI R_BI^T,     w_B = R_BI w_I            (R_BI: site rotation in the base frame)

The filter (after MIT Cheetah's linear position/velocity estimator, with an accelerometer
bias added) has the (9 + 3 nc)-dimensional state (21 for the 4 sole points)

    x = [p_WB (3), v_WB (3), p_W_k (3 per contact point k, 4 points), b_I (3)]

in m, m/s, m, m/s^2: base position and velocity (world), contact-point positions (world),
accelerometer bias (IMU frame). Process, with the accelerometer as input (specific force
f_I = R_WI^T (a_WI - g_W), rotated to world, gravity removed, lever arm r_W = R_WB p_BI):

    a_WB = R_WI (f_I - b_I) + g_W - w_W x (w_W x r_W)       (angular acceleration term dropped)
    p+ = p + v dt + a_WB dt^2 / 2,   v+ = v + a_WB dt,   p_k+ = p_k,   b+ = b

with white noise on the acceleration, on each contact point (small in contact, large out of
contact so that a swing point just follows the kinematics) and a random walk on the bias.
Measurements from the leg kinematics, per point k (r_W_k = R_WB p_B_k(q), m, world axes,
base-relative; u_W_k = w_W x r_W_k + R_WB J_k(q) qd, the point's velocity relative to the
base origin):

    r_W_k = p_W_k - p_WB            every point (ties a contact point to the base)
    -u_W_k = v_WB                   points in contact only (their world velocity is zero)
    p_W_k,z = h_k                   opt-in (`terrain_z_noise` > 0): points in contact whose terrain
                                    height h_k (the height map under them) the caller gives

The gyro's bias is removed first, estimated against the IMU's own orientation: the
quaternion is what the position rows use (through R_WB), the rate what the velocity rows use
(through w_W x r_W_k), and a constant gyro bias b_g makes the two disagree. Left in, it is a
velocity offset r_W x b_g (|r| = the leg length: 2.6 mm/s for Tello's 4 mrad/s), which the
filter can only split between a wrong accelerometer bias and a steady drift of p_WB together
with the contact points (the 12-minute stand: 0.09 mm/s, CoM 8 cm off the feet at the fall).
The residual angle e_I (3,), rad, IMU frame, is the gyro's integral minus the quaternion's
rotation (per fresh IMU sample over dt, theta_I = 2 vec(q_prev^-1 q), small angle) not yet
explained by the bias; per axis a 2-state filter (angle offset a, rate b_g; the axes share
its 2 x 2 covariance) with

    predict:  e += w_gyro dt - theta_I - b_g dt,   P = F P F^T + diag((s_g dt)^2, walk^2 dt)
    update:   the quaternion measures a with noise s_q: k = P[:, 0] / (P00 + s_q^2),
              b_g += k1 e,  e -= k0 e

(F = [[1, dt], [0, 1]]; s_g gyro white noise, s_q orientation noise, walk the bias random walk).
The slope of a line through many noisy angles converges as s_q / (T sqrt(N)), not as the
s_q / dt of a single rate sample.

The velocity measurements of the n points in contact share H and their noise, so they are
fused exactly as one measurement of their mean with variance sigma_v^2 / n (3 rows, not 3 n).
Contact is the plan's per-point flag (CONTACT_POINTS order); with no point in contact the
velocity rows are zeroed (not merely down-weighted), so dimensions never change.
Opt-in (`contact_speed_scale` > 0): the mean is weighted, w_k = 1 / (1 + (s_k / scale)^2) with
s_k = |v_prior + u_W_k| the point's world speed under the prior, variance sigma_v^2 / sum(w):
a foot flagged down while still descending (the walk flags it down up to 12 mm early) then
barely moves the estimate. Replayed open loop on a recorded Tello walk (scale 0.15 m/s) it
cuts the velocity error from 0.109 to 0.037 m/s RMS and the 12 s height drift from +33 to
-8 mm; in closed loop the walking tuning still relies on the unweighted estimate (it falls
with it), so it is off by default.
Opt-in (`landing_speed_max` > 0), after a flight only: over `landing_window` from the first
contact flag that follows at least `landing_flight_min` without one, a flagged point with
s_k above the limit is not used as a contact yet (no velocity row, swing process noise). The
flight leaves the velocity well known from the accelerometer and p, v strongly correlated; a
landing foot flagged down while it still falls, held fixed, moved the base height estimate by
5-15 cm within a few ticks (Tello's leap and jump landings). That test trusts the prior: with
`landing_still_dv` > 0 a flagged point whose world velocity changed by less than that over the
last `landing_still_window` is used too. The change needs no prior (the point's velocity relative
to the base from the kinematics, plus the base's accelerometer-integrated velocity change), and
a point in free fall changes by g per second: a prior put off by an impact (a foot standing, read
at 0.3-0.5 m/s under it) no longer keeps every point out for the whole window.
State, covariance and the filter's model matrices are allocated at construction (only the
products' small numpy temporaries are made per tick); the gain comes from a Cholesky
factorisation of the innovation covariance (Eigen's LLT via eigenpy); one pinocchio Data
(this consumer's own).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import eigenpy
import numpy as np
import pinocchio as pin

from .tasks import LWA, WbcModel

G_W = np.array([0.0, 0.0, -9.81])
"""Gravity, m/s^2, world frame."""


class EstimatorHealth(enum.IntEnum):
    """Estimator status, worst condition first in `EstimatorOutput.health`."""

    OK = 0
    NO_CONTACT = 1      # no point in contact for longer than `max_no_contact_s`: dead reckoning
    BAD_INPUT = 2       # non-finite input or non-unit quaternion: the tick was not fused
    DIVERGED = 3        # non-finite state or covariance, or speed above `max_speed`
    NOT_INITIALIZED = 4


_OK = EstimatorHealth.OK


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model and limits of the estimator (typed: load with bgloco.tools.typed_config)."""

    accel_noise: float = 0.5           # accelerometer / process acceleration noise, m/s^2/sqrt(Hz)
    accel_bias_walk: float = 0.01      # bias random walk, m/s^2/sqrt(s)
    accel_bias_init: float = 0.1       # initial bias std, m/s^2
    position_walk: float = 0.005       # base position process noise, m/sqrt(s)
    contact_walk: float = 0.002        # contact point drift while in contact, m/sqrt(s)
    swing_walk: float = 10.0           # contact point drift out of contact, m/sqrt(s)
    kin_position_noise: float = 0.003  # leg-kinematics position noise, m
    kin_velocity_noise: float = 0.05   # leg-kinematics velocity noise, m/s
    init_position_std: float = 0.01    # initial base position std, m
    init_velocity_std: float = 0.3     # initial base velocity std, m/s
    dt_nominal: float = 0.002          # tick period used when no previous time is known, s
    dt_max: float = 0.05               # longest prediction step, s (longer gaps are clipped)
    max_no_contact_s: float = 1.0      # flight longer than this is reported as NO_CONTACT, s
    max_speed: float = 20.0            # a faster estimate is DIVERGED, m/s
    quat_norm_tol: float = 0.01        # |norm(quat) - 1| allowed on the IMU quaternion
    gyro_bias_init: float = 0.005      # initial gyro-bias std, rad/s (0: no gyro-bias estimate)
    gyro_bias_walk: float = 1e-5       # gyro-bias random walk, rad/s/sqrt(s)
    gyro_noise: float = 0.005          # gyro white noise per sample, rad/s
    quat_noise: float = 0.002          # IMU orientation noise per axis, rad
    contact_speed_scale: float = 0.0   # m/s; > 0: a contact point's velocity row is weighted by
    #   1 / (1 + (s_k / scale)^2), s_k = |v_prior + u_k| its world speed under the prior (a foot
    #   still landing or rolling is not a fixed point); 0: every point in contact counts fully
    landing_speed_max: float = 0.0     # m/s; > 0: over `landing_window` after a flight (no point flagged in
    #   contact for at least `landing_flight_min`), a point flagged in contact whose world speed under
    #   the prior s_k exceeds this is taken as not yet down (no velocity row, swing process noise). After
    #   a flight the accelerometer-integrated velocity is good (Tello, 0.2 s leap: 2 cm/s) and a landing
    #   foot flagged down while it still falls or reaches down (1-4 m/s) would be held fixed: the base
    #   height estimate then moved 5-15 cm in a few ticks; 0: off
    landing_flight_min: float = 0.05   # s, the shortest span without a contact flag that counts as a flight
    landing_window: float = 0.1        # s, from the first contact flag after a flight
    landing_still_dv: float = 0.0      # m/s; > 0: ... a point whose world velocity changed by less than this
    #   over the last `landing_still_window` is used even when faster than landing_speed_max under the
    #   prior: it has stopped, so the prior is what is wrong. The change needs no prior: the point's
    #   velocity relative to the base (kinematics) plus the base's accelerometer-integrated velocity
    #   change. Without it a prior off by more than the limit (an impact) kept every point out for the
    #   whole window; 0: the speed test alone
    landing_still_window: float = 0.02  # s, ... over this span (its two ends and its middle)
    terrain_z_noise: float = 0.0       # m per tick; > 0: a point in contact with a terrain height given
    #   (`step(..., terrain_z=)`, the height map under it) measures its own z with this noise: the base
    #   height is then tied to the map instead of drifting with every touch-down; 0: off


@dataclass(frozen=True)
class EstimatorOutput:
    """One tick's state estimate. W world, B base (torso), units m, rad, s.

    t: time of the estimate, s. p_WB (3,), m. R_WB (3, 3); quat_WB (4,) (w, x, y, z).
    v_WB (3,) base linear velocity, m/s, WORLD frame. w_B (3,) angular velocity, rad/s, BASE frame.
    p_WCoM, v_WCoM (3,): whole-body CoM position / velocity, world.
    q (nq,), v (nv,): pinocchio convention (quaternion x,y,z,w; base linear velocity in the
        BASE frame).
    contact (4,) bool: points used as in contact (CONTACT_POINTS order).
    p_W_contacts (4, 3): filtered contact-point positions, m, world.
    accel_bias_I (3,): estimated accelerometer bias, m/s^2, IMU frame.
    cov_diag (6,): position (m^2) and velocity ((m/s)^2) covariance diagonal.
    health: EstimatorHealth.
    gyro_bias_I (3,): estimated gyro bias, rad/s, IMU frame (already removed from w_B).
    """

    t: float
    p_WB: np.ndarray
    R_WB: np.ndarray
    quat_WB: np.ndarray
    v_WB: np.ndarray
    w_B: np.ndarray
    p_WCoM: np.ndarray
    v_WCoM: np.ndarray
    q: np.ndarray
    v: np.ndarray
    contact: np.ndarray
    p_W_contacts: np.ndarray
    accel_bias_I: np.ndarray
    cov_diag: np.ndarray
    health: EstimatorHealth
    gyro_bias_I: np.ndarray | None = None


def _cross(a, b) -> list:
    """a x b for 3-sequences of Python floats (np.cross costs ~15 us of Python overhead, and
    numpy scalars from indexing an array ~10x a float's arithmetic)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _ro_bool(a) -> np.ndarray:
    a = np.array(a, dtype=bool)
    a.flags.writeable = False
    return a


class StateEstimator:
    """IMU attitude + linear Kalman filter on base position / velocity (module docstring).

    `reset(...)` before the first `step`; `step(...)` once per tick.
    """

    def __init__(self, wbc: WbcModel, config: EstimatorConfig = EstimatorConfig()):
        self.wbc = wbc
        self.config = config
        model = wbc.model
        self.model = model
        self.data = model.createData()               # this consumer's own Data (STYLE 5)
        base = model.frames[wbc.base_frame_id]
        imu = model.frames[wbc.imu_frame_id]
        if base.parentJoint != 1 or imu.parentJoint != 1:
            raise ValueError("StateEstimator: the base frame and the IMU site must be on the free-flyer body")
        if not base.placement.isIdentity(1e-9):
            raise ValueError("StateEstimator: the base frame must coincide with the free-flyer joint frame")
        self.R_BI = np.array(imu.placement.rotation)      # IMU site rotation in the base frame
        self.p_BI = np.array(imu.placement.translation)   # IMU site position in the base frame, m
        q_BI = pin.Quaternion(self.R_BI)
        q_BI.normalize()
        self._q_IB = (q_BI.w, -q_BI.x, -q_BI.y, -q_BI.z)   # conjugate, (w, x, y, z)
        nc = wbc.num_contacts
        self.nc = nc
        nx = 9 + 3 * nc                                   # p, v, contact points, bias
        self.nx = nx
        # r_k per point, one merged velocity row block; with terrain_z_noise, z_k per point
        self.ny = 3 * nc + 3 + (nc if config.terrain_z_noise > 0.0 else 0)
        self._i_z = 3 * nc + 3                            # first terrain-height row
        self._i_b = 6 + 3 * nc                            # index of the bias block
        self.x = np.zeros(nx)
        self.P = np.eye(nx)
        self._F = np.eye(nx)
        self._F[0:3, 3:6] = 0.0
        self._H = np.zeros((self.ny, nx))
        self._H_full = np.zeros((self.ny, nx))
        for k in range(nc):
            r = slice(3 * k, 3 * k + 3)
            self._H_full[r, 0:3] = -np.eye(3)                        # r_k = p_k - p
            self._H_full[r, 6 + 3 * k:9 + 3 * k] = np.eye(3)
        self._H_full[3 * nc:3 * nc + 3, 3:6] = np.eye(3)             # -mean_k u_k = v
        self._z_rows = np.zeros(nc, bool)                            # terrain rows in use in _H now
        self._y = np.zeros(self.ny)
        # the output buffer's layout (`_output`): the state x, then R_WB, quat_WB, w_B, p_WCoM,
        # v_WCoM, q, v, cov_diag, gyro_bias_I
        layout, i = {}, 0
        for name, n in (("x", nx), ("R", 9), ("quat", 4), ("w", 3), ("pcom", 3), ("vcom", 3),
                        ("q", model.nq), ("v", model.nv), ("cov", 6), ("gb", 3)):
            layout[name] = slice(i, i + n)
            i += n
        layout["size"] = i
        self._out_layout = layout
        # kinematics at the base origin: qk[0:3] and vk[0:3] (base position, linear velocity) stay 0
        self._qk = np.zeros(model.nq)
        self._vk = np.zeros(model.nv)
        # Views of this Data's buffers, taken once (eigenpy returns views of the Eigen members,
        # and the Data's vectors are sized at creation, so they never move): reading them costs
        # no pinocchio call per tick.
        d = self.data
        self._p_contacts = tuple(d.oMf[f].translation for f in wbc.contact_frame_ids)
        self._p_imu = d.oMf[wbc.imu_frame_id].translation
        self._com, self._vcom = d.com[0], d.vcom[0]
        self._r_W = np.zeros((nc, 3))
        self._u_W = np.zeros((nc, 3))
        self._pattern: tuple | None = None
        self._any_contact = False
        self._q_rate = np.zeros(nx)            # process-noise rate per state, (unit)^2 / s
        self._r_diag = np.zeros(self.ny)       # measurement variance per row
        self._vel_weights = np.zeros(nc)       # -1/n_contact for contact points, else 0
        self._P_diag = self.P.reshape(-1)[::nx + 1]   # view of P's diagonal (P is updated in place)
        self._F_dt = 0.0                       # the dt in F's p-v block
        self._t_prev: float | None = None
        # gyro bias against the IMU quaternion (module docstring)
        self._gb_e = (0.0, 0.0, 0.0)           # residual angle e_I, rad, IMU frame
        self._gb_P = (0.0, 0.0, 0.0)           # its filter's covariance (P00, P01, P11)
        self._gb_l = (0.0, 0.0, 0.0)           # the estimate b_g, rad/s, IMU frame (floats)
        self._gb = np.zeros(3)                 # the same as an array
        self._gb_quat = (1.0, 0.0, 0.0, 0.0)   # previous fresh IMU quaternion (w, x, y, z)
        self._gb_t = 0.0                       # its time, s
        self._t_last_contact = 0.0
        self._initialized = False
        self._last: EstimatorOutput | None = None

    # ------------------------------------------------------------------ kinematics
    def _attitude(self, imu_quat_wxyz, imu_gyro_I):
        """R_WI, R_WB, quat (pin, x y z w; a list of floats), w_B from the IMU reading."""
        # q_WB = q_WI (x) q_IB (Hamilton product, w x y z), q_IB the conjugate of q_BI
        aw, ax, ay, az = imu_quat_wxyz.tolist()
        bw, bx, by, bz = self._q_IB
        w = aw * bw - ax * bx - ay * by - az * bz
        x = aw * bx + ax * bw + ay * bz - az * by
        y = aw * by - ax * bz + ay * bw + az * bx
        z = aw * bz + ax * by - ay * bx + az * bw
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        if w < 0:
            n = -n
        w, x, y, z = w * n, x * n, y * n, z * n
        R_WB = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        R_WI = R_WB @ self.R_BI
        w_B = self.R_BI @ imu_gyro_I
        return R_WI, R_WB, [x, y, z, w], w_B

    def _leg_kinematics(self, quat_xyzw, w_B, q_joints, qd_joints):
        """Kinematics with the base at the world origin (zero linear velocity): contact points'
        r_W (base-relative positions, world axes) and u_W (velocities relative to the base
        origin); CoM position / velocity relative to the base origin; IMU lever arm r_W_I."""
        wbc, model, data = self.wbc, self.model, self.data
        qk, vk = self._qk, self._vk
        qk[3:7] = quat_xyzw
        qk[wbc.q_index] = q_joints
        vk[3:6] = w_B
        vk[wbc.v_index] = qd_joints
        pin.forwardKinematics(model, data, qk, vk)
        pin.updateFramePlacements(model, data)
        r_W, u_W = self._r_W, self._u_W
        for k, f in enumerate(wbc.contact_frame_ids):
            r_W[k] = self._p_contacts[k]
            u_W[k] = pin.getFrameVelocity(model, data, f, LWA).linear
        pin.centerOfMass(model, data, pin.KinematicLevel.VELOCITY, False)
        return self._com, self._vcom, self._p_imu

    # ------------------------------------------------------------------ API
    def reset(self, t: float, q_joints, qd_joints, imu_quat, imu_gyro, contact, *,
              p_WB_xy=(0.0, 0.0), ground_z: float = 0.0, v_WB=(0.0, 0.0, 0.0)) -> EstimatorOutput:
        """Initialise from one reading: orientation from the IMU, base height from the leg
        kinematics with the points in `contact` on the ground at height `ground_z` (m, world;
        all points if none is in contact: the lowest on the ground), base (x, y) = p_WB_xy (m),
        velocity v_WB (m/s, world)."""
        c = self.config
        contact = np.asarray(contact, bool)
        _, R_WB, quat, w_B = self._attitude(np.asarray(imu_quat, float), np.asarray(imu_gyro, float))
        self._leg_kinematics(quat, w_B, q_joints, qd_joints)
        z_pts = self._r_W[contact, 2] if contact.any() else np.array([self._r_W[:, 2].min()])
        self.x[:] = 0.0
        self.x[0:2] = p_WB_xy
        self.x[2] = ground_z - float(np.mean(z_pts))
        self.x[3:6] = v_WB
        for k in range(self.nc):
            self.x[6 + 3 * k:9 + 3 * k] = self.x[0:3] + self._r_W[k]
        self.P[:] = 0.0
        d = np.full(self.nx, c.kin_position_noise ** 2)
        d[0:3] = c.init_position_std ** 2
        d[3:6] = c.init_velocity_std ** 2
        d[self._i_b:] = c.accel_bias_init ** 2
        self.P[np.diag_indices(self.nx)] = d
        self._t_prev = float(t)
        self._t_last_contact = float(t)
        self._t_last_flag = float(t)
        self._landing_until = -math.inf
        n_hist = max(2, int(round(c.landing_still_window / c.dt_nominal)) + 1)
        self._hist_u = np.zeros((n_hist, self.nc, 3))  # ring: u_k per tick (kinematics, world)
        self._hist_V = np.zeros((n_hist, 3))           # ring: the accelerometer-integrated base velocity
        self._hist_i = 0                               # next slot to write
        self._hist_n = 0                               # slots written (up to n_hist)
        self._V_imu = np.zeros(3)
        self._gb_e = (0.0, 0.0, 0.0)
        self._gb_P = (c.quat_noise ** 2, 0.0, c.gyro_bias_init ** 2)
        self._gb_l = (0.0, 0.0, 0.0)
        self._gb[:] = 0.0
        self._gb_quat = tuple(np.asarray(imu_quat, float).tolist())
        self._gb_t = float(t)
        self._initialized = True
        return self._output(t, R_WB, quat, w_B, q_joints, qd_joints, contact, EstimatorHealth.OK)

    def step(self, t: float, q_joints, qd_joints, imu_quat, imu_gyro, imu_accel, contact,
             terrain_z=None) -> EstimatorOutput:
        """One tick.

        t: time, s. q_joints, qd_joints: (nj,) rad, rad/s, config order.
        imu_quat: (4,) IMU orientation in world (w, x, y, z). imu_gyro: (3,) rad/s, IMU frame.
        imu_accel: (3,) specific force, m/s^2, IMU frame. contact: (4,) bool per point (plan).
        terrain_z: None, or (4,) the terrain height under each point, m, world (NaN: unknown);
            used with `terrain_z_noise` > 0 for the points in contact.
        """
        if not self._initialized:
            raise RuntimeError("StateEstimator.step before reset")
        c = self.config
        imu_quat = np.asarray(imu_quat, float)
        imu_accel = np.asarray(imu_accel, float)
        imu_gyro = np.asarray(imu_gyro, float)
        q_joints = np.asarray(q_joints, float)
        qd_joints = np.asarray(qd_joints, float)
        # one finite test for all inputs: a sum of squares is finite iff every term is (inputs
        # beyond 1e154, which would overflow it, are not valid readings either)
        qn = float(imu_quat @ imu_quat)
        total = (qn + float(imu_gyro @ imu_gyro) + float(imu_accel @ imu_accel)
                 + float(q_joints @ q_joints) + float(qd_joints @ qd_joints))
        if not math.isfinite(total) or abs(math.sqrt(qn) - 1.0) > c.quat_norm_tol:
            last = self._last
            return EstimatorOutput(**{**last.__dict__, "t": float(t), "health": EstimatorHealth.BAD_INPUT})
        dt = c.dt_nominal if self._t_prev is None else min(max(t - self._t_prev, 0.0), c.dt_max)
        self._t_prev = float(t)
        contact = np.asarray(contact, bool)
        if c.gyro_bias_init > 0:
            self._update_gyro_bias(float(t), imu_quat, imu_gyro)
            imu_gyro = imu_gyro - self._gb
        R_WI, R_WB, quat, w_B = self._attitude(imu_quat, imu_gyro)
        _, _, r_WI = self._leg_kinematics(quat, w_B, q_joints, qd_joints)
        if c.landing_speed_max > 0.0 and contact.any():
            if t - self._t_last_flag >= c.landing_flight_min:       # the first flag after a flight
                self._landing_until = float(t) + c.landing_window
            self._t_last_flag = float(t)
            if t < self._landing_until:
                contact = self._landed(contact)
        self._set_contact_pattern(contact)

        # --- predict -------------------------------------------------------------------
        x, P, F, ib = self.x, self.P, self._F, self._i_b
        w_W = (R_WB @ w_B).tolist()
        f_W = R_WI @ (imu_accel - x[ib:ib + 3])
        a_WB = f_W + G_W
        a_WB -= _cross(w_W, _cross(w_W, r_WI.tolist()))
        x[0:3] += dt * x[3:6] + (0.5 * dt * dt) * a_WB
        x[3:6] += dt * a_WB
        if c.landing_still_dv > 0.0:
            self._V_imu += dt * a_WB
            i = self._hist_i
            self._hist_u[i] = self._u_W
            self._hist_V[i] = self._V_imu
            self._hist_i = (i + 1) % len(self._hist_V)
            self._hist_n = min(self._hist_n + 1, len(self._hist_V))
        if dt != self._F_dt:                   # the p-v block: only when the period changes
            F[0, 3] = F[1, 4] = F[2, 5] = dt
            self._F_dt = dt
        F[0:3, ib:ib + 3] = (-0.5 * dt * dt) * R_WI
        F[3:6, ib:ib + 3] = -dt * R_WI
        np.matmul(F @ P, F.T, out=P)
        self._P_diag += self._q_rate * dt      # a strided view of P's diagonal

        # --- update from the leg kinematics ---------------------------------------------
        H, y, nc = self._H, self._y, self.nc
        y[0:3 * nc] = self._r_W.reshape(-1)
        if c.contact_speed_scale > 0.0 and self._any_contact:
            self._weigh_velocity_rows()
        y[3 * nc:3 * nc + 3] = self._vel_weights @ self._u_W   # -mean of u_k over the contact points
        if terrain_z is not None and c.terrain_z_noise > 0.0:
            self._set_terrain_rows(terrain_z)
        elif self._z_rows.any():
            self._set_terrain_rows(None)
        PHt = P @ H.T
        S = H @ PHt
        S.reshape(-1)[::self.ny + 1] += self._r_diag   # S's diagonal (a strided view)
        innov = y - H @ x
        llt = eigenpy.LLT(S)                  # S = H P H^T + R is symmetric positive definite
        if llt.info() != eigenpy.ComputationInfo.Success:
            return self._output(t, R_WB, quat, w_B, q_joints, qd_joints, contact, EstimatorHealth.DIVERGED)
        K = llt.solve(PHt.T).T                # K = P H^T S^-1
        x += K @ innov
        P_new = P - K @ PHt.T
        np.add(P_new, P_new.T, out=P)          # symmetrised (into P: no overlap, no temporary copy)
        P *= 0.5

        # --- health ---------------------------------------------------------------------
        if self._any_contact:
            self._t_last_contact = float(t)
        health = _OK
        if t - self._t_last_contact > c.max_no_contact_s:
            health = EstimatorHealth.NO_CONTACT
        xs = float(x.sum()) + float(P[0, 0] + P[3, 3])
        if not math.isfinite(xs) or float(x[3:6] @ x[3:6]) > c.max_speed ** 2:
            health = EstimatorHealth.DIVERGED
        return self._output(t, R_WB, quat, w_B, q_joints, qd_joints, contact, health)

    def _update_gyro_bias(self, t: float, imu_quat: np.ndarray, imu_gyro: np.ndarray) -> None:
        """One sample of the gyro-bias estimate against the IMU quaternion (module docstring).
        A repeated quaternion (a stale IMU message) is skipped; a gap longer than dt_max only
        moves the reference sample."""
        quat = tuple(imu_quat.tolist())
        prev = self._gb_quat
        if quat == prev:
            return
        dt = t - self._gb_t
        self._gb_quat, self._gb_t = quat, t
        if dt <= 0.0 or dt > self.config.dt_max:
            return
        # q_rel = q_prev^-1 (x) q (Hamilton, w x y z): the rotation over dt in the IMU frame
        aw, ax, ay, az = prev[0], -prev[1], -prev[2], -prev[3]
        qw, qx, qy, qz = quat
        w = aw * qw - ax * qx - ay * qy - az * qz
        x = aw * qx + ax * qw + ay * qz - az * qy
        y = aw * qy - ax * qz + ay * qw + az * qx
        z = aw * qz + ax * qy - ay * qx + az * qw
        k = 2.0 / math.sqrt(w * w + x * x + y * y + z * z)
        if w < 0:
            k = -k
        c = self.config
        gx, gy, gz = imu_gyro.tolist()
        bx, by, bz = self._gb_l
        # predict: e += (w_gyro - b_g) dt - theta_I;  P = F P F^T + Q   (Python floats: 3-vectors)
        ex, ey, ez = self._gb_e
        ex += (gx - bx) * dt - k * x
        ey += (gy - by) * dt - k * y
        ez += (gz - bz) * dt - k * z
        p00, p01, p11 = self._gb_P
        p00 += dt * (2.0 * p01 + dt * p11) + (c.gyro_noise * dt) ** 2
        p01 += dt * p11
        p11 += c.gyro_bias_walk ** 2 * dt
        # update: the quaternion measures the angle offset (innovation e)
        s = p00 + c.quat_noise ** 2
        k0, k1 = p00 / s, p01 / s
        self._gb_l = (bx + k1 * ex, by + k1 * ey, bz + k1 * ez)
        self._gb[:] = self._gb_l
        r = 1.0 - k0
        self._gb_e = (r * ex, r * ey, r * ez)
        self._gb_P = (r * p00, r * p01, p11 - k1 * p01)

    def _landed(self, contact: np.ndarray) -> np.ndarray:
        """landing_speed_max: `contact` without the points whose world speed under the prior,
        s_k = |v_prior + u_k|, exceeds the limit (this tick's kinematics; not yet down), unless
        `landing_still_dv` finds them stopped."""
        c = self.config
        slow = np.array(self._prior_speeds2()) <= c.landing_speed_max ** 2
        if c.landing_still_dv > 0.0:
            slow |= self._still()
        return contact & slow

    def _still(self) -> np.ndarray:
        """landing_still_dv: (nc,) bool, the points whose world velocity changed by less than the
        limit between the newest of the last ticks' kinematics and the oldest, and the newest and the
        middle one (v_k = v_base + u_k; the base's change from the accelerometer alone)."""
        L = len(self._hist_V)
        if self._hist_n < L:
            return np.zeros(self.nc, bool)
        new = (self._hist_i - 1) % L
        lim2 = self.config.landing_still_dv ** 2
        ok = np.ones(self.nc, bool)
        for old in (self._hist_i % L, (self._hist_i - 1 - L // 2) % L):
            dv = (self._hist_u[new] - self._hist_u[old]) + (self._hist_V[new] - self._hist_V[old])
            ok &= np.einsum("ij,ij->i", dv, dv) <= lim2
        return ok

    def _prior_speeds2(self) -> list[float]:
        """s_k^2 = |v_prior + u_k|^2 per contact point: its world speed under the prior, squared
        (m^2/s^2; this tick's kinematics u_k, the state's base velocity)."""
        vx, vy, vz = self.x[3:6].tolist()
        return [(vx + ux) ** 2 + (vy + uy) ** 2 + (vz + uz) ** 2 for ux, uy, uz in self._u_W.tolist()]

    def _weigh_velocity_rows(self) -> None:
        """contact_speed_scale: the velocity measurement is the weighted mean of −u_k over the
        points in contact, w_k = 1 / (1 + (s_k / scale)^2) with s_k = |v_prior + u_k|, and its
        variance sigma^2 / sum(w) (n points of weight 1: the unweighted case)."""
        c, nc = self.config, self.nc
        inv = 1.0 / c.contact_speed_scale ** 2
        s2 = self._prior_speeds2()
        w = [0.0] * nc
        total = 0.0
        for k, on in enumerate(self._pattern):
            if on:
                w[k] = 1.0 / (1.0 + s2[k] * inv)
                total += w[k]
        for k in range(nc):
            self._vel_weights[k] = -w[k] / total
        self._r_diag[3 * nc:3 * nc + 3] = c.kin_velocity_noise ** 2 / total

    def _set_terrain_rows(self, terrain_z) -> None:
        """Terrain-height rows z_k = terrain_z[k] for the points in contact with a finite height;
        the others' rows are zeroed (None: all). The height map is the only absolute height the
        robot has: the leg kinematics tie the base to the contact points, and each touch-down
        (a point flagged down a few mm before it settles) moves both up a little (+1 cm per 4 s
        on flat ground, about 1 cm per stair climbed, in closed-loop Tello runs)."""
        i0, y, H, r = self._i_z, self._y, self._H, self._r_diag
        var = self.config.terrain_z_noise ** 2
        pattern = self._pattern
        for k in range(self.nc):
            z = math.nan if terrain_z is None or not pattern[k] else float(terrain_z[k])
            if z == z:                                       # finite (NaN != NaN)
                y[i0 + k] = z
                if not self._z_rows[k]:
                    H[i0 + k, 8 + 3 * k] = 1.0
                    r[i0 + k] = var
                    self._z_rows[k] = True
            elif self._z_rows[k]:
                H[i0 + k, 8 + 3 * k] = 0.0
                r[i0 + k] = 1.0
                y[i0 + k] = 0.0
                self._z_rows[k] = False

    def _set_contact_pattern(self, contact: np.ndarray) -> None:
        """Process-noise rates, measurement rows and noise for this contact pattern (cached)."""
        key = tuple(contact.tolist())          # Python bools (contact is a bool array)
        if key == self._pattern:
            return
        self._pattern = key
        self._any_contact = any(key)
        c, nc = self.config, self.nc
        rate = self._q_rate
        rate[0:3] = c.position_walk ** 2
        rate[3:6] = c.accel_noise ** 2
        for k in range(nc):
            walk = c.contact_walk if key[k] else c.swing_walk
            rate[6 + 3 * k:9 + 3 * k] = walk ** 2
        rate[self._i_b:] = c.accel_bias_walk ** 2
        self._H[:] = self._H_full
        self._r_diag[0:3 * nc] = c.kin_position_noise ** 2
        n_in = sum(key)
        # n independent measurements v = -u_k (same H rows, same noise) are exactly one
        # measurement of their mean with variance sigma^2 / n: 3 rows instead of 3 n.
        for k in range(nc):
            self._vel_weights[k] = -1.0 / n_in if key[k] else 0.0
        if n_in:
            self._r_diag[3 * nc:3 * nc + 3] = c.kin_velocity_noise ** 2 / n_in
        else:
            self._H[3 * nc:3 * nc + 3] = 0.0   # no point in contact: nothing about v_WB
            self._r_diag[3 * nc:3 * nc + 3] = 1.0
        # terrain-height rows: off until `_set_terrain_rows` turns them on this tick
        self._H[self._i_z:] = 0.0
        self._r_diag[self._i_z:] = 1.0
        self._z_rows[:] = False

    def _output(self, t, R_WB, quat_xyzw, w_B, q_joints, qd_joints, contact, health) -> EstimatorOutput:
        # Every float array of the output is a view of ONE new buffer, frozen once (a view of a
        # read-only array is read-only): copying and freezing each of them cost twice as much.
        L = self._out_layout
        buf = np.empty(L["size"])
        x, wbc = self.x, self.wbc
        buf[L["x"]] = x
        p_WB, v_WB = buf[0:3], buf[3:6]
        R = buf[L["R"]].reshape(3, 3)
        R[:] = R_WB
        qx, qy, qz, qw = quat_xyzw
        buf[L["quat"]] = (qw, qx, qy, qz)
        buf[L["w"]] = w_B
        # CoM from the kinematics at the base origin (linear in the base translation/velocity)
        np.add(p_WB, self._com, out=buf[L["pcom"]])
        np.add(v_WB, self._vcom, out=buf[L["vcom"]])
        q = buf[L["q"]]
        q[0:3] = p_WB
        q[3:7] = quat_xyzw
        q[wbc.q_index] = q_joints
        v = buf[L["v"]]
        np.matmul(R_WB.T, v_WB, out=v[0:3])
        v[3:6] = w_B
        v[wbc.v_index] = qd_joints
        buf[L["cov"]] = self._P_diag[0:6]
        buf[L["gb"]] = self._gb
        buf.flags.writeable = False
        out = EstimatorOutput(
            t=float(t), p_WB=p_WB, R_WB=R, quat_WB=buf[L["quat"]], v_WB=v_WB, w_B=buf[L["w"]],
            p_WCoM=buf[L["pcom"]], v_WCoM=buf[L["vcom"]], q=q, v=v, contact=_ro_bool(contact),
            p_W_contacts=buf[6:6 + 3 * self.nc].reshape(self.nc, 3),
            accel_bias_I=buf[self._i_b:self._i_b + 3], cov_diag=buf[L["cov"]],
            health=health if type(health) is EstimatorHealth else EstimatorHealth(health),
            gyro_bias_I=buf[L["gb"]])
        self._last = out
        return out
