"""The MuJoCo scene: robot MJCF + terrain boxes from a course (+ optional payload).

Built with `mujoco.MjSpec` from the robot's own MJCF (`robot.mjcf_path`; its
floor-free model), so every robot fact comes from `bgloco.robots.load(name)`:
joint order, actuator limits, sites, standing keyframe.

Terrain: one static box per interval of constant height of the course
(`Course.boxes`), its top at the surface, its bottom `floor_depth` below the
lowest surface. A gap is a real hole: its box is only the pit floor at the gap
bottom. Terrain geoms have contype 0 / conaffinity 1 (robot geoms have
contype 1 / conaffinity 0, robots/*.xml), so only robot-terrain contacts exist.

The firmware torque law is put into MuJoCo's actuators (see `MotorBank`):
each robot motor becomes an affine actuator whose parameters the harness
rewrites for every command, so the law is evaluated at every physics step
with the true joint state and clamped to the actuator limit by `forcerange`.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from bgloco.sim_harness.courses import Course

TERRAIN_PREFIX = "terrain_"
CARRY_BOX = "carry_box"


@dataclass(frozen=True)
class SceneConfig:
    """Terrain and scene geometry."""

    timestep: float = 0.0005  # s, MuJoCo timestep (docs/sim_protocol.md: 0.5 ms)
    start_x: float = 0.0  # m, world x of the torso at the start (on the course's first flat)
    terrain_half_width: float = 1.0  # m, terrain extends |y| <= this
    terrain_before: float = 1.0  # m of ground before x = 0
    terrain_after: float = 3.0  # m of ground after the course end (run-out past the finish)
    floor_depth: float = 0.2  # m, terrain boxes reach this far below the lowest surface
    friction: float = 0.9  # sliding friction of the terrain (robots' feet: 0.9)
    carry_box_size: tuple[float, float, float] = (0.12, 0.0, 0.10)  # m, payload half sizes x, y, z; y = 0: fit between the hands
    carry_box_grip: float = 0.02  # m, y half size is half the hand distance minus this


@dataclass
class Scene:
    """A compiled scene and the indices the harness needs (no numeric id is hard-coded)."""

    model: mujoco.MjModel
    qpos_start: np.ndarray  # (nq,) start pose: standing keyframe at (start_x, 0) on the course
    joint_qpos_idx: np.ndarray  # (n,) qpos index per joint, config order
    joint_dof_idx: np.ndarray  # (n,) qvel index per joint
    actuator_idx: np.ndarray  # (n,) actuator per joint
    actuator_gear: np.ndarray  # (n,) gear of each actuator (joint torque = gear * actuator force)
    torso_body: int
    imu_quat_adr: int  # sensordata index of the IMU framequat (4)
    imu_gyro_adr: int  # ... gyro (3)
    imu_accel_adr: int  # ... accelerometer (3)
    com_adr: int  # ... subtreecom of the torso (3), world
    com_vel_adr: int  # ... subtreelinvel of the torso (3), world
    terrain_geom: np.ndarray  # (ngeom,) bool: terrain geoms
    foot_geom: np.ndarray  # (ngeom,) int: 0 not a foot, 1 left foot, 2 right foot
    foot_sites: np.ndarray  # (4,) site ids: left toe, left heel, right toe, right heel
    carry_box_body: int  # -1 without payload


def _add_sensor(spec, name, stype, objtype, objname):
    s = spec.add_sensor()
    s.name, s.type, s.objtype, s.objname = name, stype, objtype, objname
    return s


def build_scene(robot, course: Course, config: SceneConfig = SceneConfig(), *, carry_box_kg: float = 0.0) -> Scene:
    """Compile robot + terrain (+ payload) into a MuJoCo model.

    `robot` is a `bgloco.robots.Robot` (uses: mjcf_path, config, joint_names,
    limits.tau_max, qpos_nominal). `carry_box_kg` > 0 adds a box of that mass
    welded between the two hand sites (the `carry` hook).
    """
    cfg = robot.config
    spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    spec.option.timestep = config.timestep
    spec.modelname = f"{robot.name}_{course.name}"
    world = spec.worldbody

    # ---- terrain
    boxes = course.boxes(config.terrain_before - config.start_x, config.terrain_after)
    z_bottom = min(b[2] for b in boxes) - config.floor_depth
    for i, (x0, x1, top, is_gap) in enumerate(boxes):
        g = world.add_geom()
        g.name = f"{TERRAIN_PREFIX}{i}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [0.5 * (x1 - x0), config.terrain_half_width, 0.5 * (top - z_bottom)]
        g.pos = [0.5 * (x0 + x1), 0.0, 0.5 * (top + z_bottom)]
        g.contype, g.conaffinity, g.condim = 0, 1, 3
        g.friction = [config.friction, 0.005, 0.0001]
        g.rgba = [0.25, 0.25, 0.28, 1] if is_gap else ([0.55, 0.58, 0.6, 1] if i % 2 else [0.5, 0.53, 0.56, 1])
    light = world.add_light()
    light.pos, light.dir = [1, -1, 4], [-0.25, 0.25, -1]
    try:
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    except AttributeError:  # older field name
        light.directional = True

    # ---- motors: the firmware law tau = kp (q_des - q) + kd (qd_des - qd) + tau_ff as an affine
    # actuator (MotorBank sets its parameters per command), clamped to +-tau_max by forcerange.
    for name, tau_max in zip(robot.joint_names, robot.limits.tau_max):
        act = spec.actuator(name)
        if act is None:
            raise ValueError(f"robot {robot.name}: no actuator {name!r} in {robot.mjcf_path}")
        gear = float(act.gear[0])
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm = np.zeros(len(act.gainprm))
        act.biasprm = np.zeros(len(act.biasprm))
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-tau_max / gear, tau_max / gear]

    # ---- IMU and CoM sensors
    S, O = mujoco.mjtSensor, mujoco.mjtObj
    _add_sensor(spec, "bg_imu_quat", S.mjSENS_FRAMEQUAT, O.mjOBJ_SITE, cfg.imu_site)
    _add_sensor(spec, "bg_imu_gyro", S.mjSENS_GYRO, O.mjOBJ_SITE, cfg.imu_site)
    _add_sensor(spec, "bg_imu_accel", S.mjSENS_ACCELEROMETER, O.mjOBJ_SITE, cfg.imu_site)
    _add_sensor(spec, "bg_com", S.mjSENS_SUBTREECOM, O.mjOBJ_BODY, cfg.torso_body)
    _add_sensor(spec, "bg_com_vel", S.mjSENS_SUBTREELINVEL, O.mjOBJ_BODY, cfg.torso_body)

    # ---- start pose: the standing keyframe, moved to start_x on the first flat
    qpos_start = np.array(robot.qpos_nominal, dtype=float)
    qpos_start[0] = config.start_x
    qpos_start[2] += course.height_at(config.start_x)

    if carry_box_kg > 0:
        _add_carry_box(spec, robot, qpos_start, carry_box_kg, config)
        # the box's free joint comes after the robot's joints in qpos
    model = spec.compile()
    if carry_box_kg > 0:
        box_jnt = model.body(CARRY_BOX).jntadr[0]
        adr = model.jnt_qposadr[box_jnt]
        qpos_full = model.qpos0.copy()
        qpos_full[: len(qpos_start)] = qpos_start
        qpos_full[adr:adr + 7] = _carry_box_pose(robot, qpos_start)
        qpos_start = qpos_full

    def sensor_adr(name):
        return int(model.sensor_adr[model.sensor(name).id])

    joint_ids = [model.joint(nm).id for nm in robot.joint_names]
    act_ids = np.array([model.actuator(nm).id for nm in robot.joint_names])
    terrain = np.array([model.geom(g).name.startswith(TERRAIN_PREFIX) for g in range(model.ngeom)])
    site_names = [cfg.feet.left.toe, cfg.feet.left.heel, cfg.feet.right.toe, cfg.feet.right.heel]
    foot_sites = np.array([model.site(s).id for s in site_names])
    foot_geom = np.zeros(model.ngeom, dtype=int)
    for side, sites in ((1, foot_sites[:2]), (2, foot_sites[2:])):
        for b in {int(model.site_bodyid[s]) for s in sites}:
            foot_geom[model.geom_bodyid == b] = side
    foot_geom[terrain] = 0
    return Scene(
        model=model,
        qpos_start=qpos_start,
        joint_qpos_idx=np.array([model.jnt_qposadr[j] for j in joint_ids]),
        joint_dof_idx=np.array([model.jnt_dofadr[j] for j in joint_ids]),
        actuator_idx=act_ids,
        actuator_gear=np.array(model.actuator_gear[act_ids, 0]),
        torso_body=int(model.body(cfg.torso_body).id),
        imu_quat_adr=sensor_adr("bg_imu_quat"),
        imu_gyro_adr=sensor_adr("bg_imu_gyro"),
        imu_accel_adr=sensor_adr("bg_imu_accel"),
        com_adr=sensor_adr("bg_com"),
        com_vel_adr=sensor_adr("bg_com_vel"),
        terrain_geom=terrain,
        foot_geom=foot_geom,
        foot_sites=foot_sites,
        carry_box_body=int(model.body(CARRY_BOX).id) if carry_box_kg > 0 else -1,
    )


def _hand_frames(robot, qpos):
    """World positions of both hand sites and their bodies' poses at `qpos` (robot alone)."""
    m = robot.mj_model_robot
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    out = []
    for site in (robot.config.hands.left, robot.config.hands.right):
        sid = m.site(site).id
        bid = int(m.site_bodyid[sid])
        out.append((m.body(bid).name, d.site_xpos[sid].copy(), d.xpos[bid].copy(), d.xquat[bid].copy()))
    return out


