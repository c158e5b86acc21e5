"""Convex MPC on a 3D single rigid body (seed paper, "Model Predictive Control").

State (paper eq. for x): x = [p_WC, R_WB, v_WC, w_B]
    p_WC (3,)   CoM position, world, m
    R_WB (3,3)  body orientation, body -> world
    v_WC (3,)   CoM velocity, world, m/s
    w_B  (3,)   angular velocity of the body, BODY frame, rad/s (the paper's
                "angular velocity of the body frame"; with it the inertia I_B
                is constant and R_{k+1} = R_k exp([w] dt) as in the paper)
Inputs: 4 point forces f_W (4, 3), world frame, N, at the contact points
gait.CONTACT_POINTS (left toe, left heel, right toe, right heel).

Continuous single-rigid-body dynamics (the "true" nonlinear SRB):
    m dv/dt      = sum_i f_i + m g_W
    I dw/dt + w x I w = R^T sum_i (p_i - p) x f_i
    dR/dt        = R [w]x

Discrete model, knot of length dt with zero-order-hold forces (see `srb_step`):
translation exact; torque about the knot's time-mean CoM (exact for the
translational motion) at the mid-knot attitude; w by Euler with that mean
torque; R by the exponential of the integral of w (torque about the
(dt - s)-weighted mean CoM). Second order in dt for the rotation, which matters
for a humanoid whose CoM travels ~2.5 cm per knot over feet that carry its
whole weight (the plain explicit scheme is off by ~1e-3 rad per knot).

Convexification (the paper's "linear around the reference trajectory"): the
map is linearised about a nominal trajectory (x̄_k, f̄_k):
  - warm start: the previous plan shifted to the new knots (from its predicted
    state at t0, the model rolled out with its forces sampled at the new knot
    midpoints), i.e. the real-time-iteration shift; the measured state enters
    as dx_0 = x_0 ⊖ x̄_0, so a push does not make the nominal diverge;
  - cold start: the reference trajectory with static-equilibrium forces, then
    `cold_start_passes - 1` re-linearisations about the rollout of the last
    solution (sequential convex programming; converges in 2-3 passes);
  - with `warm_lin_err_max` > 0, a warm-started solve whose linear prediction
    left the rollout by more than that is solved again from cold, and the plan
    with the smaller error is kept: a measured state far off the previous plan
    (an estimate's velocity jump) leaves the shifted plan a poor nominal.
Errors live on the manifold: R = R̄ Exp(xi). With the defect
d_k = F(x̄_k, f̄_k) ⊖ x̄_{k+1}: dx_{k+1} = A_k dx_k + B_k (f_k - f̄_k) + d_k, and
the condensed prediction dX = s + S (F - F̄) leaves only forces as decision
variables (dense QP). The rollouts and the Jacobians A_k, B_k are the model's own code
(`_step_floats`) traced once into CasADi and differentiated there (see "The discrete model over a
horizon, compiled once" below). The plan's states are the nonlinear model rolled out
with the optimal forces (so they obey the true SRB to discretisation accuracy);
`MpcPlan.linearization_error` says how far the QP's linear prediction was.

Cost (paper's cost "in similar fashion as the 2D trajectory optimisation,
except the orientation part"):
    sum_k |p_k - p^des_k|^2_Qp + |e_R,k|^2_QR + |v_k - v^des_k|^2_Qv
          + |w_k - w^des_k|^2_Qw + |f_k|^2_Qf
with the paper's orientation error
    R^err_k = R^des_k^T R_k,   e_R,k = ((R^err_k - R^err_k^T)/2)^vee
(small-angle form of theta·axis), linearised as e_R ≈ ē_R + ½(tr(M̄) I - M̄^T) xi,
M̄ = R^des^T R̄. The reference orientation is propagated with the paper's
third-order expansion R^des_{k+1} = R^des_k (I + [w]dt + [w]^2dt^2/2 + [w]^3dt^3/6).

Constraints per contact point and knot: friction pyramid |fx|, |fy| <= mu fz
(world z is the contact normal: the project's terrain is made of horizontal
patches), f_min <= fz <= f_max in contact, f = 0 out of contact (so flight
knots predict a ballistic motion). The reference may lower f_max and mu per knot
(`MpcReference.f_max`, `.mu`: a landing after a flight phase, within the landing leg's torques).
Centre of pressure (optional, `MpcSettings.toe_share` = (s_lo, s_hi)): where toe and
heel of a foot are both in contact, the toe carries a share s = fz_toe / (fz_toe + fz_heel)
in [s_lo, s_hi] of the foot's load, two rows per foot and knot:
    (1 - s_hi) fz_toe - s_hi fz_heel <= 0 <= (1 - s_lo) fz_toe - s_lo fz_heel.
The CoP is then x_heel + s (x_toe - x_heel): a robot whose ankle torque cannot hold the
CoP at the toe or heel (Digit: 42 N m against its 470 N weight) keeps it within reach.
Kinematic box (optional, `MpcSettings.kin_x_half` = b > 0): at the end of each knot k >=
`kin_from`, for each foot with a point in contact in knot k, the CoM's offset from the foot's
centre along the reference heading, h . (p_{k+1} - c_foot), lies in [-b - s, b + s] with a slack
s >= 0 per row costing kin_weight s^2 + kin_weight_l1 s (the linear term keeps the box exact while
the forces can meet it; a state already outside it still solves). The 2D world's TO has this box
(policies/srbd.py): the walk under the BG-policy sets it to the policy's (walk.policy_walk_config).

QP: proxsuite dense, over the forces of the (knot, point) pairs in contact only
(the others are zero by the schedule and are left out), in units of m g;
bounds as box constraints, the pyramid as 4 rows per pair. One QP object per
possible size is allocated at construction (at most 44 pairs), each with
initial_guess = WARM_START set before its init(); each solve re-inits the QP of
its size and warm-starts it from the nominal forces.

Knots: nominal 0.05 s (the gait grid, daemon/gait.py). Knot boundaries are put
on the absolute 0.05 s gait grid, so a contact switch always falls on a knot
boundary; the first and last knots absorb the offset of t0 (a knot shorter
than 0.2·dt is merged into its neighbour). The horizon is exactly 0.5 s,
with 10 or 11 knots. Finer knots were not needed: with the second-order
rotation the prediction error against the continuous SRB over the horizon is
~2 mrad / 5 mrad/s (tests/test_mpc.py), and the dense solve grows as N^3.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass

import numpy as np

from bgloco.daemon.gait import KNOT_DT
from bgloco.daemon.qp import proxqp
from bgloco.daemon.schedule import ContactWindow

GRAVITY = 9.81
"""Gravity magnitude, m/s^2 (g_W = [0, 0, -GRAVITY])."""
NUM_POINTS = 4
"""Contact points (gait.CONTACT_POINTS)."""
NX = 12
"""Error-state size: [dp, xi, dv, dw]."""
NU = 3 * NUM_POINTS
"""Forces per knot."""

_G_W = np.array([0.0, 0.0, -GRAVITY])
_I3 = np.eye(3)
_INF = 1e20  # proxsuite's "no bound"
_STATUS = {"PROXQP_SOLVED": "solved", "PROXQP_MAX_ITER_REACHED": "max_iter",
           "PROXQP_PRIMAL_INFEASIBLE": "primal_infeasible", "PROXQP_DUAL_INFEASIBLE": "dual_infeasible",
           "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE": "closest_feasible"}
"""proxsuite solver status (by its enum name: no proxsuite constant at import, bgloco.daemon.qp) -> plan status."""


# --------------------------------------------------------------------------
# SO(3) helpers
def hat(w: np.ndarray) -> np.ndarray:
    """(3,) -> (3,3) skew matrix [w]x."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _hat_batch(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) skew matrices."""
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(S: np.ndarray) -> np.ndarray:
    """(3,3) -> (3,): inverse of `hat` applied to the skew part of S."""
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([phi]x), (3,) rad -> (3,3)."""
    theta2 = float(phi @ phi)
    K = hat(phi)
    if theta2 < 1e-12:
        return _I3 + K + 0.5 * (K @ K)
    theta = math.sqrt(theta2)
    return _I3 + (math.sin(theta) / theta) * K + ((1.0 - math.cos(theta)) / theta2) * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Inverse of so3_exp for rotation angles < pi: (3,3) -> (3,) rad."""
    c = min(max(0.5 * (np.trace(R) - 1.0), -1.0), 1.0)
    theta = math.acos(c)
    w = vee(R) * 2.0  # = 2 sin(theta) axis
    if theta < 1e-6:
        return 0.5 * w
    return (theta / (2.0 * math.sin(theta))) * w


def _exp_batch(phi: np.ndarray) -> np.ndarray:
    """Rodrigues for (N,3) rotation vectors -> (N,3,3)."""
    t2 = np.einsum("ni,ni->n", phi, phi)
    small = t2 < 1e-12
    t = np.sqrt(np.where(small, 1.0, t2))
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / np.where(small, 1.0, t2))
    K = _hat_batch(phi)
    return _I3 + a[:, None, None] * K + b[:, None, None] * (K @ K)


