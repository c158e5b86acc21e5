"""Robot models: MuJoCo vs pinocchio dynamics, published figures, standing keyframe, PD hold, CLI.

Frames: MuJoCo qvel has the base linear velocity in the WORLD frame and the angular velocity in
the body frame; pinocchio v has both in the body (local) frame. With qvel = T v,
T = blockdiag(R_WB, I3, I_n):
    M_pin = T^T M_mj T
    nle_pin = T^T (qfrc_bias + M_mj Tdot v),   Tdot v = [R_WB (omega_B x v_B); 0; 0]
(the second term because pinocchio's zero acceleration is zero *body-frame* acceleration), and
    J_pin(LOCAL_WORLD_ALIGNED) = J_mj T.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import shutil
import xml.etree.ElementTree as ET

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: offscreen rendering test

import mujoco  # noqa: E402
import numpy as np
import pinocchio as pin
import pytest

from bgloco import robots
from bgloco.robots.config import load_config
from bgloco.tools import robots_cmd

NAMES = ("digit", "mit_humanoid", "tello")
TOL = 1e-8

# Published figures (../shared/reference/robots.md); Tello's total is not published (16-20 kg plausible).
PUBLISHED_MASS = {"tello": None, "mit_humanoid": 24.25, "digit": 47.9}
PUBLISHED_SEGMENTS = {
    "tello": {"thigh": 0.2268, "shank": 0.260},
    "mit_humanoid": {"thigh": 0.2495, "shank": 0.2785},
    "digit": {"thigh": 0.12, "shin": 0.435, "tarsus": 0.408},
}


@pytest.fixture(scope="module", params=NAMES)
def robot(request):
    return robots.load(request.param)


def test_names():
    assert robots.names() == NAMES


def test_unknown_robot_lists_valid_names():
    with pytest.raises(robots.RobotModelError) as exc:
        robots.load("atlas")
    for n in NAMES:
        assert n in str(exc.value)


# ------------------------------------------------------------------ dynamics agreement
def _random_state(robot, rng):
    m = robot.mj_model
    qpos = np.zeros(m.nq)
    qpos[:3] = rng.uniform(-1, 1, 3) + [0, 0, 1]
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat)
    lo, hi = robot.limits.q_min, robot.limits.q_max
    qpos[robot.mj_qpos_idx] = rng.uniform(lo, hi)
    qvel = rng.normal(scale=2.0, size=m.nv)
    return qpos, qvel


def test_pinocchio_matches_mujoco(robot):
    """Mass matrix, bias forces and toe/heel Jacobians at 20 random states, to 1e-8."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    pm = robot.pin_model
    pd = pm.createData()
    rng = np.random.default_rng(7)
    foot_sites = []
    for foot in (robot.config.feet.left, robot.config.feet.right):
        foot_sites += [foot.toe, foot.heel]
    M_mj = np.zeros((m.nv, m.nv))
    jacp = np.zeros((3, m.nv))
    jacr = np.zeros((3, m.nv))
    for _ in range(20):
        qpos, qvel = _random_state(robot, rng)
        d.qpos[:], d.qvel[:] = qpos, qvel
        d.qacc_warmstart[:] = 0
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M_mj)
        q, v = robot.mj_to_pin(qpos, qvel)
        T = robot.velocity_transform(qpos)
        R = T[:3, :3]

        M_pin = pin.crba(pm, pd, q).copy()
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        np.testing.assert_allclose(M_pin, T.T @ M_mj @ T, rtol=0, atol=TOL)

        Tdot_v = np.zeros(m.nv)
        Tdot_v[:3] = R @ np.cross(v[3:6], v[:3])
        nle_pin = pin.nonLinearEffects(pm, pd, q, v)
        np.testing.assert_allclose(nle_pin, T.T @ (d.qfrc_bias + M_mj @ Tdot_v), rtol=0, atol=TOL)
        np.testing.assert_allclose(pin.rnea(pm, pd, q, v, np.zeros(m.nv)), nle_pin, rtol=0, atol=TOL)

        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        for s in foot_sites:
            sid, fid = robot.mj_site_id[s], robot.pin_frame_id[s]
            mujoco.mj_jacSite(m, d, jacp, jacr, sid)
            J = pin.getFrameJacobian(pm, pd, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(J[:3], jacp @ T, rtol=0, atol=TOL, err_msg=s)
            np.testing.assert_allclose(J[3:], jacr @ T, rtol=0, atol=TOL, err_msg=s)
            np.testing.assert_allclose(pd.oMf[fid].translation, d.site_xpos[sid], rtol=0, atol=TOL)
            np.testing.assert_allclose(pd.oMf[fid].rotation, d.site_xmat[sid].reshape(3, 3), rtol=0, atol=TOL)
        # whole-body CoM and kinetic energy (a frame-free check of the velocity map)
        np.testing.assert_allclose(pin.centerOfMass(pm, pd, q), d.subtree_com[robot.mj_torso_id], atol=TOL)
        assert abs(0.5 * v @ M_pin @ v - 0.5 * qvel @ M_mj @ qvel) < TOL * max(1.0, qvel @ qvel)


def test_armature_in_both_models(robot):
    """The rotor inertia reaches both models: M grows by exactly the armature on the joint diagonal."""
    pm = robot.pin_model
    pd = pm.createData()
    q = np.array(robot.q_pin_nominal)
    M = pin.crba(pm, pd, q).copy()
    saved = pm.armature.copy()
    try:
        pm.armature[:] = 0.0
        M0 = pin.crba(pm, pm.createData(), q).copy()
    finally:
        pm.armature[:] = saved
    dM = np.diag(M - M0)[robot.pin_v_joint_idx]
    np.testing.assert_allclose(dM, robot.limits.armature, atol=1e-12)
    assert robot.limits.armature.min() > 0
    np.testing.assert_allclose(robot.mj_model.dof_armature[robot.mj_dof_idx], robot.limits.armature, atol=1e-12)
    assert np.all(robot.mj_model.dof_damping == 0) and np.all(robot.mj_model.dof_frictionloss == 0)


def test_conversions_round_trip_and_integrate(robot):
    """mj_to_pin / pin_to_mj are inverses, and both integrate a velocity to the same pose."""
    rng = np.random.default_rng(3)
    m = robot.mj_model
    for _ in range(5):
        qpos, qvel = _random_state(robot, rng)
        q, v = robot.mj_to_pin(qpos, qvel)
        qpos2, qvel2 = robot.pin_to_mj(q, v)
        np.testing.assert_allclose(qpos2, qpos, atol=1e-14)
        np.testing.assert_allclose(qvel2, qvel, atol=1e-12)
        # pinocchio integrates on SE(3), MuJoCo p and R separately: they agree to O(dt^2)
        dt = 1e-6
        qpos_next = qpos.copy()
        mujoco.mj_integratePos(m, qpos_next, qvel, dt)
        q_next = pin.integrate(robot.pin_model, q, v * dt)
        # same configuration (quaternion up to sign)
        qn_mj, _ = robot.mj_to_pin(qpos_next, np.zeros(m.nv))
        if qn_mj[3:7] @ q_next[3:7] < 0:
            qn_mj[3:7] *= -1
        np.testing.assert_allclose(qn_mj, q_next, rtol=0, atol=1e-10)


def test_joint_order_is_the_same_everywhere(robot):
    m = robot.mj_model
    cfg_names = [j.name for j in robot.config.joints]
    assert [m.joint(i).name for i in range(1, m.njnt)] == cfg_names
    assert [m.actuator(i).name for i in range(m.nu)] == cfg_names
    assert [m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)] == cfg_names
    assert list(robot.pin_model.names)[2:] == cfg_names
    assert np.all(np.diff(robot.mj_qpos_idx) == 1) and np.all(np.diff(robot.mj_dof_idx) == 1)
    np.testing.assert_array_equal(robot.mj_qpos_idx, robot.pin_q_joint_idx)
    np.testing.assert_array_equal(robot.mj_dof_idx, robot.pin_v_joint_idx)


