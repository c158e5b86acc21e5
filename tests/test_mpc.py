"""Convex SRB MPC (daemon/mpc.py): model, convexification, constraints, plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bgloco.daemon import mpc as M
from bgloco.daemon.gait import BgAction, Gait
from bgloco.daemon.schedule import ContactSchedule, FootGeometry, Foothold

MASS = 18.0
INERTIA = np.diag([0.6, 0.55, 0.15])
MU = 0.6
F_MIN, F_MAX = 2.0, 400.0
H_COM = 0.6


def rot(axis, angle):
    return M.so3_exp(np.asarray(axis, float) / np.linalg.norm(axis) * angle)


# ----- an independent integrator of the true continuous SRB (not the MPC's code) -----
def srb_rhs(p, R, v, w, f_W, p_W):
    """m a = sum f - m g ; I dw + w x I w = R^T sum (p_i - p) x f_i ; dR = R [w]."""
    a = f_W.sum(0) / MASS - np.array([0.0, 0.0, 9.81])
    tau_W = sum(np.cross(p_W[i] - p, f_W[i]) for i in range(4))
    wdot = np.linalg.solve(INERTIA, R.T @ tau_W - np.cross(w, INERTIA @ w))
    skew = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return v, R @ skew, a, wdot


def integrate(p, R, v, w, f_W, p_W, duration, h=2.5e-4):
    """RK4 with constant forces over `duration`; R projected back onto SO(3) each step."""
    steps = max(1, int(round(duration / h)))
    h = duration / steps
    for _ in range(steps):
        k1 = srb_rhs(p, R, v, w, f_W, p_W)
        k2 = srb_rhs(p + h / 2 * k1[0], R + h / 2 * k1[1], v + h / 2 * k1[2], w + h / 2 * k1[3], f_W, p_W)
        k3 = srb_rhs(p + h / 2 * k2[0], R + h / 2 * k2[1], v + h / 2 * k2[2], w + h / 2 * k2[3], f_W, p_W)
        k4 = srb_rhs(p + h * k3[0], R + h * k3[1], v + h * k3[2], w + h * k3[3], f_W, p_W)
        p, R, v, w = (x + h / 6 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip((p, R, v, w), k1, k2, k3, k4))
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
    return p, R, v, w


# ----- fixtures -----
def make_mpc(**settings):
    return M.ConvexMpc(MASS, INERTIA, MU, F_MIN, F_MAX, M.MpcSettings(**settings))


def walking_schedule(gait=Gait.WALK, v=0.5, t_start=0.0, yaw=0.0, n=2):
    c, s = math.cos(yaw), math.sin(yaw)
    left = Foothold([-0.1 * s, 0.1 * c, 0.0], yaw)
    right = Foothold([0.1 * s, -0.1 * c, 0.0], yaw)
    sch = ContactSchedule(left, right, t_start, FootGeometry(0.08, 0.04))
    for _ in range(n):
        r = sch.last_footholds()[1]
        a = BgAction(v, 0.3 * v + 0.05, 0.6 * v + 0.05, gait)
        d = np.array([c, s, 0.0])
        lat = np.array([-s, c, 0.0])
        sch.append(a, Foothold(r.p_W + a.step_x_left * d + 0.2 * lat, yaw), Foothold(r.p_W + a.step_x_right * d, yaw))
    return sch


def solve(mpc, sch, t0, state, v_des=None, yaw_rate=0.0):
    tk = mpc.knot_times(t0)
    w = sch.window(tk)
    ref = M.make_reference(tk, state, w.v_des if v_des is None else v_des, yaw_rate, H_COM, w.support_z)
    return mpc.solve(t0, state, w, ref)


def perturbed_state(v=(0.4, 0.05, 0.0)):
    R = rot([1.0, 0.5, 0.2], 0.05)
    return M.SrbState([0.02, 0.0, H_COM], R, v, [0.1, -0.15, 0.05])


# ----- tests -----
def test_knot_times_on_gait_grid_and_constant_horizon():
    mpc = make_mpc()
    for t0 in (0.0, 0.003, 0.0125, 0.025, 0.049, 1.2345):
        tk = mpc.knot_times(t0)
        dt = np.diff(tk)
        assert tk[0] == t0 and tk[-1] == pytest.approx(t0 + 0.5, abs=1e-12)
        assert 10 <= len(dt) <= mpc.n_max == 11
        inner = tk[1:-1] / 0.05
        assert np.allclose(inner, np.round(inner), atol=1e-9)       # contact switches on boundaries
        assert dt.min() >= 0.2 * 0.05 - 1e-12 and dt.max() <= 1.2 * 0.05 + 1e-12


def test_orientation_error_is_papers_small_angle_form():
    R_des = rot([0, 0, 1], 0.3)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for theta in (1e-3, 0.1, 0.5):
        R = R_des @ rot(axis, theta)
        e = M.orientation_error(R_des, R)
        R_err = R_des.T @ R
        S = 0.5 * (R_err - R_err.T)
        assert np.allclose(e, [S[2, 1], S[0, 2], S[1, 0]])
        assert np.allclose(e, math.sin(theta) * axis, atol=1e-12)     # = theta axis for small theta


def test_reference_follows_speed_heading_yaw_rate_and_height():
    mpc = make_mpc()
    yaw0 = 0.4
    state = M.SrbState([1.0, 2.0, 0.55], rot([0, 0, 1], yaw0), [0, 0, 0], [0, 0, 0])
    tk = mpc.knot_times(0.0)
    ground = np.full(len(tk), 0.1)
    ref = M.make_reference(tk, state, 0.8, 0.5, H_COM, ground)
    yaw_end = M.yaw_of(ref.R_WB[-1])
    assert yaw_end == pytest.approx(yaw0 + 0.5 * 0.5, abs=1e-6)      # third-order exp, per knot
    # position: integral of v along the turning heading
    s = np.linspace(0, 0.5, 2001)
    ex = np.trapezoid(0.8 * np.cos(yaw0 + 0.5 * s), s)
    ey = np.trapezoid(0.8 * np.sin(yaw0 + 0.5 * s), s)
    assert ref.p_WC[-1, 0] - 1.0 == pytest.approx(ex, abs=2e-4)
    assert ref.p_WC[-1, 1] - 2.0 == pytest.approx(ey, abs=2e-4)
    assert np.allclose(ref.p_WC[:, 2], 0.1 + H_COM)
    assert np.allclose(ref.w_B[:, 2], 0.5)
    for R in ref.R_WB:
        assert abs(R[2, 2] - 1.0) < 1e-9                             # zero roll and pitch


def test_jacobians_match_finite_differences_on_the_manifold():
    mpc = make_mpc()
    rng = np.random.default_rng(3)
    state = perturbed_state()
    dt = np.array([0.05, 0.03])
    p_W = np.tile(np.array([[0.08, 0.1, 0.0], [-0.04, 0.1, 0.0], [0.08, -0.1, 0.0], [-0.04, -0.1, 0.0]]), (2, 1, 1))
    f = np.abs(rng.normal(40.0, 10.0, (2, 4, 3))) * np.array([0.2, 0.2, 1.0])
    P, Rs, V, W, (A, B) = mpc._rollout(state, f, p_W, dt, jacobians=True)
    # the same Jacobians from the nominal states themselves (the cold start's path), and the
    # rollout is the float model knot by knot
    (Ph, Rh, Vh, Wh), (A2, B2) = mpc.linearize(P[:-1], Rs[:-1], V[:-1], W[:-1], f, p_W, dt)
    assert np.abs(A2 - A).max() < 1e-12 and np.abs(B2 - B).max() < 1e-12
    for j in range(2):
        out = M.srb_step(P[j], Rs[j], V[j], W[j], f[j], p_W[j], dt[j], MASS, INERTIA, np.linalg.inv(INERTIA))
        assert np.abs(out[0] - P[j + 1]).max() < 1e-13 and np.abs(out[1] - Rs[j + 1]).max() < 1e-13
        assert np.abs(Ph[j] - out[0]).max() < 1e-13 and np.abs(Wh[j] - out[3]).max() < 1e-13
    k = 1

    def step(dx, df):
        p = P[k] + dx[0:3]
        R = Rs[k] @ M.so3_exp(dx[3:6])
        out = M.srb_step(p, R, V[k] + dx[6:9], W[k] + dx[9:12], f[k] + df.reshape(4, 3), p_W[k], dt[k],
                         MASS, INERTIA, np.linalg.inv(INERTIA))
        return np.concatenate([out[0] - P[k + 1], M.so3_log(Rs[k + 1].T @ out[1]), out[2] - V[k + 1],
                               out[3] - W[k + 1]])

    eps = 1e-6
    A_fd = np.column_stack([(step(eps * e, np.zeros(12)) - step(-eps * e, np.zeros(12))) / (2 * eps)
                            for e in np.eye(12)])
    B_fd = np.column_stack([(step(np.zeros(12), eps * e) - step(np.zeros(12), -eps * e)) / (2 * eps)
                            for e in np.eye(12)])
    assert np.abs(A[k] - A_fd).max() < 1e-6
    assert np.abs(B[k] - B_fd).max() < 1e-8


def test_compiled_model_refuses_an_input_of_the_wrong_size():
    """The compiled model takes raw pointers: a wrong-sized input is an error, not a read past it."""
    ev = M._Evaluator(M._horizon_function("roll", 2))
    good = [np.zeros(18), np.zeros((2, 12)), np.zeros((2, 12)), np.full(2, 0.05), np.ones(M.N_PAR)]
    (X,) = ev(*good)
    assert X.shape == (3, 18)
    with pytest.raises(ValueError, match="input 1 has 12 values, expected 24"):
        ev(good[0], np.zeros(12), *good[2:])


def test_prediction_matches_true_rigid_body_dynamics():
    """The plan's states = the true nonlinear SRB integrated with the plan's own forces.

    Tolerance over the 0.5 s horizon, from a 0.05 rad attitude deviation at walking speed
    (0.4 m/s, single support then the left foot lands): CoM position and velocity 1e-9
    (exact), attitude 4 mrad, angular velocity 0.01 rad/s (measured 2.0e-3, 4.9e-3: the
    0.05 s knots' discretisation of the rotation).
    """
    mpc = make_mpc()
    sch = walking_schedule()
    state = perturbed_state()
    t0 = 0.013
    plan = solve(mpc, sch, t0, state)
    assert plan.status == "solved"
    p, R, v, w = state.p_WC, state.R_WB, state.v_WC, state.w_B
    worst = np.zeros(4)
    for k in range(len(plan.dt)):
        p, R, v, w = integrate(p, R, v, w, plan.f_W[k], plan.p_W_contacts[k], plan.dt[k])
        worst = np.maximum(worst, [np.abs(p - plan.p_WC[k + 1]).max(), np.abs(v - plan.v_WC[k + 1]).max(),
                                   np.abs(M.so3_log(plan.R_WB[k + 1].T @ R)).max(),
                                   np.abs(w - plan.w_B[k + 1]).max()])
    # translation is exact for zero-order-hold forces; rotation to the knots' second order
    assert worst[0] < 1e-9 and worst[1] < 1e-9 and worst[2] < 4e-3 and worst[3] < 1e-2, worst
    # the plan moves: a comparison against a standing still body would not pass trivially
    assert np.abs(plan.p_WC[-1] - state.p_WC).max() > 0.1


def test_linear_prediction_matches_rollout_after_warm_start():
    """Convexification: the QP's linear model predicts the nonlinear model with its forces."""
    mpc = make_mpc()
    sch = walking_schedule()
    state = perturbed_state()
    first = solve(mpc, sch, 0.0, state)
    plan = solve(mpc, sch, 0.0, state)   # warm: linearised about the first solution
    assert first.status == plan.status == "solved"
    assert plan.linearization_error < 2e-3


def test_standing_plan_supports_weight_and_holds_pose():
    mpc = make_mpc()
    sch = ContactSchedule(Foothold([0.0, 0.1, 0.0], 0.0), Foothold([0.0, -0.1, 0.0], 0.0), 10.0)
    state = M.SrbState([0.0, 0.0, H_COM], np.eye(3), [0, 0, 0], [0, 0, 0])
    plan = solve(mpc, sch, 0.0, state, v_des=0.0)
    assert plan.status == "solved"
    fz = plan.f_W[:, :, 2].sum(axis=1)
    assert np.allclose(fz[:-1], MASS * 9.81, rtol=0.01)              # every knot but the last
    assert np.abs(plan.p_WC - state.p_WC).max() < 2e-3
    assert np.abs(plan.rpy).max() < 2e-3
    # toe and heel share the load so that there is no pitch moment: heel is nearer the CoM
    f = plan.f_W[0]
    assert f[1, 2] > f[0, 2] and f[1, 2] * 0.04 == pytest.approx(f[0, 2] * 0.08, rel=0.05)


def test_mass_properties_change_the_force_that_holds_the_body():
    """set_mass_properties (a carried box): the standing plan then holds the new weight, and
    the old one again after the box is put down; bad values are refused."""
    mpc = make_mpc()
    sch = ContactSchedule(Foothold([0.0, 0.1, 0.0], 0.0), Foothold([0.0, -0.1, 0.0], 0.0), 10.0)
    state = M.SrbState([0.0, 0.0, H_COM], np.eye(3), [0, 0, 0], [0, 0, 0])
    for mass in (MASS + 2.0, MASS):
        mpc.set_mass_properties(mass, INERTIA * mass / MASS)
        plan = solve(mpc, sch, 0.0, state, v_des=0.0)
        assert plan.status == "solved"
        np.testing.assert_allclose(plan.f_W[:-1, :, 2].sum(axis=1), mass * 9.81, rtol=0.01)
        assert np.abs(plan.p_WC - state.p_WC).max() < 2e-3
    for bad in ((0.0, INERTIA), (float("nan"), INERTIA), (MASS, -INERTIA)):
        with pytest.raises(ValueError, match="positive"):
            mpc.set_mass_properties(*bad)


@pytest.mark.parametrize("gait", [Gait.WALK, Gait.LEAP, Gait.JUMP])
def test_forces_satisfy_friction_bounds_and_schedule(gait):
    mpc = make_mpc()
    sch = walking_schedule(gait, v=0.8)
    state = perturbed_state(v=(0.8, 0.0, 0.0))
    for t0 in (0.0, 0.07, 0.16, 0.31):
        plan = solve(mpc, sch, t0, state)
        assert plan.status == "solved"
        f = plan.f_W
        c = plan.contact
        tol = 1e-9
        assert np.all(f[~c] == 0.0)                                   # no force without contact
        fz = f[..., 2][c]
        assert np.all(fz >= F_MIN - tol) and np.all(fz <= F_MAX + tol)
        assert np.all(np.abs(f[..., 0][c]) <= MU * fz + tol)
        assert np.all(np.abs(f[..., 1][c]) <= MU * fz + tol)


def test_flight_is_ballistic_with_zero_force():
    mpc = make_mpc()
    sch = walking_schedule(Gait.LEAP, v=1.0)
    state = M.SrbState([0.0, 0.0, H_COM], np.eye(3), [1.0, 0.0, 0.3], [0, 0, 0])
    plan = solve(mpc, sch, 0.0, state)
    flight = ~plan.contact.any(axis=1)
    assert flight.sum() == 4                                          # leap: 0.2-0.4 s
    for k in np.flatnonzero(flight):
        assert np.all(plan.f_W[k] == 0.0)
        dt = plan.dt[k]
        assert np.allclose(plan.v_WC[k + 1], plan.v_WC[k] + np.array([0, 0, -9.81]) * dt, atol=1e-12)
        assert np.allclose(plan.p_WC[k + 1], plan.p_WC[k] + plan.v_WC[k] * dt - [0, 0, 0.5 * 9.81 * dt * dt],
                           atol=1e-12)
        Iw = INERTIA @ plan.w_B[k]      # torque-free: angular momentum conserved in world
        Iw1 = INERTIA @ plan.w_B[k + 1]
        assert np.allclose(plan.R_WB[k] @ Iw, plan.R_WB[k + 1] @ Iw1, atol=1e-3)


def test_plan_sample_zero_order_hold_and_interpolation():
    mpc = make_mpc()
    sch = walking_schedule()
    plan = solve(mpc, sch, 0.02, perturbed_state())
    k = 3
    t_a, t_b = plan.t_knots[k], plan.t_knots[k + 1]
    for t in (t_a, 0.5 * (t_a + t_b), t_b - 1e-9):
        smp = plan.sample(t)
        assert np.array_equal(smp.f_W, plan.f_W[k]) and np.array_equal(smp.contact, plan.contact[k])
    mid = plan.sample(0.5 * (t_a + t_b))
    assert np.allclose(mid.p_WC, 0.5 * (plan.p_WC[k] + plan.p_WC[k + 1]))
    assert np.allclose(mid.v_WC, 0.5 * (plan.v_WC[k] + plan.v_WC[k + 1]))
    half = M.so3_log(plan.R_WB[k].T @ mid.R_WB)
    full = M.so3_log(plan.R_WB[k].T @ plan.R_WB[k + 1])
    assert np.allclose(half, 0.5 * full, atol=1e-12)
    assert np.allclose(plan.sample(plan.t0).p_WC, plan.p_WC[0])
    assert np.allclose(plan.sample(plan.t0 + 0.5).p_WC, plan.p_WC[-1])


def test_warm_start_uses_previous_plan_and_reset_forgets_it():
    mpc = make_mpc()
    sch = walking_schedule()
    state = perturbed_state()
    cold = solve(mpc, sch, 0.0, state)
    warm = solve(mpc, sch, 0.0, state)
    assert np.abs(warm.f_W - cold.f_W).max() < 2.0                      # N: same problem, same answer
    assert warm.iterations <= cold.iterations + 2
    mpc.reset()
    again = solve(mpc, sch, 0.0, state)
    assert np.allclose(again.f_W, cold.f_W, atol=1e-9)


def test_constructor_rejects_bad_robot_numbers():
    with pytest.raises(ValueError):
        M.ConvexMpc(-1.0, INERTIA, MU, 0.0, 100.0)
    with pytest.raises(ValueError):
        M.ConvexMpc(MASS, -INERTIA, MU, 0.0, 100.0)
    with pytest.raises(ValueError):
        M.ConvexMpc(MASS, INERTIA, MU, 50.0, 10.0)


def test_closed_loop_walking_stays_upright_and_tracks_speed():
    from bgloco.tools.bench_mpc import WalkScenario, walk

    out = walk(MASS, INERTIA, WalkScenario(v_des=0.5, duration=2.0, yaw_rate=0.3))
    fin = out["final_state"]
    assert all(s == "solved" for s in out["statuses"])
    assert abs(fin.p_WC[2] - H_COM) < 0.03
    assert math.acos(min(1.0, fin.R_WB[2, 2])) < 0.05                  # tilt
    assert M.yaw_of(fin.R_WB) == pytest.approx(0.3 * 2.0, abs=0.1)    # the operator's yaw rate
    dist = np.linalg.norm(fin.p_WC[:2])
    assert dist == pytest.approx(0.5 * 1.8, abs=0.15)                 # 0.2 s standing first


def test_warm_start_from_a_pushed_state_keeps_the_linear_model_accurate():
    """Warm start linearises about the shifted previous plan; the measured state is off it
    (a small push: 3 mm, 0.01 rad, 0.05 m/s, 0.1 rad/s)."""
    mpc = make_mpc()
    sch = walking_schedule()
    first = solve(mpc, sch, 0.0, perturbed_state())
    pred = first.sample(0.03)
    pushed = M.SrbState(pred.p_WC + [0.0, 0.003, 0.0], pred.R_WB @ rot([1.0, 0.3, 0.0], 0.01),
                        pred.v_WC + [0.0, 0.05, 0.0], pred.w_B + [0.1, 0.0, 0.0])
    plan = solve(mpc, sch, 0.03, pushed)
    assert plan.status == "solved"
    assert np.allclose(plan.p_WC[0], pushed.p_WC) and np.allclose(plan.R_WB[0], pushed.R_WB)
    # measured 4.0e-3 (the bilinear lever-arm x force term); a wrong-signed initial
    # error in the free response gives 2.4e-2
    assert plan.linearization_error < 8e-3


def test_a_poor_warm_start_is_solved_again_from_cold():
    """A state far off the previous plan's prediction (an estimate's velocity jump: 0.5 m/s
    backwards, 0.3 m/s up, a spin) makes the warm start's nominal a poor linearisation: the QP's
    forces, rolled out, leave its linear prediction by decimetres and tip the body. With
    `warm_lin_err_max` the solve is redone from cold (the reference) and keeps that plan."""
    def jumped(mpc):
        sch = walking_schedule()
        pred = solve(mpc, sch, 0.0, perturbed_state()).sample(0.03)
        state = M.SrbState(pred.p_WC, pred.R_WB, pred.v_WC + [-0.5, 0.0, 0.3], pred.w_B + [0.4, -0.5, -0.2])
        plan = solve(mpc, sch, 0.03, state)
        mpc.reset()
        return plan, solve(mpc, sch, 0.03, state)

    off, cold = jumped(make_mpc())
    assert off.linearization_error > 0.3                      # measured 0.57 m
    assert cold.linearization_error < 0.03                    # 0.013
    assert np.abs(off.rpy[:, 1]).max() > 0.1                  # the warm plan pitches 0.17 rad
    on, cold_on = jumped(make_mpc(warm_lin_err_max=0.05))
    assert on.status == "solved"
    assert on.linearization_error == pytest.approx(cold.linearization_error, abs=1e-9)
    assert np.allclose(on.f_W, cold_on.f_W, atol=1e-6) and np.allclose(on.f_W, cold.f_W, atol=1e-6)
    assert np.abs(on.rpy[:, 1]).max() < 0.05                  # 0.023
    # a good warm start (a small push) is kept as it is: the same forces with the option on or off
    plans = []
    for lim in (0.0, 0.05):
        mpc = make_mpc(warm_lin_err_max=lim)
        sch = walking_schedule()
        pred = solve(mpc, sch, 0.0, perturbed_state()).sample(0.03)
        plans.append(solve(mpc, sch, 0.03, M.SrbState(pred.p_WC, pred.R_WB, pred.v_WC + [0.0, 0.05, 0.0], pred.w_B)))
    assert plans[0].linearization_error < 0.05
    assert np.array_equal(plans[0].f_W, plans[1].f_W)
    with pytest.raises(ValueError, match="warm_lin_err_max"):
        make_mpc(warm_lin_err_max=-0.1)


def test_a_fallen_state_is_refused_explicitly():
    mpc = make_mpc()
    sch = walking_schedule()
    with pytest.raises(ValueError, match="fallen"):
        solve(mpc, sch, 0.0, M.SrbState([0, 0, 0.3], rot([1, 0, 0], 2.0), [0, 0, 0], [0, 0, 0]))
    with pytest.raises(ValueError, match="fallen"):
        solve(mpc, sch, 0.0, M.SrbState([0, 0, 0.6], np.eye(3), [0, 0, 0], [40.0, 0, 0]))


def test_toe_share_keeps_the_centre_of_pressure_between_bounds():
    """MpcSettings.toe_share: where toe and heel of a foot are both down, the toe carries a share of
    the foot's normal load within the bounds (CoP within an ankle's reach); without the setting the
    same pitched state puts the load on one point."""
    sch = walking_schedule(Gait.WALK, v=0.8)
    state = M.SrbState([0.06, 0.0, H_COM], rot([0.0, 1.0, 0.0], -0.08), [0.8, 0.0, 0.0], [0.0, -0.5, 0.0])
    free = solve(make_mpc(), sch, 0.0, state)
    lo, hi = 0.3, 0.6
    plan = solve(make_mpc(toe_share=(lo, hi)), sch, 0.0, state)
    assert plan.status == "solved" and free.status == "solved"

    def shares(p):
        out = []
        for f in range(2):
            both = p.contact[:, 2 * f] & p.contact[:, 2 * f + 1]
            fz = p.f_W[both][:, 2 * f:2 * f + 2, 2]
            tot = fz.sum(axis=1)
            out.extend((fz[tot > 1.0, 0] / tot[tot > 1.0]).tolist())
        return np.array(out)

    s = shares(plan)
    assert s.size > 5
    assert np.all(s >= lo - 1e-4) and np.all(s <= hi + 1e-4), s
    assert np.any((shares(free) < lo - 0.05) | (shares(free) > hi + 0.05))   # the constraint binds
    with pytest.raises(ValueError):
        make_mpc(toe_share=(0.7, 0.6))


def _falling_onto_feet(v_WC):
    """An MPC, a double-support schedule (both feet at the origin's sides for 10 s), a level body at
    H_COM moving at v_WC, its knot times, contact window and knot count."""
    mpc = make_mpc()
    sch = ContactSchedule(Foothold([0.0, 0.1, 0.0], 0.0), Foothold([0.0, -0.1, 0.0], 0.0), 10.0)
    state = M.SrbState([0.0, 0.0, H_COM], np.eye(3), v_WC, [0, 0, 0])
    tk = mpc.knot_times(0.0)
    return mpc, state, tk, sch.window(tk), len(tk) - 1


def test_reference_lowers_force_bound_and_friction_per_knot():
    """MpcReference.f_max / .mu (a landing after a flight phase): on the marked knots each point's
    normal force stays under the lower bound and |fx|, |fy| <= mu fz with the lower mu; the other
    knots keep the MPC's own bounds. A body falling onto its feet asks for more than the bound."""
    mpc, state, tk, w, n = _falling_onto_feet([0.8, 0.0, -1.0])
    free = mpc.solve(0.0, state, w, M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z))
    assert free.f_W[0, :, 2].max() > 0.9 * MASS * 9.81                  # unbounded: a force spike
    f_max = np.full(n, np.inf)
    f_max[:4] = 0.6 * MASS * 9.81
    mu = np.full(n, np.inf)
    mu[:4] = 0.1
    mpc.reset()
    plan = mpc.solve(0.0, state, w, M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z, f_max, mu))
    assert plan.status == "solved"
    f = plan.f_W
    tol = 1e-6
    assert np.all(f[:4, :, 2] <= 0.6 * MASS * 9.81 + tol)
    assert np.all(np.abs(f[:4, :, :2]) <= 0.1 * f[:4, :, 2:3] + tol)
    assert np.all(f[4:, :, 2] <= F_MAX + tol) and np.all(np.abs(f[4:, :, :2]) <= MU * f[4:, :, 2:3] + tol)
    assert f[4:, :, 2].max() > 0.6 * MASS * 9.81 + 1.0                 # the later knots are not bounded
    assert np.abs(f[:4, :, 0]).max() > 0.05 * f[:4, :, 2].max()         # braking at the lower mu (binds)
    with pytest.raises(ValueError):
        M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z, np.zeros(n))
    with pytest.raises(ValueError):
        M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z, None, -np.ones(n))


