"""Whole-Body Impulse Control (seed paper, section "Whole Body Impulse Control"; Kim et al. 2019).

One tick, given the estimated state (q, v) (pinocchio convention, see `bgloco.daemon.tasks`),
the planned contact flags of the toe/heel points and the reference reaction forces
f_r^MPC (world frame, N), in three stages:

1. Null-space task recursion for the joint-acceleration command (paper eqs. qddot_cmd,
   contact):

       qdd_0 = Jc_bar (-Jcd v)                          Jc: active point contacts, 3 rows each
       N_0   = I - Jc_bar Jc
       for i = 1..n (orientation > CoM > swing feet > hands > joint posture):
           J_{i|pre} = J_i N_{i-1}
           qdd_i     = qdd_{i-1} + J_{i|pre}_bar (xdd_i^cmd - Jd_i v - J_i qdd_{i-1})
           N_i       = N_{i-1} (I - J_{i|pre}_bar J_{i|pre})

   with the dynamically consistent pseudo-inverse (paper eq. below attractor_rmp)

       J_bar = A^-1 J^T (J A^-1 J^T)^+ .

   (J A^-1 J^T)^+ is the pseudo-inverse of the symmetric PSD task-space inverse inertia: its
   Cholesky inverse when the condition bound |L|_F |L^-1|_F < 1/`pinv_rtol`, else by
   eigen-decomposition with eigenvalues below `pinv_rtol` x the largest (and below 1e-12)
   truncated (the same result wherever both apply). Truncation, not damping, because only an exact generalized inverse keeps
   the strict priority J_k N_i = 0 (k <= i): damping (J A^-1 J^T + l^2 I)^-1 would leak
   lower tasks into higher ones. Rank deficiency is the normal case here: two point
   contacts of a line foot give 6 rows of rank 5, and projected lower tasks lose rank in
   the null space of the higher ones.

   The lowest task (joint posture) is always rank deficient after projection; it alone is
   solved damped, (L + l^2 I)^-1 (`last_task_damping`): its update stays in range(N_{n-1}),
   so strict priority is untouched, and no projector is built after it. The two point
   contacts of a line foot (same rigid body) are reduced to 5 independent rows: the toe's
   3 and 2 of the heel's (d^T (v_T - v_H) = 0 for d = p_T - p_H holds for any rigid motion,
   so the heel row along the axis of d's largest component is dependent), which spans the
   same row space, so N_0 is unchanged.

   Identities (tested in tests/test_wbic.py): J J_bar J = J (= J J_bar = I for full row
   rank), J_bar J is A^-1-symmetric (A^-1 N^T = N A^-1), N^2 = N, J_k N_i = 0 for k <= i.

2. The QP (paper eq. qp_cost) over z = [delta_fb (6), delta_f (3 nc)]:

       min  delta_f^T Q1 delta_f + delta_fb^T Q2 delta_fb
       s.t. S_f (A qdd + b + g) = S_f Jc^T f_r       floating-base rows of the dynamics
            qdd = qdd_cmd + [delta_fb; 0]
            f_r = f_r^MPC + delta_f
            W f_r >= 0                               per point: fz_min <= n.f <= fz_max,
                                                      |t_k . f| <= mu_pyr n.f (inner pyramid,
                                                      mu_pyr = mu / sqrt(2))

   sized ONCE for all contact points (proxsuite dense, box constraints): an inactive
   point has its delta_f boxed to 0 and its f_r^MPC replaced by 0, so f_r = 0 there.
   Warm-started from the previous solution.

   Fast path (`qp_fast_path`): without the inequalities it is an equality-constrained
   least-squares problem with the closed-form minimiser (H = diag(2 Q2, 2 Q1), inactive
   points' columns dropped: their H^-1 entries set to 0)

       z* = H^-1 A^T (A H^-1 A^T)^-1 b,     A H^-1 A^T = A_ff A_ff^T / (2 Q2) + J_b J_b^T / (2 Q1)

   (6 x 6, positive definite since A_ff is). The QP is convex, so whenever z* satisfies the
   friction and force limits it IS the QP's solution (the KKT conditions hold with zero
   inequality multipliers), and proxsuite runs only when a limit is active. Standing that is
   almost every tick; it removes proxsuite's varying iteration count from the usual tick.

3. Inverse dynamics: tau_full = A qdd + b + g - Jc^T f_r; its joint rows are the torque
   (its base rows vanish by the QP's equality). Forward dynamics with these torques and
   contact forces gives back qdd (tested).

The joint command for the firmware integrates qdd over one tick from the current state:
qd_des = qd + qdd dt, q_des = q + qd dt + qdd dt^2 / 2 (within the joint's range), with small joint gains
(`joint_kp`, `joint_kd`) as real WBIC deployments use, and tau_ff = tau (clipped to
the torque limits).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import eigenpy
import numpy as np
import pinocchio as pin

from .controller import CommandMode, JointCommand
from .qp import proxqp
from .tasks import (ComTask, ContactSet, JointPostureTask, OrientationTask, PointTask,
                    SwingFootTask, Task, WbcModel, update_kinematics)

QP_STATUS_SOLVED = 0
"""The QP was solved (values of wbc_t.QP_STATUS_*)."""
QP_STATUS_FAILED = 1
"""The QP failed; forces = reference, base acceleration from the dynamics rows."""
QP_STATUS_SKIPPED = 2


@dataclass(frozen=True)
class WbicConfig:
    """WBIC gains and weights (typed: load with bgloco.tools.typed_config)."""

    kp_orientation: tuple[float, float, float] = (150.0, 150.0, 150.0)  # body orientation Kp, 1/s^2
    kd_orientation: tuple[float, float, float] = (20.0, 20.0, 20.0)     # body orientation Kd, 1/s
    kp_com: tuple[float, float, float] = (100.0, 100.0, 150.0)          # CoM position Kp, 1/s^2
    kd_com: tuple[float, float, float] = (20.0, 20.0, 20.0)             # CoM position Kd, 1/s
    kp_swing: float = 400.0           # swing-foot position Kp, 1/s^2
    kd_swing: float = 40.0            # swing-foot position Kd, 1/s
    swing_yaw: bool = False           # swing task also steers the foot heading (targets' 4th entry)
    kp_hand: float = 100.0            # hand position Kp, 1/s^2
    kd_hand: float = 20.0             # hand position Kd, 1/s
    kp_joint: float = 60.0            # joint posture Kp, 1/s^2
    kd_joint: float = 12.0            # joint posture Kd, 1/s
    q1_force: float = 1.0             # Q1: weight on the reaction-force slack, 1/N^2 (Cheetah-Software value)
    q2_base: float = 0.1              # Q2: weight on the floating-base acceleration slack, s^4/m^2 (Cheetah-Software value)
    friction_mu: float = 0.6          # Coulomb friction coefficient (pyramid uses mu / sqrt(2))
    fz_min: float = 0.0               # minimum normal force per active point, N
    fz_max: float = 400.0             # maximum normal force per point, N
    pinv_rtol: float = 1e-6           # eigenvalue truncation of (J A^-1 J^T)^+, relative to the largest
    last_task_damping: float = 1e-4   # damping l^2 of the lowest task (joint posture), relative to mean(diag L); 0: exact pinv
    joint_kp: float = 5.0             # firmware joint stiffness with the torque command, N*m/rad
    joint_kd: float = 0.5             # firmware joint damping with the torque command, N*m*s/rad
    dt: float = 0.002                 # tick period used to integrate q_des / qd_des, s
    qp_eps_abs: float = 1e-6          # proxsuite absolute tolerance
    qp_max_iter: int = 200            # proxsuite's cap on its outer iterations ...
    qp_max_iter_in: int = 25          # ... and on the inner ones within each (its default, 1 500, let one
                                      # hard QP run for seconds inside a tick)
    qp_fast_path: bool = True         # closed-form minimiser when no limit is active (module doc, 2.)
    reach_joint: str = "{foot}_hip_pitch"  # joint whose origin a swing foot's reach (WbicTargets.swing_reach)
                                      # is measured from ({foot}: the foot's name)
    flat_joint: str = "{foot}_ankle_pitch"  # joint that levels a swing foot's sole (WbicTargets.swing_flat)


@dataclass(frozen=True)
class WbicTargets:
    """Task targets of one tick. Frames: W world, B base; units m, rad, s.

    R_WB_des (3, 3), w_W_des (3,) rad/s, dw_W_des (3,) rad/s^2: body orientation.
    p_WCoM_des, v_WCoM_des, a_WCoM_des (3,): CoM position, velocity, acceleration.
    swing: foot name -> (p_W_mid (3,), v_W_mid (3,), a_W_mid (3,)[, yaw_des rad]) of the sole
        midpoint (and the foot heading, used with WbicConfig.swing_yaw), for feet whose
        points are all out of contact (others are ignored).
    hands: hand name -> (p_W (3,), v_W (3,), a_W (3,)); absent hands have no task.
    q_joints_des: (nj,) joint posture target, rad, config order (None: nominal pose).
    swing_reach: foot name -> max distance, m, from the leg's `WbicConfig.reach_joint` origin to the
        swing target (sole midpoint): a target farther away is pulled in along the line to that joint
        (its velocity relative to that joint's without the outward part), so the leg keeps a bent knee (a foot that
        lands a flight phase: a stretched knee takes the impact on its joint stop). Absent: no limit.
    swing_flat: foot names whose sole is levelled in swing: the joint posture target of the foot's
        `WbicConfig.flat_joint` is its angle that makes toe and heel equally high (toe and heel touch
        down together: no heel strike that rolls the foot while the estimator takes it as standing).
    """

    R_WB_des: np.ndarray
    p_WCoM_des: np.ndarray
    w_W_des: np.ndarray | None = None
    dw_W_des: np.ndarray | None = None
    v_WCoM_des: np.ndarray | None = None
    a_WCoM_des: np.ndarray | None = None
    swing: dict = field(default_factory=dict)
    hands: dict = field(default_factory=dict)
    q_joints_des: np.ndarray | None = None
    swing_reach: dict = field(default_factory=dict)
    swing_flat: tuple = ()


@dataclass(frozen=True)
class WbicOutput:
    """Result of one WBIC tick.

    tau: (nj,) joint torque from inverse dynamics, N*m, config joint order (unclipped).
    qdd: (nv,) generalized acceleration after the QP, pinocchio convention (base linear
        part in the base frame), m/s^2 and rad/s^2.
    qdd_cmd: (nv,) the task recursion's command before the QP.
    f_W: (nc, 3) reaction force per contact point after the QP, N, world frame (0 if inactive).
    contact: (nc,) bool, contact points used.
    task_names, task_active (bool), task_errors: per task, highest priority first; error
        norm |x_des - x| in m or rad (0 for inactive tasks).
    delta_fb (6,), delta_f (nc, 3): the QP's slacks.
    qp_status: QP_STATUS_*; qp_iter: iterations (0: the closed-form fast path); qp_time,
    solve_time: QP and whole tick, s.
    """

    tau: np.ndarray
    qdd: np.ndarray
    qdd_cmd: np.ndarray
    f_W: np.ndarray
    contact: np.ndarray
    task_names: tuple[str, ...]
    task_active: np.ndarray
    task_errors: np.ndarray
    delta_fb: np.ndarray
    delta_f: np.ndarray
    qp_status: int
    qp_iter: int
    qp_time: float
    solve_time: float


_EYES = {}
_LLT_OK = eigenpy.ComputationInfo.Success


def _eye(m: int) -> np.ndarray:
    """Cached read-only identity (m, m)."""
    e = _EYES.get(m)
    if e is None:
        e = np.eye(m)
        e.flags.writeable = False
        _EYES[m] = e
    return e


def _gram_pinv(L: np.ndarray, rtol: float) -> np.ndarray:
    """(J A^-1 J^T)^+ of a symmetric PSD (m, m) matrix L.

    Fast path: the inverse by Cholesky (Eigen's LLT through eigenpy, which pinocchio ships:
    about half the cost of numpy's LAPACK wrappers at these sizes), accepted when the Frobenius-norm condition bound
    |L|_F |L^-1|_F (>= cond_2(L)) is below 1/rtol, i.e. when no eigenvalue would be truncated
    below. Otherwise the eigen-decomposition with eigenvalues below max(rtol * largest, 1e-12)
    truncated (exact generalized inverse of the numerically rank-deficient matrix)."""
    m = L.shape[0]
    if m == 0:
        return np.zeros((0, 0))
    llt = eigenpy.LLT(L)
    if llt.info() == _LLT_OK:
        Linv = llt.solve(_eye(m))
        if math.sqrt(np.vdot(L, L) * np.vdot(Linv, Linv)) * rtol < 1.0:
            return Linv
    w, U = np.linalg.eigh(L)
    keep = w > max(rtol * w[-1], 1e-12)
    Uk = U[:, keep]
    return (Uk / w[keep]) @ Uk.T


def dyn_pinv(J: np.ndarray, Ainv: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """Dynamically consistent pseudo-inverse J_bar = A^-1 J^T (J A^-1 J^T)^+, (nv x m).

    J: (m, nv); Ainv: (nv, nv) inverse joint-space inertia. (J A^-1 J^T)^+ by `_gram_pinv`
    (exact inverse when well conditioned, truncated eigen-decomposition otherwise)."""
    AinvJt = Ainv @ J.T
    return AinvJt @ _gram_pinv(J @ AinvJt, rtol)


class Wbic:
    """The WBIC of one robot: own pinocchio Data, tasks, and a proxsuite QP sized at start.

    Task order (priority, high to low): contact > body_orientation > com_position >
    swing_<foot> (each foot) > hand tasks (one per hand site) > joint_posture.
    """

    def __init__(self, wbc: WbcModel, config: WbicConfig = WbicConfig()):
        self.wbc = wbc
        self.config = config
        model = wbc.model
        self.model = model
        self.data = model.createData()          # this consumer's own Data (STYLE 5)
        nv, nc = model.nv, wbc.num_contacts
        self.nv, self.nc = nv, nc
        c = config
        self.orientation = OrientationTask(model, wbc.base_frame_id, c.kp_orientation, c.kd_orientation)
        self.com = ComTask(model, c.kp_com, c.kd_com)
        self.swing: dict[str, SwingFootTask] = {}
        for foot, (i_toe, i_heel) in wbc.foot_points.items():
            self.swing[foot] = SwingFootTask(model, wbc.contact_frame_ids[i_toe],
                                             wbc.contact_frame_ids[i_heel], c.kp_swing, c.kd_swing,
                                             name=f"swing_{foot}", control_yaw=c.swing_yaw)
        self.hands: dict[str, PointTask] = {
            name: PointTask(model, fid, c.kp_hand, c.kd_hand, name=f"hand_{name}")
            for name, fid in zip(wbc.hand_names, wbc.hand_frame_ids)}
        self.posture = JointPostureTask(wbc, c.kp_joint, c.kd_joint)
        self._reach_joint: dict[str, int] = {}
        self._flat_joint: dict[str, int] = {}
        self._q = np.zeros(model.nq)
        self.tasks: list[Task] = ([self.orientation, self.com] + list(self.swing.values())
                                  + list(self.hands.values()) + [self.posture])
        self.task_names = tuple(t.name for t in self.tasks)
        self.contacts = ContactSet(model, wbc.contact_frame_ids, tuple(wbc.foot_points.values()))

        # --- buffers (allocated once) -----------------------------------------------
        self._a_zero = np.zeros(nv)
        self._f_ref = np.zeros(3 * nc)

        # --- the QP, sized for all contact points (constant dimensions) ---------------
        n = 6 + 3 * nc
        self._qp_n = n
        self._H = np.zeros((n, n))
        self._H[:6, :6] = 2.0 * c.q2_base * np.eye(6)
        self._H[6:, 6:] = 2.0 * c.q1_force * np.eye(3 * nc)
        self._H_inv_all = np.r_[np.full(6, 0.5 / c.q2_base), np.full(3 * nc, 0.5 / c.q1_force)]
        self._H_inv = self._H_inv_all.copy()   # H^-1 diagonal, 0 on inactive points (per pattern)
        self._g = np.zeros(n)
        self._A_eq = np.zeros((6, n))
        self._b_eq = np.zeros(6)
        # W per point (rows: normal, +-t1, +-t2 pyramid faces); flat ground, normal = +z world.
        mu = c.friction_mu / np.sqrt(2.0)
        W = np.array([[0.0, 0.0, 1.0],
                      [1.0, 0.0, -mu], [-1.0, 0.0, -mu],
                      [0.0, 1.0, -mu], [0.0, -1.0, -mu]])
        self._W = W
        self._C = np.zeros((5 * nc, n))
        self._l_W = np.tile(np.array([c.fz_min, -np.inf, -np.inf, -np.inf, -np.inf]), nc)
        self._u_W = np.tile(np.array([c.fz_max, 0.0, 0.0, 0.0, 0.0]), nc)
        self._l_W_off = np.tile(np.array([-np.inf] * 5), nc)
        self._u_W_off = np.tile(np.array([np.inf] * 5), nc)
        for i in range(nc):
            self._C[5 * i:5 * i + 5, 6 + 3 * i:9 + 3 * i] = W
        self._C_f = self._C[:, 6:]               # W per point on the force slacks (view)
        self._l_in = np.zeros(5 * nc)
        self._u_in = np.zeros(5 * nc)
        self._l_box = np.full(n, -np.inf)
        self._u_box = np.full(n, np.inf)
        self._qp = proxqp.dense.QP(n, 6, 5 * nc, True)
        self._qp.settings.eps_abs = c.qp_eps_abs
        self._qp.settings.max_iter = c.qp_max_iter
        self._qp.settings.max_iter_in = c.qp_max_iter_in
        self._qp.settings.verbose = False
        # proxsuite 0.8: the initial guess must be chosen BEFORE init() (after: segfault).
        self._qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._qp_initialized = False
        self._pattern: tuple | None = None
        self._rows = np.zeros(3 * nc, bool)
        self._off = np.ones(3 * nc, bool)        # ~_rows
        self._in_swing: dict[str, bool] = {}     # per foot: no point of it in contact (per pattern)
        self._kp = np.full(wbc.nj, c.joint_kp)   # joint_command's constant gains (JointCommand copies)
        self._kd = np.full(wbc.nj, c.joint_kd)
        self._tau_min = -np.asarray(wbc.tau_max)
        # joint position limits in config order (the MJCF ranges pinocchio read; unbounded: +-inf)
        self._q_lo = np.asarray(model.lowerPositionLimit[wbc.q_index], float).copy()
        self._q_hi = np.asarray(model.upperPositionLimit[wbc.q_index], float).copy()
        self._l_pat = self._l_W_off.copy()
        self._u_pat = self._u_W_off.copy()

    # ---------------------------------------------------------------------------------
    def _contact_pattern(self, contact: np.ndarray) -> np.ndarray:
        """(3 nc,) bool force rows of the active points; sets the QP's per-pattern bounds
        (friction rows of inactive points unbounded, their slack boxed to 0). Cached."""
        key = tuple(contact.tolist())
        if key != self._pattern:
            self._pattern = key
            self._rows = np.repeat(contact, 3)
            self._off = ~self._rows
            self._in_swing = {foot: not (key[i_toe] or key[i_heel])
                              for foot, (i_toe, i_heel) in self.wbc.foot_points.items()}
            rows5 = np.repeat(contact, 5)
            self._l_pat = np.where(rows5, self._l_W, self._l_W_off)
            self._u_pat = np.where(rows5, self._u_W, self._u_W_off)
            self._l_box[6:] = np.where(self._rows, -np.inf, 0.0)
            self._u_box[6:] = np.where(self._rows, np.inf, 0.0)
            self._H_inv[6:] = np.where(self._rows, self._H_inv_all[6:], 0.0)
        return self._rows

    def _within_reach(self, foot: str, p, v, a, reach: float):
        """Swing target (p, v, a) pulled within `reach` of the foot's reach joint (WbicTargets.swing_reach);
        needs this tick's kinematics."""
        jid = self._reach_joint.get(foot)
        if jid is None:
            jid = self.model.getJointId(self.config.reach_joint.format(foot=foot))
            if jid >= self.model.njoints:
                raise ValueError(f"wbic: no joint {self.config.reach_joint.format(foot=foot)!r} for swing_reach")
            self._reach_joint[foot] = jid
        h = self.data.oMi[jid].translation
        d = np.asarray(p, float) - h
        r = float(np.linalg.norm(d))
        if r <= reach or r < 1e-9:
            return p, v, a
        u = d / r
        # relative to the joint: the outward part of the target's velocity is dropped (the target
        # moves with the joint, e.g. falls with the body in flight)
        v_h = self.data.oMi[jid].rotation @ self.data.v[jid].linear
        dv = np.asarray(v, float) - v_h
        a = np.asarray(a, float)
        return h + reach * u, v_h + dv - max(float(dv @ u), 0.0) * u, a - max(float(a @ u), 0.0) * u

    def _levelled(self, feet, contact, q_des: np.ndarray) -> np.ndarray:
        """q_des with the flat joint of each swing foot in `feet` at the angle that levels its sole
        (toe and heel frames at one height; first order in the joint, from this tick's kinematics)."""
        for foot in feet:
            i_toe, i_heel = self.wbc.foot_points[foot]
            if contact[i_toe] or contact[i_heel]:
                continue
            j = self._flat_joint.get(foot)
            if j is None:
                name = self.config.flat_joint.format(foot=foot)
                if name not in self.wbc.joint_names:
                    raise ValueError(f"wbic: no joint {name!r} for swing_flat")
                j = self._flat_joint[foot] = self.wbc.joint_names.index(name)
            jid = self.model.getJointId(self.wbc.joint_names[j])
            pt = self.data.oMf[self.wbc.contact_frame_ids[i_toe]].translation
            ph = self.data.oMf[self.wbc.contact_frame_ids[i_heel]].translation
            d = pt - ph
            # rate of the sole's pitch (toe up) with the joint: the joint axis' component along
            # the sole's horizontal normal (d x z)
            axis = pin.getJointJacobian(self.model, self.data, jid, pin.LOCAL_WORLD_ALIGNED)[
                3:, self.model.joints[jid].idx_v]                  # the joint's axis, world
            n = np.cross(np.array([0.0, 0.0, 1.0]), d)
            nn = float(np.linalg.norm(n))
            rate = -float(axis @ n) / nn if nn > 1e-9 else 0.0
            if abs(rate) < 0.3:
                continue
            pitch_up = math.atan2(float(d[2]), float(np.linalg.norm(d[:2])))
            q_now = float(self._q[self.wbc.q_index[j]])
            q_des[j] = q_now - pitch_up / rate
        return q_des

    def set_targets(self, targets: WbicTargets, contact: np.ndarray) -> None:
        """Write the targets into the tasks and switch swing / hand tasks on or off."""
        self._contact_pattern(np.asarray(contact, dtype=bool))      # (cached per pattern)
        self.orientation.set_target(targets.R_WB_des, targets.w_W_des, targets.dw_W_des)
        self.com.set_target(targets.p_WCoM_des, targets.v_WCoM_des, targets.a_WCoM_des)
        in_swing = self._in_swing
        for foot, task in self.swing.items():
            tgt = targets.swing.get(foot)
            task.active = in_swing[foot] and tgt is not None
            if task.active:
                p, v, a = tgt[:3]
                if foot in targets.swing_reach:
                    p, v, a = self._within_reach(foot, p, v, a, float(targets.swing_reach[foot]))
                task.set_target(p, v, a, yaw_des=tgt[3] if len(tgt) > 3 else None)
        for name, task in self.hands.items():
            tgt = targets.hands.get(name)
            task.active = tgt is not None
            if task.active:
                task.set_target(*tgt)
        q_des = self.wbc.q_nominal if targets.q_joints_des is None else targets.q_joints_des
        if targets.swing_flat:
            q_des = self._levelled(targets.swing_flat, contact, np.array(q_des, float))
        self.posture.set_target(q_des)

    def step(self, q: np.ndarray, v: np.ndarray, contact, f_W_ref, targets: WbicTargets) -> WbicOutput:
        """One WBIC tick.

        q: (nq,), v: (nv,) estimated state, pinocchio convention.
        contact: (nc,) bool per contact point (CONTACT_POINTS order), from the plan.
        f_W_ref: (nc, 3) reference reaction forces (MPC or stand distribution), N, world.
        targets: the task targets (WbicTargets).
        """
        t0 = time.perf_counter()
        model, data, c = self.model, self.data, self.config
        contact = np.asarray(contact, dtype=bool)
        update_kinematics(model, data, q, v, self._a_zero)
        self._q = q
        self.contacts.update(data)
        self._contact_pattern(contact)
        self.set_targets(targets, contact)
        active = [t for t in self.tasks if t.active]
        for task in active:
            task.update(data, q, v)
        Ainv = data.Minv
        # --- 1. task recursion (paper eqs. qddot_cmd, contact) ----------------------------
        # Carried in the form Phi_i = N_i A^-1 (symmetric): with the dynamically consistent
        # projectors A^-1 N^T = N A^-1 and N^2 = N,
        #   J_bar_{i|pre} = A^-1 N_{i-1}^T J_i^T L^+ = Phi_{i-1} J_i^T L^+,
        #   L = J_{i|pre} A^-1 J_{i|pre}^T = J_i Phi_{i-1} J_i^T,
        #   Phi_i = N_{i-1} (I - J_bar J_{i|pre}) A^-1 = Phi_{i-1} - (Phi_{i-1} J_i^T) L^+ (Phi_{i-1} J_i^T)^T
        # which is the paper's recursion with one (nv, m) product per task instead of (nv, nv) ones.
        # qdd (the command) is a new array each tick: WbicOutput.qdd_cmd, not a copy.
        Jc, Jcdv = self.contacts.reduced(contact)                         # line feet: 5 rows per foot
        if Jc.shape[0]:
            X = Ainv @ Jc.T
            Lp = _gram_pinv(Jc @ X, c.pinv_rtol)
            XL = X @ Lp                                                  # Jc_bar
            qdd = XL @ -Jcdv                                              # qdd_0 = Jc_bar (-Jcd v)
            Phi = Ainv - XL @ X.T                                         # N_0 A^-1
        else:
            qdd = np.zeros(self.nv)
            Phi = Ainv
        last = len(active) - 1
        for k, task in enumerate(active):
            J, cols = task.J, task.cols
            if cols is None:
                X = Phi @ J.T                                             # A^-1 J_{i|pre}^T
                L = J @ X
                Jqdd = J @ qdd
            else:
                # J selects v[cols] (joint posture): J^T and J's products are slices (Phi is
                # symmetric); L is a copy, its diagonal is damped in place below.
                X = Phi[:, cols]
                L = Phi[cols, cols].copy()
                Jqdd = qdd[cols]
            if k == last and c.last_task_damping > 0:
                # Lowest task: damped least squares. Its update X (L + l^2 I)^-1 (...) still lies
                # in range(N_{i-1}), so no higher task is disturbed; no N_i is needed after it.
                m = L.shape[0]
                lam2 = c.last_task_damping * max(float(L.trace()) / m, 1e-12)
                L.reshape(-1)[::m + 1] += lam2                            # diagonal (L: new, contiguous)
                XL = eigenpy.LLT(L).solve(X.T).T                          # L + l^2 I is PD
            else:
                XL = X @ _gram_pinv(L, c.pinv_rtol)                       # J_bar_{i|pre}
            qdd += XL @ (task.xdd_cmd - task.Jdv - Jqdd)
            if k < last:
                Phi = Phi - XL @ X.T

        # --- 2. QP over the slacks (paper eq. qp_cost) -----------------------------------
        f_ref = self._f_ref
        f_ref[:] = np.asarray(f_W_ref, dtype=float).reshape(-1)
        off = self._off
        f_ref[off] = 0.0
        M, nle = data.M, data.nle
        Jc_all = self.contacts.J_all
        JcT_base = Jc_all[:, :6].T                                      # S_f Jc^T, (6, 3nc)
        # S_f(A (qdd_cmd + [dfb; 0]) + b + g) = S_f Jc^T (f_ref + df)
        #   =>  A_ff dfb - S_f Jc^T df = S_f Jc^T f_ref - S_f (A qdd_cmd + b + g)
        A_eq = self._A_eq
        A_eq[:, :6] = M[:6, :6]
        np.negative(JcT_base, out=A_eq[:, 6:])
        self._b_eq[:] = JcT_base @ f_ref - (M[:6] @ qdd + nle[:6])
        # W (f_ref + df) within [l, u]  =>  l - W f_ref <= W df <= u - W f_ref
        Wf = self._C_f @ f_ref
        np.subtract(self._l_pat, Wf, out=self._l_in)
        np.subtract(self._u_pat, Wf, out=self._u_in)
        tq = time.perf_counter()
        z = self._closed_form() if c.qp_fast_path else None
        qp_iter = 0
        if z is not None:
            ok = True
        else:
            qp = self._qp
            if not self._qp_initialized:
                qp.init(self._H, self._g, self._A_eq, self._b_eq, self._C, self._l_in, self._u_in,
                        self._l_box, self._u_box)
                self._qp_initialized = True
            else:
                qp.update(A=self._A_eq, b=self._b_eq, l=self._l_in, u=self._u_in,
                          l_box=self._l_box, u_box=self._u_box, update_preconditioner=False)
            qp.solve()
            res = qp.results
            z = res.x.copy()                       # (proxsuite's buffer; the closed form's z is new)
            qp_iter = int(res.info.iter)
            ok = res.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED and math.isfinite(float(z.sum()))
        qp_time = time.perf_counter() - tq
        if ok:
            status = QP_STATUS_SOLVED
            d_fb = z[:6]
            d_f = z[6:]
        else:
            # Fallback: keep the reference forces and satisfy the base rows exactly.
            status = QP_STATUS_FAILED
            d_f = np.zeros(3 * self.nc)
            d_fb = np.linalg.solve(M[:6, :6], self._b_eq)
        out_qdd = qdd.copy()
        out_qdd[:6] += d_fb
        f_r = f_ref + d_f
        f_r[off] = 0.0
        # --- 3. inverse dynamics: tau_full = A qdd + b + g - Jc^T f_r ----------------------
        tau_full = M @ out_qdd + nle - Jc_all.T @ f_r
        tau = tau_full[self.wbc.v_index]
        act, errs = [], []
        for t in self.tasks:
            act.append(t.active)
            errs.append(t.error_norm if t.active else 0.0)
        return WbicOutput(
            tau=tau, qdd=out_qdd, qdd_cmd=qdd, f_W=f_r.reshape(self.nc, 3),
            contact=contact.copy(), task_names=self.task_names,
            task_active=np.array(act), task_errors=np.array(errs),
            delta_fb=d_fb, delta_f=d_f.reshape(self.nc, 3), qp_status=status,
            qp_iter=qp_iter, qp_time=qp_time, solve_time=time.perf_counter() - t0)

    def _closed_form(self) -> np.ndarray | None:
        """The QP's equality-constrained minimiser z* = H^-1 A^T (A H^-1 A^T)^-1 b (module doc,
        2., fast path), or None when it violates a friction / force limit (then the QP is needed)
        or the 6 x 6 system is not positive definite. Reads the buffers `step` filled."""
        A = self._A_eq
        AHi = A * self._H_inv                          # A H^-1 (H diagonal)
        llt = eigenpy.LLT(AHi @ A.T)
        if llt.info() != _LLT_OK:
            return None
        z = AHi.T @ llt.solve(self._b_eq)
        Wdf = self._C_f @ z[6:]
        # l_in - 1e-9 <= W df <= u_in + 1e-9, as the smallest margin to either bound (one
        # reduction, numpy's costly call at this size, instead of two; a NaN propagates and fails)
        if np.minimum(Wdf - self._l_in, self._u_in - Wdf).min() >= -1e-9:
            return z
        return None

    def joint_command(self, out: WbicOutput, q_joints: np.ndarray, qd_joints: np.ndarray) -> JointCommand:
        """The firmware command from a WBIC result and the current joint state.

        q_joints, qd_joints: (nj,) rad, rad/s, config order. Integrates qdd over one tick
        (dt): qd_des = qd + qdd dt, q_des = q + qd dt + qdd dt^2/2, clipped to the joint's range
        (the task recursion knows no joint limits: a swing leg flexing fast asks for a q_des past
        its stop, which the firmware cannot reach and the daemon's safety check vetoes); gains
        joint_kp/joint_kd; tau_ff = tau clipped to +-tau_max.
        """
        dt = self.config.dt
        qdd_j = out.qdd[self.wbc.v_index]
        qd_des = qd_joints + qdd_j * dt
        q_des = np.minimum(np.maximum(q_joints + qd_joints * dt + 0.5 * dt * dt * qdd_j, self._q_lo), self._q_hi)
        # np.clip's Python wrapper costs twice the two ufuncs it amounts to
        tau_ff = np.minimum(np.maximum(out.tau, self._tau_min), self.wbc.tau_max)
        return JointCommand(q_des=q_des, qd_des=qd_des, kp=self._kp, kd=self._kd, tau_ff=tau_ff,
                            mode=CommandMode.ACTIVE)
