"""Walking controller: planner rules, touch-down handling, and closed-loop walking in MuJoCo (the
harness's in-process Emulator) from ESTIMATED state.

The closed loop hands the controller only what the emulated devices deliver (encoders, IMU,
height map), exactly what the daemon gets on BG_JOINT_STATE / BG_IMU / BG_HEIGHTMAP; ground
truth (MuJoCo's qpos/qvel) is read by the test only to judge the result."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from bgloco import robots
from bgloco.daemon.controller import (CONTROLLERS, CommandMode, Controller, OperatorRequest,
                                      controller_factory, robot_facts_from_robot)
from bgloco.daemon.footholds import HeightMapLine
from bgloco.daemon.gait import BgAction, Gait
from bgloco.daemon.mpc import yaw_of
from bgloco.daemon.planner import PlannerObs, ScriptedPlanner, patches
from bgloco.daemon.safety import SafetyChecker
from bgloco.daemon.schedule import Foothold
from bgloco.daemon.walk import TerrainMemory, WalkConfig, WalkController
from bgloco.messages import bglcm, joint_order_hash
from bgloco.sim_harness import judge as judge_mod
from bgloco.sim_harness.courses import Course, Flat, resolve
from bgloco.sim_harness.emulator import Emulator, InputsReader

_ROBOTS = {}
FLAT_12M = Course("flat_12m", (Flat(1.5), Flat(11.0)))
"""Flat ground ending at x = 12.5 m (the committed `flat` course ends at 7.5 m)."""


def _robot(name):
    if name not in _ROBOTS:
        _ROBOTS[name] = robots.load(name)
    return _ROBOTS[name]


def run_walking(name, seconds, *, course="flat", speed=0.5, yaw_rate=0.0, config=None, seed=0,
                stop_x=None, operator_at=None, scene=None, carry_box_kg=0.0):
    """Closed loop at 500 Hz on the Emulator (0.5 ms physics). Returns a dict of logs.

    config: WalkConfig (None: the controller's own, with the robot's walk.toml tuning).
    operator_at: optional callable t -> OperatorRequest (overrides speed / yaw_rate).
    scene: optional SceneConfig (e.g. wider ground for turning).
    carry_box_kg > 0: a box of that mass between the hands, and the operator's carry request naming it."""
    robot = _robot(name)
    ctrl = WalkController(robot_facts_from_robot(robot), robot, config)
    kw = {} if scene is None else {"scene_config": scene}
    if carry_box_kg > 0:
        kw["carry_box_kg"] = carry_box_kg
    emu = Emulator(robot, course if isinstance(course, Course) else resolve(course), seed=seed, take_every=4, **kw)
    msg = bglcm.joint_command_t()
    msg.joint_order_hash = joint_order_hash(robot.joint_names)
    msg.num_joints = robot.n_joints
    inputs = InputsReader(emu).inputs

    op0 = OperatorRequest(nominal_speed=speed, yaw_rate=yaw_rate, carry=carry_box_kg > 0,
                          carry_kg=carry_box_kg)
    ctrl.reset(inputs(op0))
    # the daemon's post-check (bgloco.daemon.safety): a command it would veto is replaced by the
    # damping command here too, and recorded (log["vetoes"]: (t, why))
    safety = SafetyChecker(robot_facts_from_robot(robot))
    log = {"t": [], "x": [], "y": [], "z": [], "yaw": [], "vx_head": [], "v_des": [], "tilt": [],
           "v_err": [], "vx_est": [], "vx_true": [], "verdict": None, "early": 0, "late": 0, "qp_failed": 0, "vetoes": []}
    n = int(round(seconds / 0.002))
    try:
        for k in range(n):
            op = operator_at(k * 0.002) if operator_at else op0
            cmd = ctrl.step(inputs(op))
            est = ctrl.last_estimate
            if k % 5 == 0 and est is not None:   # BG_ESTIMATE's 100 Hz: the odometry frame's scans
                emu.note_estimate(est.t, est.p_WCoM, yaw_of(est.R_WB))
            why = safety.post_check(cmd, getattr(ctrl, "foot_targets", None))
            if why:
                log["vetoes"].append((k * 0.002, why))
                cmd = safety.veto(why)
            msg.seq, msg.mode = k, int(cmd.mode)
            msg.q_des, msg.qd_des = cmd.q_des.tolist(), cmd.qd_des.tolist()
            msg.kp, msg.kd, msg.tau_ff = cmd.kp.tolist(), cmd.kd.tolist(), cmd.tau_ff.tolist()
            assert emu.apply_command(bglcm.joint_command_t.decode(msg.encode()))
            emu.advance(4)
            # --- evaluation only (ground truth) ---
            qpos = emu.data.qpos
            R = pin.Quaternion(qpos[3], qpos[4], qpos[5], qpos[6]).toRotationMatrix()
            yaw = math.atan2(R[1, 0], R[0, 0])
            p_com, v_com = emu.com()
            log["t"].append(emu.t)
            log["x"].append(p_com[0])
            log["y"].append(p_com[1])
            log["z"].append(qpos[2])
            log["yaw"].append(yaw)
            log["tilt"].append(np.arccos(np.clip(R[2, 2], -1, 1)))
            log["vx_head"].append(v_com[0] * math.cos(yaw) + v_com[1] * math.sin(yaw))
            log["v_err"].append(float(np.linalg.norm(ctrl.last_estimate.v_WCoM - v_com)))
            log["vx_est"].append(float(ctrl.last_estimate.v_WCoM[0]))
            log["vx_true"].append(float(v_com[0]))
            dbg = ctrl.last_debug
            log["v_des"].append(dbg.action.v_des if dbg is not None and dbg.action is not None else 0.0)
            if dbg is not None:
                log["early"] += int(any(dbg.early))
                log["late"] += int(any(dbg.late))
            if ctrl.last_wbic is not None and ctrl.last_wbic.qp_status != 0:
                log["qp_failed"] += 1
            v = emu.judge_update()
            if v.status != judge_mod.RUNNING:
                log["verdict"] = v
                break
            if stop_x is not None and p_com[0] >= stop_x:
                break
    finally:
        ctrl.close()
    log["ctrl"] = ctrl
    for key in ("t", "x", "y", "z", "yaw", "vx_head", "v_des", "tilt", "v_err", "vx_est", "vx_true"):
        log[key] = np.array(log[key])
    return log


def speed_rms(log, t_from=2.0):
    """RMS of (forward CoM speed, 0.6 s moving average over a gait cycle) - commanded, from t_from."""
    v = log["vx_head"]
    w = 300  # 0.6 s at 2 ms
    if v.size < w + 10:
        return math.inf
    avg = np.convolve(v, np.ones(w) / w, mode="valid")
    t = log["t"][w - 1:]
    vd = log["v_des"][w - 1:]
    m = t >= t_from
    return float(np.sqrt(np.mean((avg[m] - vd[m]) ** 2)))


def _failed(log):
    v = log["verdict"]
    return v is not None and v.status == judge_mod.FAILURE


# ----------------------------------------------------------------------------- fast
def test_terrain_median_is_numpys():
    """walk._median (the fused terrain height's median, in the tick) equals np.median bit for bit."""
    from bgloco.daemon.walk import _median
    rng = np.random.default_rng(1)
    for _ in range(2000):
        v = rng.normal(0.0, 0.1, int(rng.integers(1, 11))).tolist()
        assert _median(v) == float(np.median(v))


def test_walk_controller_is_registered_controller():
    assert CONTROLLERS["walk"] == ("bgloco.daemon.walk", "WalkController")
    assert controller_factory("walk") is WalkController
    robot = _robot("tello")
    ctrl = WalkController(robot_facts_from_robot(robot), robot)
    try:
        assert isinstance(ctrl, Controller) and ctrl.name == "walk"
        assert ctrl.config.planner == "scripted"
    finally:
        ctrl.close()
    with pytest.raises(ValueError):
        WalkController(robot_facts_from_robot(robot), robot, WalkConfig(planner="nope"))


def test_walk_config_from_toml_and_env(tmp_path, monkeypatch):
    """The walk controller's typed config: TOML via $BGLOCO_WALK_CONFIG (unknown keys rejected),
    planner / MPC-worker overrides from the environment (the daemon's --planner to wire)."""
    from bgloco.daemon.walk import walk_config_from_env
    f = tmp_path / "walk.toml"
    f.write_text('planner = "scripted"\nmpc_period = 0.04\n[wbic]\nkp_swing = 300.0\n')
    monkeypatch.setenv("BGLOCO_WALK_CONFIG", str(f))
    monkeypatch.setenv("BGLOCO_WALK_MPC", "process")
    cfg = walk_config_from_env()
    assert cfg.mpc_period == 0.04 and cfg.wbic.kp_swing == 300.0 and cfg.mpc_worker == "process"
    assert cfg.planner == "scripted"
    f.write_text('plannr = "scripted"\n')
    with pytest.raises(Exception):
        walk_config_from_env()