def test_reference_force_weight_per_knot():
    """MpcReference.q_f: an array equal to MpcSettings.q_f gives the plan of None; a heavier weight
    on the first knots makes their forces smaller (a falling body: the later knots brake more)."""
    mpc, state, tk, w, n = _falling_onto_feet([0.3, 0.0, -0.6])
    base = mpc.solve(0.0, state, w, M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z))
    mpc.reset()
    same = mpc.solve(0.0, state, w, M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z,
                                                     q_f=np.full(n, mpc.settings.q_f)))
    np.testing.assert_allclose(same.f_W, base.f_W, atol=1e-9)
    heavy = np.full(n, mpc.settings.q_f)
    heavy[:3] *= 100.0
    mpc.reset()
    plan = mpc.solve(0.0, state, w, M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z, q_f=heavy))
    assert plan.status == "solved"
    early = lambda f: float(np.sum(f[:3] ** 2))
    assert early(plan.f_W) < 0.9 * early(base.f_W)
    assert plan.f_W[3:, :, 2].sum() > base.f_W[3:, :, 2].sum()
    for bad in (np.zeros(n), np.full(n, np.nan)):
        with pytest.raises(ValueError):
            M.make_reference(tk, state, 0.0, 0.0, H_COM, w.support_z, q_f=bad)


