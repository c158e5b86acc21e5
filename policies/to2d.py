"""Trajectory optimisation (TO) of the planar SRB over one gait's 0.6 s.

The problem (seed paper, "Basal Ganglia Policy Training", the TO after the ẋ
equation), on N = 12 knots of dt = 0.05 s with the gait's fixed contact table
c (bgloco.daemon.gait):

    min_{x_1..N, f_0..N-1}  Σ_{k=1}^{N} (x_k − x_k^des)ᵀ Q_k (x_k − x_k^des)
                           + Σ_{k=0}^{N-1} f_kᵀ Q_f f_k
    s.t. x_{k+1} = x_k + ẋ(x_k, f_k) dt                    (dynamics, bilinear torque)
         −μ f_ik,z ≤ f_ik,x ≤ μ f_ik,z                     (friction)
         0 ≤ f_ik,z ≤ f_max                                (reaction force)
         x_lo ≤ p_k,x − a_jk,x ≤ x_hi,
         z_lo ≤ p_k,z − a_jk,z ≤ z_hi                      (kinematic box, foot j on the ground)
         f_ik (1 − c_ik) = 0                               (contact, c fixed by the gait)
         |θ_k| ≤ θ_max                                     (pitch limit, training.md)
         n_a · (p_k − a_jk) ≤ b_a                          (optional: the leg's reach)

The reach (off unless SrbdParams.reach_radius > 0; not in the seed paper) keeps
the hip within reach_radius of the ankle, |(p − a) − c| ≤ r, as linear cuts
(SrbdParams.reach_cuts: tangents of that circle, a few directions about the
vertical) on the same (knot, foot) pairs as the box: the box's corners lie
beyond a leg's reach (README, session 20). Like the box, the cuts are exact in
the condensed QP (p is affine in the forces).

with x = [p_x, p_z, θ, v_x, v_z, ω] (bgloco.policies.srbd), a_jk the ankle
of foot j on its foothold at knot k, and the weights of training.md:
Q_k = diag(0, 10, 5, 10, 0, 5) (z, pitch, v_x, pitch rate) for k < N,
Q_N = diag(0, 50, 50, 50, 50, 50) (the precursor's "terminal 50", read as the
terminal weight of the state error but p_x, so the step ends without a
falling v_z the next step would have to absorb), Q_f = 1e-6 I (N⁻²).

Which state a foot's box constrains: x_k (k = 1..N) is bound to foot j when j
is on the ground in the interval that starts at x_k (knot k) or ends at x_k
(knot k − 1), on the foothold it stands on there; x_N is also bound to the
right foot's new foothold, where every gait lands it at 0.6 s (the next
action starts from that right stance, so it must be reachable). x_0 is given.

Two solvers of this same problem:

* `IpoptTO`: the reference. CasADi + Ipopt, multiple shooting exactly as
  written above, one `nlpsol` per gait built once with a parameter vector
  (x_0, x^des, footholds).
* `SqpTO`: the fast one. Condensed (forces only; states are the exact
  bilinear rollout of the forces) and re-linearised: each iteration
  linearises the rollout X(u) at the current forces, solves the resulting
  convex QP (DAQP, a dual active-set solver; proxsuite as an option), and
  repeats. One linearised QP alone is a trap
  (its forces, rolled out in the bilinear dynamics, drift in pitch:
  training.md), so at least two QPs are always solved.

Both report the honest metric: the cost of their forces rolled out in the
true dynamics (`rollout_cost`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs, dtrtri

from bgloco.daemon.gait import GAITS, KNOT_DT, NUM_KNOTS, Gait, GaitSequence
from bgloco.daemon.qp import proxqp
from bgloco.policies.srbd import (GRAVITY, NC, NX, POINT_FOOT, Contacts, SrbdParams, rollout,
                                  training_srbd)

N = NUM_KNOTS
DT = KNOT_DT


@dataclass(frozen=True)
class CostWeights:
    """TO cost weights (training.md, the precursor's values)."""

    z: float = 10.0
    """CoM height error, 1/m²."""
    vx: float = 10.0
    """Forward velocity error, s²/m²."""
    pitch: float = 5.0
    """Pitch error, 1/rad²."""
    pitch_rate: float = 5.0
    """Pitch-rate error, s²/rad²."""
    terminal: float = 50.0
    """Weight of every state component but p_x on x_N (z, pitch, v_x, v_z, pitch rate)."""
    force: float = 1e-6
    """Force weight Q_f, 1/N²."""

    def q_diag(self) -> np.ndarray:
        """(N, 6) diagonal of Q_k for x_1..x_N."""
        q = np.tile([0.0, self.z, self.pitch, self.vx, 0.0, self.pitch_rate], (N, 1))
        q[-1] = [0.0, self.terminal, self.terminal, self.terminal, self.terminal, self.terminal]
        return q


@dataclass(frozen=True)
class ToProblem:
    """One TO instance (world frame W, m, rad, m/s).

    gait: the contact sequence.
    x0: (6,) initial state.
    x_des: (N, 6) reference for x_1..x_N.
    feet_W: (2, 2, 2) ankle positions [foot: left, right][foothold: 0 = where
        the foot stands now, 1 = the new one from the action][x, z].
    """

    gait: Gait
    x0: np.ndarray
    x_des: np.ndarray
    feet_W: np.ndarray

    def params_vector(self) -> np.ndarray:
        """The NLP parameter vector [x0 (6), x_des (6N), feet (8)]."""
        return np.concatenate([self.x0, self.x_des.ravel(), self.feet_W.ravel()])


@dataclass(frozen=True)
class ToSolution:
    """A TO result.

    success: the solver converged (False = the TO failed: done in the env).
    forces: (N, 4, 2) contact forces (f_x, f_z), N, zero out of contact.
    X: (N + 1, 6) the forces rolled out in the true dynamics, X[0] = x0.
    cost: rollout cost of `forces` (the honest metric).
    solve_time: wall time of the solve, s.
    iterations: solver iterations (Ipopt) or QPs solved (SQP).
    """

    success: bool
    forces: np.ndarray
    X: np.ndarray
    cost: float
    solve_time: float
    iterations: int


def reference(x0: np.ndarray, v_des: float, z_ground_start: float, z_ground_end: float,
              params: SrbdParams) -> np.ndarray:
    """getRef(v_x,des) of Algorithm 1: (N, 6) reference for x_1..x_N.

    x^des_k = [x0_x + v_des k dt, z_g(k) + h_nom, 0, v_des, 0, 0], the ground
    height z_g ramping linearly from the stance foot's height to the new
    footholds' mean height over the horizon (paper: "nominal robot height
    from the ground, zero pitch angle, and zero angular velocity").
    """
    k = np.arange(1, N + 1)
    x_des = np.zeros((N, NX))
    x_des[:, 0] = x0[0] + v_des * DT * k
    x_des[:, 1] = z_ground_start + (z_ground_end - z_ground_start) * k / N + params.com_height
    x_des[:, 3] = v_des
    return x_des


@dataclass(frozen=True)
class GaitPlan:
    """Per-gait index structure shared by both solvers.

    active: (n_a, 2) int (knot, point) of every point-knot in contact.
    kin: (n_kin, 3) int (state index k in 1..N, foot, foothold 0/1).
    """

    seq: GaitSequence
    active: np.ndarray
    kin: np.ndarray


def gait_plan(gait: Gait) -> GaitPlan:
    seq = GAITS[Gait(gait)]
    active = np.argwhere(seq.contact)  # row-major: sorted by knot, then point
    kin = []
    for k in range(1, N + 1):
        for j in range(2):
            on = seq.foot_contact(j)
            if k < N and on[k]:
                kin.append((k, j, int(seq.foothold[k, j])))
            elif on[k - 1]:
                kin.append((k, j, int(seq.foothold[k - 1, j])))
            elif k == N and j == 1:  # the right foot lands on its new foothold at 0.6 s
                kin.append((k, j, 1))
    return GaitPlan(seq, active, np.array(kin, dtype=int))


PLANS = {g: gait_plan(g) for g in Gait}


def contacts_of(problem: ToProblem, params: SrbdParams) -> Contacts:
    """Contact flags and contact-point positions (N, 4, 2) of a problem."""
    seq = GAITS[problem.gait]
    p_c = np.empty((N, NC, 2))
    off = params.point_offsets
    for i in range(NC):
        j = POINT_FOOT[i]
        a = problem.feet_W[j][seq.foothold[:, j]]  # (N, 2)
        p_c[:, i, 0] = a[:, 0] + off[i]
        p_c[:, i, 1] = a[:, 1]
    return Contacts(seq.contact.copy(), p_c)


def rollout_cost(X: np.ndarray, forces: np.ndarray, x_des: np.ndarray,
                 weights: CostWeights) -> float:
    """The TO cost of a trajectory: X (N + 1, 6) with X[0] = x0, forces (N, 4, 2)."""
    e = X[1:] - x_des
    return float(np.sum(weights.q_diag() * e * e) + weights.force * np.sum(forces * forces))


def evaluate(problem: ToProblem, forces: np.ndarray, params: SrbdParams,
             weights: CostWeights) -> tuple[np.ndarray, float]:
    """Roll `forces` out in the true dynamics; return (X, rollout cost)."""
    X = rollout(problem.x0, forces, contacts_of(problem, params), params)
    return X, rollout_cost(X, forces, problem.x_des, weights)


def constraint_violation(problem: ToProblem, forces: np.ndarray, X: np.ndarray,
                         params: SrbdParams) -> dict[str, float]:
    """Largest violation (≥ 0) of each constraint family by (forces, X)."""
    plan = PLANS[problem.gait]
    c = plan.seq.contact
    fx, fz = forces[:, :, 0], forces[:, :, 1]
    out = {
        "friction": float(max(0.0, np.max(np.abs(fx) - params.mu * fz))),
        "force": float(max(0.0, np.max(-fz), np.max(fz - params.f_max))),
        "contact": float(np.max(np.abs(forces[~c]))) if (~c).any() else 0.0,
        "pitch": float(max(0.0, np.max(np.abs(X[1:, 2]) - params.pitch_max))),
    }
    kin = 0.0
    for k, j, h in plan.kin:
        a = problem.feet_W[j, h]
        dx, dz = X[k, 0] - a[0], X[k, 1] - a[1]
        kin = max(kin, params.kin_x_lo - dx, dx - params.kin_x_hi,
                  params.kin_z_lo - dz, dz - params.kin_z_hi)
    out["kinematic"] = float(max(0.0, kin))
    n, b = params.reach_cuts()
    reach = 0.0
    if len(b):
        for k, j, h in plan.kin:
            reach = max(reach, float(np.max(n @ (X[k, 0:2] - problem.feet_W[j, h]) - b)))
    out["reach"] = float(max(0.0, reach))
    return out


def _symbolic_step(params: SrbdParams, x, f, p_c):
    """CasADi version of srbd.step: x (6), f (4×2 as list of (fx, fz)), p_c list of (x, z)."""
    px, pz, th, vx, vz, w = x[0], x[1], x[2], x[3], x[4], x[5]
    fx_sum = 0
    fz_sum = 0
    tau = 0
    for (fx, fz), (cx, cz) in zip(f, p_c):
        fx_sum = fx_sum + fx
        fz_sum = fz_sum + fz
        # τ_y = (r × f)_y = r_z f_x − r_x f_z,  r = p_c − p   (bilinear in p and f)
        tau = tau + (cz - pz) * fx - (cx - px) * fz
    return ca.vertcat(px + DT * vx, pz + DT * vz, th + DT * w,
                      vx + DT * fx_sum / params.mass,
                      vz + DT * (fz_sum / params.mass - GRAVITY),
                      w + DT * tau / params.inertia)


def _symbolic_contact_points(params: SrbdParams, seq: GaitSequence, feet):
    """p_c[k][i] = (x, z) symbolic, from feet (8,) = feet_W.ravel()."""
    off = params.point_offsets
    out = []
    for k in range(N):
        row = []
        for i in range(NC):
            j = POINT_FOOT[i]
            h = int(seq.foothold[k, j])
            base = 4 * j + 2 * h
            row.append((feet[base] + off[i], feet[base + 1]))
        out.append(row)
    return out


def _initial_forces(plan: GaitPlan, params: SrbdParams) -> np.ndarray:
    """(N, 4, 2) weight shared over the points in contact, no tangential force."""
    f = np.zeros((N, NC, 2))
    for k in range(N):
        on = plan.seq.contact[k]
        if on.any():
            f[k, on, 1] = params.mass * GRAVITY / on.sum()
    return f


class IpoptTO:
    """Reference TO: CasADi + Ipopt, multiple shooting, one nlpsol per gait (built once)."""

    def __init__(self, params: SrbdParams | None = None, weights: CostWeights | None = None,
                 tol: float = 1e-8, max_iter: int = 500):
        self.params = params or training_srbd()
        self.weights = weights or CostWeights()
        self._solvers = {}
        self._bounds = {}
        for g in Gait:
            self._build(g, tol, max_iter)

    def _build(self, gait: Gait, tol: float, max_iter: int) -> None:
        prm, plan = self.params, PLANS[gait]
        seq = plan.seq
        X = ca.SX.sym("X", NX, N)          # x_1..x_N
        F = ca.SX.sym("F", 2 * NC, N)      # f_0..f_{N-1}: [fx0, fz0, fx1, fz1, ...]
        P = ca.SX.sym("P", NX + NX * N + 8)
        x0 = P[0:NX]
        x_des = ca.reshape(P[NX:NX + NX * N], NX, N)  # column k-1 = x_k^des (row-major ravel → reshape)
        feet = P[NX + NX * N:]
        p_c = _symbolic_contact_points(prm, seq, feet)
        q = self.weights.q_diag()
        J = 0
        g, lbg, ubg = [], [], []
        x_prev = x0
        for k in range(N):
            f = [(F[2 * i, k], F[2 * i + 1, k]) for i in range(NC)]
            # dynamics integration (forward Euler)
            g.append(X[:, k] - _symbolic_step(prm, x_prev, f, p_c[k]))
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            # friction cone: fx − μ fz ≤ 0 and −fx − μ fz ≤ 0
            for fx, fz in f:
                g.append(ca.vertcat(fx - prm.mu * fz, -fx - prm.mu * fz))
                lbg += [-ca.inf, -ca.inf]
                ubg += [0.0, 0.0]
            e = X[:, k] - x_des[:, k]
            J = J + ca.sum1(ca.DM(q[k]) * e * e) + self.weights.force * ca.sumsqr(F[:, k])
            x_prev = X[:, k]
        for k, j, h in plan.kin:  # kinematic box
            base = 4 * j + 2 * h
            g.append(ca.vertcat(X[0, k - 1] - feet[base], X[1, k - 1] - feet[base + 1]))
            lbg += [prm.kin_x_lo, prm.kin_z_lo]
            ubg += [prm.kin_x_hi, prm.kin_z_hi]
        n_cut, b_cut = prm.reach_cuts()
        for k, j, h in plan.kin if len(b_cut) else ():  # the leg's reach (optional)
            base = 4 * j + 2 * h
            for (nx, nz), b in zip(n_cut, b_cut):
                g.append(nx * (X[0, k - 1] - feet[base]) + nz * (X[1, k - 1] - feet[base + 1]))
                lbg.append(-ca.inf)
                ubg.append(float(b))
        w = ca.vertcat(ca.vec(X), ca.vec(F))
        nlp = {"x": w, "f": J, "g": ca.vertcat(*g), "p": P}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": tol, "ipopt.max_iter": max_iter}
        self._solvers[gait] = ca.nlpsol(f"to_{gait.name.lower()}", "ipopt", nlp, opts)
        # variable bounds: pitch limit on X; force bound and contact (c = 0 → f = 0) on F
        lbx_X = np.tile([-np.inf, -np.inf, -prm.pitch_max, -np.inf, -np.inf, -np.inf], (N, 1))
        ubx_X = -lbx_X
        c = seq.contact.astype(float)  # (N, 4)
        fz_ub = prm.f_max * c
        fx_ub = prm.mu * prm.f_max * c
        ubx_F = np.stack([fx_ub, fz_ub], axis=2).reshape(N, 2 * NC)
        lbx_F = np.stack([-fx_ub, 0 * fz_ub], axis=2).reshape(N, 2 * NC)
        self._bounds[gait] = (np.concatenate([lbx_X.ravel(), lbx_F.ravel()]),
                              np.concatenate([ubx_X.ravel(), ubx_F.ravel()]),
                              np.array(lbg), np.array(ubg))

    def solve(self, problem: ToProblem) -> ToSolution:
        gait = Gait(problem.gait)
        lbx, ubx, lbg, ubg = self._bounds[gait]
        f0 = _initial_forces(PLANS[gait], self.params)
        w0 = np.concatenate([problem.x_des.ravel(), f0.reshape(N, 2 * NC).ravel()])
        # x_des.ravel() is row-major (N, 6) = column-major (6, N): matches vec(X)
        solver = self._solvers[gait]
        t0 = time.perf_counter()
        sol = solver(x0=w0, p=problem.params_vector(), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        t = time.perf_counter() - t0
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        forces = w[NX * N:].reshape(N, NC, 2) * PLANS[gait].seq.contact[:, :, None]
        X, cost = evaluate(problem, forces, self.params, self.weights)
        return ToSolution(bool(stats["success"]), forces, X, cost, t, int(stats["iter_count"]))


class SqpTO:
    """Fast TO: condensed QP (DAQP by default, or proxsuite), re-linearised (SQP).

    Variables u, per foot-knot with the foot on the ground (toe and heel of a
    flat line foot stand at the same height): [F_x, f_z,toe, f_z,heel], scaled
    by m g so they are O(1) (f = m g u). The foot's tangential force enters the
    dynamics only through F_x = f_x,toe + f_x,heel (both points have the same
    r_z, so the torque r_z f_x does not care how F_x is split), and the paper's
    per-point friction  |f_x,i| ≤ μ f_z,i  is feasible for some split iff
    |F_x| ≤ μ (f_z,toe + f_z,heel)  (take f_x,i = F_x f_z,i / Σ f_z).  This drops
    the exact null direction (moving f_x from heel to toe) that made the raw
    condensed Hessian singular but for Q_f; the split returned is the
    proportional one, which satisfies the per-point cone exactly.

    The states are the exact bilinear rollout X(u) (condensing). Iteration s
    linearises X(u) ≈ X(ū) + J (u − ū), J = ∂X/∂u (CasADi, exact), and solves

        min_u ‖X(ū) + J (u − ū) − X^des‖²_Q + ‖u‖²_R + λ ‖u − ū‖²

        H = 2 (Jᵀ Q J + R + λ I),  g = 2 (Jᵀ Q c − λ ū),  c = X(ū) − J ū − X^des

    (R = Q_f (m g)² on F_x and f_z; λ a Levenberg–Marquardt term, relative to
    the largest diagonal of Jᵀ Q J, that vanishes at a fixed point u = ū and
    keeps the Hessian's condition number ≲ 1/λ_rel; training.md: ~5e7 raw),
    subject to friction and force bounds (linear in u, exact), the kinematic
    box (p is affine in u, so its rows of J are exact) and the pitch limit
    (θ rows of J, linearised). The objective is divided by its largest
    diagonal (scaling). `qps` QPs are solved (default 3 = the first
    linearisation + 2 re-linearisations), and up to `extra_qps` more while the
    true rollout still breaks the pitch limit by more than 1e-4 rad; the
    returned forces are those of the last QP and X is their exact rollout.

    QP back end (`qp_solver`):

    * "daqp" (default): DAQP, a dual active-set solver (CasADi's `conic`
      plugin), exact to `primal_tol`, one dense problem per gait built once and
      evaluated through CasADi's buffer API. With `whiten` (default) the QP is
      posed in w = Lᵀ u (H = L Lᵀ, identity Hessian; the f_z bounds become
      rows, the F_x bounds, implied by friction and f_z ≤ f_max, are left
      out). From the third QP on, the previous QP's active set (DAQP's working
      set) is tried first: its KKT system is solved in numpy and accepted only
      if primal feasible with multipliers of the right sign, i.e. when it IS
      the optimum; else corrected up to `guess_iters` times, else DAQP solves
      it from scratch (`_active_set_solve`). A solution DAQP returns is
      checked primal feasible (a dual active-set method is primal feasible
      only at the optimum); not feasible = infeasible QP = failure.
    * "proxsuite": the earlier back end (proxsuite dense, warm-started),
      kept for comparison: `max_iter`, `max_iter_in`, `eps_abs`, `eps_first`.

    `cost_rtol` (default 5e-3, the 0.5 % the bench asks of the cost; None: exactly
    `qps` QPs, the earlier rule):
    after the `qps` QPs, more (up to `max_qps` in all) while the true rollout
    cost of successive iterates still changes by more than cost_rtol
    (relative), or the pitch limit is broken. A QP with the pitch rows that
    turns out infeasible is, once, replaced by one without them from the same
    point (the rows linearised far from the solution can be infeasible for a
    feasible problem); success needs the last QP to enforce every row.
    `last_guessed` (diagnostic): QPs of the last solve that the active-set
    guess solved.
    """

    def __init__(self, params: SrbdParams | None = None, weights: CostWeights | None = None,
                 qps: int = 3, max_iter: int = 100, lm: float = 0.0, eps_abs: float = 1e-9,
                 whiten: bool = True, max_iter_in: int = 100, extra_qps: int = 2,
                 eps_first: float = 1e-9, qp_solver: str = "daqp", primal_tol: float = 1e-9,
                 cost_rtol: float | None = 5e-3, max_qps: int = 6, guess_iters: int = 3):
        if qps < 2:
            raise ValueError("one linearised QP is a trap (training.md): qps must be >= 2")
        self.params = params or training_srbd()
        self.weights = weights or CostWeights()
        self.qps = qps
        self.max_iter = max_iter
        self.max_iter_in = max_iter_in
        self.extra_qps = extra_qps
        self.eps_first = eps_first
        self.lm = lm
        self.eps_abs = eps_abs
        self.whiten = whiten
        if qp_solver not in ("daqp", "proxsuite"):
            raise ValueError(f"qp_solver must be 'daqp' or 'proxsuite', not {qp_solver!r}")
        self.qp_solver = qp_solver
        self.primal_tol = primal_tol
        self.cost_rtol = cost_rtol
        self.max_qps = max_qps
        self.last_guessed = 0
        self.guess_iters = guess_iters
        self.f_scale = self.params.mass * GRAVITY
        if self.params.reach_radius > 0.0 and qp_solver != "daqp":
            raise ValueError(f"SqpTO: the reach (reach_radius {self.params.reach_radius}) has rows on the "
                             "'daqp' back end only; use qp_solver='daqp' or reach_radius=0")
        self._g = {}
        for g in Gait:
            self._build(g)

    def _build(self, gait: Gait) -> None:
        prm, plan = self.params, PLANS[gait]
        seq = plan.seq
        # foot-knots on the ground: (k, j, [points])
        groups = []
        for k in range(N):
            for j in range(2):
                pts = [i for i in range(NC) if POINT_FOOT[i] == j and seq.contact[k, i]]
                if pts:
                    groups.append((k, j, pts))
        n_u = sum(1 + len(p) for _, _, p in groups)
        x0 = ca.SX.sym("x0", NX)
        u = ca.SX.sym("u", n_u)
        feet = ca.SX.sym("feet", 8)
        p_c = _symbolic_contact_points(prm, seq, feet)
        fs = self.f_scale
        col = 0
        fx_col, fz_col = [], []  # per group: column of F_x; per point: column of f_z
        by_knot = {k: [] for k in range(N)}
        for k, j, pts in groups:
            fx_col.append(col)
            cols = list(range(col + 1, col + 1 + len(pts)))
            fz_col.append(cols)
            by_knot[k].append((j, pts, col, cols))
            col += 1 + len(pts)
        xs = []
        x = x0
        for k in range(N):
            f = [(0, 0)] * NC
            for j, pts, cx, cz in by_knot[k]:
                # F_x applied at the first point: same r_z for every point of the foot
                f[pts[0]] = (fs * u[cx], fs * u[cz[0]])
                for i, c in zip(pts[1:], cz[1:]):
                    f[i] = (0, fs * u[c])
            x = _symbolic_step(prm, x, f, p_c[k])
            xs.append(x)
        Xs = ca.vertcat(*xs)  # (6N,) x_1..x_N stacked
        fun = ca.Function(f"lin_{gait.name.lower()}", [x0, u, feet],
                          [Xs, ca.densify(ca.jacobian(Xs, u))])
        sim = ca.Function(f"sim_{gait.name.lower()}", [x0, u, feet], [Xs])
        # evaluate both through CasADi's buffer API into preallocated numpy arrays
        # (a DM → numpy conversion of the 72 × n_u Jacobian costs ~10× the evaluation)
        io = dict(x0=np.zeros(NX), u=np.zeros(n_u), feet=np.zeros(8), X=np.zeros(NX * N),
                  JT=np.zeros((n_u, NX * N)), Xsim=np.zeros(NX * N))
        lin_buf, lin_eval = fun.buffer()
        sim_buf, sim_eval = sim.buffer()
        for b in (lin_buf, sim_buf):
            b.set_arg(0, memoryview(io["x0"]))
            b.set_arg(1, memoryview(io["u"]))
            b.set_arg(2, memoryview(io["feet"]))
        lin_buf.set_res(0, memoryview(io["X"]))
        lin_buf.set_res(1, memoryview(io["JT"]))  # column-major (6N × n_u) = row-major Jᵀ
        sim_buf.set_res(0, memoryview(io["Xsim"]))
        io.update(lin_buf=lin_buf, lin_eval=lin_eval, sim_buf=sim_buf, sim_eval=sim_eval)
        # constant parts of the QP
        q = self.weights.q_diag().ravel()
        r_diag = np.full(n_u, 2.0 * self.weights.force * fs ** 2)
        for c in fx_col:  # F_x split evenly over two points: f_x,i² sum = F_x² / 2
            n_p = len(groups[fx_col.index(c)][2])
            r_diag[c] /= n_p
        fmax = prm.f_max / fs
        n_g = len(groups)
        fr = np.zeros((2 * n_g, n_u))  # F_x − μ Σf_z ∈ [−2μ Σfmax, 0] ; F_x + μ Σf_z ∈ [0, 2μ Σfmax]
        fr_l = np.zeros(2 * n_g)
        fr_u = np.zeros(2 * n_g)
        l_box = np.zeros(n_u)
        u_box = np.zeros(n_u)
        for a, (cx, cz) in enumerate(zip(fx_col, fz_col)):
            zmax = fmax * len(cz)
            fr[2 * a, cx] = 1.0
            fr[2 * a, cz] = -prm.mu
            fr[2 * a + 1, cx] = 1.0
            fr[2 * a + 1, cz] = prm.mu
            fr_l[2 * a], fr_u[2 * a] = -2 * prm.mu * zmax, 0.0
            fr_l[2 * a + 1], fr_u[2 * a + 1] = 0.0, 2 * prm.mu * zmax
            l_box[cx], u_box[cx] = -prm.mu * zmax, prm.mu * zmax
            l_box[cz], u_box[cz] = 0.0, fmax
        kin_rows_x = np.array([NX * (k - 1) + 0 for k, _, _ in plan.kin])
        kin_rows_z = kin_rows_x + 1
        pitch_rows = np.array([NX * k + 2 for k in range(N)])
        n_in = 2 * n_g + 2 * len(plan.kin) + N
        qp = (proxqp.dense.QP(n_u, 0, n_in + n_u, False) if self.whiten
              else proxqp.dense.QP(n_u, 0, n_in, True))
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.eps_primal_inf = 1e-9
        qp.settings.eps_dual_inf = 1e-9
        qp.settings.max_iter = self.max_iter
        qp.settings.max_iter_in = self.max_iter_in
        qp.settings.verbose = False
        qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        n_fr = len(fr)
        state_rows = np.concatenate([kin_rows_x, kin_rows_z, pitch_rows])
        n_kin = len(plan.kin)
        state_lo = np.concatenate([np.full(n_kin, prm.kin_x_lo), np.full(n_kin, prm.kin_z_lo),
                                   np.full(N, -prm.pitch_max)])
        state_hi = np.concatenate([np.full(n_kin, prm.kin_x_hi), np.full(n_kin, prm.kin_z_hi),
                                   np.full(N, prm.pitch_max)])
        state_lo_first, state_hi_first = state_lo.copy(), state_hi.copy()
        state_lo_first[2 * n_kin:], state_hi_first[2 * n_kin:] = -1e3, 1e3
        lo_all = np.concatenate([fr_l, np.zeros(len(state_rows)), l_box])
        hi_all = np.concatenate([fr_u, np.zeros(len(state_rows)), u_box])
        kin_k = plan.kin[:, 0]
        pairs = [(a, b) for a in range(len(kin_k)) for b in range(a + 1, len(kin_k))
                 if kin_k[a] == kin_k[b]]
        kin_pairs = (np.array([a for a, _ in pairs], dtype=int), np.array([b for _, b in pairs], dtype=int))
        # the leg's reach (optional): m cuts per box row, n·(p_k − a) ≤ b, as rows of X (ST: 6N × n_cut)
        cut_dirs, cut_bounds = prm.reach_cuts()
        m_cut = len(cut_bounds)
        cut_kin = np.repeat(np.arange(n_kin), m_cut)
        cut_n = np.tile(cut_dirs, (n_kin, 1))
        cut_ST = np.zeros((NX * N, n_kin * m_cut))
        for r, (a, (nx, nz)) in enumerate(zip(cut_kin, cut_n)):
            k = int(plan.kin[a, 0])
            cut_ST[NX * (k - 1), r], cut_ST[NX * (k - 1) + 1, r] = nx, nz
        extra = dict(kin_first=np.flatnonzero(kin_k == 1), kin_pairs=kin_pairs,
                     n_cut=n_kin * m_cut, cut_kin=cut_kin, cut_n=cut_n, cut_ST=cut_ST,
                     cut_b=np.tile(cut_bounds, n_kin), cut_dirs=cut_dirs, cut_bounds=cut_bounds,
                     n_fr=n_fr, state_rows=state_rows, state_lo=state_lo, state_hi=state_hi,
                     state_lo_first=state_lo_first, state_hi_first=state_hi_first,
                     lo_all=lo_all, hi_all=hi_all, eye=np.eye(n_u),
                     C_all=np.zeros((n_fr + len(state_rows) + n_u, n_u)),
                     q2=self.weights.q_diag())
        u0 = np.zeros(n_u)
        for k in range(N):
            n_on = sum(len(cz) for _, _, _, cz in by_knot[k])
            for _, _, _, cz in by_knot[k]:
                u0[cz] = 1.0 / n_on
        self._g[gait] = dict(fun=fun, sim=sim, io=io, q=q, r_diag=r_diag, fr=fr, fr_l=fr_l, fr_u=fr_u,
                             l_box=l_box, u_box=u_box, kin_rows_x=kin_rows_x,
                             kin_rows_z=kin_rows_z, pitch_rows=pitch_rows, qp=qp,
                             initialised=False, u0=u0, n_u=n_u, plan=plan, groups=groups,
                             fx_col=fx_col, fz_col=fz_col,
                             fz_all=np.array([c for cz in fz_col for c in cz]),
                             pt_group=np.array([a for a, (_, _, pts) in enumerate(groups) for _ in pts]),
                             pt_knot=np.array([k for k, _, pts in groups for _ in pts]),
                             pt_index=np.array([i for _, _, pts in groups for i in pts]),
                             pt_count=np.array([len(pts) for _, _, pts in groups]), **extra)
        if self.qp_solver == "daqp":
            self._build_daqp(gait)

    def _build_daqp(self, gait: Gait) -> None:
        """The dense QP on DAQP (dual active set, CasADi's `conic` plugin), built once
        per gait and evaluated through CasADi's buffer API on preallocated arrays.

        Rows: foot friction (constant) and the state rows of the kinematic box and
        the pitch limit (their rows of J); the force bounds are DAQP's simple bounds.
        DAQP factorises H itself (it works in the whitened variables internally),
        so no Cholesky / triangular inverse is done here.
        """
        d = self._g[gait]
        n_u, n_fr, n_s = d["n_u"], d["n_fr"], len(d["state_rows"]) + d["n_cut"]
        n_in = n_fr + n_s
        fz_all = d["fz_all"]
        # whitened: the f_z bounds become rows (the F_x bounds are implied by friction
        # and f_z ≤ f_max: left out, they only add degenerate active rows)
        n_rows = n_in + len(fz_all) if self.whiten else n_in
        conic = ca.conic(f"qp_{gait.name.lower()}", "daqp",
                         {"h": ca.Sparsity.dense(n_u, n_u), "a": ca.Sparsity.dense(n_rows, n_u)},
                         {"error_on_fail": False, "print_time": False,
                          "daqp": {"primal_tol": self.primal_tol, "iter_limit": 1000}})
        dq = dict(h=np.zeros((n_u, n_u)), g=np.zeros(n_u),
                  a=np.zeros((n_u, n_rows)),  # row-major (n_u × n_rows) = column-major A (n_rows × n_u)
                  lba=np.zeros(n_rows), uba=np.zeros(n_rows),
                  lbx=np.full(n_u, -np.inf), ubx=np.full(n_u, np.inf),
                  x=np.zeros(n_u), cost=np.zeros(1), lam_a=np.zeros(n_rows), lam_x=np.zeros(n_u))
        dq["lba"][:n_fr], dq["uba"][:n_fr] = d["fr_l"], d["fr_u"]
        # the QP's rows in u, transposed: [friction | state rows (set per QP) | (I if whitened)]
        CT = np.zeros((n_u, n_rows))
        CT[:, :n_fr] = d["fr"].T
        if self.whiten:
            CT[fz_all, n_in + np.arange(len(fz_all))] = 1.0
            dq["lba"][n_in:], dq["uba"][n_in:] = d["l_box"][fz_all], d["u_box"][fz_all]
            dq["h"][:] = np.eye(n_u)
        else:
            dq["a"][:] = CT
            dq["lbx"][:], dq["ubx"][:] = d["l_box"], d["u_box"]
        dq["CT"] = CT
        buf, ev = conic.buffer()
        for i, nm in enumerate(conic.name_in()):
            if nm in dq:
                buf.set_arg(i, memoryview(dq[nm]))
        for i, nm in enumerate(conic.name_out()):
            if nm in dq:
                buf.set_res(i, memoryview(dq[nm]))
        d["daqp"] = dict(conic=conic, buf=buf, ev=ev, io=dq, n_in=n_in)

    def _presolve(self, problem: ToProblem, fk: np.ndarray) -> bool:
        """Cheap necessary conditions of the kinematic box (exact implications of
        the constraints, so they never reject a feasible problem):

        * x_1's position does not depend on the forces (p_1 = p_0 + dt v_0):
          it must lie in the box of every foot it is bound to;
        * a state bound to two feet needs their boxes to intersect:
          max_j(a_j + lo) ≤ min_j(a_j + hi) in x and in z.
        """
        prm, d = self.params, self._g[Gait(problem.gait)]
        tol = 1e-9
        x0 = problem.x0
        # x_1 in the box (and the reach) of every foot bound to it
        rel = x0[0:2] + DT * x0[3:5] - fk[d["kin_first"]]  # (n_first, 2) CoM − foot
        if rel.size and (rel[:, 0].min() < prm.kin_x_lo - tol or rel[:, 0].max() > prm.kin_x_hi + tol
                         or rel[:, 1].min() < prm.kin_z_lo - tol or rel[:, 1].max() > prm.kin_z_hi + tol):
            return False
        if rel.size and d["n_cut"] and (rel @ d["cut_dirs"].T - d["cut_bounds"]).max() > tol:
            return False
        # two boxes on the same state intersect iff their feet are within the box's width
        pa, pb = d["kin_pairs"]
        if len(pa):
            sep = np.abs(fk[pa] - fk[pb])
            if sep[:, 0].max() > prm.kin_x_hi - prm.kin_x_lo + tol \
                    or sep[:, 1].max() > prm.kin_z_hi - prm.kin_z_lo + tol:
                return False
        return True

    def forces_of(self, gait: Gait, u: np.ndarray) -> np.ndarray:
        """(N, 4, 2) per-point forces, N, from the scaled foot variables u.

        F_x is split over the foot's points in proportion to their f_z (the
        split that satisfies every point's friction cone when the foot's does).
        """
        d = self._g[Gait(gait)]
        fz = np.maximum(u[d["fz_all"]], 0.0) * self.f_scale       # per point in contact
        tot = np.bincount(d["pt_group"], fz, minlength=len(d["fx_col"]))  # Σ f_z per foot-knot
        fx_g = u[d["fx_col"]] * self.f_scale
        share = np.where(tot[d["pt_group"]] > 1e-12, fz / np.maximum(tot[d["pt_group"]], 1e-300),
                         1.0 / d["pt_count"][d["pt_group"]])
        f = np.zeros((N, NC, 2))
        f[d["pt_knot"], d["pt_index"], 1] = fz
        f[d["pt_knot"], d["pt_index"], 0] = fx_g[d["pt_group"]] * share
        return f

    def solve(self, problem: ToProblem) -> ToSolution:
        if self.qp_solver == "daqp":
            return self._solve_daqp(problem)
        return self._solve_proxsuite(problem)

    def _solve_daqp(self, problem: ToProblem) -> ToSolution:
        """The SQP with its QPs on DAQP (see `_build_daqp`); same iterations as
        `_solve_proxsuite` (`qps` QPs, + up to `extra_qps` while the true rollout
        breaks the pitch limit, the first QP without the pitch rows), + the
        `cost_rtol` rule (class docstring)."""
        gait = Gait(problem.gait)
        d = self._g[gait]
        prm, plan = self.params, d["plan"]
        t0 = time.perf_counter()
        x0 = problem.x0
        io = d["io"]
        io["x0"][:] = x0
        io["feet"][:] = problem.feet_W.ravel()
        fk = problem.feet_W[plan.kin[:, 1], plan.kin[:, 2]]  # (n_kin, 2) foot of each box row
        if not self._presolve(problem, fk):
            t = time.perf_counter() - t0
            forces = np.zeros((N, NC, 2))
            X, cost = evaluate(problem, forces, prm, self.weights)
            return ToSolution(False, forces, X, cost, t, 0)
        fk_flat = np.concatenate([fk[:, 0], fk[:, 1], np.zeros(N)])
        x_des = problem.x_des.ravel()
        dq = d["daqp"]
        qio, ev = dq["io"], dq["ev"]
        A, lba, uba, Hq, gq, xq = qio["a"], qio["lba"], qio["uba"], qio["h"], qio["g"], qio["x"]
        n_fr, rows, pitch_rows = d["n_fr"], d["state_rows"], d["pitch_rows"]
        q, r_half = d["q"], 0.5 * d["r_diag"]
        lbx, ubx, CT = qio["lbx"], qio["ubx"], qio["CT"]
        whiten, n_in = self.whiten, dq["n_in"]
        rtol = self.cost_rtol
        j_prev = np.inf
        lba_s, uba_s = lba[n_fr:n_in], uba[n_fr:n_in]  # views: the state rows' bounds
        s_lo, s_hi = d["state_lo"] + fk_flat, d["state_hi"] + fk_flat
        s_lo_first, s_hi_first = d["state_lo_first"] + fk_flat, d["state_hi_first"] + fk_flat
        n_cut, cut_ST = d["n_cut"], d["cut_ST"]
        if n_cut:   # the reach's cuts after the state rows: n·p ≤ b + n·a (no lower bound)
            c_lo = np.full(n_cut, -1e3)
            c_hi = d["cut_b"] + np.einsum("ij,ij->i", d["cut_n"], fk[d["cut_kin"]])
            s_lo, s_hi = np.concatenate([s_lo, c_lo]), np.concatenate([s_hi, c_hi])
            s_lo_first, s_hi_first = np.concatenate([s_lo_first, c_lo]), np.concatenate([s_hi_first, c_hi])
        guess = None
        n_guess = 0
        diag = np.diag_indices(d["n_u"])
        tol = 1e-6  # feasibility of a returned QP solution (scaled units: 1e-6 m g ≈ 2e-4 N)
        u_bar = d["u0"]
        ok = True
        n_qp = 0
        n_loop = (max(self.qps, self.max_qps) if rtol is not None else self.qps) + self.extra_qps
        relax = True  # the first QP leaves the pitch rows out
        relaxed_last = False
        retried = False
        for it in range(n_loop):
            io["u"][:] = u_bar
            if it >= 1 and (rtol is not None or it >= self.qps):
                # the true rollout of the last QP's forces (no Jacobian needed)
                io["sim_eval"]()
                Xs = io["Xsim"]
                pitch_ok = np.max(np.abs(Xs[pitch_rows])) <= prm.pitch_max + 1e-4
                if rtol is None:
                    if pitch_ok and not relaxed_last:
                        break  # the linearised pitch limit holds in the true rollout: done
                else:
                    e = Xs - x_des
                    j_cur = float(e @ (q * e) + u_bar @ (r_half * u_bar))
                    if it >= self.qps and pitch_ok and not relaxed_last and (
                            abs(j_cur - j_prev) <= rtol * j_cur or it >= self.max_qps):
                        break  # the rollout cost stopped changing (or the cap)
                    j_prev = j_cur
            io["lin_eval"]()
            Xb, JT = io["X"], io["JT"]  # X(ū) (6N,), Jᵀ = (∂X/∂u)ᵀ (n_u × 6N)
            JQ = JT * q
            H = JQ @ JT.T
            # X(u) ≈ c + J u, c = X(ū) − J ū:  Jᵀ Q (c − X^des) = Jᵀ Q (X(ū) − X^des) − JᵀQJ ū
            g = JQ @ (Xb - x_des) - H @ u_bar
            if self.lm:
                lam = self.lm * np.max(H[diag])
                H[diag] += lam
                g -= lam * u_bar
            H[diag] += r_half
            Jr = JT[:, rows]  # (n_u × n_s): the state rows' Jacobian, transposed
            Xr = Xb[rows]
            if n_cut:
                Jr = np.concatenate([Jr, JT @ cut_ST], axis=1)
                Xr = np.concatenate([Xr, Xb @ cut_ST])
            if whiten:
                # u = L⁻ᵀ w, H = L Lᵀ: the QP in w has the identity Hessian, its rows
                # (force bounds included) are C L⁻ᵀ, stored transposed: L⁻¹ Cᵀ
                L, info = dpotrf(H, lower=1, clean=1)
                if info == 0:
                    Linv, info = dtrtri(L, lower=1)
                if info != 0:
                    ok = False
                    break
                CT[:, n_fr:n_in] = Jr
                np.matmul(Linv, CT, out=A)
                np.matmul(Linv, g, out=gq)
            else:
                s = 1.0 / np.max(H[diag])
                np.multiply(H, s, out=Hq)
                np.multiply(g, s, out=gq)
                A[:, n_fr:n_in] = Jr
            cr = Xr - u_bar @ Jr
            np.subtract(s_lo_first if relax else s_lo, cr, out=lba_s)
            np.subtract(s_hi_first if relax else s_hi, cr, out=uba_s)
            w = None
            guessed = False
            if whiten and guess is not None:
                # the previous QP's active set, corrected a few times, often is this
                # QP's: solve its KKT system and accept it only if it is the optimum
                w, guess = _active_set_solve(A, gq, lba, uba, guess, self.guess_iters)
                guessed = w is not None
                n_guess += guessed
            if w is None:
                ev()
                w = xq
                if whiten and self.guess_iters and n_qp >= 1:
                    # (not from the first QP: it leaves the pitch rows out, and its
                    # active set rarely is the second's; measured)
                    # DAQP's working set at the optimum (rows with a multiplier):
                    # linearly independent, unlike every row that merely touches its bound
                    act = np.flatnonzero(qio["lam_a"])
                    guess = (act, qio["lam_a"][act] > 0)
            n_qp += 1
            u_new = Linv.T @ w if whiten else xq.copy()
            # DAQP ends primal feasible at the optimum, or reports infeasibility
            # (not visible through the buffer API): check the returned point
            # (a guessed solution was checked in _active_set_solve, to 1e-9)
            if not guessed:
                Cu = w @ A if whiten else u_new @ A  # (whitened: Aᵀw = C u)
                viol = max((lba - Cu).max(), (Cu - uba).max())
                if not whiten:
                    viol = max(viol, (lbx - u_new).max(), (u_new - ubx).max())
                if not viol <= tol:  # (False for NaN too)
                    if not relax and not retried and it + 2 < n_loop:
                        # the pitch rows, linearised at a point far from the solution,
                        # can be infeasible for a feasible problem: once, take one
                        # more QP without them from here, then enforce them again
                        retried = relax = True
                        guess = None
                        continue
                    ok = False
                    break
            relaxed_last, relax = relax, False
            u_bar = u_new
        ok = ok and not relaxed_last  # the last QP solved enforced every constraint
        self.last_guessed = n_guess
        return self._finish(problem, d, u_bar, ok, n_qp, t0)

    def _finish(self, problem: ToProblem, d: dict, u_bar: np.ndarray, ok: bool, n_qp: int,
                t0: float) -> ToSolution:
        """Forces of u_bar, their exact rollout and cost."""
        io = d["io"]
        u_bar = u_bar.copy()
        u_bar[d["fz_all"]] = np.maximum(u_bar[d["fz_all"]], 0.0)  # QP tolerance: f_z ≥ 0 exactly
        forces = self.forces_of(problem.gait, u_bar)
        X = np.empty((N + 1, NX))
        X[0] = problem.x0
        io["u"][:] = u_bar
        io["sim_eval"]()
        X[1:] = io["Xsim"].reshape(N, NX)
        e = X[1:] - problem.x_des
        cost = float(np.sum(d["q2"] * e * e) + self.weights.force * np.sum(forces * forces))
        t = time.perf_counter() - t0
        return ToSolution(ok, forces, X, cost, t, n_qp)

    def _solve_proxsuite(self, problem: ToProblem) -> ToSolution:
        gait = Gait(problem.gait)
        d = self._g[gait]
        prm, plan = self.params, d["plan"]
        t0 = time.perf_counter()
        x0 = problem.x0
        feet = problem.feet_W.ravel()
        x_des = problem.x_des.ravel()
        io = d["io"]
        io["x0"][:] = x0
        io["feet"][:] = feet
        fk = problem.feet_W[plan.kin[:, 1], plan.kin[:, 2]]  # (n_kin, 2) foot of each box row
        fk_flat = np.concatenate([fk[:, 0], fk[:, 1], np.zeros(N)])
        if not self._presolve(problem, fk):
            # a necessary condition of the kinematic box fails: the TO is infeasible
            t = time.perf_counter() - t0
            forces = np.zeros((N, NC, 2))
            X, cost = evaluate(problem, forces, prm, self.weights)
            return ToSolution(False, forces, X, cost, t, 0)
        u_bar = d["u0"]
        q = d["q"]
        ok = True
        n_qp = 0
        for it in range(self.qps + self.extra_qps):
            io["u"][:] = u_bar
            io["lin_eval"]()
            Xb, Jb = io["X"], io["JT"].T  # X(ū) (6N,), J = ∂X/∂u (6N × n_u) (a view)
            if it >= self.qps and np.max(np.abs(Xb[d["pitch_rows"]])) <= prm.pitch_max + 1e-4:
                break  # the linearised pitch limit holds in the true rollout: done
            c = Xb - Jb @ u_bar  # X(u) ≈ c + J u  (affine model at ū)
            JQ = Jb.T * q
            H = JQ @ Jb
            lam = self.lm * np.max(np.diag(H))
            H[np.diag_indices_from(H)] += 0.5 * d["r_diag"] + lam
            H *= 2.0
            g = 2.0 * (JQ @ (c - x_des) - lam * u_bar)
            s = 1.0 / np.max(np.diag(H))
            H *= s
            g *= s
            # state rows of the kinematic box and the pitch limit: [x rows; z rows; θ rows]
            Jr = Jb[d["state_rows"]]
            cr = c[d["state_rows"]]
            # the pitch rows linearised at the initial guess can be infeasible for a
            # feasible problem: the first QP leaves them out (wide bounds), the later
            # ones, linearised near the solution, enforce them
            lo_s, hi_s = d["state_lo_first" if n_qp == 0 else "state_lo"], \
                d["state_hi_first" if n_qp == 0 else "state_hi"]
            n_fr, n_s = d["n_fr"], len(cr)
            lo_all, hi_all = d["lo_all"], d["hi_all"]
            lo_all[n_fr:n_fr + n_s] = lo_s + fk_flat - cr
            hi_all[n_fr:n_fr + n_s] = hi_s + fk_flat - cr
            qp = d["qp"]
            if self.whiten:
                # u = L⁻ᵀ w with H = L Lᵀ: the QP in w has the identity Hessian;
                # the (now dense) box rows join the general constraints.
                L = np.linalg.cholesky(H)
                Linv, info = dtrtri(L, lower=1)  # triangular inverse (LAPACK)
                if info != 0:
                    ok = False
                    break
                Linv_T = Linv.T
                gw = Linv_T.T @ g
                Cw = d["C_all"]
                Cw[:n_fr] = d["fr"] @ Linv_T
                Cw[n_fr:n_fr + n_s] = Jr @ Linv_T
                Cw[n_fr + n_s:] = Linv_T
                if not d["initialised"]:
                    qp.init(d["eye"], gw, None, None, Cw, lo_all, hi_all)
                    d["initialised"] = True
                else:
                    # the equilibration follows C's scale, which the whitening changes
                    # every iteration: recompute it (keeping it stale fails some problems)
                    qp.update(H=d["eye"], g=gw, C=Cw, l=lo_all, u=hi_all,
                              update_preconditioner=True)
            else:
                n_in = n_fr + n_s
                C = np.vstack([d["fr"], Jr])
                if not d["initialised"]:
                    qp.init(H, g, None, None, C, lo_all[:n_in], hi_all[:n_in], d["l_box"],
                            d["u_box"])
                    d["initialised"] = True
                else:
                    qp.update(H=H, g=g, C=C, l=lo_all[:n_in], u=hi_all[:n_in],
                              l_box=d["l_box"], u_box=d["u_box"], update_preconditioner=True)
            # the first QP only supplies the next linearisation point: it may use a
            # looser tolerance (eps_first; measured: no gain, so default = eps_abs)
            qp.settings.eps_abs = self.eps_first if n_qp == 0 else self.eps_abs
            if n_qp and self.whiten:
                # warm start from the previous iterate: same rows, same bounds,
                # so its multipliers carry over; x in the new whitened variables
                qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
                qp.solve(L.T @ u_bar, None, z_prev)
            else:
                qp.settings.initial_guess = \
                    proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
                qp.solve()
            z_prev = qp.results.z.copy()
            n_qp += 1
            if qp.results.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
                ok = False
                break
            u_bar = qp.results.x.copy() if not self.whiten else Linv_T @ qp.results.x
        u_bar = u_bar.copy()
        u_bar[d["fz_all"]] = np.maximum(u_bar[d["fz_all"]], 0.0)  # QP tolerance: f_z ≥ 0 exactly
        forces = self.forces_of(gait, u_bar)
        # exact bilinear rollout of the returned forces (the F_x split does not
        # change the dynamics, so the condensed X(u) is that rollout)
        X = np.empty((N + 1, NX))
        X[0] = x0
        io["u"][:] = u_bar
        io["sim_eval"]()
        X[1:] = io["Xsim"].reshape(N, NX)
        e = X[1:] - problem.x_des
        cost = float(np.sum(d["q2"] * e * e)
                     + self.weights.force * np.sum(forces * forces))
        t = time.perf_counter() - t0
        return ToSolution(ok, forces, X, cost, t, n_qp)


def _active_set_solve(A: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      guess: tuple[np.ndarray, np.ndarray], iters: int):
    """Solve  min ½‖w‖² + gᵀw  s.t.  lo ≤ Aᵀw ≤ hi  from a guessed active set.

    A: (n, m) constraint rows as columns. guess: (rows, at_upper). Each try solves
    the KKT system of the guessed rows as equalities (w = A_S ν − g,
    A_Sᵀ A_S ν = b_S + A_Sᵀ g) and accepts w only if it is primal feasible and
    every multiplier has the sign of its bound (ν ≥ 0 on a lower, ≤ 0 on an upper
    bound): then w is THE optimum (the objective is strictly convex). Otherwise
    the wrong-signed rows leave, the violated rows join, and it tries again, at
    most `iters` times. Returns (w, final guess) or (None, None): the caller then
    solves the QP from scratch.
    """
    act, up = guess
    for _ in range(iters):
        if act.size > A.shape[0]:
            return None, None
        if act.size == 0:
            nu = np.zeros(0)
            w = -g
        else:
            M = A[:, act]
            b = np.where(up, hi[act], lo[act])
            c, info = dpotrf(M.T @ M, lower=0, clean=0)
            if info != 0:
                return None, None
            nu, info = dpotrs(c, b + g @ M, lower=0)
            if info != 0:
                return None, None
            w = M @ nu - g
        r = w @ A
        v_lo = lo - r > 1e-9
        v_hi = r - hi > 1e-9
        wrong = np.where(up, nu > 1e-10, nu < -1e-10)
        if not (v_lo.any() or v_hi.any() or wrong.any()):
            return w, (act, up)
        keep = ~wrong
        new_lo, new_hi = np.flatnonzero(v_lo), np.flatnonzero(v_hi)
        act = np.concatenate([act[keep], new_lo, new_hi])
        up = np.concatenate([up[keep], np.zeros(len(new_lo), bool), np.ones(len(new_hi), bool)])
    return None, None


# --------------------------------------------------------------------------- benchmark


def sample_problem(rng: np.random.Generator, gait: Gait,
                   params: SrbdParams | None = None) -> ToProblem:
    """A TO problem drawn like the 2D world's: right foot in stance at the
    origin, the CoM near it moving forward (a state a previous step ends in),
    v_des within the action range, and footholds where a stepping policy puts
    them: near where the CoM will be when the foot lands (x0 + v0 t_land plus
    a spread), on flat ground, platforms or stairs (0 or ±0.05..0.15 m).
    About half of these are feasible: the rest test failure detection."""
    prm = params or training_srbd()
    gait = Gait(gait)

    def height():
        return 0.0 if rng.random() < 0.5 else float(rng.choice([-1, 1]) * rng.uniform(0.05, 0.15))

    x0 = np.array([rng.uniform(-0.05, 0.1), prm.com_height + rng.uniform(-0.03, 0.03),
                   rng.uniform(-0.1, 0.1), rng.uniform(0.2, 1.2), rng.uniform(-0.2, 0.2),
                   rng.uniform(-0.3, 0.3)])
    v0 = x0[3]
    v_des = rng.uniform(0.2, 1.5)
    x_l_old = rng.uniform(-0.3, 0.05)
    if gait == Gait.WALK:
        x_l = x0[0] + 0.3 * v0 + rng.uniform(-0.05, 0.2)
        x_r = x_l + 0.3 * v_des + rng.uniform(-0.05, 0.2)
    elif gait == Gait.LEAP:
        x_l = x0[0] + 0.4 * v0 + rng.uniform(0.0, 0.3)
        x_r = x_l + 0.2 * v_des + rng.uniform(-0.05, 0.15)
    else:
        x_l = x0[0] + 0.4 * v0 + rng.uniform(-0.1, 0.2)
        x_r = x_l + rng.uniform(-0.03, 0.03)
    z_l = height()
    z_r_new = z_l if gait == Gait.JUMP else (z_l if rng.random() < 0.5 else height())
    feet = np.array([[[x_l_old, 0.0], [x_l, z_l]], [[0.0, 0.0], [x_r, z_r_new]]])
    x_des = reference(x0, v_des, 0.0, 0.5 * (z_l + z_r_new), prm)
    return ToProblem(gait, x0, x_des, feet)


def bench_to(n_problems: int = 1000, seed: int = 0, json_out: str | None = None,
             qps: int = 3) -> dict:
    """Fast (SQP on DAQP) vs reference (Ipopt) on the same sampled problems.

    Per gait: median solve time of each over all problems and over those both
    solve, the time ratio (Ipopt / fast), the rollout-cost ratio (fast rollout
    cost / Ipopt rollout cost: median, mean, 99th percentile, worst, share
    within 0.5 %) over problems both solve, and failure counts. Times are wall
    (perf_counter around the solve call) and this thread's CPU time
    (thread_time, less sensitive to other load on a shared machine).
    """
    params, weights = training_srbd(), CostWeights()
    ipopt, fast = IpoptTO(params, weights), SqpTO(params, weights, qps=qps)
    rng = np.random.default_rng(seed)
    out = {"n_problems": n_problems, "seed": seed, "qps": qps, "gaits": {}}
    for gait in Gait:
        t_f, t_i, ratio, both, cpu_i, cpu_f = [], [], [], [], [], []
        fail_f = fail_i = 0
        for _ in range(n_problems):
            prob = sample_problem(rng, gait, params)
            c0 = time.thread_time()
            si = ipopt.solve(prob)
            c1 = time.thread_time()
            sf = fast.solve(prob)
            c2 = time.thread_time()
            cpu_i.append(c1 - c0)
            cpu_f.append(c2 - c1)
            t_i.append(si.solve_time)
            t_f.append(sf.solve_time)
            fail_i += not si.success
            fail_f += not sf.success
            both.append(si.success and sf.success)
            if si.success and sf.success:
                ratio.append(sf.cost / si.cost)
        ratio = np.array(ratio)
        t_i, t_f = np.array(t_i), np.array(t_f)
        med_i, med_f = float(np.median(t_i)), float(np.median(t_f))
        both = np.array(both)
        out_solved = {
            "ipopt_median_ms_solved": 1e3 * float(np.median(t_i[both])) if both.any() else None,
            "fast_median_ms_solved": 1e3 * float(np.median(t_f[both])) if both.any() else None,
        }
        cpu_i, cpu_f = np.array(cpu_i), np.array(cpu_f)
        out_solved["ipopt_median_cpu_ms"] = 1e3 * float(np.median(cpu_i))
        out_solved["fast_median_cpu_ms"] = 1e3 * float(np.median(cpu_f))
        out_solved["speedup_cpu"] = float(np.median(cpu_i) / np.median(cpu_f))
        if both.any():
            out_solved["speedup_solved"] = float(np.median(t_i[both]) / np.median(t_f[both]))
            out_solved["speedup_cpu_solved"] = float(np.median(cpu_i[both]) / np.median(cpu_f[both]))
        out["gaits"][gait.name.lower()] = {
            "ipopt_median_ms": 1e3 * med_i,
            "fast_median_ms": 1e3 * med_f,
            "speedup": med_i / med_f,
            "cost_ratio_median": float(np.median(ratio)) if ratio.size else None,
            "cost_ratio_p99": float(np.percentile(ratio, 99)) if ratio.size else None,
            "cost_ratio_max": float(np.max(ratio)) if ratio.size else None,
            "cost_ratio_mean": float(np.mean(ratio)) if ratio.size else None,
            "n_both_solved": int(ratio.size),
            "ipopt_failures": int(fail_i),
            "fast_failures": int(fail_f),
            "cost_ratio_within_0p5pct": float(np.mean(ratio <= 1.005)) if ratio.size else None,
            **out_solved,
        }
    if json_out:
        with open(json_out, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="Benchmark fast TO (SQP/proxsuite) vs Ipopt")
    ap.add_argument("--n-problems", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--qps", type=int, default=3)
    ap.add_argument("--json-out", default=None)
    a = ap.parse_args(argv)
    print(json.dumps(bench_to(a.n_problems, a.seed, a.json_out, a.qps), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