# ------------------------------------------------------------------ published figures
def test_mass(robot):
    mass = float(robot.mj_model.body_subtreemass[robot.mj_torso_id])
    assert abs(mass - pin.computeTotalMass(robot.pin_model)) < 1e-9
    assert abs(mass - robot.srbd.mass) < 1e-9
    published = PUBLISHED_MASS[robot.name]
    if published is None:  # Tello: the config states the estimate
        assert robot.config.mass_total_is_estimate
        assert 16.0 <= robot.config.mass_total <= 20.0
        published = robot.config.mass_total
    assert abs(mass - published) <= 0.02 * published
    assert abs(mass - robot.config.mass_total) <= 0.02 * robot.config.mass_total


def test_segment_lengths(robot):
    m = robot.mj_model
    d = robot.mj_data_standing()
    published = PUBLISHED_SEGMENTS[robot.name]
    cfg_segments = {s.name: s for s in robot.config.segments}
    assert set(cfg_segments) == set(published)
    for name, length in published.items():
        seg = cfg_segments[name]
        assert seg.length == pytest.approx(length, abs=1e-12)
        for side in ("left", "right"):
            a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, seg.from_body.replace("left_", f"{side}_"))
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, seg.to_body.replace("left_", f"{side}_"))
            assert a >= 0 and b >= 0
            assert np.linalg.norm(d.xpos[b] - d.xpos[a]) == pytest.approx(length, abs=1e-9), (side, name)


