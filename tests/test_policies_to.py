"""The 2D trajectory optimisation: dynamics, constraints, fast (SQP) vs reference (Ipopt)."""

from __future__ import annotations

import numpy as np
import pytest

from bgloco.daemon.gait import GAITS, NUM_KNOTS, Gait
from bgloco.policies import to2d
from bgloco.policies.srbd import GRAVITY, Contacts, rollout, step, training_srbd


@pytest.fixture(scope="module")
def params():
    return training_srbd()


@pytest.fixture(scope="module")
def solvers(params):
    return to2d.IpoptTO(params), to2d.SqpTO(params)


def _feasible_problems(ipopt, gait, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        p = to2d.sample_problem(rng, gait, ipopt.params)
        s = ipopt.solve(p)
        if s.success:
            out.append((p, s))
    return out


def test_step_is_the_papers_euler_step(params):
    x = np.array([0.1, 0.6, 0.05, 0.8, -0.1, 0.3])
    p_c = np.array([[0.2, 0.0], [0.05, 0.0], [-0.1, 0.02], [-0.25, 0.02]])
    f = np.array([[5.0, 40.0], [-3.0, 30.0], [2.0, 60.0], [0.0, 20.0]])
    nxt = step(params, x, f, p_c)
    dt = 0.05
    r = p_c - x[:2]
    tau = sum(r[i, 1] * f[i, 0] - r[i, 0] * f[i, 1] for i in range(4))  # (r × f)_y
    np.testing.assert_allclose(nxt[:3], x[:3] + dt * x[[3, 4, 5]])
    np.testing.assert_allclose(nxt[3:5], x[3:5] + dt * (f.sum(0) / params.mass - [0, GRAVITY]))
    np.testing.assert_allclose(nxt[5], x[5] + dt * tau / params.inertia)


def test_torque_sign_pitch_about_plus_y(params):
    """An upward force ahead of the CoM pitches the nose up: ω about +y decreases."""
    x = np.array([0.0, 0.6, 0.0, 0.0, 0.0, 0.0])
    f = np.zeros((4, 2))
    f[0, 1] = 100.0
    p_c = np.array([[0.1, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    assert step(params, x, f, p_c)[5] < 0.0


def test_rollout_zeroes_forces_out_of_contact(params):
    n = NUM_KNOTS
    flags = np.zeros((n, 4), dtype=bool)
    forces = np.full((n, 4, 2), 50.0)
    X = rollout(np.array([0, 0.6, 0, 1.0, 0, 0]), forces, Contacts(flags, np.zeros((n, 4, 2))), params)
    t = 0.05 * np.arange(n + 1)
    np.testing.assert_allclose(X[:, 0], t * 1.0)  # ballistic
    np.testing.assert_allclose(X[:, 4], -GRAVITY * t)


def test_one_linearised_qp_is_refused(params):
    with pytest.raises(ValueError):
        to2d.SqpTO(params, qps=1)


@pytest.mark.parametrize("gait", list(Gait))
def test_solutions_satisfy_the_constraints(solvers, params, gait):
    ipopt, fast = solvers
    for p, si in _feasible_problems(ipopt, gait, 3, seed=10 + int(gait)):
        sf = fast.solve(p)
        assert sf.success
        for sol, name in ((si, "ipopt"), (sf, "fast")):
            v = to2d.constraint_violation(p, sol.forces, sol.X, params)
            assert v["contact"] == 0.0, name
            assert v["friction"] < 1e-5 and v["force"] < 1e-4, (name, v)
            assert v["kinematic"] < 1e-5, (name, v)
            assert v["pitch"] < 1e-3, (name, v)
            # forces only where the gait has contact; X is the true rollout of the forces
            assert np.all(sol.forces[~GAITS[gait].contact] == 0.0)
            X, cost = to2d.evaluate(p, sol.forces, params, fast.weights)
            np.testing.assert_allclose(sol.X, X, atol=1e-6)
            assert sol.cost == pytest.approx(cost, rel=1e-9)


@pytest.mark.parametrize("gait", list(Gait))
def test_fast_agrees_with_ipopt(solvers, gait):
    ipopt, fast = solvers
    for p, si in _feasible_problems(ipopt, gait, 4, seed=20 + int(gait)):
        sf = fast.solve(p)
        assert sf.success
        assert sf.cost <= si.cost * 1.005 + 1e-9, (sf.cost, si.cost)
        assert sf.cost >= si.cost * 0.99  # not better than the reference beyond tolerance


def test_infeasible_problem_fails_in_both(solvers, params):
    """Right foot 1.5 m ahead of the CoM's reach: no solution; both solvers say so."""
    ipopt, fast = solvers
    x0 = np.array([0.0, params.com_height, 0, 0.5, 0, 0])
    feet = np.array([[[0.0, 0.0], [1.2, 0.0]], [[0.0, 0.0], [1.5, 0.0]]])
    p = to2d.ToProblem(Gait.WALK, x0, to2d.reference(x0, 1.0, 0, 0, params), feet)
    assert not ipopt.solve(p).success
    assert not fast.solve(p).success


def test_bench_to_reports_every_gait(tmp_path):
    out = to2d.bench_to(n_problems=3, seed=1, json_out=str(tmp_path / "b.json"))
    assert set(out["gaits"]) == {"walk", "leap", "jump"}
    for g in out["gaits"].values():
        assert g["speedup"] > 0 and g["fast_median_ms"] > 0
    assert (tmp_path / "b.json").exists()


# ----------------------------------------------------------------- the fast solver's QP back ends


def test_one_qp_is_refused_in_every_form(params):
    with pytest.raises(ValueError):
        to2d.SqpTO(params, qps=1, cost_rtol=1e-4, max_qps=6)
    with pytest.raises(ValueError):
        to2d.SqpTO(params, qp_solver="osqp")


def _reference_qp(A, g, lo, hi):
    """min ½‖w‖² + gᵀw s.t. lo ≤ Aᵀw ≤ hi on CasADi's qpOASES (an independent solver)."""
    import casadi as ca

    n, m = A.shape
    s = ca.conic("ref", "qpoases", {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)},
                 {"printLevel": "none", "print_time": False})
    out = s(h=np.eye(n), g=g, a=A.T, lba=lo, uba=hi)
    assert s.stats()["success"]
    return np.asarray(out["x"]).ravel()


def test_active_set_solve_is_exact_or_declines():
    """The guessed-active-set solve returns the QP's optimum or nothing, never a wrong point."""
    rng = np.random.default_rng(0)
    hits = 0
    for trial in range(40):
        n, m = 8, 14
        A = rng.normal(size=(n, m))
        g = rng.normal(size=n) * 3
        lo = -rng.random(m)
        hi = rng.random(m)
        w_ref = _reference_qp(A, g, lo, hi)
        r = w_ref @ A
        act = np.flatnonzero((r <= lo + 1e-7) | (r >= hi - 1e-7))
        up = r[act] >= hi[act] - 1e-7
        # the true active set: found in one try
        w, _ = to2d._active_set_solve(A, g, lo, hi, (act, up), 1)
        assert w is not None
        np.testing.assert_allclose(w, w_ref, atol=1e-6)
        # a corrupted guess: either the optimum or None
        bad = (rng.permutation(m)[:3], rng.random(3) < 0.5)
        w, _ = to2d._active_set_solve(A, g, lo, hi, bad, 3)
        if w is not None:
            hits += 1
            np.testing.assert_allclose(w, w_ref, atol=1e-6)
    assert hits < 40  # the corrupted guesses do get declined sometimes


@pytest.mark.parametrize("gait", list(Gait))
def test_backends_and_guess_agree(solvers, params, gait):
    """DAQP (default, with and without the active-set guess) and proxsuite: same solution."""
    ipopt, fast = solvers
    no_guess = to2d.SqpTO(params, guess_iters=0)
    prox = to2d.SqpTO(params, qp_solver="proxsuite")
    raw = to2d.SqpTO(params, whiten=False)
    for p, si in _feasible_problems(ipopt, gait, 3, seed=30 + int(gait)):
        sf = fast.solve(p)
        assert sf.success and sf.iterations >= 2
        for other in (no_guess, raw):
            so = other.solve(p)
            assert so.success
            assert so.cost == pytest.approx(sf.cost, rel=1e-6)
        sp = prox.solve(p)  # the earlier back end: iterative, to its own tolerance
        assert sp.success
        assert sp.cost == pytest.approx(sf.cost, rel=5e-3)
        assert max(sp.cost, sf.cost) <= si.cost * 1.005 + 1e-9


@pytest.mark.parametrize("gait", list(Gait))
def test_cost_stopping_rule(solvers, params, gait):
    """The true-rollout-cost rule: at least `qps` QPs, at most the cap, Ipopt's cost."""
    ipopt, fast = solvers
    fixed = to2d.SqpTO(params, cost_rtol=None)
    for p, si in _feasible_problems(ipopt, gait, 3, seed=40 + int(gait)):
        sf = fast.solve(p)
        assert sf.success and 3 <= sf.iterations <= fast.max_qps + fast.extra_qps
        assert sf.cost <= si.cost * 1.005 + 1e-9
        assert fixed.solve(p).iterations >= 3


def test_cost_rule_fixes_slow_sqp_convergence(solvers, params):
    """A walk problem (bench seed 0, #416) where 3 QPs end 2.2 % above Ipopt: the
    cost rule goes on and reaches Ipopt's cost."""
    ipopt, fast = solvers
    rng = np.random.default_rng(0)
    for _ in range(417):
        p = to2d.sample_problem(rng, Gait.WALK, params)
    si = ipopt.solve(p)
    assert si.success
    s3 = to2d.SqpTO(params, cost_rtol=None).solve(p)
    sf = fast.solve(p)
    assert sf.success and sf.iterations > 3
    assert sf.cost <= si.cost * 1.005
    assert sf.cost < s3.cost


def test_the_legs_reach_cuts_the_box_in_both_solvers(params):
    """SrbdParams.reach_radius: the hip within r of the ankle, as linear cuts. Both solvers keep
    it, agree on which problems it makes infeasible and on the cost (0.5 %); problems whose
    unconstrained solutions break it (by up to 5 cm here) still have solutions within it."""
    import dataclasses

    reach = dataclasses.replace(params, reach_radius=0.46)
    n_cut, b_cut = reach.reach_cuts()
    # the cuts are tangents of the circle about reach_centre (points on it meet one with equality)
    a = np.radians(np.asarray(reach.reach_angles_deg))
    on = np.stack([np.sin(a), np.cos(a)], 1) * 0.46 + [reach.reach_cx, reach.reach_cz]
    np.testing.assert_allclose(np.einsum("ij,ij->i", n_cut, on), b_cut, atol=1e-12)
    assert params.reach_cuts()[1].size == 0                       # off by default
    ipopt, fast, plain = to2d.IpoptTO(reach), to2d.SqpTO(reach), to2d.SqpTO(params)
    rng = np.random.default_rng(7)
    broke = solved = 0
    for gait in Gait:
        n = 0
        while n < 8:
            p = to2d.sample_problem(rng, gait, params)
            s0 = plain.solve(p)
            if not s0.success:
                continue
            n += 1
            broke += to2d.constraint_violation(p, s0.forces, s0.X, reach)["reach"] > 1e-3
            si, sf = ipopt.solve(p), fast.solve(p)
            assert si.success == sf.success, (gait, si.success, sf.success)
            if not sf.success:
                continue
            solved += 1
            for sol in (si, sf):
                v = to2d.constraint_violation(p, sol.forces, sol.X, reach)
                assert v["reach"] < 1e-6 and v["kinematic"] < 1e-5, v
            assert sf.cost <= si.cost * 1.005 + 1e-9 and sf.cost >= si.cost * 0.99
            assert sf.cost >= s0.cost * (1 - 1e-3)                   # a constraint more costs
    assert broke >= 3 and solved >= 15, (broke, solved)
    with pytest.raises(ValueError, match="daqp"):
        to2d.SqpTO(reach, qp_solver="proxsuite")


def test_a_step_out_of_the_legs_reach_is_infeasible(params):
    """A walk from the CoM 0.2 m ahead of the standing (right) foot at standing height: inside the
    box (+-0.219 m), beyond the reach (|hip - ankle| 0.4625 m > 0.46 m). The box alone allows it;
    with the reach both solvers call it infeasible."""
    import dataclasses

    reach = dataclasses.replace(params, reach_radius=0.46)
    h = params.com_height
    x0 = np.array([0.2, h, 0.0, 0.0, 0.0, 0.0])
    feet = np.array([[[-0.05, 0.0], [0.3, 0.0]], [[0.0, 0.0], [0.5, 0.0]]])
    p = to2d.ToProblem(Gait.WALK, x0, to2d.reference(x0, 0.0, 0, 0, params), feet)
    assert np.hypot(0.2 - reach.reach_cx, h - reach.reach_cz) > 0.46
    assert to2d.SqpTO(params).solve(p).success
    assert not to2d.SqpTO(reach).solve(p).success
    assert not to2d.IpoptTO(reach).solve(p).success
