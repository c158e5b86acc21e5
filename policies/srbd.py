"""Planar single-rigid-body model of the 2D training world: parameters and dynamics.

State (seed paper, "Basal Ganglia Policy Training", Eq. for x):

    x = [p_x, p_z, θ, v_x, v_z, ω]   (6,)

in the sagittal world frame W (x forward, z up, y to the robot's left):
p = CoM position (m), θ = pitch about +y (rad; positive = nose down, the
right-handed convention, so the daemon can pass the pitch of its quaternion
unchanged), v = CoM velocity (m/s), ω = pitch rate about +y (rad/s).

Contact points, in the column order of `bgloco.daemon.gait.CONTACT_POINTS`:
left toe, left heel, right toe, right heel. A foot is a line from its heel
(ankle + HEEL_X) to its toe (ankle + TOE_X); its foothold x is the ankle's x.

Dynamics (paper Eq. for ẋ), forward Euler with dt = 0.05 s:

    p_{k+1} = p_k + dt v_k
    θ_{k+1} = θ_k + dt ω_k
    v_{k+1} = v_k + dt (Σ_i f_ik / m − g e_z)
    ω_{k+1} = ω_k + dt / I · Σ_i τ_y(p_ci − p_k, f_ik)

with the 2D moment about +y of a force f = (f_x, f_z) applied at r = (r_x, r_z)
from the CoM:  τ_y = (r × f)_y = r_z f_x − r_x f_z.  The product of r (which
depends on the state p_k) and f makes the model bilinear; everything else is
linear.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from bgloco.daemon.gait import KNOT_DT

GRAVITY = 9.81
"""m/s²."""
NX = 6
"""State size [p_x, p_z, θ, v_x, v_z, ω]."""
NC = 4
"""Contact points: left toe, left heel, right toe, right heel."""
POINT_FOOT = (0, 0, 1, 1)
"""Foot (0 = left, 1 = right) of each contact point."""


@dataclass(frozen=True)
class SrbdParams:
    """Planar SRB of the training robot plus the TO's limits.

    Defaults are the authors' public 2D precursor for Tello
    (../shared/reference/training.md); `training_srbd()` replaces the body
    numbers by the robot description once `bgloco.robots` provides them.
    """

    mass: float = 11.9
    """Body mass m, kg."""
    inertia: float = 0.12
    """Sagittal (pitch) inertia I about the CoM, kg·m²."""
    com_height: float = 0.765
    """Nominal CoM height above the stance ground, m (reference z and the kinematic box centre)."""
    toe_x: float = 0.10
    """Toe contact point, m ahead of the foot's reference point (its foothold x)."""
    heel_x: float = -0.06
    """Heel contact point, m ahead of the foot's reference point (negative: behind)."""
    mu: float = 0.8
    """Coulomb friction coefficient."""
    f_max: float = 150.0
    """Normal-force limit per contact point, N."""
    pitch_max: float = math.radians(30.0)
    """|θ| limit on every knot of the TO, rad."""
    kin_x_lo: float = -0.35
    kin_x_hi: float = 0.35
    """Kinematic box in x: kin_x_lo ≤ p_x − foot_x ≤ kin_x_hi (CoM relative to the foot centre), m."""
    kin_z_lo: float = 0.765 - 0.30
    kin_z_hi: float = 0.765 + 0.30
    """Kinematic box in z: kin_z_lo ≤ p_z − foot_z ≤ kin_z_hi (CoM above the foot sole), m."""
    reach_radius: float = 0.0
    """m, > 0: the leg's reach in the TO, |(p − foot) − reach_centre| ≤ this for every foot the box
    binds (the hip-to-ankle distance; `reach_cuts`); 0: off (the box alone, the seed paper's TO)."""
    reach_cx: float = 0.0
    reach_cz: float = 0.0
    """m: reach_centre, the ankle relative to the foot centre and sole minus the hip relative to the
    CoM (nominal pose), so that (p − foot) − reach_centre is the hip relative to the ankle."""
    reach_angles_deg: tuple[float, ...] = (-30.0, -15.0, 0.0, 15.0, 30.0)
    """Directions of the reach's linear cuts, deg from vertical (forward positive): each cut is the
    circle's tangent there, n·((p − foot) − c) ≤ reach_radius with n = (sin a, cos a). The box's
    corners lie within ±35° of vertical for Tello, and between two cuts 15° apart the polygon
    passes the circle by at most r (1/cos 7.5° − 1) = 0.9 % of r."""
    robot: str = "tello (precursor numbers)"
    """Where the body numbers came from (goes into the export metadata)."""

    def reach_cuts(self) -> tuple[np.ndarray, np.ndarray]:
        """(normals (m, 2), bounds (m,)): the reach as m linear cuts n·(p − foot) ≤ b on the CoM
        relative to a foot (none when reach_radius is 0)."""
        if not self.reach_radius > 0.0:
            return np.zeros((0, 2)), np.zeros(0)
        a = np.radians(np.asarray(self.reach_angles_deg, float))
        n = np.stack([np.sin(a), np.cos(a)], axis=1)
        return n, self.reach_radius + n @ np.array([self.reach_cx, self.reach_cz])

    @property
    def point_offsets(self) -> np.ndarray:
        """(4,) x offset of each contact point from its foot's ankle, m."""
        return np.array([self.toe_x, self.heel_x, self.toe_x, self.heel_x])