def test_proxsuite_iteration_caps_reach_the_solvers():
    """Every QP of the MPC pool (and the WBIC's) carries both iteration caps, so a solve is
    bounded (outer x inner iterations): with proxsuite's default inner cap (1 500 per outer
    iteration) a solve from a falling robot's state ran 300 000 iterations, 50 s."""
    from bgloco.daemon.mpc import ConvexMpc, MpcSettings
    s = MpcSettings()
    assert s.max_iter * s.max_iter_in <= 1000
    mpc = ConvexMpc(18.0, np.diag([0.5, 0.4, 0.2]), 0.6, 10.0, 500.0, s)
    for qp, *_ in mpc._pool.values():
        assert qp.settings.max_iter == s.max_iter and qp.settings.max_iter_in == s.max_iter_in
    from bgloco import robots
    from bgloco.daemon.stand import StandController
    from bgloco.daemon.controller import robot_facts_from_robot
    rob = robots.load("tello")
    w = StandController(robot_facts_from_robot(rob), rob).wbic
    assert w._qp.settings.max_iter == w.config.qp_max_iter and w._qp.settings.max_iter_in == w.config.qp_max_iter_in


def test_along_and_across_weights_act_in_the_heading_frame():
    """q_p / q_v with different x and y weights (Tello's: along the heading 300 / 100, across 50 / 20):
    the same walk turned by 90 deg about z gives the same forces turned by 90 deg (the weights act
    along and across the reference heading); applied in world axes instead they do not."""
    settings = dict(q_p=(300.0, 50.0, 300.0), q_v=(100.0, 20.0, 10.0))
    yaw = math.pi / 2
    Rz = rot([0, 0, 1], yaw)
    s0 = perturbed_state()
    s1 = M.SrbState(Rz @ s0.p_WC, Rz @ s0.R_WB, Rz @ s0.v_WC, s0.w_B)

    def forces(heading_frame=True):
        out = []
        for y, st in ((0.0, s0), (yaw, s1)):
            mpc = make_mpc(**settings)
            mpc._heading_frame = heading_frame
            out.append(solve(mpc, walking_schedule(yaw=y), 0.0, st).f_W)
        return out

    f0, f1 = forces()
    assert np.abs(f0).max() > 10.0
    np.testing.assert_allclose(f1, f0 @ Rz.T, atol=1e-3 * np.abs(f0).max())
    g0, g1 = forces(heading_frame=False)
    assert np.abs(g1 - g0 @ Rz.T).max() > 0.5         # world axes: a different plan when turned