def test_realtime_daemon_solves_the_mpc_in_the_worker(monkeypatch):
    """The daemon in real time builds the walk controller with the MPC worker process (a solve
    never runs inside a tick); lockstep keeps the synchronous solver; an explicit env wins."""
    import os

    from bgloco.daemon.app import controller_environment
    from bgloco.daemon.walk import walk_config_from_env
    env = {}
    controller_environment("lockstep", env)
    assert "BGLOCO_WALK_MPC" not in env
    env = {"BGLOCO_WALK_MPC": "sync"}
    controller_environment("realtime", env)
    assert env["BGLOCO_WALK_MPC"] == "sync"
    monkeypatch.setenv("BGLOCO_WALK_MPC", "")        # recorded, so the value set below is undone
    monkeypatch.delenv("BGLOCO_WALK_MPC")
    monkeypatch.delenv("BGLOCO_WALK_CONFIG", raising=False)
    assert walk_config_from_env().mpc_worker == "sync"
    controller_environment("realtime", os.environ)       # what daemon.app.run does
    assert walk_config_from_env().mpc_worker == "process"


def test_walk_config_layers_robot_tuning_under_the_env_file(tmp_path, monkeypatch):
    """robots/<name>/walk.toml under $BGLOCO_WALK_CONFIG: each layer sets only its keys; a partial
    table keeps WalkConfig's own defaults (not WbicConfig's / MpcSettings')."""
    from bgloco.daemon.walk import walk_config_from_env
    monkeypatch.delenv("BGLOCO_WALK_CONFIG", raising=False)
    monkeypatch.delenv("BGLOCO_WALK_PLANNER", raising=False)
    monkeypatch.delenv("BGLOCO_WALK_MPC", raising=False)
    robot_dir = tmp_path / "robot"
    robot_dir.mkdir()
    assert walk_config_from_env(robot_dir) == WalkConfig()          # no walk.toml: the defaults
    (robot_dir / "walk.toml").write_text('swing_clearance = 0.1\n[mpc]\ntoe_share = [0.2, 0.7]\n'
                                         '[wbic]\nkp_swing = 300.0\n')
    cfg = walk_config_from_env(robot_dir)
    d = WalkConfig()
    assert cfg.swing_clearance == 0.1 and cfg.mpc.toe_share == (0.2, 0.7) and cfg.wbic.kp_swing == 300.0
    assert cfg.mpc.q_v == d.mpc.q_v and cfg.wbic.kp_com == d.wbic.kp_com     # WalkConfig's defaults kept
    env = tmp_path / "env.toml"
    env.write_text('swing_clearance = 0.2\n[wbic]\nkd_swing = 30.0\n')
    monkeypatch.setenv("BGLOCO_WALK_CONFIG", str(env))
    cfg = walk_config_from_env(robot_dir)
    assert cfg.swing_clearance == 0.2 and cfg.wbic.kd_swing == 30.0 and cfg.wbic.kp_swing == 300.0
    assert cfg.mpc.toe_share == (0.2, 0.7)
    (robot_dir / "walk.toml").write_text('swing_clearence = 0.1\n')          # typo: rejected
    with pytest.raises(Exception):
        walk_config_from_env(robot_dir)
    # the committed robot files load
    for name in robots.names():
        walk_config_from_env(_robot(name).dir)


def _obs(x_c=0.0, v=0.5, vx=0.5):
    return PlannerObs(t=0.0, p_WC=np.array([x_c, 0.0, 0.6]), v_WC=np.array([vx, 0.0, 0.0]), yaw=0.0,
                      stance_left=Foothold([0.0, 0.1, 0.0], 0.0), stance_right=Foothold([0.0, -0.1, 0.0], 0.0),
                      v_nominal=v)


def _line(heights, res=0.05, x0=0.0):
    return HeightMapLine(np.array([x0, 0.0]), 0.0, res, np.array(heights, float), gap_below=-0.25)


def test_scripted_planner_nominal_flat():
    pl = ScriptedPlanner(0.06, 0.06)
    a = pl.plan(_obs(), _line(np.zeros(30)))
    assert a.gait == Gait.WALK and a.v_des == 0.5
    assert a.step_x_left == pytest.approx(0.45 * 0.5) and a.step_x_right == pytest.approx(0.75 * 0.5)
    # faster than commanded: steps further
    b = pl.plan(_obs(vx=0.8), _line(np.zeros(30)))
    assert b.step_x_left > a.step_x_left


def test_scripted_planner_never_steps_into_a_gap():
    """A gap under the nominal footholds: the feet move to solid ground with toe/heel margin."""
    h = np.zeros(40)
    h[4:8] = -1.0     # gap [0.175, 0.375) m: under the nominal left (0.225) and right (0.375)
    line = _line(h)
    pl = ScriptedPlanner(0.06, 0.06)
    a = pl.plan(_obs(), line)
    ps = patches(line, 0.0, 0.02, 0.25)
    for x in (a.step_x_left, a.step_x_right):
        assert not line.is_gap(x)
        for edge in (x - 0.06 - 0.03 + 1e-9, x + 0.06 + 0.03 - 1e-9):
            assert not line.is_gap(edge), (x, ps)
    assert pl.last_reason == "moved"


def test_scripted_planner_one_step_per_stair():
    """Stairs of 0.3 m treads from x = 0.3 m: both feet go to each tread's middle in turn."""
    res = 0.05
    xs = np.arange(60) * res
    h = np.where(xs < 0.275, 0.0, np.minimum(np.floor((xs - 0.275) / 0.3) + 1, 5) * 0.1)
    line = _line(h)
    pl = ScriptedPlanner(0.06, 0.06)
    a = pl.plan(_obs(x_c=0.05), line)
    assert pl.last_reason == "stair"
    mid1 = 0.275 + 0.15
    assert a.step_x_left == pytest.approx(mid1, abs=0.03) and a.step_x_right == a.step_x_left
    # standing on tread 1 (right foot at its middle): the next action goes to tread 2
    obs = replace(_obs(x_c=0.0), stance_right=Foothold([mid1, -0.1, 0.1], 0.0),
                  stance_left=Foothold([mid1, 0.1, 0.1], 0.0))
    b = pl.plan(obs, line)
    assert pl.last_reason == "stair"
    assert b.step_x_left == pytest.approx(0.3, abs=0.03)
    # on the last tread (x in [1.475, 1.775)), the top level beyond: both feet just past its edge
    mid5 = 0.275 + 4 * 0.3 + 0.15
    obs = replace(_obs(x_c=0.0), stance_right=Foothold([mid5, -0.1, 0.5], 0.0),
                  stance_left=Foothold([mid5, 0.1, 0.5], 0.0))
    h2 = np.where(xs < 1.775, h, 0.6)
    c = pl.plan(obs, _line(h2))
    assert pl.last_reason == "stair" and c.step_x_left == c.step_x_right
    edge = 1.775 - mid5
    assert edge + 0.06 + 0.03 <= c.step_x_left <= edge + 0.06 + 0.03 + 0.06


def _stairs_line(up=True):
    """Treads of 0.3 m from x = 0.3 m (0.1 m rise, up or down), on a 0.05 m line."""
    xs = np.arange(60) * 0.05
    k = np.where(xs < 0.275, 0.0, np.minimum(np.floor((xs - 0.275) / 0.3) + 1, 5))
    return _line((0.1 if up else -0.1) * k)


