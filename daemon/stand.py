"""Standing controller: state estimator + reaction-force distribution + WBIC (no MPC).

Per tick (all four sole points in contact, the plan's contact = all True):

1. Estimate the state from the joint encoders and the IMU (`StateEstimator`).
2. Desired centroidal wrench about the CoM C (world frame), from the same PD laws as the
   WBIC's CoM and orientation tasks so that the forces and qdd_cmd agree:

       F_W   = m (a_des + Kp_com (p_des - p_WCoM) + Kd_com (v_des - v_WCoM) - g_W)
       tau_W = I_W (Kp_R log(R_des R_WB^T) + Kd_R (w_des - w_W)),  I_W = R_WB I_C_B R_WB^T

   (I_C_B: the SRBD inertia of the nominal pose about the CoM, torso axes, from the robot.)
3. Distribute over the sole points k with a small QP (proxsuite, sized once, warm-started):

       min_f  |G f - [F_W; tau_W]|^2_S + eps |f|^2,   G = [I ... I; [p_k - p_C]x ...]
       s.t.   fz_min <= f_z,k <= fz_max,  |f_x,k|, |f_y,k| <= mu/sqrt(2) f_z,k

   solved first without constraints (one Cholesky solve); when that minimiser satisfies the
   constraints it is the QP's solution (convex QP), otherwise proxsuite solves the QP.

4. WBIC with targets: orientation (roll = pitch = 0, yaw held at its offset from the feet's
   heading at reset), CoM over the middle of the support points at the nominal CoM height
   above them (slid there from the pose at reset in `ramp_s`), no swing tasks, hand tasks
   when the operator's `carry` flag is set (hands held at their nominal position in the BODY
   frame, i.e. moving with the torso), joint posture = nominal pose.

   Every target is anchored to the support points AS ESTIMATED NOW (the filter's contact
   points p_W_k), not to a world position fixed at reset:

       p_WCoM_des(t) = p_W_feet(t) + (1 - h(t)) d_0 + h(t) d_goal,   p_W_feet = mean_k p_W_k
       yaw_des(t)    = yaw_feet(t) + (yaw_B0 - yaw_feet0)

   (d_0 = p_WCoM - p_W_feet at reset, d_goal = (0, 0, com_height), h the ramp). The
   estimator's base position is not observable (the leg kinematics only tie the base to the
   contact points, which are themselves states): it drifts with the integrated velocity
   error, and the contact points with it. The CoM and the contact points share that error,
   so p_WCoM_des - p_WCoM = d - (p_WCoM - p_W_feet) depends on the relative kinematics only;
   a world-fixed target instead moved the real CoM by minus the drift, off the feet (the fall
   of the 12-minute soak). yaw_feet is the heading of the sum of the two feet's heel-to-toe
   vectors (the same argument for an IMU yaw drift).
5. The joint command: tau_ff plus small-gain position / velocity targets (Wbic.joint_command).

Implements the daemon's `Controller` protocol (bgloco.daemon.controller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import eigenpy
import numpy as np
import pinocchio as pin

from .controller import (CommandMode, ControllerInputs, ControllerMode, JointCommand,
                         RobotFacts)
from .estimator import EstimatorConfig, EstimatorHealth, EstimatorOutput, StateEstimator
from .qp import proxqp
from .tasks import WbcModel, wbc_model_from_robot
from .wbic import Wbic, WbicConfig, WbicOutput, WbicTargets

G_W = np.array([0.0, 0.0, -9.81])
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False


@dataclass(frozen=True)
class StandConfig:
    """Standing controller settings (typed)."""

    wbic: WbicConfig = field(default_factory=WbicConfig)            # WBIC gains and QP weights
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)  # estimator noise model
    ramp_s: float = 1.0            # time to slide the CoM target from the pose at reset, s
    com_height: float = 0.0        # CoM height above the sole points, m (0: the robot's nominal)
    wrench_weight_force: float = 1.0    # S on the force rows, 1/N^2
    wrench_weight_torque: float = 10.0  # S on the torque rows, 1/(N m)^2
    force_regularization: float = 1e-4  # eps on |f|^2, 1/N^2


class ForceDistribution:
    """Reaction forces at nc points realising a desired wrench about the CoM, with friction
    (the QP in the module docstring). One proxsuite QP, sized at construction."""

    def __init__(self, nc: int, wbic_config: WbicConfig, w_force: float, w_torque: float, eps: float):
        self.nc = nc
        n = 3 * nc
        # 2 S (diagonal) and 2 eps I: the QP's H = 2 (G^T S G + eps I) and g = -2 G^T S w are
        # formed with the factor 2 inside (exact: scaling by 2 is, in floating point)
        self._s2 = 2.0 * np.array([w_force] * 3 + [w_torque] * 3)
        self._eps2_eye = 2.0 * eps * np.eye(n)
        self._G = np.zeros((6, n))
        for k in range(nc):
            self._G[0:3, 3 * k:3 * k + 3] = np.eye(3)
        # The torque rows' entries of [r_k]x, r_k = p_k - p_C, as one indexed assignment per solve:
        # rows 3, 4, 5 of point k's columns (3k, 3k+1, 3k+2) hold (0, -z, y), (z, 0, -x), (-y, x, 0).
        # _skew_at: (rows, columns) of the six nonzeros per point; _skew_src / _skew_sign: which
        # entry of r (flattened (nc, 3)) and its sign.
        self._skew_at = (np.tile([3, 3, 4, 4, 5, 5], nc),
                         np.concatenate([3 * k + np.array([1, 2, 0, 2, 0, 1]) for k in range(nc)]))
        self._skew_src = np.concatenate([3 * k + np.array([2, 1, 2, 0, 1, 0]) for k in range(nc)])
        self._skew_sign = np.tile([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0], nc)
        mu = wbic_config.friction_mu / np.sqrt(2.0)
        W = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, -mu], [-1.0, 0.0, -mu],
                      [0.0, 1.0, -mu], [0.0, -1.0, -mu]])
        self._C = np.zeros((5 * nc, n))
        for k in range(nc):
            self._C[5 * k:5 * k + 5, 3 * k:3 * k + 3] = W
        self._l = np.tile([wbic_config.fz_min, -np.inf, -np.inf, -np.inf, -np.inf], nc)
        self._u = np.tile([wbic_config.fz_max, 0.0, 0.0, 0.0, 0.0], nc)
        # the fast path's feasibility test l - 1e-9 <= C f <= u + 1e-9, one-sided in one product:
        # [C; -C] f >= [l - 1e-9; -(u + 1e-9)]
        self._C2 = np.vstack((self._C, -self._C))
        self._lu_tol = np.concatenate((self._l - 1e-9, -(self._u + 1e-9)))
        self._qp = proxqp.dense.QP(n, 0, 5 * nc, False)
        self._qp.settings.eps_abs = 1e-6
        self._qp.settings.verbose = False
        # proxsuite 0.8: choose the initial guess BEFORE init().
        self._qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._init = False
        self.status_ok = True
        self.used_qp = False     # whether the last solve needed the QP (constraints active)

    def solve(self, p_W_points: np.ndarray, p_WC: np.ndarray, wrench_W: np.ndarray) -> np.ndarray:
        """(nc, 3) forces, N, world. p_W_points (nc, 3), p_WC (3,): m, world; wrench_W (6,):
        force (N) and torque about the CoM (N m), world."""
        G = self._G
        G[self._skew_at] = (p_W_points - p_WC).take(self._skew_src) * self._skew_sign   # [r_k]x blocks
        GtS2 = G.T * self._s2                        # 2 G^T S, S diagonal
        H = GtS2 @ G
        H += self._eps2_eye                          # H = 2 (G^T S G + eps I)
        minus_g = GtS2 @ wrench_W                    # -g = 2 G^T S w
        # Fast path: the unconstrained minimiser is the QP's solution whenever it is feasible
        # (convex QP), which is the usual case when standing.
        f_free = eigenpy.LLT(H).solve(minus_g)       # H is PD
        if (self._C2 @ f_free >= self._lu_tol).all():
            self.status_ok = True
            self.used_qp = False
            return f_free.reshape(self.nc, 3)
        self.used_qp = True
        g = -minus_g
        qp = self._qp
        if not self._init:
            qp.init(H, g, None, None, self._C, self._l, self._u)
            self._init = True
        else:
            qp.update(H=H, g=g, update_preconditioner=False)
        qp.solve()
        x = qp.results.x
        self.status_ok = (qp.results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
                          and bool(np.all(np.isfinite(x))))
        if not self.status_ok:   # weight shared equally: always inside the cone
            f = np.zeros((self.nc, 3))
            f[:, 2] = max(wrench_W[2], 0.0) / self.nc
            return f
        return x.reshape(self.nc, 3).copy()


class StandController:
    """Stand on both feet holding CoM and orientation (module docstring).

    robot: the daemon's RobotFacts (joint order, gains, limits); `robot_model`: the
    `bgloco.robots.Robot` (loaded by name when None) for the pinocchio model, frames and SRBD.
    """

    name = "stand"

    def __init__(self, robot: RobotFacts, robot_model=None, config: StandConfig = StandConfig()):
        if robot_model is None:
            from bgloco import robots
            robot_model = robots.load(robot.name)
        if tuple(robot_model.joint_names) != tuple(robot.joint_names):
            raise ValueError("stand: the robot model's joint order differs from the daemon's")
        self.robot = robot
        self.config = config
        self.wbc: WbcModel = wbc_model_from_robot(robot_model)
        self.estimator = StateEstimator(self.wbc, config.estimator)
        self.wbic = Wbic(self.wbc, config.wbic)
        self.dist = ForceDistribution(self.wbc.num_contacts, config.wbic, config.wrench_weight_force,
                                      config.wrench_weight_torque, config.force_regularization)
        self.I_C_B = np.array(robot_model.srbd.I_C_B)
        self.mass = self.wbc.mass
        # CoM height above the soles and hand positions in the base frame, nominal pose
        model = self.wbc.model
        data = model.createData()
        q_nom = np.array(robot_model.q_pin_nominal)
        pin.framesForwardKinematics(model, data, q_nom)
        com = pin.centerOfMass(model, data, q_nom)
        z_soles = np.mean([data.oMf[f].translation[2] for f in self.wbc.contact_frame_ids])
        self.com_height = config.com_height if config.com_height > 0 else float(com[2] - z_soles)
        oMb = data.oMf[self.wbc.base_frame_id]
        self.p_B_hands = {n: oMb.actInv(data.oMf[f].translation)
                          for n, f in zip(self.wbc.hand_names, self.wbc.hand_frame_ids)}
        self._contact = np.ones(self.wbc.num_contacts, bool)
        self._toe_heel = tuple(self.wbc.foot_points.values())   # (toe, heel) index per foot
        self._t0 = 0.0
        self._d_com0 = np.zeros(3)       # CoM - feet anchor at reset, m, world axes
        self._d_com_goal = np.array([0.0, 0.0, self.com_height])   # CoM - feet anchor, goal
        self._d_com_ramp = np.zeros(3)   # d_goal - d_0, m
        c = config.wbic
        self._gains = tuple(np.array(g, float) for g in (c.kp_com, c.kd_com, c.kp_orientation,
                                                         c.kd_orientation))
        self._yaw_offset = 0.0           # torso yaw - feet heading at reset, rad
        self._R_des = np.eye(3)
        self.last_estimate: EstimatorOutput | None = None
        self.last_wbic: WbicOutput | None = None
        self.last_forces_ref = np.zeros((self.wbc.num_contacts, 3))

    @property
    def mode(self) -> ControllerMode:
        return ControllerMode.STAND

    def reset(self, inputs: ControllerInputs) -> None:
        if inputs.num_joints != self.wbc.nj:
            raise ValueError(f"stand: {inputs.num_joints} joints in the inputs, robot has {self.wbc.nj}")
        est = self.estimator.reset(inputs.t, inputs.q, inputs.qd, inputs.imu_quat, inputs.imu_gyro,
                                   self._contact)
        self.last_estimate = est
        self._t0 = inputs.t
        p_feet, yaw_feet = self.feet_anchor(est)
        self._d_com0 = np.array(est.p_WCoM) - p_feet
        self._d_com_ramp = self._d_com_goal - self._d_com0
        R = est.R_WB
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
        self._yaw_offset = math.remainder(yaw - yaw_feet, 2.0 * math.pi)
        self._R_des = pin.rpy.rpyToMatrix(0.0, 0.0, yaw)

    def feet_anchor(self, est: EstimatorOutput) -> tuple[np.ndarray, float]:
        """The support the targets are anchored to: p_W_feet (3,), m, world, the mean of the
        estimated contact points, and yaw_feet, rad, the heading of the sum of the feet's
        heel-to-toe vectors (world)."""
        pts = est.p_W_contacts.tolist()          # Python floats: cheaper than numpy at this size
        n = len(pts)
        sx = sy = sz = 0
        for x, y, z in pts:
            sx, sy, sz = sx + x, sy + y, sz + z
        p = np.array([sx / n, sy / n, sz / n])
        dx = dy = 0.0
        for i_toe, i_heel in self._toe_heel:
            dx += pts[i_toe][0] - pts[i_heel][0]
            dy += pts[i_toe][1] - pts[i_heel][1]
        return p, math.atan2(dy, dx)

    def targets(self, est: EstimatorOutput, t: float, carry: bool) -> WbicTargets:
        """WBIC targets at time t, anchored to the estimated feet (module docstring, 4.):
        the CoM offset slid from the pose at reset to the goal in ramp_s, smooth-step so that
        velocity and acceleration targets are continuous at the ends."""
        T = self.config.ramp_s
        s = 1.0 if T <= 0 else min(1.0, max(0.0, (t - self._t0) / T))
        h = s * s * (3.0 - 2.0 * s)
        dh = 0.0 if T <= 0 or s >= 1.0 else 6.0 * s * (1.0 - s) / T
        ddh = 0.0 if T <= 0 or s >= 1.0 else (6.0 - 12.0 * s) / (T * T)
        d = self._d_com_ramp
        p_feet, yaw_feet = self.feet_anchor(est)
        yaw = yaw_feet + self._yaw_offset
        cy, sy = math.cos(yaw), math.sin(yaw)
        R_des = self._R_des
        R_des[0, 0], R_des[0, 1], R_des[1, 0], R_des[1, 1] = cy, -sy, sy, cy
        hands = {}
        if carry:
            R, p = est.R_WB, est.p_WB
            w_W = R @ est.w_B
            for n, p_B in self.p_B_hands.items():
                r_W = R @ p_B
                # a point fixed in the base frame: p_W = p_WB + R p_B, v_W = v_WB + w_W x r_W
                hands[n] = (p + r_W, est.v_WB + np.cross(w_W, r_W), np.zeros(3))
        # the feet are at rest in stance: the anchor adds no velocity / acceleration target
        p_feet += self._d_com0
        if s < 1.0:
            p_feet += h * d
            v_des, a_des = dh * d, ddh * d
        else:
            p_feet += d
            v_des = a_des = _ZERO3
        return WbicTargets(R_WB_des=R_des.copy(), p_WCoM_des=p_feet, v_WCoM_des=v_des,
                           a_WCoM_des=a_des, hands=hands)

    def desired_wrench(self, est: EstimatorOutput, tgt: WbicTargets) -> np.ndarray:
        """(6,) force (N) and torque about the CoM (N m), world: the module docstring's PD laws."""
        kp_c, kd_c, kp_R, kd_R = self._gains
        out = np.empty(6)
        a = tgt.a_WCoM_des + kp_c * (tgt.p_WCoM_des - est.p_WCoM) + kd_c * (tgt.v_WCoM_des - est.v_WCoM)
        a -= G_W
        np.multiply(a, self.mass, out=out[0:3])
        R = est.R_WB
        dw = kp_R * pin.log3(tgt.R_WB_des @ R.T) - kd_R * (R @ est.w_B)
        out[3:6] = R @ (self.I_C_B @ (R.T @ dw))          # I_W dw, I_W = R I_C_B R^T
        return out

    def step(self, inputs: ControllerInputs) -> JointCommand:
        est = self.estimator.step(inputs.t, inputs.q, inputs.qd, inputs.imu_quat, inputs.imu_gyro,
                                  inputs.imu_accel, self._contact)
        self.last_estimate = est
        if est.health in (EstimatorHealth.DIVERGED, EstimatorHealth.NOT_INITIALIZED):
            return JointCommand(q_des=inputs.q, qd_des=np.zeros(self.wbc.nj), kp=np.zeros(self.wbc.nj),
                                kd=self.robot.kd_damp, tau_ff=np.zeros(self.wbc.nj), mode=CommandMode.DAMP)
        tgt = self.targets(est, inputs.t, bool(inputs.operator.carry))
        wrench = self.desired_wrench(est, tgt)
        # the sole points from the current kinematics (estimator's contact states)
        f_ref = self.dist.solve(est.p_W_contacts, est.p_WCoM, wrench)
        self.last_forces_ref = f_ref
        out = self.wbic.step(est.q, est.v, self._contact, f_ref, tgt)
        self.last_wbic = out
        return self.wbic.joint_command(out, inputs.q, inputs.qd)
