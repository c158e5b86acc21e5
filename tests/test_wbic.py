"""WBIC math: dynamically consistent pseudo-inverse, task Jacobians, strict priority, the QP's
contact limits, and inverse dynamics against pinocchio's forward dynamics. On the shipped
robots (bgloco.robots), random states near the standing pose."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from bgloco import robots
from bgloco.daemon.tasks import LWA, update_kinematics, wbc_model_from_robot
from bgloco.daemon.wbic import (QP_STATUS_SOLVED, Wbic, WbicConfig, WbicTargets, dyn_pinv)

ROBOTS = robots.names()


def random_state(robot, rng, joint_spread=0.25, v_scale=0.5):
    """(q, v) pinocchio: nominal pose + noise, random base orientation (tilt <~ 0.3 rad)."""
    q = np.array(robot.q_pin_nominal)
    qj = q[robot.pin_q_joint_idx] + rng.uniform(-joint_spread, joint_spread, robot.n_joints)
    q[robot.pin_q_joint_idx] = np.clip(qj, robot.limits.q_min + 1e-3, robot.limits.q_max - 1e-3)
    q[:3] += rng.normal(0, 0.05, 3)
    quat = pin.Quaternion(pin.exp3(rng.normal(0, 0.15, 3)))
    q[3:7] = quat.coeffs()
    v = rng.normal(0, v_scale, robot.nv)
    return q, v


def contact_consistent(wbc, q, v, contact):
    """v projected so that the active contact points do not move (J_c v = 0)."""
    model = wbc.model
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    rows = [pin.getFrameJacobian(model, data, f, LWA)[:3]
            for f, c in zip(wbc.contact_frame_ids, contact) if c]
    if not rows:
        return v
    Jc = np.vstack(rows)
    return v - np.linalg.pinv(Jc) @ (Jc @ v)


def make_targets(wbic, rng, swing=True, hands=True, q_des=None):
    """Random targets near the current task values (read from a first update)."""
    wbc = wbic.wbc
    data = wbic.data
    p_com = data.com[0] + rng.normal(0, 0.03, 3)
    R_des = pin.exp3(rng.normal(0, 0.1, 3)) @ data.oMf[wbc.base_frame_id].rotation
    sw = {}
    if swing:
        for foot, (it, ih) in wbc.foot_points.items():
            mid = 0.5 * (data.oMf[wbc.contact_frame_ids[it]].translation
                         + data.oMf[wbc.contact_frame_ids[ih]].translation)
            sw[foot] = (mid + rng.normal(0, 0.03, 3), rng.normal(0, 0.1, 3), rng.normal(0, 1, 3))
    hd = {}
    if hands:
        for name, fid in zip(wbc.hand_names, wbc.hand_frame_ids):
            hd[name] = (data.oMf[fid].translation + rng.normal(0, 0.05, 3), np.zeros(3), np.zeros(3))
    return WbicTargets(R_WB_des=R_des, p_WCoM_des=p_com, w_W_des=rng.normal(0, 0.1, 3),
                       v_WCoM_des=rng.normal(0, 0.1, 3), swing=sw, hands=hd, q_joints_des=q_des)


def prime(wbic, q, v):
    update_kinematics(wbic.model, wbic.data, q, v, np.zeros(wbic.nv))


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    return robots.load(request.param)


# --------------------------------------------------------------------------- pseudo-inverse
def test_dyn_pinv_full_rank_identities(robot):
    """Full row rank J (6 x nv): J J_bar = I; N = I - J_bar J has J N = 0, N^2 = N and
    A^-1 N^T = N A^-1 (dynamic consistency); J_bar equals the closed form A^-1 J^T (J A^-1 J^T)^-1."""
    rng = np.random.default_rng(1)
    model = robot.pin_model
    data = model.createData()
    for _ in range(5):
        q, _ = random_state(robot, rng)
        A = pin.crba(model, data, q)
        Ainv = np.linalg.inv(A)
        J = rng.normal(size=(6, model.nv))
        Jb = dyn_pinv(J, Ainv)
        N = np.eye(model.nv) - Jb @ J
        np.testing.assert_allclose(J @ Jb, np.eye(6), atol=1e-9)
        np.testing.assert_allclose(J @ N, 0, atol=1e-9)
        np.testing.assert_allclose(N @ N, N, atol=1e-9)
        np.testing.assert_allclose(Ainv @ N.T, N @ Ainv, atol=1e-9)
        closed = Ainv @ J.T @ np.linalg.inv(J @ Ainv @ J.T)
        np.testing.assert_allclose(Jb, closed, atol=1e-9)


def test_dyn_pinv_rank_deficient_contacts(robot):
    """The 4-point contact Jacobian of two line feet (12 rows, rank 10): J J_bar J = J,
    J J_bar is the orthogonal projector onto range(J), J N = 0 and A^-1 N^T = N A^-1."""
    rng = np.random.default_rng(2)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc)
    q, v = random_state(robot, rng)
    prime(wbic, q, v)
    wbic.contacts.update(wbic.data)
    J = wbic.contacts.J_all
    assert np.linalg.matrix_rank(J, tol=1e-8) == 10
    Ainv = wbic.data.Minv
    Jb = dyn_pinv(J, Ainv)
    P = J @ Jb
    np.testing.assert_allclose(P @ J, J, atol=1e-9)
    np.testing.assert_allclose(P, P.T, atol=1e-9)
    np.testing.assert_allclose(P @ P, P, atol=1e-9)
    N = np.eye(wbc.nv) - Jb @ J
    np.testing.assert_allclose(J @ N, 0, atol=1e-9)
    np.testing.assert_allclose(Ainv @ N.T, N @ Ainv, atol=1e-9)
    # Minv from pinocchio is A^-1
    np.testing.assert_allclose(wbic.data.Minv @ wbic.data.M, np.eye(wbc.nv), atol=1e-8)


# --------------------------------------------------------------------------- Jacobians (FD)
def _task_values(wbic, q, v):
    """All task values x(q) and J v, Jdv at (q, v), after a full update."""
    prime(wbic, q, v)
    data, wbc = wbic.data, wbic.wbc
    wbic.contacts.update(data)
    out = {}
    for task in [wbic.orientation, wbic.com, *wbic.swing.values(), *wbic.hands.values(), wbic.posture]:
        task.update(data, q, v)
        out[task.name] = (task.J.copy(), task.Jdv.copy())
    out["contacts"] = (wbic.contacts.J_all.copy(), wbic.contacts.Jdv_all.copy())
    pos = {
        "body_orientation": data.oMf[wbc.base_frame_id].rotation.copy(),
        "com_position": data.com[0].copy(),
        "contacts": wbic.contacts.p_W.reshape(-1).copy(),
        "joint_posture": q[wbc.q_index].copy(),
    }
    for foot, (it, ih) in wbc.foot_points.items():
        pT = data.oMf[wbc.contact_frame_ids[it]].translation
        pH = data.oMf[wbc.contact_frame_ids[ih]].translation
        pos[f"swing_{foot}"] = np.r_[0.5 * (pT + pH), pT[2] - pH[2]]
    for name, fid in zip(wbc.hand_names, wbc.hand_frame_ids):
        pos[f"hand_{name}"] = data.oMf[fid].translation.copy()
    return out, pos


def test_task_jacobians_match_finite_differences(robot):
    """J v = d/dt x along q(t) = integrate(q, t v) and Jdv = d/dt (J v) at fixed v, by central
    differences on the manifold (pin.integrate); orientation through the SO(3) log."""
    rng = np.random.default_rng(3)
    wbic = Wbic(wbc_model_from_robot(robot))
    model = robot.pin_model
    eps = 1e-6
    for _ in range(3):
        q, v = random_state(robot, rng)
        vals, _ = _task_values(wbic, q, v)
        qp_, qm_ = pin.integrate(model, q, eps * v), pin.integrate(model, q, -eps * v)
        vals_p, pos_p = _task_values(wbic, qp_, v)
        vals_m, pos_m = _task_values(wbic, qm_, v)
        for name, (J, Jdv) in vals.items():
            if name == "body_orientation":
                fd = pin.log3(pos_p[name] @ pos_m[name].T) / (2 * eps)
            else:
                fd = (pos_p[name] - pos_m[name]) / (2 * eps)
            np.testing.assert_allclose(J @ v, fd, atol=1e-5, err_msg=f"{robot.name} {name}: J")
            fd_dot = (vals_p[name][0] @ v - vals_m[name][0] @ v) / (2 * eps)
            np.testing.assert_allclose(Jdv, fd_dot, atol=1e-4, err_msg=f"{robot.name} {name}: Jdv")


# --------------------------------------------------------------------------- hierarchy
def test_lower_priority_tasks_do_not_change_higher_ones(robot):
    """With the right foot in swing: changing the targets of lower tasks (hands, posture, then
    also the swing foot and the CoM) leaves each higher task's acceleration J_i qdd + Jd_i v
    unchanged; the contact points' accelerations stay 0, and the feasible high tasks
    (orientation, CoM) are met exactly."""
    rng = np.random.default_rng(4)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc)
    contact = np.array([True, True, False, False])
    f_ref = np.zeros((4, 3))
    for _ in range(4):
        q, v = random_state(robot, rng)
        v = contact_consistent(wbc, q, v, contact)
        prime(wbic, q, v)
        base = make_targets(wbic, rng)
        out0 = wbic.step(q, v, contact, f_ref, base)
        acc0 = {t.name: t.J @ out0.qdd_cmd + t.Jdv for t in wbic.tasks if t.active}
        cmd0 = {t.name: t.xdd_cmd.copy() for t in wbic.tasks if t.active}
        Jc = wbic.contacts.J_all[:6]
        np.testing.assert_allclose(Jc @ out0.qdd_cmd + wbic.contacts.Jdv_all[:6], 0, atol=1e-7)
        for name in ("body_orientation", "com_position"):
            np.testing.assert_allclose(acc0[name], cmd0[name], atol=1e-6, err_msg=name)
        names = [t.name for t in wbic.tasks if t.active]
        # change the targets of every task from position k down; tasks above k must not move
        for k_name in ("joint_posture", "hand_left", "swing_right", "com_position"):
            k = names.index(k_name)
            other = make_targets(wbic, rng, q_des=wbc.q_nominal + rng.normal(0, 0.3, wbc.nj))
            mixed = WbicTargets(
                R_WB_des=base.R_WB_des, w_W_des=base.w_W_des,
                p_WCoM_des=other.p_WCoM_des if k_name == "com_position" else base.p_WCoM_des,
                v_WCoM_des=other.v_WCoM_des if k_name == "com_position" else base.v_WCoM_des,
                swing=other.swing if k <= names.index("swing_right") else base.swing,
                hands=other.hands if k <= names.index("hand_left") else base.hands,
                q_joints_des=other.q_joints_des)
            out1 = wbic.step(q, v, contact, f_ref, mixed)
            np.testing.assert_allclose(Jc @ out1.qdd_cmd + wbic.contacts.Jdv_all[:6], 0, atol=1e-7)
            changed_below = False
            for t in wbic.tasks:
                if not t.active:
                    continue
                acc1 = t.J @ out1.qdd_cmd + t.Jdv
                i = names.index(t.name)
                if i < k:
                    np.testing.assert_allclose(acc1, acc0[t.name], atol=1e-6,
                                               err_msg=f"{robot.name}: {t.name} moved by {k_name}")
                elif not np.allclose(acc1, acc0[t.name], atol=1e-4):
                    changed_below = True
            assert changed_below, "the lower task targets had no effect at all (test is vacuous)"


def test_projected_null_space_identities(robot):
    """N_i of the recursion: J_k N_i = 0 for every k <= i, N_i^2 = N_i, N_i A^-1 symmetric."""
    rng = np.random.default_rng(5)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc)
    q, v = random_state(robot, rng)
    prime(wbic, q, v)
    wbic.step(q, v, np.ones(4, bool), np.zeros((4, 3)), make_targets(wbic, rng, swing=False))
    Ainv = wbic.data.Minv
    Js = [wbic.contacts.J_all]
    Jc = wbic.contacts.J_all
    N = np.eye(wbc.nv) - dyn_pinv(Jc, Ainv) @ Jc
    for t in [t for t in wbic.tasks if t.active]:
        Jpre = t.J @ N
        N = N - (N @ dyn_pinv(Jpre, Ainv)) @ Jpre
        Js.append(t.J)
        for J in Js:
            np.testing.assert_allclose(J @ N, 0, atol=1e-8)
        np.testing.assert_allclose(N @ N, N, atol=1e-8)
        np.testing.assert_allclose(N @ Ainv, (N @ Ainv).T, atol=1e-8)


# --------------------------------------------------------------------------- QP and ID
def _fext_from_contacts(model, data, q, frame_ids, f_W):
    """External spatial forces per joint (local joint frames) of point forces f_W (nc, 3)."""
    pin.framesForwardKinematics(model, data, q)
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for fid, f in zip(frame_ids, f_W):
        frame = model.frames[fid]
        p = data.oMf[fid].translation
        f_world = pin.Force(f, np.cross(p, f))  # at the world origin, world axes
        fext[frame.parentJoint] += data.oMi[frame.parentJoint].actInv(f_world)
    return fext


@pytest.mark.parametrize("contact", [(True, True, True, True), (True, True, False, False),
                                     (False, False, False, False)])
def test_inverse_dynamics_gives_back_qdd_under_forward_dynamics(robot, contact):
    """tau from the WBIC, with the QP's contact forces as external forces, through pin.aba
    gives back the WBIC's qdd (base rows of the dynamics hold through the QP's equality)."""
    rng = np.random.default_rng(6)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc)
    model = robot.pin_model
    data = model.createData()
    contact = np.array(contact)
    w = wbc.mass * 9.81 / max(1, contact.sum())
    for _ in range(3):
        q, v = random_state(robot, rng)
        v = contact_consistent(wbc, q, v, contact)
        prime(wbic, q, v)
        f_ref = np.tile([0.0, 0.0, w], (4, 1)) + rng.normal(0, 5, (4, 3))
        out = wbic.step(q, v, contact, f_ref, make_targets(wbic, rng))
        assert out.qp_status == QP_STATUS_SOLVED
        tau_full = np.zeros(model.nv)
        tau_full[wbc.v_index] = out.tau
        fext = _fext_from_contacts(model, data, q, wbc.contact_frame_ids, out.f_W)
        qdd_fd = pin.aba(model, data, q, v, tau_full, fext)
        np.testing.assert_allclose(qdd_fd, out.qdd, atol=1e-6 * max(1, np.abs(out.qdd).max()))
        assert np.all(out.f_W[~contact] == 0.0)


def test_qp_respects_friction_unilateral_and_max_force(robot):
    """Reference forces far outside the cone (pulling, sliding, too strong) come out of the QP
    inside the inner friction pyramid, with fz_min <= fz <= fz_max; solutions stay solved as the
    contact set changes between ticks on the same (once-sized, warm-started) QP."""
    rng = np.random.default_rng(7)
    cfg = WbicConfig(fz_max=250.0)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc, cfg)
    mu = cfg.friction_mu / np.sqrt(2)
    sets = [(True,) * 4, (True, True, False, False), (False, False, True, True), (True, False, True, False)]
    for k in range(8):
        contact = np.array(sets[k % len(sets)])
        q, v = random_state(robot, rng)
        v = contact_consistent(wbc, q, v, contact)
        prime(wbic, q, v)
        f_ref = rng.normal(0, 150, (4, 3))
        f_ref[0] = [300.0, 0.0, -50.0]   # sliding and pulling
        f_ref[2] = [0.0, 0.0, 900.0]     # above fz_max
        out = wbic.step(q, v, contact, f_ref, make_targets(wbic, rng))
        assert out.qp_status == QP_STATUS_SOLVED
        f = out.f_W
        tol = 1e-4
        for i in range(4):
            if not contact[i]:
                assert np.all(f[i] == 0.0)
                continue
            assert cfg.fz_min - tol <= f[i, 2] <= cfg.fz_max + tol
            assert abs(f[i, 0]) <= mu * f[i, 2] + tol
            assert abs(f[i, 1]) <= mu * f[i, 2] + tol
        # the base rows of the dynamics hold after the QP
        M, nle = wbic.data.M, wbic.data.nle
        res = M[:6] @ out.qdd + nle[:6] - wbic.contacts.J_all[:, :6].T @ f.reshape(-1)
        np.testing.assert_allclose(res, 0, atol=1e-5 * wbc.mass * 10)


@pytest.mark.parametrize("contact", [(True,) * 4, (True, True, False, False), (False,) * 4])
def test_qp_fast_path_equals_proxsuite(robot, contact):
    """Reference forces inside the cone: the closed-form minimiser (qp_iter 0) is proxsuite's
    solution of the same QP (qp_fast_path off) to its tolerance. Forces outside the cone: the
    fast path declines and proxsuite solves (qp_iter > 0), on both settings alike."""
    rng = np.random.default_rng(11)
    wbc = wbc_model_from_robot(robot)
    fast, slow = Wbic(wbc), Wbic(wbc, WbicConfig(qp_fast_path=False))
    contact = np.array(contact)
    w = wbc.mass * 9.81 / max(1, contact.sum())
    for k in range(4):
        q, v = random_state(robot, rng)
        v = contact_consistent(wbc, q, v, contact)
        f_ref = np.tile([0.0, 0.0, w], (4, 1)) + rng.normal(0, 3, (4, 3))
        if k == 3:
            f_ref[0] = [300.0, 0.0, -50.0]   # sliding and pulling: a limit is active
        tgt_seed = int(rng.integers(1 << 30))
        outs = []
        for wb in (fast, slow):
            prime(wb, q, v)
            outs.append(wb.step(q, v, contact, f_ref, make_targets(wb, np.random.default_rng(tgt_seed))))
        a, b = outs
        assert a.qp_status == b.qp_status == QP_STATUS_SOLVED
        if k == 3 and contact[0]:
            assert a.qp_iter > 0
        else:
            assert a.qp_iter == 0
        scale = max(1.0, np.abs(b.f_W).max())
        np.testing.assert_allclose(a.f_W, b.f_W, atol=1e-5 * scale)
        np.testing.assert_allclose(a.qdd, b.qdd, atol=1e-5 * max(1.0, np.abs(b.qdd).max()))
        np.testing.assert_allclose(a.tau, b.tau, atol=1e-4 * max(1.0, np.abs(b.tau).max()))


def test_joint_command_integrates_one_tick(robot):
    """q_des / qd_des integrate qdd over dt from the current joint state; small gains; clipped tau."""
    rng = np.random.default_rng(8)
    wbc = wbc_model_from_robot(robot)
    cfg = WbicConfig(dt=0.002)
    wbic = Wbic(wbc, cfg)
    q, v = random_state(robot, rng)
    contact = np.ones(4, bool)
    v = contact_consistent(wbc, q, v, contact)
    prime(wbic, q, v)
    out = wbic.step(q, v, contact, np.tile([0, 0, wbc.mass * 9.81 / 4], (4, 1)), make_targets(wbic, rng))
    qj, qdj = q[wbc.q_index], v[wbc.v_index]
    cmd = wbic.joint_command(out, qj, qdj)
    qddj = out.qdd[wbc.v_index]
    np.testing.assert_allclose(cmd.qd_des, qdj + cfg.dt * qddj)
    np.testing.assert_allclose(cmd.q_des, qj + cfg.dt * qdj + 0.5 * cfg.dt ** 2 * qddj)
    assert np.all(cmd.kp == cfg.joint_kp) and np.all(cmd.kd == cfg.joint_kd)
    assert np.all(np.abs(cmd.tau_ff) <= wbc.tau_max + 1e-12)


def test_joint_command_keeps_q_des_within_the_joint_range(robot):
    """A joint at (or past) its stop moving outwards gets q_des at the stop, not past it (the
    daemon's safety check vetoes a q_des outside the range: a swing leg flexing fast in flight
    had the walk controller reset mid-air); inside the range q_des is the integrated one."""
    rng = np.random.default_rng(9)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc, WbicConfig(dt=0.002))
    q, v = random_state(robot, rng)
    contact = np.ones(4, bool)
    v = contact_consistent(wbc, q, v, contact)
    prime(wbic, q, v)
    out = wbic.step(q, v, contact, np.tile([0, 0, wbc.mass * 9.81 / 4], (4, 1)), make_targets(wbic, rng))
    from bgloco.daemon.controller import robot_facts_from_robot
    facts = robot_facts_from_robot(robot)                 # the limits the safety check uses
    lo, hi = np.asarray(facts.q_min, float), np.asarray(facts.q_max, float)
    qj = np.clip(q[wbc.q_index], lo, hi)
    qdj = np.zeros(wbc.nj)
    qj[0], qdj[0] = hi[0] - 0.01, 30.0           # 0.06 rad past the upper stop in one tick
    qj[1], qdj[1] = lo[1] + 0.01, -30.0          # and past the lower one
    cmd = wbic.joint_command(out, qj, qdj)
    assert cmd.q_des[0] == hi[0] and cmd.q_des[1] == lo[1]
    assert np.all(cmd.q_des >= lo) and np.all(cmd.q_des <= hi)
    qddj = out.qdd[wbc.v_index]
    free = np.abs(qdj) == 0
    inside = free & (qj + 0.002 * qdj + 2e-6 * qddj > lo) & (qj + 0.002 * qdj + 2e-6 * qddj < hi)
    np.testing.assert_allclose(cmd.q_des[inside], (qj + 2e-6 * qddj)[inside])


def test_reduced_line_foot_contact_rows_span_the_same_space(robot):
    """The 5-rows-per-foot contact Jacobian (one dependent heel row dropped) has full row rank
    and the same row space as the 6-row stack: same N_0, same qdd_0."""
    rng = np.random.default_rng(9)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc)
    for contact in ([True] * 4, [True, True, False, False], [True, False, True, True]):
        contact = np.array(contact)
        q, v = random_state(robot, rng)
        v = contact_consistent(wbc, q, v, contact)
        prime(wbic, q, v)
        wbic.contacts.update(wbic.data)
        Jr, dr = wbic.contacts.reduced(contact)
        rows = np.repeat(contact, 3)
        Jf, df = wbic.contacts.J_all[rows], wbic.contacts.Jdv_all[rows]
        assert Jr.shape[0] == 5 * int(contact[:2].all()) + 5 * int(contact[2:].all()) + 3 * (
            int(contact[:2].sum() == 1) + int(contact[2:].sum() == 1))
        assert np.linalg.matrix_rank(Jr, tol=1e-9) == Jr.shape[0] == np.linalg.matrix_rank(Jf, tol=1e-8)
        Ainv = wbic.data.Minv
        Nr = np.eye(wbc.nv) - dyn_pinv(Jr, Ainv) @ Jr
        Nf = np.eye(wbc.nv) - dyn_pinv(Jf, Ainv) @ Jf
        np.testing.assert_allclose(Nr, Nf, atol=1e-8)
        np.testing.assert_allclose(dyn_pinv(Jr, Ainv) @ -dr, dyn_pinv(Jf, Ainv) @ -df, atol=1e-7)


def _paper_recursion(wbic, contact):
    """The seed paper's recursion written literally (explicit N products, full 3-row point
    contacts, pseudo-inverses by numpy's SVD pinv), from the tasks' current buffers."""
    Ainv = wbic.data.Minv
    nv = wbic.nv

    def jbar(J):
        return Ainv @ J.T @ np.linalg.pinv(J @ Ainv @ J.T, rcond=1e-9, hermitian=True)

    rows = np.repeat(contact, 3)
    Jc, Jcdv = wbic.contacts.J_all[rows], wbic.contacts.Jdv_all[rows]
    Jcb = jbar(Jc)
    qdd = Jcb @ (-Jcdv)
    N = np.eye(nv) - Jcb @ Jc
    for t in [t for t in wbic.tasks if t.active]:
        Jpre = t.J @ N
        Jb = jbar(Jpre)
        qdd = qdd + Jb @ (t.xdd_cmd - t.Jdv - t.J @ qdd)
        N = N @ (np.eye(nv) - Jb @ Jpre)
    return qdd


@pytest.mark.parametrize("contact", [(True, True, True, True), (True, True, False, False)])
def test_recursion_equals_the_papers_literal_form(robot, contact):
    """The implementation (Phi = N A^-1 form, reduced line-foot rows, Cholesky fast path) gives
    the same qdd_cmd as the literal recursion of the paper (with last_task_damping = 0)."""
    rng = np.random.default_rng(10)
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc, WbicConfig(last_task_damping=0.0))
    contact = np.array(contact)
    for _ in range(3):
        q, v = random_state(robot, rng)
        v = contact_consistent(wbc, q, v, contact)
        prime(wbic, q, v)
        out = wbic.step(q, v, contact, np.zeros((4, 3)), make_targets(wbic, rng))
        ref = _paper_recursion(wbic, contact)
        np.testing.assert_allclose(out.qdd_cmd, ref, atol=1e-6 * max(1.0, np.abs(ref).max()))


def _tello_wbic_at(q_changes):
    """Tello's WBIC with its kinematics at the nominal pose changed by {joint: angle}."""
    robot = robots.load("tello")
    wbc = wbc_model_from_robot(robot)
    wbic = Wbic(wbc, WbicConfig())
    q = np.array(robot.q_pin_nominal, float)
    for name, angle in q_changes.items():
        q[wbc.model.joints[wbc.model.getJointId(name)].idx_q] = angle
    update_kinematics(wbc.model, wbic.data, q, np.zeros(wbc.model.nv), np.zeros(wbc.model.nv))
    wbic._q = q
    return wbc, wbic