def _mjcf_tables(path):
    """Joint ranges, armature and motor ctrlrange read straight from the XML file."""
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j for j in root.find("worldbody").iter("joint")}
    motors = {a.get("joint"): a for a in root.find("actuator")}
    return joints, motors


def test_limits_mjcf_match_config(robot):
    joints, motors = _mjcf_tables(robot.mjcf_path)
    assert set(joints) == {j.name for j in robot.config.joints}
    assert [a.get("joint") for a in ET.parse(robot.mjcf_path).getroot().find("actuator")] == \
        [j.name for j in robot.config.joints]
    for jc in robot.config.joints:
        lo, hi = map(float, joints[jc.name].get("range").split())
        assert (lo, hi) == pytest.approx((jc.q_min, jc.q_max), abs=1e-9), jc.name
        assert float(joints[jc.name].get("armature")) == pytest.approx(jc.armature, abs=1e-12)
        clo, chi = map(float, motors[jc.name].get("ctrlrange").split())
        assert (clo, chi) == pytest.approx((-jc.tau_max, jc.tau_max), abs=1e-9), jc.name
        assert jc.qd_max > 0 and jc.kp > 0 and jc.kd > 0
    pm = robot.pin_model
    for jc in robot.config.joints:
        iq, iv = robot.pin_q_idx[jc.name], robot.pin_v_idx[jc.name]
        assert pm.lowerPositionLimit[iq] == pytest.approx(jc.q_min) and pm.upperPositionLimit[iq] == pytest.approx(jc.q_max)
        assert pm.effortLimit[iv] == jc.tau_max and pm.velocityLimit[iv] == jc.qd_max


PUBLISHED_LIMITS = {
    # name: (q_min, q_max, tau_max, qd_max) for joints whose figures are published
    "mit_humanoid": {"left_hip_yaw": (-3, 3, 34, 48), "left_hip_abad": (-3, 3, 34, 48),
                     "left_hip_pitch": (-3, 3, 72, 40), "left_knee": (0, 3, 144, 20),
                     "left_ankle_pitch": (-1.5, 1.5, 68, 24), "left_shoulder_pitch": (-3, 3, 34, 48),
                     "left_elbow": (-3, 3, 55, 30)},
    "digit": {"left_hip_roll": (-60, 60, 126.7, 4.58), "left_hip_yaw": (-40, 40, 79.2, 7.33),
              "left_hip_pitch": (-60, 90, 216.9, 8.51), "left_knee": (-80, 58, 231.3, 8.51),
              "left_toe_pitch": (-44, 34, 42, 11.52), "left_toe_roll": (-37, 33, 42, 11.52),
              "right_toe_roll": (-33, 37, 42, 11.52),
              "left_shoulder_roll": (-75, 75, 126.7, 4.58), "left_shoulder_pitch": (-145, 145, 126.7, 4.58),
              "left_shoulder_yaw": (-100, 100, 79.2, 7.33), "left_elbow": (-77.5, 77.5, 126.7, 4.58)},
}