def _carry_box_pose(robot, qpos):
    (_, p_l, _, _), (_, p_r, _, _) = _hand_frames(robot, qpos)
    return np.array([*(0.5 * (p_l + p_r)), 1.0, 0.0, 0.0, 0.0])


def _add_carry_box(spec, robot, qpos, mass, config: SceneConfig):
    """A free box of `mass` between the hands, welded to both hand bodies at the start pose.

    Hook for the box-carrying task: the weld keeps the box's pose relative to
    each hand body as it is at the start (the daemon's hand tasks hold the
    hands; the box adds its weight and inertia to the arms).
    """
    hands = _hand_frames(robot, qpos)
    (_, p_l, _, _), (_, p_r, _, _) = hands
    hx, hy, hz = config.carry_box_size
    if hy <= 0:
        hy = max(0.5 * float(np.linalg.norm(p_l - p_r)) - config.carry_box_grip, 0.02)
    pose = _carry_box_pose(robot, qpos)
    body = spec.worldbody.add_body()
    body.name = CARRY_BOX
    body.pos = pose[:3]
    body.add_freejoint()
    # explicit inertial: robot MJCFs set inertiafromgeom="false"
    body.explicitinertial = True
    body.mass = mass
    body.ipos = [0.0, 0.0, 0.0]
    body.inertia = [mass / 3.0 * (hy**2 + hz**2), mass / 3.0 * (hx**2 + hz**2), mass / 3.0 * (hx**2 + hy**2)]
    g = body.add_geom()
    g.name = f"{CARRY_BOX}_geom"
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = [hx, hy, hz]
    g.density = 0.0
    g.contype, g.conaffinity = 1, 0
    g.rgba = [0.8, 0.6, 0.3, 1]
    for hand_body, _p_site, p_body, q_body in hands:
        eq = spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_WELD
        eq.objtype = mujoco.mjtObj.mjOBJ_BODY
        eq.name1, eq.name2 = CARRY_BOX, hand_body
        # relpose: pose of body2 (hand) in body1 (box) frame at the start; anchor at the box centre
        R_box = np.eye(3)
        rel_p = R_box.T @ (p_body - pose[:3])
        data = np.zeros(len(eq.data))
        data[3:6] = rel_p
        data[6:10] = q_body  # box frame is world-aligned at the start
        data[10] = 1.0  # torquescale
        eq.data = data


__all__ = ["SceneConfig", "Scene", "build_scene", "TERRAIN_PREFIX", "CARRY_BOX"]
