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
