"""Load a robot: MuJoCo model, pinocchio model from the same MJCF, name maps, nominal pose, SRBD.

State conventions (both models have the same actuated joint order, checked at load):

    MuJoCo    qpos = [p_WB (3), quat_WB wxyz (4), q_joints (n)]
              qvel = [v_WB in WORLD (3), omega_B in BODY (3), qd_joints (n)]
    pinocchio q    = [p_WB (3), quat_WB xyzw (4), q_joints (n)]
              v    = [v_B in BODY/local (3), omega_B in BODY (3), qd_joints (n)]

so qvel = T(q) v with T = blockdiag(R_WB, I3, I_n) (`velocity_transform`). Generalised forces
map with T^T (power is invariant); see tests/test_robots.py for the bias-force term that T's
time derivative adds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from bgloco.robots.config import RobotConfig, load_config

ROBOTS_DIR = Path(__file__).resolve().parent


class RobotModelError(ValueError):
    """The MJCF and the config disagree, or a configured name is missing."""


def names() -> tuple[str, ...]:
    """Names of the robots shipped in robots/ (folders with a config.toml), sorted."""
    return tuple(sorted(p.parent.name for p in ROBOTS_DIR.glob("*/config.toml")))


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class SrbdParams:
    """Single-rigid-body parameters of the nominal (standing) pose, for the MPC and the 2D world.

    The inertia is that of the whole robot frozen in its nominal pose, about its CoM, expressed
    in the torso frame; the planar model uses its sagittal projection Iyy (seed paper: "computed
    in nominal pose then projected onto the sagittal plane").
    """

    mass: float  # kg, total mass
    I_C_B: np.ndarray  # (3, 3) kg m^2, inertia about the CoM C, torso-frame axes
    Iyy: float  # kg m^2, sagittal projection: I_C_B[1, 1]
    p_BC: np.ndarray  # (3,) m, CoM position in the torso frame, nominal pose
    com_height: float  # m, CoM above the floor in the standing keyframe


@dataclass(frozen=True)
class Limits:
    """Per-joint limits and gains in joint order (arrays of shape (n,))."""

    q_min: np.ndarray  # rad
    q_max: np.ndarray  # rad
    tau_max: np.ndarray  # N m
    qd_max: np.ndarray  # rad/s
    kp: np.ndarray  # N m/rad, pose hold
    kd: np.ndarray  # N m s/rad, pose hold
    kd_damp: np.ndarray  # N m s/rad, damping mode
    armature: np.ndarray  # kg m^2


def quat_wxyz_to_R(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion given as (w, x, y, z)."""
    w, x, y, z = np.asarray(quat_wxyz, dtype=float) / np.linalg.norm(quat_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


class Robot:
    """One robot: MuJoCo and pinocchio models of the same MJCF, name maps, nominal pose, SRBD.

    Attributes (all read-only by convention; consumers make their own MjData / pin.Data):
        name, config (RobotConfig), dir (Path), mjcf_path, scene_path
        mj_model: mujoco.MjModel of the scene (robot + floor); mj_model_robot: the robot alone
        pin_model: pinocchio.Model (FreeFlyer root named config.free_joint)
        joint_names: actuated joints in order; n_joints; nq, nv (of both models)
        mj_qpos_adr / mj_dof_adr / mj_actuator_id / pin_q_idx / pin_v_idx: name -> index
        mj_qpos_idx, mj_dof_idx, mj_actuator_idx, pin_q_joint_idx, pin_v_joint_idx: (n,) int arrays
        mj_site_id / pin_frame_id: configured site name -> MuJoCo site id / pinocchio frame id
        mj_torso_id, pin_torso_frame_id
        q_nominal: (n,) rad; qpos_nominal: (nq,) MuJoCo; q_pin_nominal: (nq,) pinocchio
        limits: Limits; srbd: SrbdParams
    """

    def __init__(self, config: RobotConfig, directory: Path):
        self.config = config
        self.name = config.name
        self.dir = Path(directory)
        self.mjcf_path = self.dir / config.mjcf
        self.scene_path = self.dir / config.scene
        for p in (self.mjcf_path, self.scene_path):
            if not p.is_file():
                raise RobotModelError(f"{self.name}: MJCF file {p} does not exist")
        try:
            self.mj_model = mujoco.MjModel.from_xml_path(str(self.scene_path))
            self.mj_model_robot = mujoco.MjModel.from_xml_path(str(self.mjcf_path))
        except ValueError as exc:
            raise RobotModelError(f"{self.name}: MuJoCo cannot load {self.scene_path}: {exc}") from exc
        self.pin_model = pin.buildModelFromMJCF(str(self.mjcf_path))
        self.joint_names = config.joint_names
        self.n_joints = len(self.joint_names)
        self._check_and_index()
        self._set_pin_limits()
        self._nominal()
        self.srbd = self._srbd()

    # ------------------------------------------------------------------ checks and maps
    def _err(self, msg: str) -> RobotModelError:
        return RobotModelError(f"robot {self.name!r} ({self.mjcf_path.name} vs config.toml): {msg}")

    def _mj_id(self, obj: mujoco.mjtObj, name: str, what: str) -> int:
        i = mujoco.mj_name2id(self.mj_model, obj, name)
        if i < 0:
            raise self._err(f"{what} {name!r} is not in the MJCF")
        return i

    def _pin_frame(self, name: str, what: str) -> int:
        if not self.pin_model.existFrame(name):
            raise self._err(f"{what} {name!r} is not a frame of the pinocchio model")
        return self.pin_model.getFrameId(name)

    def _check_and_index(self) -> None:
        m, pm, cfg = self.mj_model, self.pin_model, self.config
        # the free joint belongs to the torso body, and it is the only non-hinge joint
        fj = self._mj_id(mujoco.mjtObj.mjOBJ_JOINT, cfg.free_joint, "free joint")
        if m.jnt_type[fj] != mujoco.mjtJoint.mjJNT_FREE or fj != 0:
            raise self._err(f"joint {cfg.free_joint!r} must be the first joint and free")
        self.mj_torso_id = self._mj_id(mujoco.mjtObj.mjOBJ_BODY, cfg.torso_body, "torso body")
        if m.jnt_bodyid[fj] != self.mj_torso_id:
            raise self._err(f"the free joint is not on the torso body {cfg.torso_body!r}")
        mj_hinges = [m.joint(i).name for i in range(1, m.njnt)]
        for i in range(1, m.njnt):
            if m.jnt_type[i] != mujoco.mjtJoint.mjJNT_HINGE:
                raise self._err(f"joint {m.joint(i).name!r} is not a hinge")
        missing = [n for n in self.joint_names if n not in mj_hinges]
        if missing:
            raise self._err(f"configured joint(s) {missing} are not in the MJCF (it has {mj_hinges})")
        if tuple(mj_hinges) != self.joint_names:
            raise self._err(f"MJCF joint order {mj_hinges} differs from the config order {list(self.joint_names)}")
        # actuators: one motor per joint, same names, same order
        acts = [m.actuator(i).name for i in range(m.nu)]
        if tuple(acts) != self.joint_names:
            raise self._err(f"actuator order {acts} differs from the config joint order {list(self.joint_names)}")
        self.mj_qpos_adr, self.mj_dof_adr, self.mj_actuator_id = {}, {}, {}
        for k, jc in enumerate(cfg.joints):
            jid = self._mj_id(mujoco.mjtObj.mjOBJ_JOINT, jc.name, "joint")
            aid = self._mj_id(mujoco.mjtObj.mjOBJ_ACTUATOR, jc.name, "actuator")
            if m.actuator_trntype[aid] != mujoco.mjtTrn.mjTRN_JOINT or m.actuator_trnid[aid, 0] != jid:
                raise self._err(f"actuator {jc.name!r} does not drive joint {jc.name!r}")
            if abs(m.actuator_gear[aid, 0] - 1.0) > 1e-12:
                raise self._err(f"actuator {jc.name!r} must have gear 1 (torque = ctrl)")
            lo, hi = m.jnt_range[jid]
            if not m.jnt_limited[jid] or abs(lo - jc.q_min) > 1e-9 or abs(hi - jc.q_max) > 1e-9:
                raise self._err(f"joint {jc.name!r} range [{lo}, {hi}] != config [{jc.q_min}, {jc.q_max}]")
            clo, chi = m.actuator_ctrlrange[aid]
            if not m.actuator_ctrllimited[aid] or abs(clo + jc.tau_max) > 1e-9 or abs(chi - jc.tau_max) > 1e-9:
                raise self._err(f"actuator {jc.name!r} ctrlrange [{clo}, {chi}] != +-tau_max {jc.tau_max}")
            dof = m.jnt_dofadr[jid]
            if abs(m.dof_armature[dof] - jc.armature) > 1e-12:
                raise self._err(f"joint {jc.name!r} armature {m.dof_armature[dof]} != config {jc.armature}")
            if m.dof_damping[dof] != 0 or m.dof_frictionloss[dof] != 0:
                raise self._err(f"joint {jc.name!r} has MJCF damping/frictionloss: keep them 0 (the PD is the controller's)")
            self.mj_qpos_adr[jc.name] = int(m.jnt_qposadr[jid])
            self.mj_dof_adr[jc.name] = int(dof)
            self.mj_actuator_id[jc.name] = int(aid)
        # pinocchio: joint 1 is the free flyer, then the hinges in the same order
        pin_names = [pm.names[i] for i in range(1, pm.njoints)]
        if pin_names[0] != cfg.free_joint or pm.joints[1].shortname() != "JointModelFreeFlyer":
            raise self._err(f"pinocchio's first joint is {pin_names[0]!r}, expected the free flyer {cfg.free_joint!r}")
        if tuple(pin_names[1:]) != self.joint_names:
            raise self._err(f"pinocchio joint order {pin_names[1:]} differs from the config order")
        if pm.nq != m.nq or pm.nv != m.nv:
            raise self._err(f"pinocchio nq/nv {pm.nq}/{pm.nv} != MuJoCo {m.nq}/{m.nv}")
        self.pin_q_idx = {n: int(pm.joints[pm.getJointId(n)].idx_q) for n in self.joint_names}
        self.pin_v_idx = {n: int(pm.joints[pm.getJointId(n)].idx_v) for n in self.joint_names}
        arm_pin = np.array([pm.armature[self.pin_v_idx[n]] for n in self.joint_names])
        arm_cfg = np.array([j.armature for j in cfg.joints])
        if np.abs(arm_pin - arm_cfg).max() > 1e-12 or np.abs(pm.armature[:6]).max() > 0:
            raise self._err("pinocchio armature (parsed from the MJCF) differs from the config")
        self.mj_qpos_idx = np.array([self.mj_qpos_adr[n] for n in self.joint_names])
        self.mj_dof_idx = np.array([self.mj_dof_adr[n] for n in self.joint_names])
        self.mj_actuator_idx = np.array([self.mj_actuator_id[n] for n in self.joint_names])
        self.pin_q_joint_idx = np.array([self.pin_q_idx[n] for n in self.joint_names])
        self.pin_v_joint_idx = np.array([self.pin_v_idx[n] for n in self.joint_names])
        self.nq, self.nv = m.nq, m.nv
        # sites: feet, hands, IMU; the torso frame
        sites = [cfg.imu_site, cfg.hands.left, cfg.hands.right]
        for foot in (cfg.feet.left, cfg.feet.right):
            sites += [foot.toe, foot.heel]
        self.mj_site_id = {s: self._mj_id(mujoco.mjtObj.mjOBJ_SITE, s, "site") for s in sites}
        self.pin_frame_id = {s: self._pin_frame(s, "site") for s in sites}
        if m.site_bodyid[self.mj_site_id[cfg.imu_site]] != self.mj_torso_id:
            raise self._err(f"IMU site {cfg.imu_site!r} is not on the torso body")
        self.pin_torso_frame_id = self._pin_frame(cfg.torso_body, "torso body")
        for seg in cfg.segments:
            self._mj_id(mujoco.mjtObj.mjOBJ_BODY, seg.from_body, f"segment {seg.name!r} body")
            self._mj_id(mujoco.mjtObj.mjOBJ_BODY, seg.to_body, f"segment {seg.name!r} body")
        self.limits = Limits(*(_frozen([getattr(j, f) for j in cfg.joints]) for f in (
            "q_min", "q_max", "tau_max", "qd_max", "kp", "kd", "kd_damp", "armature")))

    def _set_pin_limits(self) -> None:
        pm = self.pin_model
        for jc in self.config.joints:
            iv, iq = self.pin_v_idx[jc.name], self.pin_q_idx[jc.name]
            pm.effortLimit[iv] = jc.tau_max
            pm.velocityLimit[iv] = jc.qd_max
            if abs(pm.lowerPositionLimit[iq] - jc.q_min) > 1e-9 or abs(pm.upperPositionLimit[iq] - jc.q_max) > 1e-9:
                raise self._err(f"pinocchio range of {jc.name!r} differs from the config")

    def _nominal(self) -> None:
        m = self.mj_model
        kid = self._mj_id(mujoco.mjtObj.mjOBJ_KEY, self.config.keyframe, "keyframe")
        qpos = m.key_qpos[kid].copy()
        q_cfg = np.array([j.q_nominal for j in self.config.joints])
        if np.abs(qpos[self.mj_qpos_idx] - q_cfg).max() > 1e-6:
            raise self._err(f"keyframe {self.config.keyframe!r} joint angles differ from config q_nominal")
        self.qpos_nominal = _frozen(qpos)
        self.q_nominal = _frozen(q_cfg)
        self.q_pin_nominal = _frozen(self.mj_to_pin(qpos, np.zeros(m.nv))[0])

    def _srbd(self) -> SrbdParams:
        return srbd_params(self.pin_model, self.q_pin_nominal, self.pin_torso_frame_id)

    # ------------------------------------------------------------------ conversions
    def velocity_transform(self, qpos: np.ndarray) -> np.ndarray:
        """T (nv, nv) with qvel_mujoco = T @ v_pinocchio: blockdiag(R_WB, I3, I_n) at MuJoCo `qpos`."""
        T = np.eye(self.nv)
        T[:3, :3] = quat_wxyz_to_R(qpos[3:7])
        return T

    def mj_to_pin(self, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo (qpos (nq,), qvel (nv,)) -> pinocchio (q (nq,), v (nv,)); see the module docstring."""
        qpos = np.asarray(qpos, dtype=float)
        qvel = np.asarray(qvel, dtype=float)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nv,):
            raise ValueError(f"expected qpos ({self.nq},) and qvel ({self.nv},), got {qpos.shape}, {qvel.shape}")
        q = np.empty(self.nq)
        v = np.empty(self.nv)
        q[:3] = qpos[:3]
        q[3:6] = qpos[4:7]  # x y z
        q[6] = qpos[3]  # w
        q[self.pin_q_joint_idx] = qpos[self.mj_qpos_idx]
        R_WB = quat_wxyz_to_R(qpos[3:7])
        v[:3] = R_WB.T @ qvel[:3]  # v_WB (world) -> body frame
        v[3:6] = qvel[3:6]  # omega already in the body frame in both
        v[self.pin_v_joint_idx] = qvel[self.mj_dof_idx]
        return q, v

    def pin_to_mj(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """pinocchio (q (nq,), v (nv,)) -> MuJoCo (qpos (nq,), qvel (nv,)); inverse of mj_to_pin."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if q.shape != (self.nq,) or v.shape != (self.nv,):
            raise ValueError(f"expected q ({self.nq},) and v ({self.nv},), got {q.shape}, {v.shape}")
        qpos = np.empty(self.nq)
        qvel = np.empty(self.nv)
        qpos[:3] = q[:3]
        qpos[3] = q[6]
        qpos[4:7] = q[3:6]
        qpos[self.mj_qpos_idx] = q[self.pin_q_joint_idx]
        R_WB = quat_wxyz_to_R(qpos[3:7])
        qvel[:3] = R_WB @ v[:3]
        qvel[3:6] = v[3:6]
        qvel[self.mj_dof_idx] = v[self.pin_v_joint_idx]
        return qpos, qvel

    # ------------------------------------------------------------------ helpers
    def mj_data_standing(self) -> mujoco.MjData:
        """A new MjData of mj_model at the standing keyframe, forward-computed."""
        d = mujoco.MjData(self.mj_model)
        mujoco.mj_resetDataKeyframe(self.mj_model, d, self.mj_model.key(self.config.keyframe).id)
        mujoco.mj_forward(self.mj_model, d)
        return d

    def height(self) -> float:
        """m, top of the highest robot geom above the floor at the standing keyframe."""
        m = self.mj_model
        d = self.mj_data_standing()
        top = -np.inf
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == 0:
                continue  # the floor
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            corners = d.geom_xpos[g] + (c + signs * h) @ d.geom_xmat[g].reshape(3, 3).T
            top = max(top, corners[:, 2].max())
        return float(top)

    def summary(self) -> str:
        """Human-readable summary (what `bgloco robots show` prints)."""
        cfg, s = self.config, self.srbd
        est = " (ESTIMATE)" if cfg.mass_total_is_estimate else ""
        lines = [
            f"{self.name}: {cfg.description}",
            f"  MJCF               {self.mjcf_path}",
            f"  mass               {s.mass:.3f} kg   (config total {cfg.mass_total:.2f} kg{est})",
            f"  height             {self.height():.3f} m (top of the model, standing)",
            f"  DoF                nq {self.nq}, nv {self.nv} = 6 (free base) + {self.n_joints} actuated joints",
            f"  nominal base z     {cfg.base_height_nominal:.3f} m, CoM z {s.com_height:.3f} m",
            f"  CoM in torso frame {np.array2string(s.p_BC, precision=4)} m",
            "  SRBD inertia about CoM, torso frame (kg m^2):",
            *("    " + np.array2string(row, precision=4, suppress_small=True) for row in s.I_C_B),
            f"  sagittal Iyy       {s.Iyy:.4f} kg m^2",
            f"  foot_offset_y0     {cfg.foot_offset_y0:.3f} m; kinematic box x {cfg.kinematic_box.x_nominal:+.3f}"
            f" +- {cfg.kinematic_box.x_half:.3f} m, z [{cfg.kinematic_box.z_min:.3f}, {cfg.kinematic_box.z_max:.3f}] m",
            f"  policy obs height shift {cfg.policy.obs_height_shift:+.2f} m",
            f"  {'joint':<22}{'q_nom':>8}{'q_min':>8}{'q_max':>8}{'tau_max':>9}{'qd_max':>8}{'armat.':>8}{'kp':>7}{'kd':>6}",
        ]
        for j in cfg.joints:
            lines.append(f"  {j.name:<22}{j.q_nominal:8.3f}{j.q_min:8.3f}{j.q_max:8.3f}{j.tau_max:9.1f}"
                         f"{j.qd_max:8.2f}{j.armature:8.4f}{j.kp:7.0f}{j.kd:6.1f}")
        return "\n".join(lines)


def srbd_params(pm, q_pin, torso_frame_id: int) -> SrbdParams:
    """The single rigid body of pinocchio model `pm` in configuration `q_pin`: total mass, inertia
    about the CoM in the torso frame `torso_frame_id`'s axes (composite rigid-body inertia), CoM in
    the torso frame and CoM height. A carried box added to the model's inertias is part of it."""
    data = pm.createData()
    q = np.array(q_pin)
    pin.ccrba(pm, data, q, np.zeros(pm.nv))
    mass = float(data.Ig.mass)
    I_C_W = np.array(data.Ig.inertia)  # about the CoM, world axes
    p_WC = np.array(data.com[0])
    pin.framesForwardKinematics(pm, data, q)
    oMb = data.oMf[torso_frame_id]
    R_WB = np.array(oMb.rotation)
    I_C_B = R_WB.T @ I_C_W @ R_WB
    p_BC = R_WB.T @ (p_WC - np.array(oMb.translation))
    return SrbdParams(mass=mass, I_C_B=_frozen(0.5 * (I_C_B + I_C_B.T)), Iyy=float(I_C_B[1, 1]),
                      p_BC=_frozen(p_BC), com_height=float(p_WC[2]))


_CACHE: dict[str, Robot] = {}


def load(name: str) -> Robot:
    """Load robot `name` (one of `names()`); raises RobotModelError with the valid names if unknown.

    Returns a shared Robot per name (models are read-only by convention; make your own MjData /
    pin.Data with `robot.pin_model.createData()`).
    """
    if name not in names():
        raise RobotModelError(f"unknown robot {name!r}; valid robots: {', '.join(names())}")
    if name not in _CACHE:
        cfg = load_config(ROBOTS_DIR / name / "config.toml")
        if cfg.name != name:
            raise RobotModelError(f"robots/{name}/config.toml says name = {cfg.name!r}")
        _CACHE[name] = Robot(cfg, ROBOTS_DIR / name)
    return _CACHE[name]