def _box_offsets(plan):
    """CoM minus foot centre along x at the end of each knot, for every foot with a point in contact
    in that knot (the rows of MpcSettings.kin_x_half)."""
    out = []
    for k in range(len(plan.dt)):
        for f in range(2):
            if plan.contact[k, 2 * f:2 * f + 2].any():
                out.append(plan.p_WC[k + 1, 0] - plan.p_W_contacts[k, 2 * f:2 * f + 2, 0].mean())
    return np.array(out)


def test_kinematic_box_keeps_the_com_within_reach_of_the_stance_feet():
    """MpcSettings.kin_x_half: a fast reference over short steps runs the CoM far ahead of the feet;
    with the box the plan keeps it within the half-width of every foot in contact (the slack is
    not used while the box can be met), and a start already outside it still solves."""
    sch = walking_schedule(Gait.WALK, v=0.3)
    state = M.SrbState([0.05, 0.0, H_COM], np.eye(3), [0.7, 0.0, 0.0], [0.0, 0.0, 0.0])
    free = solve(make_mpc(), sch, 0.0, state, v_des=1.0)
    boxed = solve(make_mpc(kin_x_half=0.15), sch, 0.0, state, v_des=1.0)
    assert free.status == "solved" and boxed.status == "solved"
    assert np.abs(_box_offsets(free)).max() > 0.2              # it binds
    assert np.abs(_box_offsets(boxed)).max() <= 0.15 + 5e-3
    outside = M.SrbState([0.25, 0.0, H_COM], np.eye(3), [1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    plan = solve(make_mpc(kin_x_half=0.15), sch, 0.0, outside, v_des=1.0)
    assert plan.status in ("solved", "max_iter") and np.all(np.isfinite(plan.f_W))
    with pytest.raises(ValueError, match="kin_x_half"):
        make_mpc(kin_x_half=-0.1)