def _log_batch(R: np.ndarray) -> np.ndarray:
    """so3_log for (N,3,3) rotations (angles < pi) -> (N,3)."""
    c = np.clip(0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    theta = np.arccos(c)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    small = theta < 1e-6
    k = np.where(small, 0.5, theta / (2.0 * np.sin(np.where(small, 1.0, theta))))
    return k[:, None] * w


def expm3(K: np.ndarray) -> np.ndarray:
    """Paper's third-order expansion of the matrix exponential, I + K + K^2/2 + K^3/6."""
    K2 = K @ K
    return _I3 + K + 0.5 * K2 + (K2 @ K) / 6.0


def rotz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R_WB: np.ndarray) -> float:
    """Heading of the body x axis about world z, rad."""
    return math.atan2(R_WB[1, 0], R_WB[0, 0])


def rpy_of(R_WB: np.ndarray) -> np.ndarray:
    """(3,) roll, pitch, yaw (ZYX: R = Rz(yaw) Ry(pitch) Rx(roll)), rad."""
    pitch = math.asin(max(-1.0, min(1.0, -R_WB[2, 0])))
    return np.array([math.atan2(R_WB[2, 1], R_WB[2, 2]), pitch, math.atan2(R_WB[1, 0], R_WB[0, 0])])


def _rpy_batch(R: np.ndarray) -> np.ndarray:
    """rpy_of for (N,3,3) -> (N,3)."""
    return np.stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]), np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0)),
                     np.arctan2(R[:, 1, 0], R[:, 0, 0])], axis=1)


def orientation_error(R_des: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Paper's orientation error ((R_err - R_err^T)/2)^vee, R_err = R_des^T R; (3,), rad (small angles)."""
    return vee(R_des.T @ R)


def _frozen(a, dtype=float) -> np.ndarray:
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------
# State, discrete model
@dataclass(frozen=True)
class SrbState:
    """Single-rigid-body state.

    p_WC: (3,) CoM position, world, m.   R_WB: (3,3) body -> world.
    v_WC: (3,) CoM velocity, world, m/s. w_B: (3,) body angular velocity, body frame, rad/s.
    """

    p_WC: np.ndarray
    R_WB: np.ndarray
    v_WC: np.ndarray
    w_B: np.ndarray

    def __post_init__(self):
        for name, shape in (("p_WC", (3,)), ("R_WB", (3, 3)), ("v_WC", (3,)), ("w_B", (3,))):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"SrbState.{name}: expected finite {shape}, got {a!r}")
            object.__setattr__(self, name, _frozen(a))


def srb_step(p, R, v, w, f_W, p_W, dt, mass, I_B, I_B_inv):
    """One knot of the discrete SRB model with zero-order-hold forces.

    p (3,) world m; R (3,3); v (3,) world m/s; w (3,) body rad/s; f_W (4,3) world N;
    p_W (4,3) contact points, world m; dt s; mass kg; I_B, I_B_inv (3,3) body kg m^2.

        a      = sum f / m + g                     (constant over the knot)
        p+     = p + v dt + a dt^2/2,  v+ = v + a dt        (exact)
        p_mean = p + v dt/2 + a dt^2/6             (time-mean CoM over the knot)
        tau_B  = Exp(-w dt/2) R^T sum (p_i - p_mean) x f_i
                 (mean torque: exact for the translation, mid-knot attitude)
        wdot   = I^-1 (tau_B - w x I w),   w+ = w + wdot dt
        R+     = R Exp(phi),  phi = int_0^dt w = w dt + dt^2/2 I^-1 (tau_B' - w x I w)
        tau_B' = the same torque about p_w = p + v dt/3 + a dt^2/12, the CoM weighted by
                 (dt - s) (the torque changes linearly in time as the CoM moves: the
                 rotation integrates it twice; with tau_B there it would be off by
                 dtau/dt dt^3 / (12 I), 1e-3 rad per knot at walking speed)

    Returns (p+, R+, v+, w+, aux) where aux = (p_mean, tau_W, tau_B, wdot, phi, p_w,
    tau_W'), the intermediate quantities. Written on Python floats: a knot costs a few microseconds, where
    the same on 3-vectors of numpy costs ~40 (numpy's per-call overhead).
    """
    out = _step_floats(np.asarray(p, float).tolist(), np.asarray(R, float).ravel().tolist(),
                       np.asarray(v, float).tolist(), np.asarray(w, float).tolist(),
                       np.asarray(f_W, float).ravel().tolist(), np.asarray(p_W, float).ravel().tolist(),
                       float(dt), float(mass), np.asarray(I_B, float).ravel().tolist(),
                       np.asarray(I_B_inv, float).ravel().tolist())
    p1, R1, v1, w1, pm, tw, tb, wd, ph, pw, tw2 = (np.array(x) for x in out)
    return p1, R1.reshape(3, 3), v1, w1, (pm, tw, tb, wd, ph, pw, tw2)


def _exp_floats(phi):
    """Rodrigues on a 3-list; row-major 3x3 list."""
    x, y, z = phi
    t2 = x * x + y * y + z * z
    if t2 < 1e-12:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    # I + a K + b K^2,  K^2 = phi phi^T - t2 I
    return [1.0 + b * (x * x - t2), -a * z + b * x * y, a * y + b * x * z,
            a * z + b * x * y, 1.0 + b * (y * y - t2), -a * x + b * y * z,
            -a * y + b * x * z, a * x + b * y * z, 1.0 + b * (z * z - t2)]


def _step_floats(p, R, v, w, f, c, dt, mass, I, Iinv, exp=_exp_floats):
    """`srb_step` on lists: p, v, w 3-lists; R, I, Iinv row-major 9-lists; f, c 12-lists.

    Only arithmetic and `exp` (Rodrigues on a 3-list): traced once on CasADi symbols with
    `_exp_sx`, the same code gives the MPC's compiled rollout and Jacobians (`_KnotModel`)."""
    Fx = f[0] + f[3] + f[6] + f[9]
    Fy = f[1] + f[4] + f[7] + f[10]
    Fz = f[2] + f[5] + f[8] + f[11]
    ax, ay, az = Fx / mass, Fy / mass, Fz / mass - GRAVITY
    h = 0.5 * dt * dt
    s6 = dt * dt / 6.0
    p1 = [p[0] + dt * v[0] + h * ax, p[1] + dt * v[1] + h * ay, p[2] + dt * v[2] + h * az]
    v1 = [v[0] + dt * ax, v[1] + dt * ay, v[2] + dt * az]
    pm = [p[0] + 0.5 * dt * v[0] + s6 * ax, p[1] + 0.5 * dt * v[1] + s6 * ay, p[2] + 0.5 * dt * v[2] + s6 * az]
    s12 = dt * dt / 12.0
    pw = [p[0] + dt / 3.0 * v[0] + s12 * ax, p[1] + dt / 3.0 * v[1] + s12 * ay, p[2] + dt / 3.0 * v[2] + s12 * az]
    # sum_i c_i x f_i once; then tau about q = sum c_i x f_i - q x F
    cx = cy = cz = 0.0
    for i in range(0, 12, 3):
        fx, fy, fz = f[i], f[i + 1], f[i + 2]
        rx, ry, rz = c[i], c[i + 1], c[i + 2]
        cx += ry * fz - rz * fy
        cy += rz * fx - rx * fz
        cz += rx * fy - ry * fx
    tw = [cx - (pm[1] * Fz - pm[2] * Fy), cy - (pm[2] * Fx - pm[0] * Fz), cz - (pm[0] * Fy - pm[1] * Fx)]
    tw2 = [cx - (pw[1] * Fz - pw[2] * Fy), cy - (pw[2] * Fx - pw[0] * Fz), cz - (pw[0] * Fy - pw[1] * Fx)]
    # body-frame torques at the mid-knot attitude R Exp(w dt/2): Exp(-w dt/2) R^T tau_W
    e = exp([-0.5 * dt * w[0], -0.5 * dt * w[1], -0.5 * dt * w[2]])
    # Mt = Eh R^T (row-major), written out: this function is the MPC's inner loop
    m0 = e[0] * R[0] + e[1] * R[1] + e[2] * R[2]
    m1 = e[0] * R[3] + e[1] * R[4] + e[2] * R[5]
    m2 = e[0] * R[6] + e[1] * R[7] + e[2] * R[8]
    m3 = e[3] * R[0] + e[4] * R[1] + e[5] * R[2]
    m4 = e[3] * R[3] + e[4] * R[4] + e[5] * R[5]
    m5 = e[3] * R[6] + e[4] * R[7] + e[5] * R[8]
    m6 = e[6] * R[0] + e[7] * R[1] + e[8] * R[2]
    m7 = e[6] * R[3] + e[7] * R[4] + e[8] * R[5]
    m8 = e[6] * R[6] + e[7] * R[7] + e[8] * R[8]
    tb = [m0 * tw[0] + m1 * tw[1] + m2 * tw[2], m3 * tw[0] + m4 * tw[1] + m5 * tw[2],
          m6 * tw[0] + m7 * tw[1] + m8 * tw[2]]
    tb2 = [m0 * tw2[0] + m1 * tw2[1] + m2 * tw2[2], m3 * tw2[0] + m4 * tw2[1] + m5 * tw2[2],
           m6 * tw2[0] + m7 * tw2[1] + m8 * tw2[2]]
    w0, w1_, w2 = w
    Iw0 = I[0] * w0 + I[1] * w1_ + I[2] * w2
    Iw1 = I[3] * w0 + I[4] * w1_ + I[5] * w2
    Iw2 = I[6] * w0 + I[7] * w1_ + I[8] * w2
    g0, g1, g2 = w1_ * Iw2 - w2 * Iw1, w2 * Iw0 - w0 * Iw2, w0 * Iw1 - w1_ * Iw0
    x0, x1, x2 = tb[0] - g0, tb[1] - g1, tb[2] - g2
    wd = [Iinv[0] * x0 + Iinv[1] * x1 + Iinv[2] * x2, Iinv[3] * x0 + Iinv[4] * x1 + Iinv[5] * x2,
          Iinv[6] * x0 + Iinv[7] * x1 + Iinv[8] * x2]
    x0, x1, x2 = tb2[0] - g0, tb2[1] - g1, tb2[2] - g2
    wd2 = [Iinv[0] * x0 + Iinv[1] * x1 + Iinv[2] * x2, Iinv[3] * x0 + Iinv[4] * x1 + Iinv[5] * x2,
           Iinv[6] * x0 + Iinv[7] * x1 + Iinv[8] * x2]
    w1 = [w0 + dt * wd[0], w1_ + dt * wd[1], w2 + dt * wd[2]]
    h2 = 0.5 * dt * dt
    ph = [dt * w0 + h2 * wd2[0], dt * w1_ + h2 * wd2[1], dt * w2 + h2 * wd2[2]]
    E = exp(ph)
    R1 = [R[0] * E[0] + R[1] * E[3] + R[2] * E[6], R[0] * E[1] + R[1] * E[4] + R[2] * E[7],
          R[0] * E[2] + R[1] * E[5] + R[2] * E[8],
          R[3] * E[0] + R[4] * E[3] + R[5] * E[6], R[3] * E[1] + R[4] * E[4] + R[5] * E[7],
          R[3] * E[2] + R[4] * E[5] + R[5] * E[8],
          R[6] * E[0] + R[7] * E[3] + R[8] * E[6], R[6] * E[1] + R[7] * E[4] + R[8] * E[7],
          R[6] * E[2] + R[7] * E[5] + R[8] * E[8]]
    return p1, R1, v1, w1, pm, tw, tb, wd, ph, pw, tw2