@functools.lru_cache(maxsize=1)
def training_srbd() -> SrbdParams:
    """The SRB parameters of the training robot (Tello): the one place to swap.

    From `bgloco.robots.load('tello')`: mass, sagittal inertia Iyy, nominal
    CoM height (srbd); the kinematic box (config.kinematic_box, foot centre
    relative to the CoM:  |x_f − x_c − x_nom| ≤ x_half,  z_min ≤ z_f − z_c ≤ z_max,
    rewritten here as bounds on the CoM relative to the foot); the toe and
    heel points from the MJCF sites at the "stand" keyframe, relative to the
    foot centre (their midpoint), which is the foothold x of the 2D world.
    Friction, force and pitch limits are training.md's precursor values.
    Falls back to training.md's precursor body numbers if robots/ fails to load.
    """
    try:
        import mujoco

        from bgloco.robots import load

        robot = load("tello")
    except Exception:  # pragma: no cover - robots/ unavailable: precursor numbers
        return SrbdParams()
    m, d = robot.mj_model, robot.mj_data_standing
    if callable(d):
        d = d()
    mujoco.mj_forward(m, d)
    site = robot.config.feet.left
    toe = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site.toe)][0]
    heel = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site.heel)][0]
    half = 0.5 * (toe - heel)
    box = robot.config.kinematic_box
    cx, cz = _reach_centre(robot, 0.5 * (toe + heel), float(robot.srbd.com_height))
    return SrbdParams(
        mass=float(robot.srbd.mass), inertia=float(robot.srbd.Iyy),
        com_height=float(robot.srbd.com_height), toe_x=float(half), heel_x=float(-half),
        kin_x_lo=float(-box.x_nominal - box.x_half), kin_x_hi=float(-box.x_nominal + box.x_half),
        kin_z_lo=float(-box.z_max), kin_z_hi=float(-box.z_min), reach_cx=cx, reach_cz=cz, robot="tello")


def _reach_centre(robot, foot_x: float, com_height: float) -> tuple[float, float]:
    """SrbdParams.reach_cx / reach_cz of the robot's left leg at the "stand" pose (pinocchio): the
    ankle relative to the foot centre (x) and sole (z, the CoM being com_height above it) minus the
    hip-pitch joint relative to the CoM."""
    import pinocchio as pin

    m = robot.pin_model
    d = m.createData()
    q = np.asarray(robot.q_pin_nominal, float)
    pin.forwardKinematics(m, d, q)
    com = pin.centerOfMass(m, d, q)
    hip = d.oMi[m.getJointId("left_hip_pitch")].translation - com
    ankle = d.oMi[m.getJointId("left_ankle_pitch")].translation - com
    # the ankle relative to the foot centre (x) and to the sole (z = com_height below the CoM)
    ankle_x = float(ankle[0] - (foot_x - com[0]))
    ankle_z = float(ankle[2] + com_height)
    return ankle_x - float(hip[0]), ankle_z - float(hip[2])


def step(params: SrbdParams, x: np.ndarray, f: np.ndarray, p_c: np.ndarray,
         dt: float = KNOT_DT) -> np.ndarray:
    """One forward-Euler step of the bilinear planar SRB (module docstring).

    x: (6,) state. f: (4, 2) contact forces (f_x, f_z), N, world frame.
    p_c: (4, 2) contact-point positions (x, z), m, world frame.
    Returns the (6,) next state.
    """
    p, theta, v, omega = x[0:2], x[2], x[3:5], x[5]
    r = p_c - p
    tau = float(np.sum(r[:, 1] * f[:, 0] - r[:, 0] * f[:, 1]))
    acc = f.sum(axis=0) / params.mass
    acc[1] -= GRAVITY
    out = np.empty(NX)
    out[0:2] = p + dt * v
    out[2] = theta + dt * omega
    out[3:5] = v + dt * acc
    out[5] = omega + dt * tau / params.inertia
    return out


@dataclass(frozen=True)
class Contacts:
    """Where and when the four contact points touch the ground over the horizon.

    flags: (N, 4) bool, True = in contact (columns CONTACT_POINTS).
    p_c: (N, 4, 2) contact-point positions (x, z) per knot, m, world frame.
    """

    flags: np.ndarray
    p_c: np.ndarray


def rollout(x0: np.ndarray, forces: np.ndarray, contacts: Contacts,
            params: SrbdParams | None = None, dt: float = KNOT_DT) -> np.ndarray:
    """Roll forces out in the true (bilinear, forward-Euler) dynamics.

    x0: (6,) initial state. forces: (N, 4, 2) per knot and contact point, N.
    contacts: the gait's contact table and contact-point positions; a force on
        a point out of contact is zeroed (the complementarity f (1 − c) = 0).
    Returns X (N + 1, 6): X[0] = x0, X[k + 1] = step(X[k], forces[k]).
    """
    params = params or training_srbd()
    n = forces.shape[0]
    f = forces * np.asarray(contacts.flags, dtype=float)[:, :, None]
    X = np.empty((n + 1, NX))
    X[0] = x0
    for k in range(n):
        X[k + 1] = step(params, X[k], f[k], contacts.p_c[k], dt)
    return X