def test_scripted_planner_stair_spread_and_com_target():
    """Tello's stairs options: going up the left foot lands at the back of the tread and the right at
    its front (both fit with the edge margin); going down both at the middle; v_des brings the CoM
    over the new feet by the action's end, capped."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    cfg = ScriptedPlannerConfig(stair_spread=0.045, stair_com_target=True, stair_speed_max=0.7)
    pl = ScriptedPlanner(0.075, 0.075, cfg)
    x0, x1 = 0.275, 0.575                      # first tread
    a = pl.plan(_obs(x_c=0.05), _stairs_line(up=True))
    assert pl.last_reason == "stair" and a.gait == Gait.WALK
    assert a.step_x_left == pytest.approx(x0 + 0.075 + 0.03)          # back: heel + margin
    assert a.step_x_right == pytest.approx(x1 - 0.075 - 0.03)         # front: toe + margin
    assert a.v_des == pytest.approx((0.5 * (x0 + x1) - 0.05) / 0.6)
    b = pl.plan(_obs(x_c=0.05), _stairs_line(up=False))
    assert pl.last_reason == "stair"
    assert b.step_x_left == b.step_x_right == pytest.approx(0.5 * (x0 + x1), abs=0.03)
    assert b.v_des == pytest.approx((b.step_x_left - 0.05) / 0.6)
    # standing on tread 1 with the CoM 0.3 m behind: the next tread, v_des capped
    mid1 = 0.5 * (x0 + x1)
    obs = replace(_obs(x_c=mid1 - 0.3), stance_right=Foothold([mid1, -0.1, 0.1], 0.0),
                  stance_left=Foothold([mid1, 0.1, 0.1], 0.0))
    c = pl.plan(obs, _stairs_line(up=True))
    assert pl.last_reason == "stair" and c.step_x_left == pytest.approx(0.3 - 0.045, abs=0.03)
    assert c.v_des == pytest.approx(0.7)
    # the defaults keep the old rule (both feet at the middle, v = x / 0.6 s)
    d = ScriptedPlanner(0.075, 0.075).plan(_obs(x_c=0.05), _stairs_line(up=True))
    assert d.step_x_left == d.step_x_right == pytest.approx(0.5 * (x0 + x1), abs=0.03)
    assert d.v_des == pytest.approx(min(d.step_x_left / 0.6, 0.6))


def test_patches_merge_noise_cuts_of_flat_ground():
    """A noise spike between two samples cuts flat ground into patches (a short one reads as a tread);
    with merge_tol the pieces of one level are one patch again, real steps stay cut."""
    h = np.zeros(40)
    h[9], h[10] = -0.011, 0.011       # two noisy samples: |dh| > flat_tol between them
    line = _line(h)
    assert len(patches(line, 0.0, 0.02, 0.25)) == 2
    ps = patches(line, 0.0, 0.02, 0.25, merge_tol=0.02)
    assert len(ps) == 1 and ps[0].x0 == -math.inf and ps[0].x1 == math.inf and ps[0].z == 0.0
    st = patches(_stairs_line(), 0.0, 0.02, 0.25, merge_tol=0.02)
    assert [round(p.z, 3) for p in st] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    gap = np.zeros(40)
    gap[8:12] = -1.0                  # a gap is never merged
    assert [p.gap for p in patches(_line(gap), 0.0, 0.02, 0.25, merge_tol=0.02)] == [False, True, False]


def test_patches_cut_a_gap_where_the_line_places_its_edges():
    """HeightMapLine.edges (a gap's edges read finer than the samples, TerrainMemory): patches cut
    there, not at the samples' cell boundary (b - 1/2) res; the other cuts and the heights are the
    line's; a line without edges keeps the cell boundaries."""
    h = np.zeros(30)
    h[10:16] = -1.0
    h[22:] = 0.1                                      # a 10 cm step up: no gap edge given for it
    grid = patches(_line(h), 0.0, 0.02, 0.25)
    assert [grid[1].x0, grid[1].x1, grid[2].x0, grid[2].x1] == pytest.approx([0.475, 0.775, 0.775, 1.075])
    fine = HeightMapLine(np.array([0.0, 0.0]), 0.0, 0.05, h, gap_below=-0.25, edges=((10, 0.4893), (16, 0.7612)))
    ps = patches(fine, 0.0, 0.02, 0.25)
    assert [p.gap for p in ps] == [p.gap for p in grid] == [False, True, False, False]
    assert [p.z for p in ps] == [p.z for p in grid]
    assert (ps[0].x1, ps[1].x0, ps[1].x1, ps[2].x0) == (0.4893, 0.4893, 0.7612, 0.7612)
    assert ps[2].x1 == grid[2].x1 == pytest.approx(1.075)


def test_patches_split_an_edge_sample_between_its_two_levels():
    """A height-map sample straddling a stair edge reads a height between the two treads (the cell saw
    part of each, or the fused median mixed them): it is no 5 cm tread of its own. The edge goes
    through its middle, the treads keep their heights, and the stairs rule steps onto the next tread's
    middle (with the sliver as the "next patch" no foot fitted on it, and the planner moved the foot
    instead: a foot skipped a tread going down). A real one-sample bump (higher than both
    neighbours) stays a patch."""
    clean = _stairs_line(up=False)
    h = clean.heights.copy()
    edges = [5, 11, 17, 23, 29]                       # last sample of each tread but the last
    for i in edges:
        h[i] = 0.5 * (h[i] + h[i + 1])
    line = _line(h)
    ps = patches(line, 0.0, 0.02, 1.0)               # gap_depth 1 m: every tread solid (an edge
    ref = patches(clean, 0.0, 0.02, 1.0)             # sample next to a gap stays its own patch)
    assert [round(p.z, 3) for p in ps] == [round(p.z, 3) for p in ref] == [0.0, -0.1, -0.2, -0.3, -0.4, -0.5]
    assert [p.x1 for p in ps[:-1]] == pytest.approx([i * 0.05 for i in edges])
    assert all(a.x1 == b.x0 for a, b in zip(ps, ps[1:]))
    pl = ScriptedPlanner(0.075, 0.075)
    a = pl.plan(_obs(x_c=0.05), line)
    assert pl.last_reason == "stair"
    assert a.step_x_left == a.step_x_right == pytest.approx(0.5 * (0.25 + 0.55))
    bump = np.zeros(40)
    bump[10] = 0.05
    assert [round(p.z, 3) for p in patches(_line(bump), 0.0, 0.02, 0.25)] == [0.0, 0.05, 0.0]


def test_scripted_planner_first_stair_step_from_a_level_goes_to_the_edge():
    """stair_first_step_max: from a level, a step onto the first tread longer than it becomes a step of
    both feet to the level's edge (toe + margin before it); the next action then steps onto the tread
    from there. Off (0) or within the limit: the tread's middle as before; on a tread it never applies."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    line = _stairs_line(up=False)                    # first tread [0.275, 0.575), middle 0.425
    on = ScriptedPlanner(0.075, 0.075, ScriptedPlannerConfig(stair_first_step_max=0.32))
    a = on.plan(_obs(x_c=0.05), line)
    edge = 0.275 - 0.075 - 0.03
    assert on.last_reason == "stair_approach"
    assert a.step_x_left == a.step_x_right == pytest.approx(edge)
    assert on._fits(patches(line, 0.0, 0.02, 0.25), a.step_x_left)
    off = ScriptedPlanner(0.075, 0.075)
    b = off.plan(_obs(x_c=0.05), line)
    assert off.last_reason == "stair" and b.step_x_left == pytest.approx(0.425)
    # from the edge the step onto the tread is short: the middle
    at_edge = replace(_obs(x_c=0.0), stance_right=Foothold([edge, -0.1, 0.0], 0.0),
                      stance_left=Foothold([edge, 0.1, 0.0], 0.0))
    c = on.plan(at_edge, line)
    assert on.last_reason == "stair" and c.step_x_left == pytest.approx(0.425 - edge)
    # standing on tread 1, the next tread (0.3 m) is taken whatever the limit
    mid1 = 0.425
    on_tread = replace(_obs(x_c=0.0), stance_right=Foothold([mid1, -0.1, -0.1], 0.0),
                       stance_left=Foothold([mid1, 0.1, -0.1], 0.0))
    d = ScriptedPlanner(0.075, 0.075, ScriptedPlannerConfig(stair_first_step_max=0.2)).plan(on_tread, line)
    assert d.step_x_left == pytest.approx(0.3)


def test_com_height_window_ramps_the_ground_reference_over_stairs():
    """WalkConfig.com_height_window: the MPC's ground height is the planned support height averaged
    over the window: a ramp through a step-up (between the old and new level, rising), the support
    height itself on level ground or with the window off."""
    from types import SimpleNamespace

    from bgloco.daemon.schedule import ContactSchedule
    sch = ContactSchedule(Foothold([0, 0.1, 0], 0.0), Foothold([0, -0.1, 0], 0.0), 0.0)
    a = BgAction(0.5, 0.3, 0.3, Gait.WALK)
    for k in range(3):                # one stair per action: both feet 0.1 m higher each time
        z = 0.1 * (k + 1)
        sch.append(a, Foothold([0.3 * (k + 1), 0.1, z], 0.0), Foothold([0.3 * (k + 1), -0.1, z], 0.0))
    tk = np.linspace(0.6, 1.1, 11)
    win = sch.window(tk)
    fake = SimpleNamespace(config=WalkConfig(com_height_window=0.6), schedule=sch, _zoff=0.0)
    g = WalkController._ground_ref(fake, tk, win)
    assert np.all(np.diff(g) >= -1e-9) and g[-1] > g[0]
    assert np.all(g <= np.max(win.support_z) + 1e-9) and np.all(g >= 0.0)
    assert np.max(np.abs(g - win.support_z)) > 0.02             # smoother than the steps
    off = SimpleNamespace(config=WalkConfig(), schedule=sch, _zoff=0.0)
    np.testing.assert_array_equal(WalkController._ground_ref(off, tk, win), win.support_z)
    flat = ContactSchedule(Foothold([0, 0.1, 0], 0.0), Foothold([0, -0.1, 0], 0.0), 0.0)
    flat.append(a, Foothold([0.3, 0.1, 0], 0.0), Foothold([0.3, -0.1, 0], 0.0))
    fake_flat = SimpleNamespace(config=WalkConfig(com_height_window=0.6), schedule=flat, _zoff=0.0)
    np.testing.assert_allclose(WalkController._ground_ref(fake_flat, tk, flat.window(tk)), 0.0, atol=1e-12)
    # the rule per boundary, written out (support heights sampled every half knot over the queue,
    # their mean within w/2 where they span over 3 cm, minus the step drop going up): the tick's
    # vectorised form gives the same numbers bit for bit, up and down a flight
    for k in range(3):
        z = 0.3 - 0.1 * (k + 1)
        sch.append(a, Foothold([0.9 + 0.3 * (k + 1), 0.1, z], 0.0), Foothold([0.9 + 0.3 * (k + 1), -0.1, z], 0.0))
    cfg = WalkConfig(com_height_window=0.6, com_height_drop_step=0.03)
    fake = SimpleNamespace(config=cfg, schedule=sch, _zoff=0.0)
    for t0 in np.arange(0.0, 3.0, 0.037):
        tk = np.concatenate([[t0], np.arange(math.ceil(t0 / 0.05 + 1e-9) * 0.05, t0 + 0.5 - 0.01, 0.05), [t0 + 0.5]])
        win = sch.window(tk)
        ts = np.arange(tk[0] - 0.3 + 0.0125, tk[-1] + 0.3, 0.025)
        zs = np.full(ts.size, np.nan)
        for i, t_s in enumerate(ts):
            c = sch.contact_at(t_s)
            if c.any():
                zs[i] = float(sch.contact_points_W(t_s)[c, 2].mean())
        want = np.array(win.support_z, float)
        for k, t in enumerate(tk):
            near = zs[np.isfinite(zs) & (np.abs(ts - t) <= 0.3)]
            if near.size and float(near.max() - near.min()) > 0.03:
                step = min(max((float(near[-1] - near[0]) - 0.03) / 0.02, 0.0), 1.0)
                want[k] = float(near.mean()) - 0.03 * step
        np.testing.assert_array_equal(WalkController._ground_ref(fake, tk, win), want)


def test_terrain_memory_fuses_scans_by_median():
    """A height is the median of the nearest samples of the `fuse` newest scans covering the
    point: on flat ground read by noisy scans (5 mm, the harness's) its RMS error is under 0.65
    of one scan's (median of 10: about 2 mm against 5); a step reads its level; a gap (NaN) in
    the newest scan stays a gap; fuse=1 is the newest scan's own sample; outside every scan the
    newest line's end holds."""
    rng = np.random.default_rng(3)
    one, fused = TerrainMemory(2.0), TerrainMemory(2.0, fuse=10)
    for k in range(40):                                   # 1 s of scans at 40 Hz, moving 0.3 m/s
        ox = 0.0075 * k
        xs = ox + 0.05 * np.arange(30)
        h = np.where(xs < 1.0, 0.0, 0.1) + 0.005 * rng.standard_normal(30)
        line = HeightMapLine(np.array([ox, 0.0]), 0.0, 0.05, h)
        one.add(0.025 * k, line)
        fused.add(0.025 * k, line)
    pts = np.linspace(0.3, 0.95, 60)
    rms_one = math.sqrt(np.mean([one.height_at_xy(x, 0.0) ** 2 for x in pts]))
    rms_fused = math.sqrt(np.mean([fused.height_at_xy(x, 0.0) ** 2 for x in pts]))
    assert 3.5e-3 < rms_one < 7e-3 and rms_fused < 0.65 * rms_one, (rms_one, rms_fused)
    assert abs(fused.height_at_xy(1.2, 0.0) - 0.1) < 2.5e-3       # on the step
    newest = one.newest
    assert one.height_at_xy(0.5, 0.0) == newest.height_at(newest.along(0.5, 0.0))
    assert fused.height_at_xy(5.0, 0.0) == newest.heights[-1]          # past every scan: the end
    h = np.zeros(30)
    h[10:14] = np.nan
    fused.add(1.0, HeightMapLine(np.array([0.3, 0.0]), 0.0, 0.05, h))
    assert math.isnan(fused.height_at_xy(0.3 + 0.05 * 11, 0.0))        # the newest scan's gap
    with pytest.raises(ValueError, match="fuse = 0"):
        TerrainMemory(2.0, fuse=0)


def test_terrain_memory_vector_reads_and_the_planner_line_are_fused():
    """`heights_at_xy` gives `height_at_xy`'s value at every point (scans along two headings, NaNs,
    fuse 1, 3 and 10, points inside, between and outside the scans); `line_for` carries the fused
    heights ahead as well as behind: on flat ground read by noisy scans the scripted planner's
    patch rule (|dh| <= flat_tol 2 cm between neighbours) finds one flat patch in the line, where
    one raw scan (5 mm noise) is cut into several."""
    from bgloco.daemon.planner import ScriptedPlannerConfig
    rng = np.random.default_rng(5)
    for fuse in (1, 3, 10):
        mem = TerrainMemory(2.0, fuse=fuse)
        for k in range(30):
            yaw = 0.0 if k < 15 else 0.3
            h = 0.01 * rng.standard_normal(25)
            h[rng.random(25) < 0.1] = np.nan
            mem.add(0.025 * k, HeightMapLine(np.array([0.01 * k, 0.002 * k]), yaw, 0.05, h))
        x, y = rng.uniform(-0.5, 1.8, 400), rng.uniform(-0.3, 0.5, 400)
        vec = mem.heights_at_xy(x, y)
        one = np.array([mem.height_at_xy(a, b) for a, b in zip(x, y)])
        np.testing.assert_array_equal(vec, one)
    # lines dropped as they age and lines of growing size (the rows are compacted and widened)
    mem = TerrainMemory(0.3, fuse=3)
    for k in range(120):
        n = 20 + k // 10
        mem.add(0.025 * k, HeightMapLine(np.array([0.01 * k, 0.0]), 0.1 * math.sin(k), 0.05,
                                         0.01 * rng.standard_normal(n)))
        if k % 7 == 0:
            x, y = rng.uniform(0.0, 2.5, 50), rng.uniform(-0.2, 0.2, 50)
            np.testing.assert_array_equal(mem.heights_at_xy(x, y),
                                          [mem.height_at_xy(a, b) for a, b in zip(x, y)])
    assert len(mem._lines) == 13
    flat_tol = ScriptedPlannerConfig().flat_tol
    mem = TerrainMemory(2.0, fuse=10)
    cuts_raw = cuts_fused = 0
    for k in range(200):                                   # 5 s of scans at 40 Hz, 0.5 m/s
        ox = 0.0125 * k
        line = HeightMapLine(np.array([ox, 0.0]), 0.0, 0.05, 0.005 * rng.standard_normal(40))
        mem.add(0.025 * k, line)
        if k >= 10:
            fl = mem.line_for(ox + 0.2, 0.0, 1.0)
            assert fl.heights.size >= line.heights.size
            cuts_raw += int((np.abs(np.diff(line.heights)) > flat_tol).any())
            cuts_fused += int((np.abs(np.diff(fl.heights[-line.heights.size:])) > flat_tol).any())
    assert cuts_raw > 20 and cuts_fused == 0, (cuts_raw, cuts_fused)


def test_schedule_drop_after_and_retarget_last():
    """Re-planning support: actions not started yet can be dropped, the last one's foot re-placed."""
    from bgloco.daemon.schedule import ContactSchedule
    sch = ContactSchedule(Foothold([0, 0.1, 0], 0.0), Foothold([0, -0.1, 0], 0.0), 0.0)
    a = BgAction(0.3, 0.1, 0.2, Gait.WALK)
    for k in range(3):
        sch.append(a, Foothold([0.1 * (2 * k + 1), 0.1, 0], 0.0), Foothold([0.2 * (k + 1), -0.1, 0], 0.0))
    assert sch.drop_after(0.7) == 1 and len(sch.entries) == 2 and sch.t_end == pytest.approx(1.2)
    e = sch.retarget_last(1, Foothold([0.5, -0.2, 0.0], 0.3))
    assert e.target[1].p_W[0] == 0.5 and sch.last_footholds()[1].yaw == 0.3
    assert sch.last_footholds()[0].p_W[0] == pytest.approx(0.3)          # left untouched
    # the right foot's swing in the last entry now ends at the new foothold
    assert sch.swing_phase(1, 0.95).target.p_W[1] == -0.2


def test_swing_yaw_row_jacobian_and_drift_match_finite_differences():
    """SwingFootTask(control_yaw=True): the heading row's J and Jdv against finite differences of
    the foot heading along q(t) = q0 (+) (v t + a t^2/2)."""
    from bgloco.daemon.tasks import SwingFootTask, update_kinematics, wbc_model_from_robot
    robot = _robot("tello")
    wbc = wbc_model_from_robot(robot)
    model = wbc.model
    data = model.createData()
    i_toe, i_heel = wbc.foot_points["left"]
    task = SwingFootTask(model, wbc.contact_frame_ids[i_toe], wbc.contact_frame_ids[i_heel], 1.0, 1.0, "s",
                         control_yaw=True)
    rng = np.random.default_rng(3)
    q0 = pin.integrate(model, np.array(robot.q_pin_nominal), 0.2 * rng.standard_normal(model.nv))
    v = rng.standard_normal(model.nv)
    a = rng.standard_normal(model.nv)

    def heading(q):
        pin.framesForwardKinematics(model, data, q)
        d = data.oMf[task.toe].translation - data.oMf[task.heel].translation
        return math.atan2(d[1], d[0])

    update_kinematics(model, data, q0, v, np.zeros(model.nv))
    task.set_target(np.zeros(3), yaw_des=0.0)
    task.update(data, q0, v)
    J4, Jdv4 = task.J[4].copy(), task.Jdv[4]
    h = 1e-4
    qt = lambda t: pin.integrate(model, q0, v * t + 0.5 * a * t * t)  # noqa: E731
    th = [heading(qt(k * h)) for k in (-1, 0, 1)]
    dth = (th[2] - th[0]) / (2 * h)
    ddth = (th[2] - 2 * th[1] + th[0]) / (h * h)
    # along this curve the joint acceleration is a (+ Lie-group terms of the base, second order)
    assert dth == pytest.approx(J4 @ v, rel=1e-4, abs=1e-6)
    assert ddth == pytest.approx(J4 @ a + Jdv4, rel=2e-3, abs=2e-3)
    assert task.e[4] == pytest.approx(math.remainder(-th[1], 2 * math.pi), abs=1e-9)


def test_mpc_worker_freezes_its_start_up_heap_before_its_loop():
    """The MPC worker's loop (run here in this process over a pipe) moves the heap it has by then
    (modules, the QP pool) out of the cyclic collector's generations before the first request, as the
    daemon does before its loop: a full collection during a solve then scans only what was made
    since (unfrozen: solves of 14-20 ms at each full collection of a large heap)."""
    import gc
    import threading
    from multiprocessing import Pipe

    from bgloco.daemon.mpc_worker import _worker_main
    model = _tello_mpc_model()
    gc.unfreeze()
    assert gc.get_freeze_count() == 0
    ours, theirs = Pipe()
    th = threading.Thread(target=_worker_main, args=(theirs, model), daemon=True)
    th.start()
    try:
        ours.send("reset")                 # handled inside the loop: the freeze came before it
        ours.send(None)
        th.join(30.0)
        assert not th.is_alive()
        assert gc.get_freeze_count() > 1000
    finally:
        gc.unfreeze()


def _tello_mpc_model():
    """The MPC model of Tello's single rigid body, as the walk controller builds it (tests of the solvers)."""
    from bgloco.daemon.mpc import MpcSettings
    from bgloco.daemon.mpc_worker import MpcModel
    srbd = _robot("tello").srbd
    return MpcModel(float(srbd.mass), tuple(np.asarray(srbd.I_C_B).ravel()), 0.6, 0.0, 300.0, MpcSettings())


def _standing_request(solver):
    """request(t0): an MPC request for Tello standing still on its two start footholds, the window
    on `solver`'s knots from t0."""
    from bgloco.daemon.mpc import SrbState, make_reference
    from bgloco.daemon.mpc_worker import MpcRequest
    from bgloco.daemon.schedule import ContactSchedule
    sch = ContactSchedule(Foothold([0, 0.126, 0], 0.0), Foothold([0, -0.126, 0], 0.0), 0.1)
    state = SrbState([0.0, 0.0, 0.6], np.eye(3), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def request(t0):
        tk = solver.knot_times(t0)
        win = sch.window(tk)
        return MpcRequest(t0, state, win, make_reference(tk, state, win.v_des, 0.0, 0.6, win.support_z))
    return request


def test_process_worker_gives_the_same_plan_as_the_tick():
    """The worker process solves the same request to the same plan as the synchronous solver, to
    the solver's accuracy: not bitwise, since two solves of one request in ONE process differ too
    on some machines (AMD EPYC: 10 against 13 proxsuite iterations, forces 1.4e-3 N and CoM
    2e-7 m apart; the cause, likely a memory-layout-dependent path in the linear algebra, is not
    pinned down). A worker with another model or request is off by newtons and centimetres."""
    from bgloco.daemon.mpc import SrbState, make_reference
    from bgloco.daemon.mpc_worker import MpcRequest, ProcessMpc, SyncMpc
    from bgloco.daemon.schedule import ContactSchedule
    srbd = _robot("tello").srbd
    model = _tello_mpc_model()
    sync, proc = SyncMpc(model), ProcessMpc(model)
    try:
        sch = ContactSchedule(Foothold([0, 0.126, 0], 0.0), Foothold([0, -0.126, 0], 0.0), 0.1)
        sch.append(BgAction(0.3, 0.1, 0.2, Gait.WALK), Foothold([0.1, 0.126, 0], 0.0), Foothold([0.2, -0.126, 0], 0.0))
        state = SrbState([0.0, 0.0, 0.6], np.eye(3), [0.1, 0.0, 0.0], [0.0, 0.0, 0.0])
        tk = sync.knot_times(0.03)
        np.testing.assert_array_equal(tk, proc.knot_times(0.03))
        win = sch.window(tk)
        req = MpcRequest(0.03, state, win, make_reference(tk, state, win.v_des, 0.0, 0.6, win.support_z))
        sync.submit(req)
        a = sync.poll()
        assert proc.submit(req) and not proc.submit(req)        # one request in flight at a time
        b = proc.wait(30.0)
        assert a is not None and b is not None and b.status == a.status == "solved"
        mg = float(srbd.mass) * 9.81
        np.testing.assert_allclose(b.f_W, a.f_W, rtol=0.0, atol=1e-4 * mg)     # 0.018 N for Tello
        np.testing.assert_allclose(b.p_WC, a.p_WC, rtol=0.0, atol=1e-5)
        assert not proc.busy and proc.poll() is None
    finally:
        proc.close()


def test_process_worker_says_ready_and_a_reset_never_waits_for_the_answer_in_flight():
    """The worker's start-up can be waited for before a loop (`wait_ready`); a reset with a request
    in flight returns at once, and the answer to that request is dropped on arrival: the next
    plan is the one asked for after the reset."""
    from bgloco.daemon.mpc_worker import ProcessMpc
    proc = ProcessMpc(_tello_mpc_model())
    try:
        request = _standing_request(proc)
        assert proc.wait_ready(30.0)
        assert proc.submit(request(0.02))
        proc.reset()                                    # the answer to t0 = 0.02 is still coming
        assert not proc.busy
        assert proc.submit(request(0.04))
        plan = proc.wait(30.0)
        assert plan is not None and plan.t0 == pytest.approx(0.04)
        assert not proc.busy and proc.poll() is None
    finally:
        proc.close()


def test_delayed_mpc_hands_its_plan_out_as_the_worker_does():
    """`DelayedMpc` (lockstep runs of the real-time code path): asynchronous, one request in
    flight (a second is refused while busy), the plan (the synchronous solver's, bit for bit) at
    the `release`-th poll and not before, a reset drops the one in flight; a walk controller
    with `mpc_worker = "delayed"` uses it and walks 2 s of flat ground from it."""
    from bgloco.daemon.mpc_worker import DelayedMpc, SyncMpc
    model = _tello_mpc_model()
    delayed, sync = DelayedMpc(model), SyncMpc(model)
    request = _standing_request(sync)
    assert delayed.asynchronous and not delayed.busy and delayed.poll() is None
    assert delayed.submit(request(0.02)) and delayed.busy
    assert not delayed.submit(request(0.04))          # one in flight
    assert delayed.poll() is None and delayed.busy    # poll 1 of 2
    plan = delayed.poll()
    sync.submit(request(0.02))
    want = sync.poll()
    assert plan is not None and plan.t0 == 0.02 and not delayed.busy
    np.testing.assert_array_equal(plan.f_W, want.f_W)
    assert delayed.poll() is None
    assert delayed.submit(request(0.06))
    delayed.reset()                                    # dropped
    assert not delayed.busy and delayed.poll() is None and delayed.poll() is None
    with pytest.raises(ValueError, match="release = 0"):
        DelayedMpc(model, release=0)
    from bgloco.daemon.walk import walk_config_from_env
    robot = _robot("tello")
    cfg = replace(walk_config_from_env(robot.dir), mpc_worker="delayed")
    ctrl = WalkController(robot_facts_from_robot(robot), robot, cfg)
    assert type(ctrl.mpc) is DelayedMpc and ctrl.mpc.asynchronous
    ctrl.close()
    log = run_walking("tello", 2.0, speed=0.3, config=cfg)
    assert not _failed(log), log["verdict"]
    assert log["x"][-1] - log["x"][0] > 0.2


class _LateMpc:
    """An asynchronous MPC (as the worker process is) whose answers come only when released."""

    asynchronous = True

    def __init__(self, sync):
        self.sync, self.error, self.busy, self.released = sync, None, False, False

    def knot_times(self, t0):
        return self.sync.knot_times(t0)

    def wait_ready(self, timeout=0.0):
        return True

    def reset(self):
        self.sync.reset()
        self.busy = False

    def submit(self, req):
        if self.busy:
            return False
        self.sync.submit(req)
        self.busy = True
        return True

    def poll(self):
        if not (self.busy and self.released):
            return None
        self.busy = False
        return self.sync.poll()

    def close(self):
        pass


def test_walk_controller_stands_until_the_first_plan_of_an_asynchronous_mpc_arrives():
    """Real time: `reset` runs inside a tick, so it only asks the worker for the first plan. The
    ticks before it arrives are commanded (ACTIVE, not damping): the WBIC holds the body with the
    weight on the feet; the plan, once in, is used."""
    robot = _robot("tello")
    ctrl = WalkController(robot_facts_from_robot(robot), robot, None)
    emu = Emulator(robot, resolve("flat"), seed=0, take_every=4)
    inputs = InputsReader(emu).inputs
    msg = bglcm.joint_command_t()
    msg.joint_order_hash = joint_order_hash(robot.joint_names)
    msg.num_joints = robot.n_joints
    try:
        ctrl.mpc = _LateMpc(ctrl.mpc)
        assert ctrl.prepare() < 1.0
        op = OperatorRequest(nominal_speed=0.5)
        ctrl.reset(inputs(op))
        assert ctrl.plan is None and ctrl.mpc.busy
        z0 = float(emu.com()[0][2])
        mg = ctrl.mass * 9.81
        for k in range(25):                         # 50 ms without a plan
            cmd = ctrl.step(inputs(op))
            assert cmd.mode == CommandMode.ACTIVE, k
            assert ctrl.plan is None
            f = ctrl.last_wbic.f_W
            assert ctrl.last_wbic.qp_status == 0
            assert float(f[:, 2].sum()) == pytest.approx(mg, rel=0.15), k
            msg.seq, msg.mode = k, int(cmd.mode)
            msg.q_des, msg.qd_des = cmd.q_des.tolist(), cmd.qd_des.tolist()
            msg.kp, msg.kd, msg.tau_ff = cmd.kp.tolist(), cmd.kd.tolist(), cmd.tau_ff.tolist()
            assert emu.apply_command(bglcm.joint_command_t.decode(msg.encode()))
            emu.advance(4)
        assert abs(float(emu.com()[0][2]) - z0) < 0.01          # it stood: the CoM within 1 cm
        ctrl.mpc.released = True
        ctrl.step(inputs(op))
        assert ctrl.plan is not None
    finally:
        ctrl.close()


class _NextTickMpc(_LateMpc):
    """An asynchronous MPC whose plan comes in the tick after its request was sent (as the
    worker's does in real time: it solves in the idle time after the tick); records when each
    request was sent."""

    def __init__(self, sync):
        super().__init__(sync)
        self.sent, self.tick = [], 0

    def submit(self, req):
        self.sent.append((self.tick, req.t0))
        self._due = self.tick + 1
        return super().submit(req)

    def poll(self):
        self.released = self.busy and self.tick >= self._due
        return super().poll()


def test_real_time_plan_work_is_one_slice_per_tick():
    """Real time (an asynchronous MPC): the plan work after the command is cut into slices, one
    per tick (`WalkController._plan_ahead`): no tick does two of a planner query, its footholds,
    the MPC request's contact window and a read of the planner's terrain line; each request
    goes from the estimate of the tick that finishes it and is sent at that tick's end (its plan
    no older for the slices); the queue always covers the next `SLICE_COVER` s,
    every request covers the MPC horizon, and Tello walks 3 s on flat ground from it."""
    from bgloco.daemon import walk as walk_mod
    robot = _robot("tello")
    ctrl = WalkController(robot_facts_from_robot(robot), robot, None)
    emu = Emulator(robot, resolve("flat"), seed=0, take_every=4)
    inputs = InputsReader(emu).inputs
    work = []                                     # (tick, what) of the heavy pieces
    tick = [0]

    def tap(obj, name, what):
        f = getattr(obj, name)

        def g(*a, **k):
            work.append((tick[0], what))
            return f(*a, **k)
        setattr(obj, name, g)

    tap(ctrl.planner, "plan", "query")
    tap(ctrl, "_footholds", "footholds")
    read = ctrl.terrain.line_for

    def line_for(x, y, ahead):
        if not ctrl.terrain.line_ready(x, y):
            work.append((tick[0], "line"))         # the planner's terrain line read (not cached)
        return read(x, y, ahead)
    ctrl.terrain.line_for = line_for
    tap(ctrl, "_window_with_measured_stance", "window")
    built, windows = [], []
    make = walk_mod.MpcRequest

    t0s, times = [], {}

    def request(*a, **k):
        req = make(*a, **k)
        built.append(tick[0])
        t0s.append(req.t0)
        windows.append(req.window)
        return req
    msg = bglcm.joint_command_t()
    msg.joint_order_hash = joint_order_hash(robot.joint_names)
    msg.num_joints = robot.n_joints
    try:
        ctrl.mpc = _NextTickMpc(ctrl.mpc)
        walk_mod.MpcRequest = request
        op = OperatorRequest(nominal_speed=0.4)
        ctrl.reset(inputs(op))
        t_first = ctrl.schedule.entries[0].t_start
        x0 = float(emu.com()[0][0])
        started = None                           # the first tick after the first action started
        for k in range(1, 1501):                  # 3 s
            tick[0] = ctrl.mpc.tick = k
            inp = inputs(op)
            times[k] = inp.t
            if started is None and inp.t > t_first:
                started = k
            cmd = ctrl.step(inp)
            assert ctrl.fault is None, (k, ctrl.fault)
            assert ctrl.schedule.covers(inp.t, walk_mod.SLICE_COVER), k
            msg.seq, msg.mode = k, int(cmd.mode)
            msg.q_des, msg.qd_des = cmd.q_des.tolist(), cmd.qd_des.tolist()
            msg.kp, msg.kd, msg.tau_ff = cmd.kp.tolist(), cmd.kd.tolist(), cmd.tau_ff.tolist()
            assert emu.apply_command(bglcm.joint_command_t.decode(msg.encode()))
            emu.advance(4)
    finally:
        walk_mod.MpcRequest = make
        ctrl.close()
    per_tick = {}
    for k, what in work:
        per_tick.setdefault(k, []).append(what)
    assert len(built) > 60 and sum(w == "query" for _, w in work) > 10
    for k, whats in per_tick.items():
        if k < started:
            continue       # reset, and re-plans before the first action starts: nothing queued is
                           # running (all dropped), so the queue is rebuilt in one tick
        assert not ("query" in whats and "window" in whats), (k, whats)
        assert not ("query" in whats and "footholds" in whats), (k, whats)
        assert not ("line" in whats and ("window" in whats or "query" in whats)), (k, whats)
        assert whats.count("line") <= 1, (k, whats)
    # requests: each built over two ticks (the window, then the rest) and, when periodic, sent
    # at the end of the next one
    sent = dict(ctrl.mpc.sent)
    fresh = [k for k, t0 in zip(built, t0s) if sent.get(k) == t0 == times.get(k)]
    assert len(fresh) >= len(built) - 1, (len(fresh), len(built))      # all but the reset's
    assert all(w.covered for w in windows)
    assert float(emu.com()[0][0]) - x0 > 0.8
    assert float(emu.com()[0][2]) > 0.4          # standing: no fall


def test_carried_box_is_in_the_walk_controllers_model_and_mpc():
    """The operator's carry_kg: half the box at each hand frame of the controller's own model
    (total mass +kg, the CoM moved towards the hands), the MPC's body as heavy; put down, the
    model is the robot's again; the model `robots.load` shares is never changed."""
    robot = _robot("tello")
    ctrl = WalkController(robot_facts_from_robot(robot), robot, None)
    try:
        model, q = ctrl.wbc.model, np.array(robot.q_pin_nominal)
        m0 = sum(i.mass for i in model.inertias)
        com0 = pin.centerOfMass(model, model.createData(), q).copy()
        hands = pin.Data(model)
        pin.framesForwardKinematics(model, hands, q)
        p_hands = np.mean([hands.oMf[f].translation for f in ctrl.wbc.hand_frame_ids], axis=0)
        ctrl._carry(2.0)
        assert sum(i.mass for i in model.inertias) == pytest.approx(m0 + 2.0)
        com = pin.centerOfMass(model, model.createData(), q)
        np.testing.assert_allclose(com, (m0 * com0 + 2.0 * p_hands) / (m0 + 2.0), atol=1e-12)
        assert ctrl.mass == pytest.approx(m0 + 2.0) and ctrl._mass_props[0] == pytest.approx(m0 + 2.0)
        assert sum(i.mass for i in robot.pin_model.inertias) == pytest.approx(m0)   # the shared one
        ctrl._carry(0.0)
        assert sum(i.mass for i in model.inertias) == pytest.approx(m0)
        np.testing.assert_allclose(pin.centerOfMass(model, model.createData(), q), com0, atol=1e-12)
        assert ctrl._mass_props[0] == pytest.approx(robot.srbd.mass)
        np.testing.assert_allclose(ctrl._mass_props[1], np.asarray(robot.srbd.I_C_B).ravel(), atol=1e-12)
    finally:
        ctrl.close()


def test_tello_steps_and_walks_slowly_from_estimated_state():
    """Tello walks 2.5 s at 0.3 m/s on flat ground in MuJoCo: no fall, moves forward, upright,
    contact sequence follows the 0.6 s walk gait; no command the daemon's safety check vetoes."""
    log = run_walking("tello", 2.5, speed=0.3)
    assert not _failed(log), log["verdict"]
    assert not log["vetoes"], log["vetoes"][:3]
    assert log["t"][-1] >= 2.49
    assert log["x"][-1] - log["x"][0] > 0.3, f"moved {log['x'][-1] - log['x'][0]:.2f} m"
    assert log["tilt"].max() < 0.2
    assert abs(log["y"][-1] - log["y"][0]) < 0.15
    assert len(log["ctrl"].actions) >= 4
    assert log["qp_failed"] < 0.01 * log["t"].size


def test_lockstep_walking_repeats_bit_for_bit():
    """The same seeded walk twice in one process, with the heap moved between the runs (numpy arrays
    and proxsuite solvers kept alive): the same trajectory to the last bit. With proxsuite's AVX2
    build it did not (bgloco.daemon.qp): a lockstep run's outcome then hung on the process's heap."""
    from bgloco.daemon.qp import proxqp

    first = run_walking("tello", 1.6, speed=0.5, seed=3)
    keep = [np.empty(n) for n in (17, 1001, 333)] + [proxqp.dense.QP(n, 0, 2 * n, True) for n in (7, 40)]
    again = run_walking("tello", 1.6, speed=0.5, seed=3)
    assert len(keep) == 5
    for key in ("x", "y", "z", "yaw", "vx_est", "tilt"):
        a, b = np.asarray(first[key]), np.asarray(again[key])
        assert a.shape == b.shape, (key, a.shape, b.shape)
        assert a.tobytes() == b.tobytes(), (
            f"{key}: first difference at tick {int(np.argmax(a != b))} of {a.size}, up to {np.abs(a - b).max():.3g}")


# ----------------------------------------------------------------------------- slow
@pytest.mark.slow
@pytest.mark.parametrize("name", ["tello", "mit_humanoid", "digit"])
def test_walks_10m_flat(name):
    """10 m on flat ground at 0.5 m/s commanded, from estimated state; speed error RMS < 0.1 m/s."""
    log = run_walking(name, 30.0, course=FLAT_12M, speed=0.5, stop_x=10.3)
    dist = log["x"][-1] - log["x"][0]
    rms = speed_rms(log)
    print(f"{name}: distance {dist:.2f} m in {log['t'][-1]:.1f} s, speed RMS {rms:.3f} m/s, "
          f"early {log['early']} late {log['late']} ticks")
    assert not _failed(log), log["verdict"]
    assert not log["vetoes"], log["vetoes"][:3]
    assert dist >= 10.0
    assert rms < 0.1


@pytest.mark.slow
def test_tello_walks_carrying_a_box():
    """A 2 kg box held in both hands (the operator's carry request names its mass): Tello walks
    7 m of flat ground at 0.5 m/s from estimated state without a fall, the box held."""
    log = run_walking("tello", 20.0, course=FLAT_12M, speed=0.5, stop_x=7.0, carry_box_kg=2.0)
    dist = log["x"][-1] - log["x"][0]
    print(f"tello with a 2 kg box: {dist:.2f} m in {log['t'][-1]:.1f} s, {log['verdict']}")
    assert not _failed(log), log["verdict"]
    assert not log["vetoes"], log["vetoes"][:3]
    assert dist >= 6.9


@pytest.mark.slow
def test_tello_turns_90_degrees():
    """Yaw-rate command 0.5 rad/s for pi/2 / 0.5 s while walking at 0.2 m/s, then 1 s straight:
    the heading turns 90 deg (+-10) without a fall. (The scene's ground is 2 m wide, |y| <= 1 m:
    the run is kept short enough to stay on it.)"""
    T = math.pi / 2 / 0.5

    def op(t):
        return OperatorRequest(nominal_speed=0.2, yaw_rate=0.5 if 1.0 <= t < 1.0 + T else 0.0)

    log = run_walking("tello", 1.0 + T + 1.0, operator_at=op)
    assert not _failed(log), log["verdict"]
    assert log["t"][-1] >= 1.0 + T + 0.99
    turn = float(np.unwrap(log["yaw"])[-1] - log["yaw"][0])
    print(f"tello turn: {math.degrees(turn):.1f} deg, y {log['y'][-1]:.2f} m")
    assert abs(math.degrees(turn) - 90.0) < 10.0
    assert np.abs(log["y"]).max() < 1.0


@pytest.mark.slow
def test_tello_walks_a_full_circle():
    """A yaw-rate command of 0.15 rad/s at 0.3 m/s (radius 2 m) for a full turn (42 s), on ground
    10 m wide with 4 m behind the start: no fall, the heading turns 360 deg (+-20) and the path's
    fitted radius is 2 m (+-0.4)."""
    from bgloco.sim_harness.scene import SceneConfig

    secs = 1.0 + 2 * math.pi / 0.15
    log = run_walking("tello", secs, speed=0.3, yaw_rate=0.15,
                      scene=SceneConfig(terrain_half_width=5.0, terrain_before=4.0))
    t, x, y = (np.array(log[k]) for k in ("t", "x", "y"))
    turn = float(np.unwrap(log["yaw"])[-1] - log["yaw"][0])
    m = t > 3.0
    A = np.c_[2 * x[m], 2 * y[m], np.ones(m.sum())]
    cx, cy, c = np.linalg.lstsq(A, x[m] ** 2 + y[m] ** 2, rcond=None)[0]
    radius = math.sqrt(c + cx * cx + cy * cy)
    print(f"tello circle: t {t[-1]:.1f} s, turn {math.degrees(turn):.0f} deg, radius {radius:.2f} m, {log['verdict']}")
    assert not _failed(log), (log["verdict"], math.degrees(turn))
    assert abs(math.degrees(turn) - 360.0) < 20.0 and abs(radius - 2.0) < 0.4


@pytest.mark.slow
def test_tello_climbs_and_descends_stairs_scripted():
    """Scripted planner, lockstep in-process: Tello climbs and descends stairs_5x0.1 (the course
    judge's success: CoM past the end, no fall, no foot in a gap)."""
    log = run_walking("tello", 40.0, course="stairs_5x0.1", speed=0.3)
    v = log["verdict"]
    print(f"tello stairs: verdict {v}, x {log['x'][-1]:.2f} m, t {log['t'][-1]:.1f} s")
    assert v is not None and v.status == judge_mod.SUCCESS, v


def test_carry_planned_force_keeps_the_total_on_the_points_down():
    """The plan's force on a point not in contact (a late foot) goes to the points in contact, shared
    equally: the total is the plan's, the points not down carry none; unchanged when every loaded
    point is down or none is."""
    from bgloco.daemon.walk import carry_planned_force
    f = np.array([[5.0, 1.0, 60.0], [0.0, 0.0, 40.0], [2.0, -1.0, 30.0], [0.0, 0.0, 0.0]])
    contact = np.array([True, True, False, False])
    out = carry_planned_force(f, contact)
    np.testing.assert_allclose(out.sum(axis=0), f.sum(axis=0))
    np.testing.assert_allclose(out[2:], 0.0)
    np.testing.assert_allclose(out[0] - f[0], out[1] - f[1])
    assert carry_planned_force(f, np.array([True, True, True, False])) is f    # the 4th carries nothing
    assert carry_planned_force(f, np.zeros(4, bool)) is f
    assert f[2, 2] == 30.0                                                       # input not modified


def test_bench_walk_tick_runs_the_mpc_in_its_worker_and_writes_json(tmp_path):
    """tools/bench_walk_tick (structure and contract only, never timings): the walk controller ticks
    on the real-time clock with its MPC in the worker process, the worker's plans reach the tick
    (fresh: younger than a few MPC periods), the robot walks without falling, and the JSON has the
    tick statistics and the machine line."""
    import json

    from bgloco.tools.bench_walk_tick import bench_walk_tick

    out = tmp_path / "walk_tick.json"
    res = bench_walk_tick("tello", 2.0, warmup_s=0.5, json_out=out)
    data = json.loads(out.read_text())
    assert data["ticks_timed"] == res["ticks_timed"] == 750 and data["mpc_worker"] == "process"
    t = data["tick_wall"]
    assert t["n"] == 750 and 0 < t["median_ms"] <= t["p99_ms"] <= t["max_ms"]
    m = data["command_wall"]          # the command's latency: a part of each tick
    assert m["n"] == 750 and 0 < m["median_ms"] <= t["median_ms"] and m["max_ms"] <= t["max_ms"]
    assert data["mpc_solves"] > 20 and data["plan_age"]["max_ms"] < 200.0
    assert data["fell"] is None and data["distance_m"] > 0.2
    assert "description" in data["machine"] and data["python_loop_1e7_s"] > 0


@pytest.mark.parametrize("bad", [0.0, -0.2, 1.5])
def test_swing_xy_end_flight_out_of_range_is_a_clear_error(bad):
    robot = _robot("tello")
    with pytest.raises(ValueError, match=r"swing_xy_end_flight must be in \(0, 1\]"):
        WalkController(robot_facts_from_robot(robot), robot, replace(WalkConfig(), swing_xy_end_flight=bad))


def test_terrain_under_contacts_reads_level_ground_once_per_contact():
    """The estimator's terrain heights (EstimatorConfig.terrain_z_noise): a point in contact gets the
    height map's height under it once it has been down `terrain_z_settle`, kept while it stays
    down and read again at its next contact; a point at an edge (the map not level within
    `terrain_z_flat` over +-`terrain_z_span`), over a gap or out of contact gets NaN."""
    from types import SimpleNamespace
    cfg = WalkConfig()
    mem = TerrainMemory(2.0)
    xs = 0.05 * np.arange(60)
    h = np.where(xs < 1.0, 0.0, 0.1)
    h[(xs > 2.0) & (xs < 2.3)] = np.nan                      # a gap
    mem.add(0.0, HeightMapLine(np.array([0.0, 0.0]), 0.0, 0.05, h))
    fake = SimpleNamespace(config=cfg, terrain=mem, _tz=np.full(4, np.nan), _tz_since=[None] * 4,
                           _tz_read=[False] * 4)
    pts = np.array([[0.5, 0.1, 0.0], [0.99, 0.1, 0.0], [1.5, -0.1, 0.1], [2.15, -0.1, 0.0]])
    est = SimpleNamespace(R_WB=np.eye(3), p_W_contacts=pts)
    read = lambda t, contact: WalkController._terrain_under_contacts(fake, t, est, np.array(contact)).copy()  # noqa: E731
    np.testing.assert_array_equal(read(0.0, [True] * 4), np.full(4, np.nan))         # not settled yet
    np.testing.assert_array_equal(read(cfg.terrain_z_settle, [True] * 4), [0.0, np.nan, 0.1, np.nan])
    est.p_W_contacts = pts + [0.3, 0.0, 0.0]                  # the estimate moves: the read heights stay
    np.testing.assert_array_equal(read(0.1, [True, True, True, False]), [0.0, np.nan, 0.1, np.nan])
    read(0.12, [False, True, True, False])                    # the first point lifts ...
    assert math.isnan(read(0.2, [True, True, True, False])[0])   # ... lands again at 0.8 m: not settled
    np.testing.assert_array_equal(read(0.2 + cfg.terrain_z_settle, [True, True, True, False]),
                                  [0.0, np.nan, 0.1, np.nan])


def swing_target_of(cfg, phase, *, flight: bool, z0: float):
    """WalkController._swing_target's trajectory for the left foot's `phase` at its lift-off, on a
    stand-in controller with config `cfg` (flight: the phase belongs to, and ends, a flight
    action), no terrain and the left sole at x = 0, height z0 (the right foot at y = -0.1)."""
    from types import SimpleNamespace
    fake = SimpleNamespace(
        config=cfg, _swings={}, schedule=SimpleNamespace(swing_phase=lambda foot, t: phase),
        _ends_flight=lambda ph: flight, _z_offset=lambda est: 0.0, _flight_action_at=lambda t: flight,
        _swing_terrain=lambda est: None)
    est = SimpleNamespace(p_W_contacts=np.array([[0.05, 0.1, z0], [-0.05, 0.1, z0], [0, -0.1, 0], [0, -0.1, 0]]))
    traj, _ = WalkController._swing_target(fake, 0, phase.t_liftoff, est)
    return traj


def test_flight_ground_ballistic_unknown_value_is_a_clear_error():
    robot = _robot("tello")
    with pytest.raises(ValueError, match=r"flight_ground_ballistic must be 'off', 'down', 'not_up' or 'all', got 'up'"):
        WalkController(robot_facts_from_robot(robot), robot, replace(WalkConfig(), flight_ground_ballistic="up"))


@pytest.mark.parametrize("bad", [0.0, 1.5])
def test_swing_xy_end_down_out_of_range_is_a_clear_error(bad):
    robot = _robot("tello")
    with pytest.raises(ValueError, match=r"swing_xy_end_down must be in \(0, 1\]"):
        WalkController(robot_facts_from_robot(robot), robot, replace(WalkConfig(), swing_xy_end_down=bad))


@pytest.mark.parametrize("dz, moves_early", [(-0.1, True), (0.1, False), (0.0, False)])
def test_swing_xy_end_down_applies_to_steps_down_only(dz, moves_early):
    """`swing_xy_end_down`: a walking swing onto a level 0.1 m lower is over its foothold after
    that fraction of the swing (then comes straight down); a step up or a level step keeps the
    full-swing curve (x still short of the foothold at 75 %)."""
    from bgloco.daemon.schedule import SwingPhase
    cfg = replace(WalkConfig(), swing_xy_end_down=0.75)
    start = Foothold(np.array([0.0, 0.1, 0.0]), 0.0)
    target = Foothold(np.array([0.3, 0.1, dz]), 0.0)
    phase = SwingPhase(0, 1.0, 1.3, start, target)
    traj = swing_target_of(cfg, phase, flight=False, z0=0.0)
    x_at = traj.evaluate(1.0 + 0.75 * 0.3).p_W[0]
    if moves_early:
        assert abs(x_at - 0.3) < 1e-6, x_at
    else:
        assert x_at < 0.29, x_at


def test_terrain_memory_reads_a_gaps_edges_finer_than_its_samples():
    """`edge_drop` > 0: the fused line carries where each gap edge lies between its samples
    (HeightMapLine.edges), read from the stored scans' own sample positions. Scans of a gap
    [1.503, 1.817) (5 cm samples, 5 mm noise, the robot moving 0.5 m/s at 40 Hz: each scan samples
    other points) place both edges within 1 cm, where the samples' cell boundaries are up to
    2.5 cm off; the scripted planner's patches cut there; off (0), the line has no edges; a
    flat line has none either."""
    from bgloco.daemon.planner import patches
    rng = np.random.default_rng(11)
    x_near, x_far = 1.503, 1.817
    for drop in (0.2, 0.0):
        mem = TerrainMemory(2.0, fuse=10, edge_drop=drop)
        errs_fine, errs_grid = [], []
        for k in range(60):
            ox = 0.3 + 0.0125 * k
            xs = ox + 0.05 * np.arange(40)
            h = np.where((xs >= x_near) & (xs < x_far), -1.0, 0.0) + 0.005 * rng.standard_normal(40)
            mem.add(0.025 * k, HeightMapLine(np.array([ox, 0.0]), 0.0, 0.05, h))
            if k < 20:
                continue
            line = mem.line_for(ox + 0.2, 0.0, 1.0)
            ps = patches(line, 0.0, 0.02, 0.25)
            gap = next(p for p in ps if p.gap)
            x0 = line.origin_W[0] + gap.x0
            x1 = line.origin_W[0] + gap.x1
            if drop == 0.0:
                assert line.edges == ()
                errs_grid += [abs(x0 - x_near), abs(x1 - x_far)]
                continue
            assert [b for b, _ in line.edges] == sorted(b for b, _ in line.edges) and len(line.edges) == 2
            errs_fine += [abs(x0 - x_near), abs(x1 - x_far)]
        if drop > 0.0:
            assert max(errs_fine) < 0.01, max(errs_fine)
        else:
            assert max(errs_grid) > 0.015, "the grid alone is already fine: vacuous"
    flat = TerrainMemory(2.0, fuse=10, edge_drop=0.2)
    for k in range(20):
        flat.add(0.025 * k, HeightMapLine(np.array([0.0125 * k, 0.0]), 0.0, 0.05, 0.005 * rng.standard_normal(40)))
    assert flat.line_for(0.2, 0.0, 1.0).edges == ()
    one = TerrainMemory(2.0, fuse=1, edge_drop=0.2)        # the newest scan alone: edges read too
    for k in range(20):
        ox = 1.0 + 0.0125 * k
        xs = ox + 0.05 * np.arange(30)
        one.add(0.025 * k, HeightMapLine(np.array([ox, 0.0]), 0.0, 0.05, np.where(xs >= x_near, -1.0, 0.0)))
    line = one.line_for(1.3, 0.0, 1.0)
    assert len(line.edges) == 1 and abs(line.origin_W[0] + line.edges[0][1] - x_near) < 0.01, line.edges
    with pytest.raises(ValueError, match="edge_drop = -0.1"):
        TerrainMemory(2.0, edge_drop=-0.1)