# --------------------------------------------------------------------------
# The discrete model over a horizon, compiled once (CasADi)
#
# Why: per solve the MPC rolls the model out twice (the nominal trajectory, then the plan) and
# linearises it at every knot. On Python floats a knot costs ~15 us and the batched-numpy
# Jacobians (about a hundred small numpy calls) ~0.5 ms: together ~0.9 ms of a ~2 ms solve.
# `_step_floats` traced once on CasADi SX scalars is the same model as one expression graph per
# horizon length; its Jacobians on the manifold come from CasADi's automatic differentiation,
# and CasADi's virtual machine evaluates the graph through its buffer interface (no per-call
# conversion): the rollout in ~0.04 ms, rollout and Jacobians in ~0.2 ms. No C compiler is
# involved (the robot computer need not have one). The Jacobians match central finite
# differences of `srb_step` (tests/test_mpc.py).
N_PAR = 19
"""Model parameters: mass (kg), I_B (9, row-major, kg m^2), I_B^-1 (9)."""
_HORIZON_FUNCTIONS: dict = {}


def _exp_sx(phi):
    """`_exp_floats` on CasADi scalars (both branches evaluated, one selected)."""
    import casadi as ca

    x, y, z = phi
    t2 = x * x + y * y + z * z
    small = t2 < 1e-12
    t2s = ca.if_else(small, 1.0, t2)
    t = ca.sqrt(t2s)
    a = ca.if_else(small, 1.0 - t2 / 6.0, ca.sin(t) / t)
    b = ca.if_else(small, 0.5 - t2 / 24.0, (1.0 - ca.cos(t)) / t2s)
    return [1.0 + b * (x * x - t2), -a * z + b * x * y, a * y + b * x * z,
            a * z + b * x * y, 1.0 + b * (y * y - t2), -a * x + b * y * z,
            -a * y + b * x * z, a * x + b * y * z, 1.0 + b * (z * z - t2)]


def _knot_functions():
    """One knot as CasADi Functions of (x (18), f (12), c (12), dt, par (N_PAR)), x = [p, R
    row-major, v, w]: `step` -> x+, and `step_jac` -> (x+, J), J (12, 24) = [A B], the Jacobian of
    the error state e = [dp, xi, dv, dw] of x+ (R = R̄ Exp(xi)) with respect to the error state of
    x and the forces, at the nominal (`ConvexMpc.linearize`)."""
    import casadi as ca

    SX = ca.SX
    x, f, c, dt, par = SX.sym("x", 18), SX.sym("f", 12), SX.sym("c", 12), SX.sym("dt"), SX.sym("par", N_PAR)
    el = lambda v: [v[i] for i in range(v.shape[0])]  # noqa: E731
    cs, mass, I, Iinv = el(c), par[0], el(par[1:10]), el(par[10:19])

    def knot(xl, fl):
        out = _step_floats(xl[0:3], xl[3:12], xl[12:15], xl[15:18], fl, cs, dt, mass, I, Iinv, exp=_exp_sx)
        return out[0] + out[1] + out[2] + out[3]

    xs, fs = el(x), el(f)
    nom = knot(xs, fs)
    # perturbed input: p + dp, R̄ (I + [xi]) (first order in xi: the Jacobian at xi = 0 is that of
    # R̄ Exp(xi)), v + dv, w + dw, f + df; output error: x+ - x̄+, xi+ = vee(skew(R̄+^T R+))
    z = SX.sym("z", 24)
    dz = el(z)
    xi = dz[3:6]
    K = [0.0, -xi[2], xi[1], xi[2], 0.0, -xi[0], -xi[1], xi[0], 0.0]
    Rb = xs[3:12]
    Rp = [Rb[3 * i + j] + sum(Rb[3 * i + k] * K[3 * k + j] for k in range(3)) for i in range(3) for j in range(3)]
    xin = [xs[i] + dz[i] for i in range(3)] + Rp + [xs[12 + i] + dz[6 + i] for i in range(6)]
    out = knot(xin, [fs[i] + dz[12 + i] for i in range(12)])
    R1, Rn = out[3:12], nom[3:12]
    Mr = [sum(Rn[3 * k + i] * R1[3 * k + j] for k in range(3)) for i in range(3) for j in range(3)]
    e = ca.vertcat(*[out[i] - nom[i] for i in range(3)],
                   0.5 * (Mr[7] - Mr[5]), 0.5 * (Mr[2] - Mr[6]), 0.5 * (Mr[3] - Mr[1]),
                   *[out[12 + i] - nom[12 + i] for i in range(6)])
    J = ca.substitute(ca.jacobian(e, z), z, ca.DM.zeros(24))
    args = [x, f, c, dt, par]
    return (ca.Function("srb_knot", args, [ca.vertcat(*nom)], {"cse": True}),
            ca.Function("srb_knot_jac", args, [ca.vertcat(*nom), J], {"cse": True}))


def _horizon_function(kind: str, n: int):
    """The CasADi Function of `kind` over n knots (built on first use, kept for the process).

    "roll":      (x0 (18), F (12, n), C (12, n), dt (1, n), par) -> X (18, n+1)
    "roll_jac":  the same -> X, J (288, n): J at the rolled-out states
    "steps_jac": (Xb (18, n), F, C, dt, par) -> Xh (18, n) (one knot from each Xb), J (288, n)
    Column k of F, C: knot k's forces and contact points, world (4 x 3 row-major); column k of J:
    knot k's (12, 24) Jacobian row-major. Column-major CasADi = row-major numpy of the transpose.
    """
    key = (kind, n)
    fn = _HORIZON_FUNCTIONS.get(key)
    if fn is not None:
        return fn
    import casadi as ca

    step, step_jac = _HORIZON_FUNCTIONS.get("knot") or _HORIZON_FUNCTIONS.setdefault("knot", _knot_functions())
    SX = ca.SX
    F, C, DT, par = SX.sym("F", 12, n), SX.sym("C", 12, n), SX.sym("dt", 1, n), SX.sym("par", N_PAR)
    if kind == "steps_jac":
        Xb = SX.sym("Xb", 18, n)
        outs = [step_jac(Xb[:, k], F[:, k], C[:, k], DT[k], par) for k in range(n)]
        res = [ca.horzcat(*[o[0] for o in outs]), ca.horzcat(*[ca.reshape(o[1].T, 288, 1) for o in outs])]
        res = [ca.densify(r) for r in res]      # (the buffer writes the non-zeros only)
        fn = ca.Function(f"srb_{kind}_{n}", [Xb, F, C, DT, par], res, {"cse": True})
    else:
        x0 = SX.sym("x0", 18)
        xk, X, Js = x0, [x0], []
        for k in range(n):
            if kind == "roll":
                xk = step(xk, F[:, k], C[:, k], DT[k], par)
            else:
                xk, Jk = step_jac(xk, F[:, k], C[:, k], DT[k], par)
                Js.append(ca.reshape(Jk.T, 288, 1))
            X.append(xk)
        res = [ca.densify(r) for r in [ca.horzcat(*X)] + ([ca.horzcat(*Js)] if Js else [])]
        fn = ca.Function(f"srb_{kind}_{n}", [x0, F, C, DT, par], res, {"cse": True})
    _HORIZON_FUNCTIONS[key] = fn
    return fn


