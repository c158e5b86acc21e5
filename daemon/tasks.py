"""Whole-body model facts and the operational-space tasks of the WBIC.

`WbcModel` is what the estimator and the WBIC need to know about a robot, looked up
by name once at start (STYLE 2): the pinocchio model (free flyer first), the joint
order of the robot config and its map to pinocchio's q / v indices, the contact
points (toe and heel sites per foot, in `bgloco.daemon.gait.CONTACT_POINTS` order),
the base body frame, the IMU site, the hand sites, the nominal pose and torque limits.

Pinocchio conventions used everywhere in the daemon (and different from MuJoCo):

    q = [p_WB (3), quat_WB (x, y, z, w), q_joints]          nq = 7 + nj
    v = [v_B (3, base linear velocity in the BASE frame), w_B (3), qd_joints]  nv = 6 + nj

MuJoCo's free joint uses the world-frame linear velocity and a (w, x, y, z) quaternion.

A task is a map x(q) with Jacobian J (dim x nv, so that xd = J v) and drift
Jd v (dim,), the task acceleration at zero joint acceleration:  xdd = J vd + Jd v.
Each task owns its buffers (allocated once) and fills them from a pinocchio Data on
which `update_kinematics` has run. The PD law of the seed paper (eq. attractor_rmp)

    xdd_cmd = xdd_des + Kp (x_des - x) + Kd (xd_des - xd)

gives the commanded task acceleration; for the orientation task the position error
is the SO(3) log  e_W = log(R_des R^T)  (world frame, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .gait import CONTACT_POINTS, FEET

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _frozen(a, dtype=float) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class WbcModel:
    """Per-robot facts of the whole-body controller (built once, shared read-only).

    model: pinocchio Model with a free-flyer root joint (nq = 7 + nj, nv = 6 + nj).
    joint_names: (nj,) joint order of every joint array in the daemon (robot config order).
    q_index, v_index: (nj,) int, index of config joint j in pinocchio's q and v.
    contact_names: contact-point names, `CONTACT_POINTS` order (left toe, left heel, ...).
    contact_frame_ids: (nc,) pinocchio frame id of each contact point (sole sites).
    foot_points: foot name -> (toe index, heel index) into the contact arrays.
    base_frame_id: pinocchio frame of the base body B (the free-flyer body).
    imu_frame_id: pinocchio frame of the IMU site I.
    hand_names / hand_frame_ids: hand sites (may be empty).
    q_nominal: (nj,) nominal standing pose, rad, config order.
    tau_max: (nj,) torque limits, N*m, config order.
    mass: total mass, kg.
    """

    model: pin.Model
    joint_names: tuple[str, ...]
    q_index: np.ndarray
    v_index: np.ndarray
    contact_names: tuple[str, ...]
    contact_frame_ids: tuple[int, ...]
    foot_points: dict
    base_frame_id: int
    imu_frame_id: int
    hand_names: tuple[str, ...]
    hand_frame_ids: tuple[int, ...]
    q_nominal: np.ndarray
    tau_max: np.ndarray
    mass: float

    @property
    def nj(self) -> int:
        return len(self.joint_names)

    @property
    def nv(self) -> int:
        return self.model.nv

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def num_contacts(self) -> int:
        return len(self.contact_frame_ids)

    @staticmethod
    def build(model: pin.Model, *, joint_names, contact_frames: dict, base_frame: str,
              imu_frame: str, hand_frames: dict | None = None, q_nominal=None,
              tau_max=None) -> "WbcModel":
        """Look every name up in `model` and check it.

        contact_frames: {contact point name: pinocchio frame name}; the point names must
            be `CONTACT_POINTS` (left_toe, left_heel, right_toe, right_heel).
        hand_frames: {hand name: frame name}, e.g. {"left_hand": "left_hand_site"}.
        q_nominal, tau_max: (nj,) in `joint_names` order (defaults: zeros, 1e3).
        """
        if model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ValueError(f"WbcModel: joint 1 of the model is {model.joints[1].shortname()}, "
                             "expected a free flyer (free joint in the MJCF)")
        joint_names = tuple(joint_names)
        q_index, v_index = [], []
        for name in joint_names:
            if not model.existJointName(name):
                raise ValueError(f"WbcModel: joint {name!r} of the config is not in the model "
                                 f"(model joints: {list(model.names)[2:]})")
            jid = model.getJointId(name)
            if model.nqs[jid] != 1 or model.nvs[jid] != 1:
                raise ValueError(f"WbcModel: joint {name!r} is not a 1-DoF joint")
            q_index.append(model.idx_qs[jid])
            v_index.append(model.idx_vs[jid])
        if sorted(v_index) != list(range(6, model.nv)):
            raise ValueError("WbcModel: the config joints do not cover the model's actuated "
                             f"DoF one to one ({model.nv - 6} in the model, {len(joint_names)} named)")
        if set(contact_frames) != set(CONTACT_POINTS):
            raise ValueError(f"WbcModel: contact points {sorted(contact_frames)}, expected "
                             f"{list(CONTACT_POINTS)}")

        def fid(name: str) -> int:
            if not model.existFrame(name):
                raise ValueError(f"WbcModel: frame {name!r} is not in the model")
            return model.getFrameId(name)

        contact_ids = tuple(fid(contact_frames[c]) for c in CONTACT_POINTS)
        foot_points = {foot: (CONTACT_POINTS.index(f"{foot}_toe"), CONTACT_POINTS.index(f"{foot}_heel"))
                       for foot in FEET}
        hand_frames = dict(hand_frames or {})
        nj = len(joint_names)
        q_nom = np.zeros(nj) if q_nominal is None else np.asarray(q_nominal, float)
        t_max = np.full(nj, 1e3) if tau_max is None else np.asarray(tau_max, float)
        if q_nom.shape != (nj,) or t_max.shape != (nj,):
            raise ValueError("WbcModel: q_nominal / tau_max must have one value per joint")
        base_id = fid(base_frame)
        if model.frames[base_id].parentJoint != 1:
            raise ValueError(f"WbcModel: base frame {base_frame!r} is not on the free-flyer body")
        return WbcModel(
            model=model, joint_names=joint_names, q_index=_frozen(q_index, int),
            v_index=_frozen(v_index, int), contact_names=tuple(CONTACT_POINTS),
            contact_frame_ids=contact_ids, foot_points=foot_points, base_frame_id=base_id,
            imu_frame_id=fid(imu_frame), hand_names=tuple(hand_frames),
            hand_frame_ids=tuple(fid(f) for f in hand_frames.values()),
            q_nominal=_frozen(q_nom), tau_max=_frozen(t_max),
            mass=float(sum(inertia.mass for inertia in model.inertias)),
        )

    # --- conversions between the config joint order and pinocchio vectors -------------
    def q_pin(self, p_WB, quat_WB_wxyz, q_joints, out: np.ndarray | None = None) -> np.ndarray:
        """(nq,) pinocchio configuration from base pose (m, world; quaternion w,x,y,z) and
        (nj,) joint positions (rad, config order)."""
        out = np.empty(self.nq) if out is None else out
        out[0:3] = p_WB
        out[3:6] = quat_WB_wxyz[1:4]
        out[6] = quat_WB_wxyz[0]
        out[self.q_index] = q_joints
        return out

    def v_pin(self, v_B, w_B, qd_joints, out: np.ndarray | None = None) -> np.ndarray:
        """(nv,) pinocchio velocity from base linear velocity v_B (m/s, BASE frame), angular
        velocity w_B (rad/s, base frame) and (nj,) joint velocities (rad/s, config order)."""
        out = np.empty(self.nv) if out is None else out
        out[0:3] = v_B
        out[3:6] = w_B
        out[self.v_index] = qd_joints
        return out


def update_kinematics(model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                      a_zero: np.ndarray) -> None:
    """Everything the WBIC reads from `data` for one tick, computed once.

    data.M (nv x nv, joint-space inertia A; pinocchio 4's Python bindings return it and
    data.Minv symmetrised, checked by tests/test_wbic.py), data.Minv (A^-1), data.nle (b + g,
    Coriolis/centrifugal + gravity, N or N*m), joint placements/velocities, the drift
    accelerations data.a (forward kinematics with a = 0, so classical frame accelerations
    are Jd v), frame placements, data.J, CoM position/velocity/drift acceleration
    (data.com[0], data.vcom[0], data.acom[0], world) and data.Jcom (3 x nv).
    `a_zero`: (nv,) zeros, preallocated by the caller.
    """
    pin.crba(model, data, q)
    pin.computeMinverse(model, data, q)
    pin.nonLinearEffects(model, data, q, v)
    # The recomputation below is cheap and overwrites the kinematics left by nle with
    # exactly the a = 0 drift we need (J-dot v terms).
    pin.forwardKinematics(model, data, q, v, a_zero)
    pin.computeJointJacobians(model, data)
    pin.updateFramePlacements(model, data)
    pin.centerOfMass(model, data, pin.KinematicLevel.ACCELERATION, False)
    pin.jacobianCenterOfMass(model, data, False)


class Task:
    """Base of an operational-space task: buffers J (dim x nv), Jdv (dim,), the error
    e = x_des - x (dim,), the velocity xd (dim,) and the command xdd_cmd (dim,).

    Subclasses implement `_fill(data)`, writing J, Jdv, e and xd; the PD law is common.
    Targets: x_des via subclass setters; xd_des, xdd_des (dim,) in the task's frame.
    """

    name: str = "task"

    def __init__(self, name: str, dim: int, nv: int, kp, kd):
        self.name = name
        self.dim = dim
        self.J = np.zeros((dim, nv))
        self.Jdv = np.zeros(dim)
        self.e = np.zeros(dim)
        self.xd = np.zeros(dim)
        self.xd_des = np.zeros(dim)
        self.xdd_des = np.zeros(dim)
        self.xdd_cmd = np.zeros(dim)
        self.kp = np.broadcast_to(np.asarray(kp, float), (dim,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, float), (dim,)).copy()
        self.active = True
        # A slice s when J is the constant selection of the velocity entries v[s] (J = I on the
        # columns s, 0 elsewhere): the WBIC then takes J's products as slices. None: a full J.
        self.cols: slice | None = None

    def update(self, data: pin.Data, q: np.ndarray, v: np.ndarray) -> None:
        """Fill J, Jdv, e, xd from `data` (after `update_kinematics` at (q, v): (nq,), (nv,),
        pinocchio convention) and compute xdd_cmd (seed paper eq. attractor_rmp)."""
        self._fill(data, q, v)
        np.subtract(self.xd_des, self.xd, out=self.xdd_cmd)
        self.xdd_cmd *= self.kd
        self.xdd_cmd += self.kp * self.e
        self.xdd_cmd += self.xdd_des

    def _fill(self, data: pin.Data, q: np.ndarray, v: np.ndarray) -> None:  # pragma: no cover
        raise NotImplementedError

    def set_velocity_targets(self, xd_des=None, xdd_des=None) -> None:
        if xd_des is None:
            self.xd_des.fill(0.0)
        else:
            self.xd_des[:] = xd_des
        if xdd_des is None:
            self.xdd_des.fill(0.0)
        else:
            self.xdd_des[:] = xdd_des

    @property
    def error_norm(self) -> float:
        """|x_des - x| (m or rad)."""
        return math.sqrt(self.e.dot(self.e))


class OrientationTask(Task):
    """Body orientation R_WF of frame F (the base). Rows: world-frame angular velocity,
    J = angular rows of the frame Jacobian (LOCAL_WORLD_ALIGNED), Jdv = angular part of
    the frame's drift acceleration (spatial = classical for the angular part).
    Error e_W = log3(R_WF_des R_WF^T), rad, world frame; targets w_W_des, dw_W_des, rad/s(^2)."""

    def __init__(self, model: pin.Model, frame_id: int, kp, kd, name: str = "body_orientation"):
        super().__init__(name, 3, model.nv, kp, kd)
        self.model = model
        self.frame_id = frame_id
        self.R_des = np.eye(3)
        self._views = DataViews(lambda d: d.oMf[frame_id].rotation)
        # The frame of the free-flyer body itself (the base task's usual case): its angular
        # Jacobian is R_WF on the flyer's angular columns and zero elsewhere, its angular drift is
        # zero (a root joint has no bias acceleration and no parent velocity), and its angular
        # velocity is R_WF w_F with w_F = v[3:6]. Exact, and three pinocchio calls fewer per tick.
        frame = model.frames[frame_id]
        self._flyer_body = (frame.parentJoint == 1 and model.joints[1].shortname() == "JointModelFreeFlyer"
                            and frame.placement.isIdentity(1e-12))

    def set_target(self, R_WF_des, w_W_des=None, dw_W_des=None) -> None:
        self.R_des[:] = R_WF_des
        self.set_velocity_targets(w_W_des, dw_W_des)

    def _fill(self, data, q, v):
        R = self._views.of(data)
        if self._flyer_body:
            self.J[:, 3:6] = R                 # (the other columns stay 0, Jdv stays 0)
            np.matmul(R, v[3:6], out=self.xd)
        else:
            J6 = pin.getFrameJacobian(self.model, data, self.frame_id, LWA)
            self.J[:] = J6[3:6]
            self.Jdv[:] = pin.getFrameClassicalAcceleration(self.model, data, self.frame_id, LWA).angular
            self.xd[:] = pin.getFrameVelocity(self.model, data, self.frame_id, LWA).angular
        self.e[:] = pin.log3(self.R_des @ R.T)


class ComTask(Task):
    """Whole-body centre of mass p_WCoM, m, world. J = Jcom (3 x nv), Jdv = acom at a = 0."""

    def __init__(self, model: pin.Model, kp, kd, name: str = "com_position"):
        super().__init__(name, 3, model.nv, kp, kd)
        self.p_des = np.zeros(3)
        self._views = DataViews(lambda d: (d.Jcom, d.acom[0], d.vcom[0], d.com[0]))

    def set_target(self, p_WCoM_des, v_WCoM_des=None, a_WCoM_des=None) -> None:
        self.p_des[:] = p_WCoM_des
        self.set_velocity_targets(v_WCoM_des, a_WCoM_des)

    def _fill(self, data, q, v):
        Jcom, acom, vcom, com = self._views.of(data)
        self.J[:] = Jcom
        self.Jdv[:] = acom
        self.xd[:] = vcom
        np.subtract(self.p_des, com, out=self.e)


class PointTask(Task):
    """Position of one frame's origin (a hand site), m, world; J = linear rows of the
    LOCAL_WORLD_ALIGNED frame Jacobian, Jdv = classical linear drift acceleration."""

    def __init__(self, model: pin.Model, frame_id: int, kp, kd, name: str):
        super().__init__(name, 3, model.nv, kp, kd)
        self.model = model
        self.frame_id = frame_id
        self.p_des = np.zeros(3)
        self._views = DataViews(lambda d: d.oMf[frame_id].translation)

    def set_target(self, p_W_des, v_W_des=None, a_W_des=None) -> None:
        self.p_des[:] = p_W_des
        self.set_velocity_targets(v_W_des, a_W_des)

    def _fill(self, data, q, v):
        self.J[:] = pin.getFrameJacobian(self.model, data, self.frame_id, LWA)[0:3]
        self.Jdv[:] = pin.getFrameClassicalAcceleration(self.model, data, self.frame_id, LWA).linear
        self.xd[:] = pin.getFrameVelocity(self.model, data, self.frame_id, LWA).linear
        np.subtract(self.p_des, self._views.of(data), out=self.e)


class SwingFootTask(Task):
    """Swing foot of a line foot with toe point T and heel point H (sole sites), 4 rows
    (5 with `control_yaw`):

        x[0:3] = (p_WT + p_WH) / 2     sole midpoint, m, world
        x[3]   = z_T - z_H             sole pitch as a height difference, m (0: sole level)
        x[4]   = atan2(d_y, d_x)       foot heading, d = p_WT - p_WH, rad (control_yaw only)

    J and Jdv are the same combinations of the two points' linear LOCAL_WORLD_ALIGNED
    Jacobians and classical drift accelerations. The 4th row keeps the sole parallel to
    the ground for landing. Without `control_yaw` foot yaw is left to the joint posture
    task; with it (turning), for r2 = d_x^2 + d_y^2 and dd = (J_T - J_H) v:

        theta_dot  = (d_x dd_y - d_y dd_x) / r2
        J_theta    = (d_x (J_T - J_H)_y - d_y (J_T - J_H)_x) / r2
        Jdv_theta  = (d_x a_y - d_y a_x) / r2 - 2 theta_dot (d_x dd_x + d_y dd_y) / r2,
                     a = a_T - a_H (drift accelerations).
    """

    def __init__(self, model: pin.Model, toe_frame_id: int, heel_frame_id: int, kp, kd, name: str,
                 control_yaw: bool = False):
        super().__init__(name, 5 if control_yaw else 4, model.nv, kp, kd)
        self.model = model
        self.toe = toe_frame_id
        self.heel = heel_frame_id
        self.control_yaw = control_yaw
        self.x_des = np.zeros(self.dim)
        self._yaw_des: float | None = None
        self._views = DataViews(lambda d: (d.oMf[toe_frame_id].translation, d.oMf[heel_frame_id].translation))

    def set_target(self, p_W_mid_des, v_W_mid_des=None, a_W_mid_des=None, dz_des: float = 0.0,
                   yaw_des: float | None = None) -> None:
        """Targets of the sole midpoint (m, m/s, m/s^2, world), the toe-heel height difference (m)
        and, with control_yaw, the foot heading yaw_des (rad; None: hold the current heading)."""
        self.x_des[0:3] = p_W_mid_des
        self.x_des[3] = dz_des
        self._yaw_des = yaw_des
        self.xd_des[:] = 0.0
        self.xdd_des[:] = 0.0
        if v_W_mid_des is not None:
            self.xd_des[0:3] = v_W_mid_des
        if a_W_mid_des is not None:
            self.xdd_des[0:3] = a_W_mid_des

    def _fill(self, data, q, v):
        m, T, H = self.model, self.toe, self.heel
        JT = pin.getFrameJacobian(m, data, T, LWA)
        JH = pin.getFrameJacobian(m, data, H, LWA)
        aT = pin.getFrameClassicalAcceleration(m, data, T, LWA).linear
        aH = pin.getFrameClassicalAcceleration(m, data, H, LWA).linear
        pT, pH = self._views.of(data)
        self.J[0:3] = 0.5 * (JT[0:3] + JH[0:3])
        self.J[3] = JT[2] - JH[2]
        self.Jdv[0:3] = 0.5 * (aT + aH)
        self.Jdv[3] = aT[2] - aH[2]
        if self.control_yaw:
            d = pT - pH
            r2 = max(d[0] * d[0] + d[1] * d[1], 1e-12)
            Jd = JT[0:2] - JH[0:2]
            dd = Jd @ v
            a = aT - aH
            self.J[4] = (d[0] * Jd[1] - d[1] * Jd[0]) / r2
            th_dot = (d[0] * dd[1] - d[1] * dd[0]) / r2
            self.Jdv[4] = (d[0] * a[1] - d[1] * a[0]) / r2 - 2.0 * th_dot * (d[0] * dd[0] + d[1] * dd[1]) / r2
            yaw = math.atan2(d[1], d[0])
            yaw_des = yaw if self._yaw_des is None else self._yaw_des
            self.e[4] = math.remainder(yaw_des - yaw, 2.0 * math.pi)
        self.xd[:] = self.J @ v
        self.e[0:3] = self.x_des[0:3] - 0.5 * (pT + pH)
        self.e[3] = self.x_des[3] - (pT[2] - pH[2])


class JointPostureTask(Task):
    """Joint positions (nj rows, rad, config order) to a posture; J = selection rows of v."""

    def __init__(self, wbc: WbcModel, kp, kd, name: str = "joint_posture"):
        super().__init__(name, wbc.nj, wbc.nv, kp, kd)
        self.J[np.arange(wbc.nj), wbc.v_index] = 1.0
        self.q_index = np.asarray(wbc.q_index)
        self.v_index = np.asarray(wbc.v_index)
        v0 = int(self.v_index[0]) if wbc.nj else 0
        if np.array_equal(self.v_index, np.arange(v0, v0 + wbc.nj)):
            self.cols = slice(v0, v0 + wbc.nj)      # config order = pinocchio order (all robots here)
        self.q_des = np.array(wbc.q_nominal, float)

    def set_target(self, q_des, qd_des=None, qdd_des=None) -> None:
        self.q_des[:] = q_des
        self.set_velocity_targets(qd_des, qdd_des)

    def _fill(self, data, q, v):
        np.subtract(self.q_des, q[self.q_index], out=self.e)
        self.xd[:] = v[self.v_index]
        # Jdv = 0: the selection is constant.


class ContactSet:
    """Point contacts (3D each) at the contact frames: per point J_k (3 x nv, linear
    LOCAL_WORLD_ALIGNED) and drift Jd_k v (3,), m/s^2, world axes; the stacked buffers
    `J_all` (3 nc x nv) and `Jdv_all` (3 nc,) for all points, active or not.

    `pairs`: (toe, heel) index pairs of points on the same rigid body (a line foot); for
    those `reduced` drops the redundant row (module doc of wbic)."""

    def __init__(self, model: pin.Model, frame_ids, pairs=()):
        self.model = model
        self.frame_ids = tuple(frame_ids)
        nc = len(self.frame_ids)
        self.nc = nc
        self.J_all = np.zeros((3 * nc, model.nv))
        self.Jdv_all = np.zeros(3 * nc)
        self.p_W = np.zeros((nc, 3))
        parent = [model.frames[f].parentJoint for f in self.frame_ids]
        self.pairs = tuple((a, b) for a, b in pairs if parent[a] == parent[b])
        self._paired = {i for ab in self.pairs for i in ab}
        self._unpaired = tuple(i for i in range(nc) if i not in self._paired)
        self._rows: dict[tuple, np.ndarray] = {}   # row selections of `reduced`, by key (cached)
        self._views = DataViews(lambda d: tuple(d.oMf[f].translation for f in self.frame_ids))

    def update(self, data: pin.Data) -> None:
        model, J, Jdv, p_W = self.model, self.J_all, self.Jdv_all, self.p_W
        for i, (f, p) in enumerate(zip(self.frame_ids, self._views.of(data))):
            J[3 * i:3 * i + 3] = pin.getFrameJacobian(model, data, f, LWA)[0:3]
            Jdv[3 * i:3 * i + 3] = pin.getFrameClassicalAcceleration(model, data, f, LWA).linear
            p_W[i] = p

    def reduced(self, contact) -> tuple[np.ndarray, np.ndarray]:
        """Independent contact rows of the active points: (r, nv) Jacobian and (r,) drift
        (new arrays: rows of `J_all`, `Jdv_all`).

        A rigid pair (toe T, heel H) both in contact gives T's 3 rows and 2 of H's: the
        combination d^T (v_T - v_H) = 0, d = p_T - p_H, holds for any motion of a rigid body,
        so one of H's rows (the world axis along which d is largest) is dependent and dropped.
        The selected row indices depend only on the contact flags and those axes: they are
        built once per combination, and each call takes the rows in one indexing per buffer."""
        contact = tuple(np.asarray(contact, bool).tolist())
        p = self.p_W.tolist()
        drop = []
        for a, b in self.pairs:
            if contact[a] and contact[b]:
                # drop H's row along the world axis j where |d_j| is largest (|d_j| >= 1/sqrt(3)):
                # with d_j != 0 that row follows from the others through d^T (v_T - v_H) = 0.
                (xa, ya, za), (xb, yb, zb) = p[a], p[b]
                dx, dy, dz = abs(xa - xb), abs(ya - yb), abs(za - zb)
                drop.append(0 if dx >= dy and dx >= dz else (1 if dy >= dz else 2))
        key = (contact, tuple(drop))
        rows = self._rows.get(key)
        if rows is None:
            rows = self._rows[key] = self._select(contact, drop)
        return self.J_all[rows], self.Jdv_all[rows]

    def _select(self, contact, drop) -> np.ndarray:
        """Row indices into J_all of `reduced` for contact flags and, per pair in contact, the
        world axis of the heel row dropped."""
        rows, drop = [], iter(drop)
        for a, b in self.pairs:
            if contact[a] and contact[b]:
                j = next(drop)
                rows += [3 * a, 3 * a + 1, 3 * a + 2] + [3 * b + k for k in range(3) if k != j]
            else:
                for i in (a, b):
                    if contact[i]:
                        rows += [3 * i, 3 * i + 1, 3 * i + 2]
        for i in self._unpaired:
            if contact[i]:
                rows += [3 * i, 3 * i + 1, 3 * i + 2]
        return np.array(rows, dtype=np.intp)


class DataViews:
    """Views of a pinocchio Data's buffers that a consumer reads every tick, taken once per Data.

    eigenpy returns the Eigen members of a Data (data.oMf[f].translation, data.com[0],
    data.Jcom, ...) as numpy views, not copies, and a Data's vectors are sized at creation
    and never move, so a view stays valid (and current) for the Data's life: reading it
    costs no pinocchio call per tick. `take(data)` makes the views; the Data is held while
    they are."""

    def __init__(self, take):
        self._take = take
        self._data = None
        self._views = None

    def of(self, data: pin.Data):
        if data is not self._data:
            self._views = self._take(data)
            self._data = data
        return self._views


def wbc_model_from_robot(robot) -> WbcModel:
    """WbcModel of a `bgloco.robots.Robot` (from `bgloco.robots.load(name)`): frame names
    from its config (torso body, IMU site, toe/heel sites, hand sites), nominal pose and
    torque limits in config joint order."""
    cfg = robot.config
    return WbcModel.build(
        robot.pin_model, joint_names=cfg.joint_names,
        contact_frames={"left_toe": cfg.feet.left.toe, "left_heel": cfg.feet.left.heel,
                        "right_toe": cfg.feet.right.toe, "right_heel": cfg.feet.right.heel},
        base_frame=cfg.torso_body, imu_frame=cfg.imu_site,
        hand_frames={"left": cfg.hands.left, "right": cfg.hands.right},
        q_nominal=robot.q_nominal, tau_max=robot.limits.tau_max)