def test_swing_reach_pulls_the_target_towards_the_hip():
    """WbicTargets.swing_reach: a swing target farther than the reach from the foot's hip joint is
    put on the line to the hip at that distance, without its outward velocity; a nearer one is kept."""
    wbc, wbic = _tello_wbic_at({})
    h = wbic.data.oMi[wbc.model.getJointId("left_hip_pitch")].translation.copy()
    far = h + np.array([0.1, 0.0, -0.6])
    p, v, a = wbic._within_reach("left", far, np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -9.0]), 0.485)
    assert np.linalg.norm(p - h) == pytest.approx(0.485)
    u = (far - h) / np.linalg.norm(far - h)
    assert np.allclose(np.cross(p - h, u), 0.0, atol=1e-12)          # along the line to the hip
    assert float(v @ u) <= 1e-12 and float(a @ u) <= 1e-12              # no outward motion
    near = h + np.array([0.0, 0.0, -0.4])
    p2, v2, a2 = wbic._within_reach("left", near, np.ones(3), np.ones(3), 0.485)
    assert np.array_equal(p2, near) and np.array_equal(v2, np.ones(3))


def test_swing_flat_levels_the_swing_sole():
    """WbicTargets.swing_flat: the posture target of the swing foot's ankle is the angle at which its
    toe and heel are level (the nominal ankle for the nominal leg, whatever the ankle is now); a foot
    in contact keeps its target."""
    wbc, wbic = _tello_wbic_at({"left_ankle_pitch": -0.2, "right_ankle_pitch": -0.9})
    j_l, j_r = wbc.joint_names.index("left_ankle_pitch"), wbc.joint_names.index("right_ankle_pitch")
    q_des = np.array(wbc.q_nominal, float) + 0.1
    out = wbic._levelled(("left", "right"), np.array([False, False, True, True]), q_des.copy())
    assert out[j_l] == pytest.approx(wbc.q_nominal[j_l], abs=2e-3)    # nominal pose: flat sole
    assert out[j_r] == q_des[j_r]                                      # right foot is down
    # the same after bending the knee: ankle compensates the knee (same pitch axis)
    wbc, wbic = _tello_wbic_at({"left_knee": 0.6})
    out = wbic._levelled(("left",), np.zeros(4, bool), np.array(wbc.q_nominal, float))
    assert out[j_l] == pytest.approx(wbc.q_nominal[j_l] + (1.1437463 - 0.6), abs=2e-2)