class _Evaluator:
    """A CasADi Function evaluated in place through its buffer interface: inputs and outputs are
    C-contiguous float64 arrays (a (cols, rows) numpy array is CasADi's (rows, cols) matrix);
    sizes are checked (the buffer takes raw pointers)."""

    def __init__(self, fn):
        self.buf, self.ev = fn.buffer()
        self.n_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self.out = [np.zeros(fn.size_out(i)[::-1]) for i in range(fn.n_out())]
        if any(o.size != fn.nnz_out(i) for i, o in enumerate(self.out)):
            raise ValueError(f"{fn.name()}: outputs must be dense")

    def __call__(self, *args) -> list[np.ndarray]:
        keep = [np.ascontiguousarray(a, dtype=float) for a in args]
        for i, a in enumerate(keep):
            if a.size != self.n_in[i]:
                raise ValueError(f"compiled SRB model: input {i} has {a.size} values, expected {self.n_in[i]}")
            self.buf.set_arg(i, memoryview(a))
        for i, o in enumerate(self.out):
            self.buf.set_res(i, memoryview(o))
        self.ev()
        return [o.copy() for o in self.out]


# --------------------------------------------------------------------------
# Reference, plan
@dataclass(frozen=True)
class MpcReference:
    """Desired states at the knot boundaries (index 0 = t0, not penalised).

    p_WC (N+1,3) m, R_WB (N+1,3,3), v_WC (N+1,3) m/s, w_B (N+1,3) rad/s body frame.
    f_max: optional (N,) per-knot bound on each contact point's normal force, N (inf: none); the
        smaller of it and the MPC's own f_max applies (None: the MPC's f_max alone). A landing
        after a flight: a bound the landing leg's knee can hold spreads the deceleration over the
        stance instead of asking for a force spike at the first knots.
    mu: optional (N,) per-knot friction coefficient of the pyramid |fx|, |fy| <= mu fz; the smaller
        of it and the MPC's own mu applies (None: the MPC's mu alone). A landing: little braking
        force (a horizontal force at the foot loads the hip and knee through the leg's length).
    q_f: optional (N,) per-knot force weight, in place of MpcSettings.q_f (None: q_f everywhere).
        Walking wants smooth forces (a larger weight), a take-off and a landing full authority.
    """

    p_WC: np.ndarray
    R_WB: np.ndarray
    v_WC: np.ndarray
    w_B: np.ndarray
    f_max: np.ndarray | None = None
    mu: np.ndarray | None = None
    q_f: np.ndarray | None = None


def _per_knot(value, n: int, name: str, valid, rule: str) -> np.ndarray | None:
    """An optional per-knot reference value as a read-only (n,) array (a scalar is broadcast);
    ValueError naming `name` and `rule` where `valid` (elementwise; NaN fails) does not hold."""
    if value is None:
        return None
    a = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    if not np.all(valid(a)):
        raise ValueError(f"make_reference: {name} must be {rule}, got {a}")
    return _frozen(a)


def make_reference(t_knots: np.ndarray, state: SrbState, v_des: np.ndarray | float, yaw_rate: float,
                   com_height: float, ground_z: np.ndarray, f_max: np.ndarray | None = None,
                   mu: np.ndarray | None = None, q_f: np.ndarray | None = None,
                   v_z: np.ndarray | None = None) -> MpcReference:
    """Reference from the desired speed along the heading and the operator's yaw rate.

    t_knots: (N+1,) knot boundaries, s. v_des: (N,) or scalar forward speed along the
    heading, m/s (per knot: the action active there). yaw_rate: rad/s about world z.
    com_height: nominal CoM height over the terrain, m. ground_z: (N+1,) terrain height
    under the CoM at each boundary, m (ContactWindow.support_z or a height map).
    f_max: optional (N,) per-knot normal-force bound per contact point, N (MpcReference.f_max).
    mu: optional (N,) per-knot friction coefficient (MpcReference.mu).
    q_f: optional (N,) per-knot force weight (MpcReference.q_f).
    v_z: optional (N+1,) vertical velocity reference at the boundaries, m/s (else 0: a flight
        phase's height reference on its ballistic arc comes with the arc's own rate).

    Seed paper: "the reference trajectory ... generated by integrating the desired
    forward velocity ...; height and angle set by nominal robot height from the
    ground, zero pitch angle and zero angular velocity" (here: the yaw rate the
    operator commands). R^des starts at the measured heading with zero roll and pitch
    and is propagated with the paper's third-order exponential.
    """
    t_knots = np.asarray(t_knots, dtype=float)
    n = len(t_knots) - 1
    dt = np.diff(t_knots)
    v_des = np.broadcast_to(np.asarray(v_des, dtype=float), (n,))
    w_des = np.array([0.0, 0.0, float(yaw_rate)])
    K = hat(w_des)
    p = np.zeros((n + 1, 3))
    R = np.zeros((n + 1, 3, 3))
    v = np.zeros((n + 1, 3))
    yaw0 = yaw_of(state.R_WB)
    R[0] = rotz(yaw0)
    p[0, :2] = state.p_WC[:2]
    for k in range(n):
        R[k + 1] = R[k] @ expm3(K * dt[k])  # paper: R^des_{k+1} = R^des_k (I + [w]dt + ...)
        yaw_mid = yaw0 + yaw_rate * (t_knots[k] + 0.5 * dt[k] - t_knots[0])
        heading = np.array([math.cos(yaw_mid), math.sin(yaw_mid), 0.0])
        p[k + 1, :2] = p[k, :2] + dt[k] * v_des[k] * heading[:2]
        v[k + 1] = v_des[k] * heading
    v[0] = v[1] if n else 0.0
    p[:, 2] = np.asarray(ground_z, dtype=float) + com_height
    if v_z is not None:
        v_z = np.asarray(v_z, dtype=float)
        if v_z.shape != (n + 1,) or not np.all(np.isfinite(v_z)):
            raise ValueError(f"make_reference: v_z must be ({n + 1},) finite, got shape {v_z.shape}")
        v[:, 2] = v_z
    w = np.tile(w_des, (n + 1, 1))
    f_max = _per_knot(f_max, n, "f_max", lambda a: a > 0.0, "> 0 (inf: no bound)")
    mu = _per_knot(mu, n, "mu", lambda a: a >= 0.0, ">= 0 (inf: the MPC's)")
    q_f = _per_knot(q_f, n, "q_f", lambda a: (a > 0.0) & np.isfinite(a), "finite and > 0")
    return MpcReference(_frozen(p), _frozen(R), _frozen(v), _frozen(w), f_max, mu, q_f)


@dataclass(frozen=True)
class PlanSample:
    """The plan read at one time t (what the WBIC asks each tick).

    f_W: (4,3) reaction forces, world, N (zero-order hold). contact: (4,) bool.
    p_WC (3,) m, R_WB (3,3), v_WC (3,) m/s, w_B (3,) body rad/s: predicted state,
    linearly interpolated between knots (R along the geodesic).
    """

    t: float
    f_W: np.ndarray
    contact: np.ndarray
    p_WC: np.ndarray
    R_WB: np.ndarray
    v_WC: np.ndarray
    w_B: np.ndarray


@dataclass(frozen=True)
class MpcPlan:
    """One MPC solution, time-stamped.

    t0: absolute time the plan was computed for (the state's time), s.
    t_knots: (N+1,) absolute knot boundaries, s; dt: (N,) knot lengths, s (nominal 0.05).
    p_WC (N+1,3) m, R_WB (N+1,3,3), rpy (N+1,3) rad (ZYX), v_WC (N+1,3) m/s,
        w_B (N+1,3) rad/s body: predicted states at the boundaries (index 0 = measured),
        the nonlinear model rolled out with the solution forces.
    f_W: (N,4,3) forces per knot per contact point, world, N.
    contact: (N,4) bool schedule used; p_W_contacts: (N,4,3) contact points, world, m.
    reference: the desired states used.
    solve_time_s: wall time of `solve` (build + QP + rollout), s; qp_time_s: proxsuite's
        part (update + solve), s.
    status: proxsuite's outcome: "solved", "max_iter" (forces = the last iterate),
        "primal_infeasible", "dual_infeasible", "closest_feasible" (forces = the nominal
        ones); forces are always projected onto the bounds and the pyramid.
    iterations: QP iterations (last pass); linearization_error: max |linear prediction -
        rollout| over positions (m) and attitudes (~rad), a check of the convexification.
    covered: whether the contact schedule covered the horizon.
    """

    t0: float
    t_knots: np.ndarray
    dt: np.ndarray
    p_WC: np.ndarray
    R_WB: np.ndarray
    rpy: np.ndarray
    v_WC: np.ndarray
    w_B: np.ndarray
    f_W: np.ndarray
    contact: np.ndarray
    p_W_contacts: np.ndarray
    reference: MpcReference
    solve_time_s: float
    qp_time_s: float
    status: str
    iterations: int
    linearization_error: float
    covered: bool

    @property
    def horizon(self) -> float:
        return float(self.t_knots[-1] - self.t_knots[0])

    def _reads(self):
        """What `sample` reuses across calls (the control tick reads one plan many times): the knot
        times as floats, the knot lengths, and per knot the rotation vector from its start to its
        end attitude (computed on first use). Built on the first read, after unpickling."""
        c = self.__dict__.get("_read_cache")
        if c is None:
            c = (self.t_knots.tolist(), self.dt.tolist(), {}, np.concatenate([self.p_WC, self.v_WC, self.w_B], axis=1))
            object.__setattr__(self, "_read_cache", c)
        return c

    def sample(self, t: float) -> PlanSample:
        """Forces (zero-order hold) and interpolated CoM/orientation plan at absolute t, s.

        Outside [t0, t0 + horizon] the first / last knot is held.
        """
        tk, dtk, logs, pvw = self._reads()
        k = min(max(bisect.bisect_right(tk, t) - 1, 0), len(dtk) - 1)
        dt = dtk[k]
        s = min(max((t - tk[k]) / dt, 0.0), 1.0) if dt > 0 else 0.0
        x = (1.0 - s) * pvw[k] + s * pvw[k + 1]      # p, v, w at once (the same per-element arithmetic)
        phi = logs.get(k)
        if phi is None:
            phi = logs[k] = so3_log(self.R_WB[k].T @ self.R_WB[k + 1])
        R = self.R_WB[k] @ so3_exp(s * phi)
        return PlanSample(float(t), self.f_W[k].copy(), self.contact[k].copy(), x[0:3], R, x[3:6], x[6:9])