@pytest.mark.parametrize("name", sorted(PUBLISHED_LIMITS))
def test_published_limits(name):
    robot = robots.load(name)
    scale = math.pi / 180 if name == "digit" else 1.0
    cfg = {j.name: j for j in robot.config.joints}
    for jn, (lo, hi, tau, qd) in PUBLISHED_LIMITS[name].items():
        j = cfg[jn]
        assert (j.q_min, j.q_max) == pytest.approx((lo * scale, hi * scale), abs=1e-6), jn
        assert (j.tau_max, j.qd_max) == pytest.approx((tau, qd)), jn


# ------------------------------------------------------------------ standing keyframe
def _cross2(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _support_polygon_contains(points_xy, p):
    """True if p lies strictly inside the convex hull of points_xy (counter-clockwise hull)."""
    hull = _convex_hull(points_xy)
    n = len(hull)
    return n >= 3 and all(_cross2(hull[(i + 1) % n] - hull[i], p - hull[i]) > 0 for i in range(n))


def _convex_hull(pts):
    pts = sorted(map(tuple, pts))
    def half(points):
        h = []
        for p in points:
            while len(h) >= 2 and _cross2(np.subtract(h[-1], h[-2]), np.subtract(p, h[-2])) <= 0:
                h.pop()
            h.append(p)
        return h
    lower, upper = half(pts), half(reversed(pts))
    return [np.array(p) for p in lower[:-1] + upper[:-1]]


def test_standing_keyframe(robot):
    m = robot.mj_model
    d = robot.mj_data_standing()
    cfg = robot.config
    sole = []
    for foot in (cfg.feet.left, cfg.feet.right):
        for s in (foot.toe, foot.heel):
            sid = robot.mj_site_id[s]
            sole.append(d.site_xpos[sid].copy())
            assert abs(d.site_xpos[sid][2]) < 2e-3, (s, d.site_xpos[sid])
        # both soles flat: toe and heel at the same height, foot not rolled
        toe, heel = d.site_xpos[robot.mj_site_id[foot.toe]], d.site_xpos[robot.mj_site_id[foot.heel]]
        assert toe[0] > heel[0] and abs(toe[1] - heel[1]) < 1e-6
    sole = np.array(sole)
    com = d.subtree_com[robot.mj_torso_id]
    assert _support_polygon_contains(sole[:, :2], com[:2]), (com, sole)
    assert com[2] == pytest.approx(cfg.com_height_nominal, abs=1e-5)
    assert d.qpos[2] == pytest.approx(cfg.base_height_nominal, abs=1e-5)
    assert robot.srbd.com_height == pytest.approx(cfg.com_height_nominal, abs=1e-5)
    # the foot collision geoms reach down to the sole and no further: no geom of the robot below z = 0
    # (more than a contact tolerance); each foot has a geom at the sole (a line foot's end spheres,
    # a box foot's sole); every geom but the feet' clear of the floor
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    foot_bodies = {m.site_bodyid[robot.mj_site_id[s]] for s in
                   (cfg.feet.left.toe, cfg.feet.right.toe)}
    fromto = np.zeros(6)
    touching = {b: [] for b in foot_bodies}
    for g in range(m.ngeom):
        if g == floor or m.geom_contype[g] == 0:
            continue
        dist = mujoco.mj_geomDistance(m, d, g, floor, 0.5, fromto)
        if m.geom_bodyid[g] in foot_bodies:
            assert dist > -2e-3, (m.geom(g).name, dist)
            if dist < 2e-3:
                touching[m.geom_bodyid[g]].append(g)
        else:
            assert dist > 0.02, (m.body(m.geom_bodyid[g]).name, dist)
    for foot in (cfg.feet.left, cfg.feet.right):
        assert touching[m.site_bodyid[robot.mj_site_id[foot.toe]]], (foot.toe, "no collision geom of the foot at the sole")
    # (that the contacts reach from heel to toe: tests/test_harness.py, a foot in a terrain box)
    # the keyframe's joint angles are the config's nominal pose
    np.testing.assert_allclose(d.qpos[robot.mj_qpos_idx], robot.q_nominal, atol=1e-9)


def test_collision_filter(robot):
    """Robot geoms never collide with each other; only with terrain (conaffinity 1)."""
    m = robot.mj_model
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    for g in range(m.ngeom):
        if g == floor:
            continue
        assert m.geom_conaffinity[g] == 0
        if m.geom_contype[g]:
            assert m.geom_contype[g] & m.geom_conaffinity[floor]
    assert m.opt.timestep in (0.001, 0.0005)


def test_pd_hold_standing(robot):
    """2 s holding the keyframe with joint PD (config gains, torques clamped): torso stays put."""
    m = robot.mj_model
    d = robot.mj_data_standing()
    lim = robot.limits
    iq, iv = robot.mj_qpos_idx, robot.mj_dof_idx
    p0 = d.qpos[:3].copy()
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    foot_bodies = {m.site_bodyid[robot.mj_site_id[s]] for s in
                   (robot.config.feet.left.toe, robot.config.feet.right.toe)}
    steps = int(round(2.0 / m.opt.timestep))
    max_dev = 0.0
    for k in range(steps):
        tau = lim.kp * (robot.q_nominal - d.qpos[iq]) - lim.kd * d.qvel[iv]
        d.ctrl[robot.mj_actuator_idx] = np.clip(tau, -lim.tau_max, lim.tau_max)
        mujoco.mj_step(m, d)
        if k % 50 == 0:
            assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
            max_dev = max(max_dev, float(np.linalg.norm(d.qpos[:3] - p0)))
            for c in d.contact[: d.ncon]:
                other = c.geom2 if c.geom1 == floor else c.geom1
                assert m.geom_bodyid[other] in foot_bodies, f"{m.body(m.geom_bodyid[other]).name} touches the floor"
    assert np.all(np.isfinite(d.qpos))
    max_dev = max(max_dev, float(np.linalg.norm(d.qpos[:3] - p0)))
    assert max_dev < 0.05, max_dev
    # standing: the floor carries the weight
    assert d.ncon >= 4


# ------------------------------------------------------------------ SRBD
def test_srbd_matches_sum_of_links(robot):
    """Nominal-pose inertia about the CoM, rebuilt from MuJoCo's link inertias (parallel axis)."""
    m = robot.mj_model
    d = robot.mj_data_standing()
    c = d.subtree_com[robot.mj_torso_id]
    I_W = np.zeros((3, 3))
    for b in range(1, m.nbody):
        R = d.ximat[b].reshape(3, 3)
        r = d.xipos[b] - c
        I_W += R @ np.diag(m.body_inertia[b]) @ R.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    R_WB = d.xmat[robot.mj_torso_id].reshape(3, 3)
    I_B = R_WB.T @ I_W @ R_WB
    s = robot.srbd
    np.testing.assert_allclose(s.I_C_B, I_B, atol=1e-9)
    assert s.Iyy == pytest.approx(I_B[1, 1], abs=1e-12)
    assert np.all(np.linalg.eigvalsh(s.I_C_B) > 0)
    np.testing.assert_allclose(R_WB @ s.p_BC + d.xpos[robot.mj_torso_id], c, atol=1e-9)


def test_config_values_are_consistent(robot):
    cfg = robot.config
    d = robot.mj_data_standing()
    com = d.subtree_com[robot.mj_torso_id]
    # p_f,y0: half the lateral distance between the feet, measured from the CoM
    ys = []
    for foot in (cfg.feet.left, cfg.feet.right):
        ys.append(0.5 * (d.site_xpos[robot.mj_site_id[foot.toe]][1] + d.site_xpos[robot.mj_site_id[foot.heel]][1]))
    assert cfg.foot_offset_y0 == pytest.approx(0.5 * (ys[0] - ys[1]), abs=1e-5)
    assert ys[0] - com[1] > 0 > ys[1] - com[1]
    box = cfg.kinematic_box
    foot_z = -com[2]  # soles at z = 0
    assert box.z_min < foot_z < box.z_max < 0
    assert box.x_half > 0
    assert cfg.policy.obs_height_shift == (-0.25 if robot.name == "digit" else 0.0)
    # hands and IMU sites exist where configured
    for s in (cfg.hands.left, cfg.hands.right, cfg.imu_site):
        assert s in robot.mj_site_id and s in robot.pin_frame_id


# ------------------------------------------------------------------ load-time checks
def _copy_robot(tmp_path, name):
    src = robots.model.ROBOTS_DIR / name
    dst = tmp_path / name
    shutil.copytree(src, dst)
    return dst


def test_missing_site_fails_clearly(tmp_path):
    dst = _copy_robot(tmp_path, "tello")
    cfg = load_config(dst / "config.toml")
    bad = dataclasses.replace(cfg, feet=dataclasses.replace(
        cfg.feet, left=dataclasses.replace(cfg.feet.left, toe="left_big_toe")))
    with pytest.raises(robots.RobotModelError, match="left_big_toe"):
        robots.Robot(bad, dst)


def test_joint_order_mismatch_fails(tmp_path):
    dst = _copy_robot(tmp_path, "mit_humanoid")
    cfg = load_config(dst / "config.toml")
    j = list(cfg.joints)
    j[0], j[1] = j[1], j[0]
    with pytest.raises(robots.RobotModelError, match="order"):
        robots.Robot(dataclasses.replace(cfg, joints=tuple(j)), dst)


def test_limit_mismatch_fails(tmp_path):
    dst = _copy_robot(tmp_path, "digit")
    cfg = load_config(dst / "config.toml")
    j = list(cfg.joints)
    j[3] = dataclasses.replace(j[3], tau_max=j[3].tau_max + 1.0)
    with pytest.raises(robots.RobotModelError, match="ctrlrange"):
        robots.Robot(dataclasses.replace(cfg, joints=tuple(j)), dst)


def test_unknown_config_key_rejected(tmp_path):
    dst = _copy_robot(tmp_path, "tello")
    text = (dst / "config.toml").read_text().replace('imu_site = "imu"', 'imu_site = "imu"\nimu_rate = 500')
    (dst / "config.toml").write_text(text)
    with pytest.raises(ValueError, match="imu_rate"):
        load_config(dst / "config.toml")


# ------------------------------------------------------------------ CLI
def _cli(argv):
    parser = argparse.ArgumentParser(prog="bgloco")
    robots_cmd.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_list_and_show(capsys):
    assert _cli(["robots", "list"]) == 0
    out = capsys.readouterr().out
    for n in NAMES:
        assert n in out
    assert _cli(["robots", "show", "mit_humanoid"]) == 0
    out = capsys.readouterr().out
    assert "24.250 kg" in out and "Iyy" in out and "left_knee" in out


def test_cli_bad_name(capsys):
    assert _cli(["robots", "show", "atlas"]) == 2
    err = capsys.readouterr().err
    assert "atlas" in err and "tello" in err and "digit" in err


def test_cli_render(tmp_path):
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = tmp_path / "tello.png"
    rc = _cli(["robots", "render", "tello", "--out", str(out), "--width", "160", "--height", "200"])
    if rc == 1 and not out.exists():  # no OpenGL backend in this process (message on stderr)
        pytest.skip("offscreen rendering unavailable (MUJOCO_GL)")
    assert rc == 0
    import matplotlib.image

    img = matplotlib.image.imread(out)
    assert img.shape[:2] == (200, 160)
    assert img[..., :3].std() > 0.02  # not a blank picture