# --------------------------------------------------------------------------
@dataclass(frozen=True)
class MpcSettings:
    """Tuning of the convex MPC (typed config; robot facts go to the constructor).

    Weights are per unit of error at a nominal 0.05 s knot and are scaled by
    each knot's length. The x and y weights of q_p and q_v act along and across the reference
    heading at each knot (world x and y when the heading is +x); with equal x and y weights the
    frame makes no difference and is not applied.
    """

    horizon: float = 0.5            # prediction horizon, s (paper: 0.5 s)
    knot_dt: float = KNOT_DT        # nominal knot length, s (gait grid)
    merge_fraction: float = 0.2     # knots shorter than this * knot_dt are merged
    q_p: tuple[float, float, float] = (50.0, 50.0, 300.0)      # CoM position (along, across the heading; z), 1/m^2
    q_rot: tuple[float, float, float] = (300.0, 300.0, 50.0)   # orientation error, 1/rad^2
    q_v: tuple[float, float, float] = (5.0, 5.0, 10.0)         # CoM velocity (along, across; z), s^2/m^2
    q_w: tuple[float, float, float] = (1.0, 1.0, 1.0)          # angular velocity, s^2/rad^2
    q_f: float = 0.02               # force magnitude, per (force / (m g))^2 per component
    terminal_factor: float = 5.0    # weight multiplier on the last knot's state
    max_iter: int = 40              # proxsuite's cap on its outer (proximal) iterations ...
    max_iter_in: int = 25           # ... and on the inner ones within each: at most 1 000 in all. Its
                                    # defaults (10 000 / 1 500; 200 / 1 500 before) let a solve from a
                                    # falling robot's state run 300 000 inner iterations (50 s: the
                                    # lockstep daemon was "lost"); normal solves take <= 12 outer and
                                    # <= 56 inner in all (bench mpc, all gaits: the same forces either way)
    eps_abs: float = 1e-6           # proxsuite absolute tolerance (forces in units of m g)
    cold_start_passes: int = 3      # linearise-solve passes without a previous plan
    warm_lin_err_max: float = 0.0   # a warm-started solve whose linearisation error (m / ~rad) is above
                                    # this is solved again as a cold start, and the plan with the smaller
                                    # error kept (0: off). A state far from the previous plan's prediction
                                    # (an estimate's velocity jump) made the warm start's nominal a poor
                                    # linearisation: a plan tumbling to -1.5 rad pitch, and the next warm
                                    # starts linearised about that one
    max_angular_rate: float = 30.0  # rad/s; a faster or upside-down body is refused (ValueError)
    qp_equilibration: bool = False  # proxsuite's Ruiz preconditioner: off, the variables are
                                    # already in units of m g (same iterations, half the QP time)
    toe_share: tuple[float, float] = (0.0, 1.0)  # bounds of a foot's normal load carried by its toe
                                    # point when toe and heel are both down: keeps the centre of
                                    # pressure where the ankle's torque limit can hold it
                                    # ((0, 1): no constraint; see ConvexMpc docstring)
    kin_x_half: float = 0.0         # kinematic box: |CoM - foot centre| along the reference heading
                                    # <= this at the end of every knot from `kin_from` on, for each foot
                                    # in contact in that knot (0: off), as a soft constraint (a slack per
                                    # row at `kin_weight`). The 2D world's TO has the same box
                                    # (policies/srbd.py from robots/<name>/config.toml [kinematic_box]):
                                    # without it a fast v_des runs the CoM ahead of short footholds, m
    kin_from: int = 1               # ... the first knot it constrains
    kin_weight: float = 1.0e6       # ... cost of a violation s (m): kin_weight s^2 + kin_weight_l1 s
    kin_weight_l1: float = 1.0e4    # ... (the linear term makes the box exact while it is cheap to meet)


class ConvexMpc:
    """Convex SRB MPC with a dense proxsuite QP sized once.

    No robot-specific code: the robot enters through mass, inertia, friction and
    force limits (from robots/<name>/config.toml via bgloco.robots).
    """

    def __init__(self, mass: float, inertia_B: np.ndarray, mu: float, f_min, f_max,
                 settings: MpcSettings = MpcSettings()):
        """mass: kg. inertia_B: (3,3) about the CoM, body frame, kg m^2. mu: friction
        coefficient. f_min, f_max: normal-force bounds when in contact, N, scalar or
        (4,) per contact point (gait.CONTACT_POINTS order)."""
        self.mass = 0.0
        self._prev: MpcPlan | None = None
        self.set_mass_properties(mass, inertia_B)   # mass, I_B, I_B_inv, f_scale, _par
        self.mu = float(mu)
        self.f_min = np.broadcast_to(np.asarray(f_min, dtype=float), (NUM_POINTS,)).copy()
        self.f_max = np.broadcast_to(np.asarray(f_max, dtype=float), (NUM_POINTS,)).copy()
        if np.any(self.f_min < 0) or np.any(self.f_max <= self.f_min):
            raise ValueError(f"need 0 <= f_min < f_max, got {self.f_min}, {self.f_max}")
        self.settings = s = settings
        self.n_max = int(math.ceil(s.horizon / s.knot_dt - 1e-9)) + 1
        self._q_diag = np.concatenate([s.q_p, s.q_rot, s.q_v, s.q_w]).astype(float)
        # different along / across weights: position and velocity errors in the heading frame (a
        # world-frame weight of 300 along x and 50 along y turned a walk on a circle into a spiral)
        self._heading_frame = s.q_p[0] != s.q_p[1] or s.q_v[0] != s.q_v[1]

        # Friction pyramid rows per contact point, constant (only which points are in
        # contact changes): fx - mu fz <= 0, fx + mu fz >= 0, fy - mu fz <= 0, fy + mu fz >= 0.
        self._pyramid = np.array([[1, 0, -self.mu], [1, 0, self.mu], [0, 1, -self.mu], [0, 1, self.mu]], dtype=float)
        # QP pool, allocated once: the QP holds only the forces of the (knot, point) pairs in
        # contact (out-of-contact forces are identically zero and dropped), so its size is
        # 3 j variables and 4 j pyramid rows for j active pairs; one proxsuite QP per j,
        # j = 1 .. 4 N_max. A QP over the active forces only is ~5x faster than the full
        # 12 N_max one with zero bounds on half of its variables (proxsuite's dense KKT
        # work grows with the variable count whether a variable is pinned or not).
        self._pool: dict[int, tuple] = {}
        if not (math.isfinite(s.warm_lin_err_max) and s.warm_lin_err_max >= 0.0):
            raise ValueError(f"warm_lin_err_max must be >= 0 (0: off), got {s.warm_lin_err_max}")
        lo_s, hi_s = (float(v) for v in s.toe_share)
        if not 0.0 <= lo_s < hi_s <= 1.0:
            raise ValueError(f"toe_share must satisfy 0 <= lo < hi <= 1, got {s.toe_share}")
        self._cop = (lo_s, hi_s) if (lo_s > 0.0 or hi_s < 1.0) else None
        # CoP rows: at most one per active pair (two per foot with toe and heel down)
        n_cop = 1 if self._cop is not None else 0
        if s.kin_x_half < 0.0 or s.kin_from < 0 or s.kin_weight <= 0.0 or s.kin_weight_l1 < 0.0:
            raise ValueError(f"kinematic box: need kin_x_half >= 0 (0: off), kin_from >= 0, kin_weight > 0, "
                             f"kin_weight_l1 >= 0; got {s.kin_x_half}, {s.kin_from}, {s.kin_weight}, {s.kin_weight_l1}")
        # kinematic box (soft): one slack variable per foot and knot after the forces, two rows each
        # (C u + s >= lo, C u - s <= hi) after the pyramid and CoP rows
        self._n_kin = 2 * self.n_max if s.kin_x_half > 0.0 else 0
        nk = self._n_kin
        for j in range(1, NUM_POINTS * self.n_max + 1):
            qp = proxqp.dense.QP(3 * j + nk, 0, (4 + n_cop) * j + 2 * nk, True)
            qs = qp.settings
            qs.initial_guess = proxqp.InitialGuess.WARM_START  # before init(): proxsuite 0.8 segfaults otherwise
            qs.eps_abs = s.eps_abs
            qs.eps_rel = 0.0
            qs.eps_primal_inf = 1e-9
            qs.eps_dual_inf = 1e-9
            qs.max_iter = s.max_iter
            qs.max_iter_in = s.max_iter_in
            qs.verbose = False
            C = np.kron(np.eye(j), self._pyramid)
            lo = np.tile([-_INF, 0.0, -_INF, 0.0], j)
            hi = np.tile([0.0, _INF, 0.0, _INF], j)
            if n_cop:      # filled per solve; unused rows stay 0 with infinite bounds
                C = np.vstack([C, np.zeros((j, 3 * j))])
                lo = np.concatenate([lo, np.full(j, -_INF)])
                hi = np.concatenate([hi, np.full(j, _INF)])
            if nk:
                C = np.block([[C, np.zeros((C.shape[0], nk))],
                              [np.zeros((nk, 3 * j)), np.eye(nk)],
                              [np.zeros((nk, 3 * j)), -np.eye(nk)]])
                lo = np.concatenate([lo, np.full(2 * nk, -_INF)])
                hi = np.concatenate([hi, np.full(2 * nk, _INF)])
            self._pool[j] = (qp, C, lo, hi)
        self._evals: dict[tuple[str, int], _Evaluator] = {}   # the compiled model (_horizon_function)
        # built now for the knot counts `knot_times` gives (a build takes ~0.15 s; in a solve it
        # would be a deadline miss); other counts (a window of fewer knots) on first use
        for n in sorted({max(1, self.n_max - 1), self.n_max}):
            for kind in ("roll", "roll_jac", "steps_jac"):
                self._eval(kind, n)

    def set_mass_properties(self, mass: float, inertia_B) -> None:
        """The single body's mass (kg) and inertia about its CoM (3, 3, body frame, kg m^2) for the
        next solves (a carried box changes them); the compiled model takes them as parameters,
        so nothing is rebuilt. The normal-force bounds stay in newtons. The constructor sets the
        robot's with it."""
        mass = float(mass)
        I_B = np.array(inertia_B, dtype=float).reshape(3, 3)
        if not (math.isfinite(mass) and mass > 0) or np.any(np.linalg.eigvalsh(0.5 * (I_B + I_B.T)) <= 0):
            raise ValueError(f"mass {mass!r} and inertia must be positive (definite)")
        if mass == self.mass and np.array_equal(I_B, self.I_B):
            return
        self.mass, self.I_B = mass, I_B
        self.I_B_inv = np.linalg.inv(I_B)
        self.f_scale = mass * GRAVITY        # decision variable u = f / (m g)
        self._par = np.concatenate([[mass], I_B.ravel(), self.I_B_inv.ravel()])
        self._prev = None                    # its forces were scaled for the other mass

    # -- time grid ----------------------------------------------------------
    def knot_times(self, t0: float) -> np.ndarray:
        """(N+1,) knot boundaries from t0 to t0 + horizon, s, inner ones on the gait grid.

        N is 10 or 11 for the default settings (QP sized for the maximum).
        """
        s = self.settings
        dt = s.knot_dt
        eps = s.merge_fraction * dt
        t_end = t0 + s.horizon
        k = math.ceil((t0 + eps) / dt - 1e-9)
        inner = []
        while k * dt < t_end - eps - 1e-12:
            inner.append(k * dt)
            k += 1
        return np.array([t0, *inner, t_end])

    def reset(self) -> None:
        """Forget the previous plan (next solve is a cold start)."""
        self._prev = None

    # -- nominal forces -----------------------------------------------------
    def _equilibrium_forces(self, p_WC: np.ndarray, contact: np.ndarray, p_W: np.ndarray) -> np.ndarray:
        """(4,3) least-norm forces, world N, that hold the weight with zero moment about p_WC.

        Solves [I ... I; [r_1]x ... [r_n]x] f = [m g e_z; 0] (r_i = p_i - p_WC) in the
        least-squares sense for the points in contact; zero elsewhere and in flight.
        """
        f = np.zeros((NUM_POINTS, 3))
        idx = np.flatnonzero(contact)
        if idx.size == 0:
            return f
        r = p_W[idx] - p_WC
        A = np.zeros((6, 3 * idx.size))
        A[0:3] = np.tile(_I3, (1, idx.size))
        A[3:6] = _hat_batch(r).transpose(1, 0, 2).reshape(3, -1)
        b = np.array([0.0, 0.0, self.f_scale, 0.0, 0.0, 0.0])
        f[idx] = np.linalg.lstsq(A, b, rcond=1e-9)[0].reshape(-1, 3)
        return f

    def _passes(self, passes: int, state, reference, t_knots, dt, contact, p_W, nominal, f_nom):
        """`passes` linearise-solve passes (sequential convex programming), each about the rollout
        of the one before; returns the last pass's `_solve_once` tuple."""
        for _ in range(passes):
            out = self._solve_once(state, reference, t_knots, dt, contact, p_W, nominal, f_nom)
            f_nom, nominal = out[0], out[5]
        return out

    def _nominal_forces(self, t_knots: np.ndarray, contact: np.ndarray, p_W: np.ndarray,
                        state: SrbState, reference: MpcReference, use_prev: bool = True) -> np.ndarray:
        """(N,4,3) nominal forces for the linearisation and the QP's warm start, world N.

        The previous solved plan sampled at the knot midpoints where it reaches and the
        contact pattern agrees (not with use_prev False); elsewhere (cold start, new knots, changed
        contacts) the static-equilibrium forces. Clipped into the bounds.
        """
        n = len(t_knots) - 1
        f = np.zeros((n, NUM_POINTS, 3))
        prev = self._prev
        t_mid = 0.5 * (t_knots[:-1] + t_knots[1:])
        reuse = np.zeros(n, dtype=bool)
        if use_prev and prev is not None and prev.status == "solved":
            j = np.clip(np.searchsorted(prev.t_knots, t_mid, side="right") - 1, 0, len(prev.dt) - 1)
            reuse = (t_mid < prev.t_knots[-1]) & np.all(prev.contact[j] == contact, axis=1)
            f[reuse] = prev.f_W[j[reuse]]
        for k in np.flatnonzero(~reuse):
            if k > 0 and np.array_equal(contact[k], contact[k - 1]) and np.array_equal(p_W[k], p_W[k - 1]):
                f[k] = f[k - 1]       # same support as the knot before (typically the new last knot)
            else:
                f[k] = self._equilibrium_forces(0.5 * (reference.p_WC[k] + reference.p_WC[k + 1]),
                                                contact[k], p_W[k])
        fz = np.minimum(np.maximum(f[..., 2], self.f_min), self._f_max_knots(reference, n)) * contact
        lim = self._mu_knots(reference, n)[:, None] * fz
        f[..., 0] = np.minimum(np.maximum(f[..., 0], -lim), lim)
        f[..., 1] = np.minimum(np.maximum(f[..., 1], -lim), lim)
        f[..., 2] = fz
        return f

    # -- linearisation --------------------------------------------------------
    def _eval(self, kind: str, n: int) -> _Evaluator:
        ev = self._evals.get((kind, n))
        if ev is None:
            ev = self._evals[(kind, n)] = _Evaluator(_horizon_function(kind, n))
        return ev

    def _rollout(self, state: SrbState, f: np.ndarray, p_W: np.ndarray, dt: np.ndarray, jacobians: bool = False):
        """The model (`srb_step`) rolled out from `state` with forces f (N,4,3) and contact points
        p_W (N,4,3), world, over knots dt (N,).

        Returns P (N+1,3), R (N+1,3,3), V (N+1,3), W (N+1,3); with `jacobians` also (A, B), each
        (N,12,12), at the rolled-out states (see `linearize`).
        """
        n = len(dt)
        x0 = np.concatenate([state.p_WC, state.R_WB.ravel(), state.v_WC, state.w_B])
        out = self._eval("roll_jac" if jacobians else "roll", n)(
            x0, f.reshape(n, NU), p_W.reshape(n, NU), dt, self._par)
        X = out[0]
        res = (X[:, 0:3], X[:, 3:12].reshape(n + 1, 3, 3), X[:, 12:15], X[:, 15:18])
        if jacobians:
            J = out[1].reshape(n, NX, NX + NU)
            res += ((J[:, :, :NX], J[:, :, NX:]),)
        return res

    def linearize(self, P, Rs, V, W, f, p_W, dt):
        """The model applied once from each nominal state x̄_k = (P[k], Rs[k], V[k], W[k]) (not a
        rollout) with forces f (N,4,3) at contact points p_W (N,4,3) over knots dt (N,), and its
        Jacobians there.

        Returns (P̂, R̂, V̂, Ŵ) = x̂_{k+1}, each (N, ...), and (A, B), each (N,12,12), with
        dx_{k+1} = A_k dx_k + B_k df_k for dx = [dp, xi, dv, dw], R = R̄ Exp(xi) (body-frame
        rotation error) and df the 4x3 forces stacked: CasADi's derivatives of `srb_step`
        (`_knot_functions`).
        """
        n = len(dt)
        Xb = np.concatenate([P, Rs.reshape(n, 9), V, W], axis=1)
        Xh, J = self._eval("steps_jac", n)(Xb, f.reshape(n, NU), p_W.reshape(n, NU), dt, self._par)
        J = J.reshape(n, NX, NX + NU)
        return ((Xh[:, 0:3], Xh[:, 3:12].reshape(n, 3, 3), Xh[:, 12:15], Xh[:, 15:18]),
                (J[:, :, :NX], J[:, :, NX:]))

    def _solve_once(self, state, ref, t_knots, dt, contact, p_W, nominal, f_nom):
        """Linearise about a nominal trajectory, condense, solve the QP over the active forces.

        nominal: (P (N+1,3), R (N+1,3,3), V (N+1,3), W (N+1,3)) states x̄_k, or those plus
        (A, B) when they are a rollout of f_nom with its Jacobians (then d = 0); f_nom (N,4,3)
        forces f̄_k.
        x̄ need not obey the model: with x̂_{k+1} = F(x̄_k, f̄_k) and the defect
        d_k = x̂_{k+1} ⊖ x̄_{k+1},  dx_{k+1} ≈ A_k dx_k + B_k df_k + d_k,  dx_0 = x_0 ⊖ x̄_0
        (first order in dx, d).
        Returns (f (N,4,3) world N, status, iterations, qp time s, linearisation error,
        nonlinear rollout from the state with f).
        """
        s = self.settings
        n = len(dt)
        P, Rs, V, W = nominal[:4]
        d = np.zeros((n, NX))
        if len(nominal) == 5:      # a rollout of f_nom with its Jacobians: consistent, d = 0
            A, B = nominal[4]
        else:
            (Ph, Rh, Vh, Wh), (A, B) = self.linearize(P[:-1], Rs[:-1], V[:-1], W[:-1], f_nom, p_W, dt)
            d[:, 0:3] = Ph - P[1:]
            d[:, 3:6] = _log_batch(Rs[1:].transpose(0, 2, 1) @ Rh)
            d[:, 6:9] = Vh - V[1:]
            d[:, 9:12] = Wh - W[1:]
        # free response s_k: s_0 = x_0 ⊖ x̄_0, s_{k+1} = A_k s_k + d_k
        s_free = np.empty((n + 1, NX))
        s_free[0, 0:3] = state.p_WC - P[0]
        s_free[0, 3:6] = so3_log(Rs[0].T @ state.R_WB)
        s_free[0, 6:9] = state.v_WC - V[0]
        s_free[0, 9:12] = state.w_B - W[0]
        for k in range(n):
            s_free[k + 1] = A[k] @ s_free[k] + d[k]

        # Active (knot, point) pairs and their force columns.
        c = contact.reshape(-1)                              # (4N,)
        pts = np.flatnonzero(c)
        j = pts.size
        cols = (3 * pts[:, None] + np.arange(3)).reshape(-1)  # into the (12N,) force vector
        if j == 0:
            f0 = np.zeros((n, NUM_POINTS, 3))
            return f0, "solved", 0, 0.0, 0.0, self._rollout(state, f0, p_W, dt)

        # Condensed prediction dX = S dF (active columns): S_{k+1} = A_k S_k + B_k on knot k's columns
        na = 3 * j
        knot_of_col = cols // NU
        bounds = np.searchsorted(knot_of_col, np.arange(n + 1))  # knot k's columns: [b_k, b_k+1)
        S = np.zeros((n, NX, na))
        Bc = B.transpose(1, 0, 2).reshape(NX, n * NU)[:, cols]   # B_k columns, per active column
        for k in range(n):
            b0, b1 = bounds[k], bounds[k + 1]
            if k:
                S[k, :, :b0] = A[k] @ S[k - 1, :, :b0]               # columns of earlier knots
            S[k, :, b0:b1] = Bc[:, b0:b1]

        # Residuals at boundaries 1..N: r_k = ē_k + E_k dx_k (paper's orientation error)
        e_bar = np.empty((n, NX))
        e_bar[:, 0:3] = P[1:] - ref.p_WC[1:]
        M = ref.R_WB[1:].transpose(0, 2, 1) @ Rs[1:]              # R_des^T R̄
        e_bar[:, 3:6] = 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0],
                                        M[:, 1, 0] - M[:, 0, 1]], axis=1)
        e_bar[:, 6:9] = V[1:] - ref.v_WC[1:]
        e_bar[:, 9:12] = W[1:] - ref.w_B[1:]
        # d/dxi vee((M Exp(xi) - (M Exp(xi))^T)/2) at xi = 0 = (tr(M) I - M^T)/2
        Erot = 0.5 * (np.trace(M, axis1=1, axis2=2)[:, None, None] * _I3 - M.transpose(0, 2, 1))
        G = S.copy()
        G[:, 3:6, :] = Erot @ S[:, 3:6, :]
        e_free = s_free[1:].copy()
        e_free[:, 3:6] = np.einsum("nij,nj->ni", Erot, s_free[1:, 3:6])
        e_bar += e_free
        if self._heading_frame:
            # rows of p and v (0, 1 and 6, 7) rotated into the reference heading at each boundary
            # (the reference has zero roll and pitch: its x axis is the heading)
            hx, hy = ref.R_WB[1:, 0, 0], ref.R_WB[1:, 1, 0]
            nrm = np.hypot(hx, hy)
            hx, hy = hx / nrm, hy / nrm
            for i0 in (0, 6):
                a, b = e_bar[:, i0].copy(), e_bar[:, i0 + 1].copy()
                e_bar[:, i0], e_bar[:, i0 + 1] = hx * a + hy * b, hx * b - hy * a
                Ga, Gb = G[:, i0, :].copy(), G[:, i0 + 1, :].copy()
                G[:, i0, :] = hx[:, None] * Ga + hy[:, None] * Gb
                G[:, i0 + 1, :] = hx[:, None] * Gb - hy[:, None] * Ga
        wk = dt / s.knot_dt
        Q = wk[:, None] * self._q_diag[None, :]
        Q[-1] *= s.terminal_factor
        G2 = G.reshape(n * NX, na)
        q = Q.reshape(-1)
        # r = ē + G (F - F̄); in u = F / (m g): cost = ½ uᵀ H u + gᵀ u + const
        F_nom = f_nom.reshape(-1)[cols]
        r0 = e_bar.reshape(-1) - G2 @ F_nom
        sc = self.f_scale
        GQ = G2.T * q
        H = (sc * sc) * (GQ @ G2)
        qf = s.q_f if ref.q_f is None else np.asarray(ref.q_f, dtype=float)[knot_of_col]
        H[np.diag_indices(na)] += qf * wk[knot_of_col]
        g = sc * (GQ @ r0)

        # Bounds: f_min <= fz <= f_max, |fx|, |fy| <= mu f_max (the pyramid does the rest).
        pt = pts % NUM_POINTS
        lb = np.empty((j, 3)); ub = np.empty((j, 3))
        lb[:, 2] = self.f_min[pt] / sc
        ub[:, 2] = self._f_max_knots(ref, n).reshape(-1)[pts] / sc
        mu_p = self._mu_knots(ref, n)[pts // NUM_POINTS]          # (j,) per active pair
        lb[:, 0] = lb[:, 1] = -mu_p * ub[:, 2]
        ub[:, 0] = ub[:, 1] = mu_p * ub[:, 2]
        lb = lb.reshape(-1); ub = ub.reshape(-1)

        qp, C, lo, hi = self._pool[j]
        if ref.mu is not None:       # the pyramid's rows with the per-knot coefficients
            C = C.copy()
            i = np.arange(j)
            for r, sgn in enumerate((-1.0, 1.0, -1.0, 1.0)):
                C[4 * i + r, 3 * i + 2] = sgn * mu_p
        if self._cop is not None:
            C, lo, hi = self._cop_rows(pts, C, lo, hi)
        u_ws = np.clip(F_nom / sc, lb, ub)
        if self._n_kin:
            H, g, C, lo, hi, lb, ub, u_ws = self._kin_rows(H, g, C, lo, hi, lb, ub, u_ws, contact, p_W,
                                                           P, s_free, S, F_nom, ref, sc)
        tic = time.perf_counter()
        qp.init(H, g, None, None, C, lo, hi, lb, ub, s.qp_equilibration)
        qp.solve(u_ws, None, None)
        qp_time = time.perf_counter() - tic
        info = qp.results.info
        status = _STATUS.get(info.status.name, str(info.status))
        u = np.array(qp.results.x)
        if self._n_kin:                   # the forces; the box's slacks follow them
            u, u_ws, lb, ub = u[:na], u_ws[:na], lb[:na], ub[:na]
        if not np.all(np.isfinite(u)) or status not in ("solved", "max_iter"):
            u = u_ws
        # Project onto the bounds (solver tolerance) so consumers get feasible forces.
        u = np.clip(u, lb, ub).reshape(j, 3)
        lim = mu_p * u[:, 2]
        u[:, 0] = np.clip(u[:, 0], -lim, lim)
        u[:, 1] = np.clip(u[:, 1], -lim, lim)
        f = np.zeros(n * NU)
        f[cols] = (u * sc).reshape(-1)
        f = f.reshape(n, NUM_POINTS, 3)

        # Check of the convexification: linear prediction vs the nonlinear rollout.
        dX = s_free[1:] + (S.reshape(n * NX, na) @ (f.reshape(-1)[cols] - F_nom)).reshape(n, NX)
        roll = self._rollout(state, f, p_W, dt)
        Pn, Rn = roll[0], roll[1]
        lin_err = max(np.abs(P[1:] + dX[:, 0:3] - Pn[1:]).max(),
                      np.abs(Rs[1:] @ _exp_batch(dX[:, 3:6]) - Rn[1:]).max())  # m / ~rad
        return f, status, int(info.iter), qp_time, float(lin_err), roll

    def _f_max_knots(self, ref: MpcReference, n: int) -> np.ndarray:
        """(N, 4) normal-force bound per knot and point, N: the MPC's f_max, lowered to the
        reference's per-knot f_max where it has one (kept above f_min)."""
        out = np.tile(self.f_max, (n, 1))
        if ref.f_max is not None:
            out = np.minimum(out, np.asarray(ref.f_max, dtype=float)[:n, None])
            out = np.maximum(out, self.f_min + 1e-6)
        return out

    def _mu_knots(self, ref: MpcReference, n: int) -> np.ndarray:
        """(N,) friction coefficient per knot: the MPC's mu, lowered to the reference's per-knot mu."""
        out = np.full(n, self.mu)
        if ref.mu is not None:
            out = np.minimum(out, np.asarray(ref.mu, dtype=float)[:n])
        return out

    def _kin_rows(self, H, g, C, lo, hi, lb, ub, u_ws, contact, p_W, P, s_free, S, F_nom, ref, sc):
        """The QP with the soft kinematic box (MpcSettings.kin_x_half): H, g, lb, ub and u_ws
        extended by the `_n_kin` slacks, and copies of C, lo, hi with the box's rows set.

        For knot k >= kin_from and foot j with a point in contact in knot k: the CoM at the knot's
        end, p_{k+1} = P[k+1] + s_free[k+1] + S_k (F - F_nom) (the condensed prediction), less the
        foot's centre (mean of its toe and heel), along the reference heading there, is within
        +-kin_x_half up to its slack s >= 0 (cost kin_weight s^2 + kin_weight_l1 s, in m). Slacks
        of unused rows are held at 0."""
        s = self.settings
        n = contact.shape[0]
        na, nk = H.shape[0], self._n_kin
        r0 = C.shape[0] - 2 * nk
        C, lo, hi = C.copy(), lo.copy(), hi.copy()
        slack_hi = np.zeros(nk)
        i = 0
        for k in range(s.kin_from, n):
            hx, hy = ref.R_WB[k + 1, 0, 0], ref.R_WB[k + 1, 1, 0]
            nrm = math.hypot(hx, hy)
            h = np.array([hx / nrm, hy / nrm, 0.0])
            Sk = (h @ S[k, 0:3, :]) * sc                              # d(h.p_{k+1}) / du, active columns
            p_free = float(h @ (P[k + 1] + s_free[k + 1, 0:3])) - float(Sk @ F_nom) / sc
            for foot in range(2):
                if i == nk or not contact[k, 2 * foot:2 * foot + 2].any():
                    continue
                d = p_free - float(h @ p_W[k, 2 * foot:2 * foot + 2].mean(axis=0))
                C[r0 + i, :na] = Sk
                C[r0 + nk + i, :na] = Sk
                lo[r0 + i] = -s.kin_x_half - d          # C u + s >= lo
                hi[r0 + nk + i] = s.kin_x_half - d      # C u - s <= hi
                slack_hi[i] = _INF
                i += 1
        Hk = np.zeros((na + nk, na + nk))
        Hk[:na, :na] = H
        Hk[np.arange(na, na + nk), np.arange(na, na + nk)] = 2.0 * s.kin_weight
        gk = np.concatenate([g, np.where(slack_hi > 0, s.kin_weight_l1, 0.0)])
        return (Hk, gk, C, lo, hi, np.concatenate([lb, np.zeros(nk)]), np.concatenate([ub, slack_hi]),
                np.concatenate([u_ws, np.zeros(nk)]))

    def _cop_rows(self, pts: np.ndarray, C: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        """Constraint matrix and bounds with the toe-share rows (module docstring) of the feet whose
        toe and heel are both active. pts: (j,) active (knot, point) pairs, 4 k + point, sorted."""
        C, lo, hi = C.copy(), lo.copy(), hi.copy()
        j = pts.size
        s_lo, s_hi = self._cop
        pos = {int(p): i for i, p in enumerate(pts)}
        r = 4 * j
        for i, p in enumerate(pts.tolist()):
            if p % 2:                       # heels are taken with their toe
                continue
            ih = pos.get(p + 1)
            if ih is None:
                continue
            zt, zh = 3 * i + 2, 3 * ih + 2
            C[r, zt], C[r, zh], hi[r] = 1.0 - s_hi, -s_hi, 0.0
            C[r + 1, zt], C[r + 1, zh], lo[r + 1] = 1.0 - s_lo, -s_lo, 0.0
            r += 2
        return C, lo, hi

    # -- solve ------------------------------------------------------------------
    def solve(self, t0: float, state: SrbState, window: ContactWindow, reference: MpcReference) -> MpcPlan:
        """Solve the MPC for the measured `state` at absolute time t0.

        window: contact schedule over self.knot_times(t0) (ContactSchedule.window).
        reference: desired states at the same knots (make_reference).
        Raises ValueError for a window that does not start at t0 or has too many knots,
        and for a state the model cannot represent (tumbling or upside down).
        """
        tic = time.perf_counter()
        s = self.settings
        t_knots = np.asarray(window.t_knots, dtype=float)
        n = len(t_knots) - 1
        if n > self.n_max or n < 1:
            raise ValueError(f"{n} knots; this MPC is sized for at most {self.n_max}")
        if abs(t_knots[0] - t0) > 1e-9:
            raise ValueError(f"window starts at {t_knots[0]}, solve asked for t0={t0}")
        if np.abs(state.w_B).max() > s.max_angular_rate or state.R_WB[2, 2] < 0.0:
            raise ValueError(f"state outside the MPC's range (|w| = {np.abs(state.w_B).max():.1f} rad/s, "
                             f"R_zz = {state.R_WB[2, 2]:.2f}): the robot has fallen; hand over to safety")
        dt = np.diff(t_knots)
        contact = np.asarray(window.contact, dtype=bool)
        p_W = np.asarray(window.p_W, dtype=float)

        # Linearisation trajectory (the convexification's "reference"):
        #  warm: the previous plan shifted to the new knots: from its prediction at t0,
        #        the model rolled out with its forces sampled at the new knot midpoints;
        #  cold: the reference states with the static-equilibrium forces, then
        #        `cold_start_passes - 1` more passes about the rollout of the last solution
        #        (sequential convex programming).
        f_nom = self._nominal_forces(t_knots, contact, p_W, state, reference)
        prev = self._prev
        warm = prev is not None and prev.status == "solved" and prev.t_knots[0] <= t0 < prev.t_knots[-1]
        cold_nominal = (reference.p_WC, reference.R_WB, reference.v_WC, reference.w_B)
        cold_passes = max(1, s.cold_start_passes)
        if warm:
            # the previous plan's prediction at t0, rolled on with its shifted forces
            x0 = prev.sample(t0)
            nominal = self._rollout(SrbState(x0.p_WC, x0.R_WB, x0.v_WC, x0.w_B), f_nom, p_W, dt, jacobians=True)
            passes = 1
        else:
            nominal, passes = cold_nominal, cold_passes
        out = self._passes(passes, state, reference, t_knots, dt, contact, p_W, nominal, f_nom)
        if warm and s.warm_lin_err_max > 0.0 and out[4] > s.warm_lin_err_max:
            f_cold = self._nominal_forces(t_knots, contact, p_W, state, reference, use_prev=False)
            cold = self._passes(cold_passes, state, reference, t_knots, dt, contact, p_W, cold_nominal, f_cold)
            if cold[4] < out[4]:
                out = cold
        f_opt, status, iters, qp_time, lin_err, roll = out
        Pn, Rn, Vn, Wn = roll
        toc = time.perf_counter()
        plan = MpcPlan(
            t0=float(t0), t_knots=_frozen(t_knots), dt=_frozen(dt), p_WC=_frozen(Pn), R_WB=_frozen(Rn),
            rpy=_frozen(_rpy_batch(Rn)), v_WC=_frozen(Vn), w_B=_frozen(Wn), f_W=_frozen(f_opt),
            contact=_frozen(contact, bool), p_W_contacts=_frozen(p_W), reference=reference,
            solve_time_s=toc - tic, qp_time_s=qp_time, status=status,
            iterations=iters, linearization_error=lin_err,
            covered=bool(window.covered))
        self._prev = plan
        return plan
