"""Generator of robots/<name>/{<name>.xml, scene.xml, config.toml} for tello, mit_humanoid, digit.

The robot figures live in the tables below (tello(), mit(), digit()); this script writes the MJCF
(primitive shapes, explicit inertials, mirrored right side, one motor per joint), solves the
standing keyframe (soles flat on z = 0 at the target base height, CoM over the middle of the
support polygon) and writes the config with the derived values (nominal CoM height, p_f,y0,
kinematic box). The written files are the source the rest of bgloco reads; edit the tables here
and rerun to change a robot, then run tests/test_robots.py:

    .venv/bin/python -m bgloco.robots._generate            # rewrites robots/<name>/
    .venv/bin/python -m bgloco.robots._generate /tmp/out   # or somewhere else
"""
import math
import os
import sys

import mujoco
import numpy as np

D = math.pi / 180

def box_I(m, a, b, c):  # full dims
    return (m * (b*b + c*c) / 12, m * (a*a + c*c) / 12, m * (a*a + b*b) / 12)

def f(x):
    s = f"{x:.9f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s

def v(xs):
    return " ".join(f(x) for x in xs)

# ---------------------------------------------------------------- link spec
class Link:
    def __init__(self, name, pos, mass, com, inertia, joint=None, pitch=0.0, geoms=(), sites=(), children=(), note=None):
        self.name, self.pos, self.mass, self.com, self.inertia = name, pos, mass, com, inertia
        self.joint, self.pitch, self.geoms, self.sites, self.children, self.note = joint, pitch, list(geoms), list(sites), list(children), note

class J:
    def __init__(self, name, axis, lo, hi, armature, tau, qd, kp, kd, est_tau=False, est_qd=False, est_arm=False, est_range=False):
        self.name, self.axis, self.lo, self.hi = name, axis, lo, hi
        self.armature, self.tau, self.qd, self.kp, self.kd = armature, tau, qd, kp, kd
        self.est_tau, self.est_qd, self.est_arm, self.est_range = est_tau, est_qd, est_arm, est_range

def mirror_link(l):
    def my(p): return (p[0], -p[1], p[2])
    j = None
    if l.joint is not None:
        o = l.joint
        ax = o.axis
        pitch_only = abs(ax[0]) < 1e-12 and abs(ax[2]) < 1e-12
        lo, hi = (o.lo, o.hi) if pitch_only else (-o.hi, -o.lo)
        j = J(o.name.replace("left_", "right_"), ax, lo, hi, o.armature, o.tau, o.qd, o.kp, o.kd,
              o.est_tau, o.est_qd, o.est_arm, o.est_range)
    geoms = []
    for g in l.geoms:
        g2 = dict(g)
        if "fromto" in g2:
            a = g2["fromto"]; g2["fromto"] = (a[0], -a[1], a[2], a[3], -a[4], a[5])
        if "pos" in g2:
            g2["pos"] = my(g2["pos"])
        if "name" in g2:
            g2["name"] = g2["name"].replace("left_", "right_")
        geoms.append(g2)
    sites = [(n.replace("left_", "right_"), my(p)) for n, p in l.sites]
    return Link(l.name.replace("left_", "right_"), my(l.pos), l.mass, my(l.com), l.inertia, j, l.pitch,
                geoms, sites, [mirror_link(c) for c in l.children],
                l.note.replace("left", "right") if l.note else None)

def chain(*links):
    for a, b in zip(links, links[1:]):
        a.children.append(b)
    return links[0]

# ---------------------------------------------------------------- xml writer
def write_body(l, out, ind, joints):
    pad = "  " * ind
    if l.note:
        out.append(f"{pad}<!-- {l.note} -->")
    q = ""
    if l.pitch:
        q = f' quat="{v((math.cos(l.pitch/2), 0, math.sin(l.pitch/2), 0))}"'
    out.append(f'{pad}<body name="{l.name}" pos="{v(l.pos)}"{q}>')
    if l.name == "torso":
        out.append(f'{pad}  <freejoint name="root"/>')
    if l.joint is not None:
        j = l.joint
        joints.append(j)
        out.append(f'{pad}  <joint name="{j.name}" axis="{v(j.axis)}" range="{f(j.lo)} {f(j.hi)}" armature="{f(j.armature)}"/>')
    out.append(f'{pad}  <inertial pos="{v(l.com)}" mass="{f(l.mass)}" diaginertia="{v(l.inertia)}"/>')
    for g in l.geoms:
        attrs = [f'class="{g["cls"]}"']
        if "name" in g: attrs.insert(0, f'name="{g["name"]}"')
        attrs.append(f'type="{g["type"]}"')
        for k in ("fromto", "pos", "size"):
            if k in g: attrs.append(f'{k}="{v(g[k])}"')
        if "rgba" in g: attrs.append(f'rgba="{v(g["rgba"])}"')
        out.append(f'{pad}  <geom {" ".join(attrs)}/>')
    for n, p in l.sites:
        out.append(f'{pad}  <site name="{n}" pos="{v(p)}"/>')
    for c in l.children:
        write_body(c, out, ind + 1, joints)
    out.append(f"{pad}</body>")

def write_mjcf(name, title, torso, extra_comment):
    out, joints = [], []
    write_body(torso, out, 2, joints)
    body = "\n".join(out)
    acts = "\n".join(f'    <motor name="{j.name}" joint="{j.name}" ctrlrange="{f(-j.tau)} {f(j.tau)}"/>' for j in joints)
    xml = f'''<!-- {title}: bgloco's own model from primitive shapes (see ../../../shared/reference/robots.md
     and config.toml beside this file for the published figures and the estimates). Written by
     robots/_generate.py: edit the tables there and rerun.
{extra_comment}
     Conventions: x forward, y left, z up; SI units, radians. The torso is the free body. Every
     body has an explicit <inertial> (geoms carry no mass). Joint damping and frictionloss are
     zero: the controller's PD/damping is the only passive torque, so MuJoCo and pinocchio
     (built from this file) have the same dynamics. Rotor inertia is the joint armature.
     Collisions: robot geoms have contype=1 conaffinity=0, so the robot never collides with itself;
     terrain needs conaffinity=1. Only the feet are meant to touch; torso/leg/arm collision geoms
     exist so that a bad contact can be detected. -->
<mujoco model="{name}">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <joint damping="0" frictionloss="0" limited="true"/>
    <motor ctrllimited="true"/>
    <site size="0.01" rgba="1 0.2 0.2 1" group="4"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2" density="0" rgba="0.7 0.7 0.75 1"/>
    </default>
    <default class="collision">
      <geom contype="1" conaffinity="0" group="3" condim="3" friction="0.9 0.005 0.0001" solref="0.005 1" density="0" rgba="0.9 0.3 0.3 0.4"/>
      <default class="foot">
        <geom rgba="0.9 0.6 0.2 0.5"/>
      </default>
    </default>
  </default>

  <worldbody>
{body}
  </worldbody>

  <actuator>
{acts}
  </actuator>
</mujoco>
'''
    return xml, joints

def write_scene(name):
    return f'''<!-- {name} standing on a flat floor: what bgloco.robots.load() gives MuJoCo. The harness builds its
     own terrain instead of the floor (terrain geoms need conaffinity=1). -->
<mujoco model="{name}_scene">
  <include file="{name}.xml"/>
  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <global offwidth="1280" offheight="1280"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512" rgb1="0.32 0.36 0.40" rgb2="0.24 0.27 0.30"/>
    <material name="grid" texture="grid" texrepeat="8 8" texuniform="true" reflectance="0.1"/>
    <texture type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.1 0.1 0.15" width="64" height="512"/>
  </asset>
  <worldbody>
    <light name="sun" pos="1 -1 4" dir="-0.25 0.25 -1" directional="true" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1" condim="3" friction="0.9 0.005 0.0001" solref="0.005 1"/>
  </worldbody>
</mujoco>
'''

# ---------------------------------------------------------------- shared pieces
GREY = (0.72, 0.74, 0.78, 1); DARK = (0.25, 0.27, 0.30, 1); ORANGE = (0.95, 0.55, 0.15, 1); BLUE = (0.2, 0.45, 0.8, 1)

def vcap(a, b, r, rgba=GREY):
    return dict(cls="visual", type="capsule", fromto=(*a, *b), size=(r,), rgba=rgba)
def ccap(a, b, r, cls="collision", name=None):
    d = dict(cls=cls, type="capsule", fromto=(*a, *b), size=(r,))
    if name: d["name"] = name
    return d
def csph(pos, r, cls="collision", name=None):
    d = dict(cls=cls, type="sphere", pos=pos, size=(r,))
    if name: d["name"] = name
    return d
def line_foot(heel, toe, z, r):
    """Collision geoms of a line foot: a sphere at each end (they touch the floor exactly at the toe and
    heel sites, z - r), and a thinner capsule between them, r / 2 above that line, for an edge under the
    arch. Why not one capsule: MuJoCo's capsule-box collision gives only one contact, the shallower
    end's, once the capsule's axis is inside the box (a heel more than r into a terrain box); the deeper
    end then falls through the floor (a Tello heel landing at 3 m/s sank 6 cm). Sphere-box contacts
    hold at any depth, and the terrain is boxes. Left-side names; mirror_link renames the right's."""
    return [csph((heel, 0, z), r, cls="foot", name="left_heel_collision"),
            csph((toe, 0, z), r, cls="foot", name="left_toe_collision"),
            ccap((heel + 2 * r, 0, z), (toe - 2 * r, 0, z), 0.5 * r, cls="foot", name="left_foot_collision")]
def vbox(pos, half, rgba=GREY):
    return dict(cls="visual", type="box", pos=pos, size=half, rgba=rgba)
def cbox(pos, half, cls="collision", name=None):
    d = dict(cls=cls, type="box", pos=pos, size=half)
    if name: d["name"] = name
    return d
def vcyl_y(pos, r, hl, rgba=DARK):
    return dict(cls="visual", type="cylinder", fromto=(pos[0], pos[1]-hl, pos[2], pos[0], pos[1]+hl, pos[2]), size=(r,), rgba=rgba)

def mit_arm(side_y, shoulder_pos, ranges, tau, qd, arm, kp, kd, est):
    """MIT Humanoid 4-DoF arm (shoulder pitch, shoulder abad, shoulder yaw, elbow). Link lengths are estimates."""
    sp = Link("left_shoulder_pitch_link", shoulder_pos, 0.789, (0, 0.02, 0), box_I(0.789, 0.08, 0.08, 0.08),
              J("left_shoulder_pitch", (0, 1, 0), *ranges[0], arm[0], tau[0], qd[0], kp[0], kd[0], est_arm=est),
              geoms=[vcyl_y((0, 0.02, 0), 0.04, 0.03, DARK)],
              note="left arm (MIT Humanoid arm): shoulder pitch, shoulder abad (roll), shoulder yaw, elbow")
    sr = Link("left_shoulder_roll_link", (0, 0.045, 0), 0.801, (0, 0, -0.03), box_I(0.801, 0.07, 0.07, 0.09),
              J("left_shoulder_roll", (1, 0, 0), *ranges[1], arm[1], tau[1], qd[1], kp[1], kd[1], est_arm=est),
              geoms=[vbox((0, 0, -0.03), (0.035, 0.035, 0.045), DARK)])
    ua = Link("left_upper_arm", (0, 0, -0.06), 0.906, (0, 0, -0.07), box_I(0.906, 0.06, 0.06, 0.17),
              J("left_shoulder_yaw", (0, 0, 1), *ranges[2], arm[2], tau[2], qd[2], kp[2], kd[2], est_arm=est),
              geoms=[vcap((0, 0, 0), (0, 0, -0.17), 0.032), ccap((0, 0, -0.02), (0, 0, -0.15), 0.03)])
    la = Link("left_lower_arm", (0, 0, -0.17), 0.348, (0, 0, -0.11), box_I(0.348, 0.04, 0.04, 0.25),
              J("left_elbow", (0, 1, 0), *ranges[3], arm[3], tau[3], qd[3], kp[3], kd[3], est_arm=est),
              geoms=[vcap((0, 0, 0), (0, 0, -0.23), 0.024), vbox((0, 0, -0.25), (0.025, 0.02, 0.03), DARK),
                     ccap((0, 0, -0.03), (0, 0, -0.24), 0.025)],
              sites=[("left_hand", (0, 0, -0.25))])
    return chain(sp, sr, ua, la)

# ================================================================ Tello
def tello():
    # estimates: torque/speed (6:1 QDD), rotor inertia, torso electronics/battery, arm (MIT) placement
    arm_r = [(-3, 3), (-3, 3), (-3, 3), (-3, 3)]
    I_r = 36 * 6.0e-5  # rotor Izz 6e-5 kg m^2 (estimate) reflected through 6:1
    torso = Link("torso", (0, 0, 0.7), 4.872, (0, 0, 0.07), box_I(4.872, 0.14, 0.22, 0.30),
                 geoms=[vbox((0, 0, 0.07), (0.07, 0.11, 0.15), BLUE), vbox((0.0, 0, 0.24), (0.05, 0.05, 0.03), DARK),
                        vbox((0, 0, -0.06), (0.05, 0.15, 0.03), DARK),
                        cbox((0, 0, 0.07), (0.07, 0.11, 0.15), name="torso_collision")],
                 sites=[("imu", (0, 0, 0.0))],
                 note="torso: 2.30 kg frame (published) + 2.572 kg electronics/battery (estimate), whole robot 18.0 kg (estimate)")
    hy = Link("left_hip_yaw_link", (0, 0.126, -0.087), 1.33, (0, 0, -0.07), box_I(1.33, 0.09, 0.09, 0.14),
              J("left_hip_yaw", (0, 0, 1), -0.6, 0.6, I_r, 24, 30, 60, 1.5, True, True, True, True),
              geoms=[vcap((0, 0, 0), (0, 0, -0.12), 0.045, DARK)],
              note="left leg: hip yaw (z), hip roll (x), hip pitch (y), knee (y), ankle pitch (y)")
    hr = Link("left_hip_roll_link", (0, 0, -0.1425), 0.44, (0, 0, 0), box_I(0.44, 0.06, 0.06, 0.06),
              J("left_hip_roll", (1, 0, 0), -0.5, 0.8, 2 * I_r, 48, 30, 100, 2.0, True, True, True, True),
              geoms=[dict(cls="visual", type="cylinder", fromto=(-0.04, 0, 0, 0.04, 0, 0), size=(0.035,), rgba=DARK)])
    th = Link("left_thigh", (0, 0, 0), 1.54, (0, 0, -0.07), box_I(1.54, 0.08, 0.08, 0.2268),
              J("left_hip_pitch", (0, 1, 0), -1.8, 1.0, 2 * I_r, 48, 30, 150, 5.0, True, True, True, True),
              geoms=[vcyl_y((0, 0, 0), 0.04, 0.045), vcap((0, 0, -0.02), (0, 0, -0.2268), 0.038),
                     ccap((0, 0, -0.05), (0, 0, -0.20), 0.04)])
    sh = Link("left_shank", (0, 0, -0.2268), 0.31, (0, 0, -0.11), box_I(0.31, 0.05, 0.05, 0.26),
              J("left_knee", (0, 1, 0), 0.0, 2.4, 2 * I_r, 48, 30, 400, 8.0, True, True, True, True),
              geoms=[vcyl_y((0, 0, 0), 0.032, 0.035), vcap((0, 0, 0), (0, 0, -0.26), 0.024),
                     ccap((0, 0, -0.03), (0, 0, -0.23), 0.025)])
    ft = Link("left_foot", (0, 0, -0.260), 0.10, (0.025, 0, -0.028), box_I(0.10, 0.15, 0.04, 0.02),
              J("left_ankle_pitch", (0, 1, 0), -1.2, 1.2, 2 * I_r, 48, 30, 120, 2.0, True, True, True, True),
              geoms=[vcap((0, 0, 0), (0, 0, -0.025), 0.018, DARK),
                     vbox((0.025, 0, -0.031), (0.075, 0.02, 0.008), ORANGE),
                     *line_foot(-0.05, 0.10, -0.029, 0.012)],
              sites=[("left_toe", (0.10, 0, -0.041)), ("left_heel", (-0.05, 0, -0.041))])
    leg = chain(hy, hr, th, sh, ft)
    # MIT arm: torque 34 (shoulders) / 55 (elbow), speed 48 / 30, reflected inertia 0.012 / 0.030
    arm = mit_arm(1, (0, 0.155, 0.17), arm_r, (34, 34, 34, 55), (48, 48, 48, 30), (0.012, 0.012, 0.012, 0.030),
                  (40, 40, 30, 30), (1.0, 1.0, 0.8, 0.8), True)
    torso.children = [leg, mirror_link(leg), arm, mirror_link(arm)]
    meta = dict(base_target=0.68, arm_q=dict(shoulder_pitch=0.0, shoulder_roll=0.12, shoulder_yaw=0.0, elbow=-0.5),
                leg_names=("hip_pitch", "knee", "ankle_pitch"), knee0=1.0)
    return torso, meta

# ================================================================ MIT Humanoid
def mit():
    t10 = 10 * D
    yaw_axis = (-math.sin(t10), 0, math.cos(t10))
    R = (-3, 3)
    torso = Link("torso", (0, 0, 0.65), 7.954, (0, 0, 0.10), box_I(7.954, 0.18, 0.26, 0.42),
                 geoms=[vbox((0, 0, 0.12), (0.08, 0.12, 0.19), BLUE), vbox((0, 0, -0.03), (0.06, 0.10, 0.04), DARK),
                        vbox((0.0, 0, 0.35), (0.06, 0.07, 0.045), DARK),
                        cbox((0, 0, 0.12), (0.08, 0.12, 0.19), name="torso_collision")],
                 sites=[("imu", (0, 0, 0.0))],
                 note="base (torso) 7.954 kg")
    hy = Link("left_hip_yaw_link", (0, 0.079, -0.05), 0.843, (0, 0, -0.03), box_I(0.843, 0.07, 0.07, 0.07),
              J("left_hip_yaw", yaw_axis, -3, 3, 0.012, 34, 48, 60, 1.5, est_arm=True),
              geoms=[vcap((0, 0, 0.01), (0, 0, -0.05), 0.035, DARK)],
              note="left leg: hip yaw (axis tilted -10 deg), hip abad (x), hip pitch (y), knee (y), ankle pitch (y)")
    hr = Link("left_hip_abad_link", (0, 0, -0.07), 1.2, (0, 0, 0), box_I(1.2, 0.08, 0.08, 0.08),
              J("left_hip_abad", (1, 0, 0), -3, 3, 0.012, 34, 48, 100, 2.0, est_arm=True),
              geoms=[dict(cls="visual", type="cylinder", fromto=(-0.045, 0, 0, 0.045, 0, 0), size=(0.04,), rgba=DARK)])
    kz = math.sqrt(0.2495**2 - 0.013**2)
    th = Link("left_upper_leg", (0, 0, 0), 2.635, (-0.004, 0, -0.06), box_I(2.635, 0.09, 0.09, 0.25),
              J("left_hip_pitch", (0, 1, 0), -3, 3, 0.020, 72, 40, 200, 6.0, est_arm=True),
              geoms=[vcyl_y((0, 0, 0), 0.05, 0.05), vcap((0, 0, -0.02), (-0.013, 0, -kz), 0.04),
                     ccap((-0.003, 0, -0.06), (-0.011, 0, -0.21), 0.042)])
    sh = Link("left_lower_leg", (-0.013, 0, -kz), 0.346, (0, 0, -0.11), box_I(0.346, 0.05, 0.05, 0.2785),
              J("left_knee", (0, 1, 0), 0, 3, 0.079, 144, 20, 450, 10.0, est_arm=True),
              geoms=[vcyl_y((0, 0, 0), 0.035, 0.035), vcap((0, 0, 0), (0, 0, -0.2785), 0.025),
                     ccap((0, 0, -0.03), (0, 0, -0.25), 0.026)])
    ft = Link("left_foot", (0, 0, -0.2785), 0.280, (0.02, 0, -0.028), box_I(0.280, 0.16, 0.05, 0.03),
              J("left_ankle_pitch", (0, 1, 0), -1.5, 1.5, 0.048, 68, 24, 160, 4.0, est_arm=True),
              geoms=[vcap((0, 0, 0), (0, 0, -0.02), 0.02, DARK), vbox((0.02, 0, -0.03), (0.08, 0.025, 0.01), ORANGE),
                     *line_foot(-0.06, 0.10, -0.0285, 0.013)],
              sites=[("left_toe", (0.10, 0, -0.0415)), ("left_heel", (-0.06, 0, -0.0415))])
    leg = chain(hy, hr, th, sh, ft)
    arm = mit_arm(1, (0, 0.16, 0.304), [R] * 4, (34, 34, 34, 55), (48, 48, 48, 30), (0.012, 0.012, 0.012, 0.030),
                  (40, 40, 30, 30), (1.0, 1.0, 0.8, 0.8), True)
    torso.children = [leg, mirror_link(leg), arm, mirror_link(arm)]
    meta = dict(base_target=0.64, arm_q=dict(shoulder_pitch=0.0, shoulder_roll=0.12, shoulder_yaw=0.0, elbow=-0.5),
                leg_names=("hip_pitch", "knee", "ankle_pitch"), knee0=0.9)
    return torso, meta

# ================================================================ Digit
def digit():
    a, b = 25 * D, 45 * D  # built-in pitch of the upper leg (back) and tarsus (forward) at q = 0 (estimate)
    torso = Link("torso", (0, 0, 0.95), 15.0, (0, 0, 0.26), (0.376, 0.344, 0.0987),
                 geoms=[vbox((0, 0, 0.22), (0.08, 0.115, 0.23), BLUE), vbox((0.0, 0, 0.50), (0.07, 0.10, 0.05), DARK),
                        vbox((0, 0, -0.02), (0.07, 0.12, 0.05), DARK),
                        cbox((0, 0, 0.22), (0.08, 0.115, 0.23), name="torso_collision")],
                 sites=[("imu", (0, 0, 0.0))],
                 note="torso 15.0 kg; inertia about its CoM 0.376 / 0.344 / 0.0987 (Agility's public model, rounded)")
    deg = lambda lo, hi: (lo * D, hi * D)
    hr = Link("left_hip_roll_link", (0, 0.091, -0.04), 0.915, (0, 0, -0.02), box_I(0.915, 0.10, 0.08, 0.08),
              J("left_hip_roll", (1, 0, 0), *deg(-60, 60), 0.1738, 126.7, 4.58, 400, 8, est_arm=True),
              geoms=[dict(cls="visual", type="cylinder", fromto=(-0.06, 0, 0, 0.06, 0, 0), size=(0.05,), rgba=DARK)],
              note="left leg (serial simplification): hip roll (x), hip yaw (z), hip pitch (y), thigh 0.12 -> "
                   "shin 0.435 (shin spring rigid, welded to the thigh) -> knee actuator modelled at the tarsus "
                   "joint (heel spring rigid: the knee motor turns the tarsus) -> tarsus 0.408 -> toe pitch (y), toe roll (x)")
    hy = Link("left_hip_yaw_link", (0, 0, -0.05), 0.818, (0, 0, -0.03), box_I(0.818, 0.08, 0.08, 0.08),
              J("left_hip_yaw", (0, 0, 1), *deg(-40, 40), 0.0679, 79.2, 7.33, 300, 6, est_arm=True),
              geoms=[vcap((0, 0, 0), (0, 0, -0.05), 0.045, DARK)])
    th = Link("left_thigh", (0, 0, -0.06), 6.244, (0, 0, -0.05), box_I(6.244, 0.14, 0.12, 0.16), pitch=a,
              joint=J("left_hip_pitch", (0, 1, 0), *deg(-60, 90), 0.1205, 216.9, 8.51, 1200, 60, est_arm=True),
              geoms=[vcyl_y((0, 0, 0), 0.07, 0.06), vcap((0, 0, 0), (0, 0, -0.12), 0.065, GREY),
                     ccap((0, 0, -0.02), (0, 0, -0.10), 0.065)])
    sn = Link("left_shin", (0, 0, -0.12), 2.422, (0, 0, -0.18), box_I(2.422, 0.08, 0.06, 0.435),
              geoms=[vcyl_y((0, 0, 0), 0.05, 0.04), vcap((0, 0, 0), (0, 0, -0.435), 0.035),
                     ccap((0, 0, -0.05), (0, 0, -0.40), 0.035)],
              note="shin: welded to the thigh (no joint; the knee's mass and the shin spring are in here)")
    ts = Link("left_tarsus", (0, 0, -0.435), 1.87, (0, 0, -0.17), box_I(1.87, 0.06, 0.05, 0.408), pitch=-(a + b),
              joint=J("left_knee", (0, 1, 0), *deg(-80, 58), 0.1205, 231.3, 8.51, 3500, 120, est_arm=True),
              geoms=[vcyl_y((0, 0, 0), 0.04, 0.04), vcap((0, 0, 0), (0, 0, -0.408), 0.028),
                     ccap((0, 0, -0.04), (0, 0, -0.38), 0.03)])
    tp = Link("left_toe_pitch_link", (0, 0, -0.408), 0.10, (0, 0, 0), box_I(0.10, 0.04, 0.04, 0.04), pitch=b,
              joint=J("left_toe_pitch", (0, 1, 0), *deg(-44, 34), 0.0361, 42, 11.52, 1000, 40, est_arm=True),
              geoms=[vcyl_y((0, 0, 0), 0.025, 0.03, DARK)])
    tr = Link("left_foot", (0, 0, 0), 0.531, (0.01, 0, -0.03), box_I(0.531, 0.20, 0.08, 0.03),
              joint=J("left_toe_roll", (1, 0, 0), *deg(-37, 33), 0.0361, 42, 11.52, 300, 3, est_arm=True),
              geoms=[vbox((0.01, 0, -0.04), (0.10, 0.04, 0.01), ORANGE),
                     cbox((0.01, 0, -0.04), (0.10, 0.04, 0.01), cls="foot", name="left_foot_collision")],
              sites=[("left_toe", (0.11, 0, -0.05)), ("left_heel", (-0.09, 0, -0.05))])
    leg = chain(hr, hy, th, sn, ts, tp, tr)
    # Digit arm: shoulder roll (x), shoulder pitch (y), shoulder yaw (z), elbow (y); lengths are estimates
    s1 = Link("left_shoulder_roll_link", (0, 0.12, 0.40), 0.535, (0, 0.03, 0), box_I(0.535, 0.08, 0.08, 0.08),
              J("left_shoulder_roll", (1, 0, 0), *deg(-75, 75), 0.1738, 126.7, 4.58, 200, 4, est_arm=True),
              geoms=[dict(cls="visual", type="cylinder", fromto=(-0.05, 0.0, 0, 0.05, 0.0, 0), size=(0.045,), rgba=DARK)],
              note="left arm: shoulder roll (x), shoulder pitch (y), shoulder yaw (z), elbow (y)")
    s2 = Link("left_shoulder_pitch_link", (0, 0.06, 0), 1.44, (0, 0, -0.05), box_I(1.44, 0.09, 0.09, 0.12),
              J("left_shoulder_pitch", (0, 1, 0), *deg(-145, 145), 0.1738, 126.7, 4.58, 200, 4, est_arm=True),
              geoms=[vcyl_y((0, 0, 0), 0.045, 0.04), vcap((0, 0, 0), (0, 0, -0.08), 0.045, DARK)])
    s3 = Link("left_upper_arm", (0, 0, -0.08), 1.065, (0, 0, -0.08), box_I(1.065, 0.07, 0.07, 0.18),
              J("left_shoulder_yaw", (0, 0, 1), *deg(-100, 100), 0.0679, 79.2, 7.33, 150, 3, est_arm=True),
              geoms=[vcap((0, 0, 0), (0, 0, -0.18), 0.04), ccap((0, 0, -0.03), (0, 0, -0.16), 0.04)])
    s4 = Link("left_lower_arm", (0, 0, -0.18), 0.56, (0, 0, -0.13), box_I(0.56, 0.05, 0.05, 0.30),
              J("left_elbow", (0, 1, 0), *deg(-77.5, 77.5), 0.1738, 126.7, 4.58, 150, 3, est_arm=True),
              geoms=[vcyl_y((0, 0, 0), 0.04, 0.035, DARK), vcap((0, 0, 0), (0, 0, -0.28), 0.03),
                     vbox((0, 0, -0.30), (0.03, 0.025, 0.035), DARK), ccap((0, 0, -0.04), (0, 0, -0.29), 0.032)],
              sites=[("left_hand", (0, 0, -0.30))])
    arm = chain(s1, s2, s3, s4)
    torso.children = [leg, mirror_link(leg), arm, mirror_link(arm)]
    meta = dict(base_target=0.90, arm_q=dict(shoulder_roll=0.12, shoulder_pitch=0.0, shoulder_yaw=0.0, elbow=-0.5),
                leg_names=("hip_pitch", "knee", "toe_pitch"), knee0=-0.3)
    return torso, meta

# ================================================================ nominal pose + config
_POLICY_WALK = {"tello": [
    "walk_com_height_drop = 0.06   # m, the walk 6 cm below standing while the BG-policy plans (its ~0.9-1 m/s:",
    "                              # the trailing knee reached its straight stop at the usual 2 cm)",
    "mpc_kinematic_box = true      # ... and the MPC keeps the CoM within the policy's 2D kinematic box"],
    "mit_humanoid": [
    "walk_com_height_drop = 0.06   # m, the walk 6 cm below standing while the BG-policy plans (Tello's setting:",
    "                              # 24 of 30 random courses ended on the flat without it, 12 with both)",
    "mpc_kinematic_box = true      # ... and the MPC keeps the CoM within the policy's 2D kinematic box"]}
"""Per-robot [policy] walk adjustments (RobotConfig.policy), measured with the policy on 30 random courses
(README, session 20); Digit's are not set (2-3 of its 30 runs ended on the flat without them, 26 with the box)."""


def fk(m, d, qpos):
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d); mujoco.mj_comPos(m, d)
    return d

def sole_points(m, d):
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in ("left_toe", "left_heel", "right_toe", "right_heel")]
    return np.array([d.site_xpos[i] for i in ids])

def set_joint(m, qpos, name, val):
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
    qpos[m.jnt_qposadr[jid]] = val

def nominal(m, meta, joints):
    d = mujoco.MjData(m)
    hp, kn, an = meta["leg_names"]
    def make(h, k):
        q = np.zeros(m.nq); q[3] = 1.0
        for side, sgn in (("left", 1), ("right", -1)):
            for jn, val in meta["arm_q"].items():
                j = next(j for j in joints if j.name == f"{side}_{jn}")
                mirror = not (abs(j.axis[0]) < 1e-12 and abs(j.axis[2]) < 1e-12)
                set_joint(m, q, j.name, val * (sgn if mirror else 1))
            set_joint(m, q, f"{side}_{hp}", h); set_joint(m, q, f"{side}_{kn}", k); set_joint(m, q, f"{side}_{an}", -(h + k))
        fk(m, d, q)
        P = sole_points(m, d)
        q[2] = -P[:, 2].min()
        fk(m, d, q)
        P = sole_points(m, d)
        com = d.subtree_com[1].copy()
        return q, P, com
    def res(x):
        q, P, com = make(*x)
        return np.array([q[2] - meta["base_target"], com[0] - P[:, 0].mean()])
    x = np.array([-0.3 if meta["knee0"] > 0 else 0.1, meta["knee0"]])
    for _ in range(30):
        r = res(x)
        Jm = np.zeros((2, 2))
        for i in range(2):
            dx = np.zeros(2); dx[i] = 1e-6
            Jm[:, i] = (res(x + dx) - r) / 1e-6
        x = x - np.linalg.solve(Jm, r)
        if np.abs(r).max() < 1e-10:
            break
    q, P, com = make(*x)
    return q, P, com, x

def toml_f(x):
    return repr(round(float(x), 9) + 0.0)

def main(outdir):
    import os
    specs = dict(
        tello=(tello, "Tello", "Tello (UIUC)", 0.0,
               "     Published (robots.md): leg geometry, link masses 9.75 kg (torso + legs). ESTIMATES: torque and speed\n"
               "     limits, rotor inertia, joint ranges, torso electronics/battery mass (whole robot 18.0 kg),\n"
               "     arms (the MIT Humanoid arm, placement estimated)."),
        mit_humanoid=(mit, "MIT Humanoid", "MIT Humanoid", 0.0,
               "     Published (robots.md): masses, thigh/shank, hip width, limits. ESTIMATES: offsets between hip\n"
               "     yaw/abad/pitch, foot toe/heel, arm link lengths, shoulder width, link inertias (boxes)."),
        digit=(digit, "Digit", "Digit v3 (Agility Robotics), serial simplification", -0.25,
               "     Serial simplification of Digit's closed-chain legs: springs rigid, the knee motor drives the\n"
               "     tarsus (modelled as a hinge at the shin-tarsus joint), toe pitch / toe roll actuated directly.\n"
               "     Published: masses, segment lengths, ranges, torque/speed limits. ESTIMATES: hip offsets, the\n"
               "     built-in pitch of thigh/tarsus at q = 0, foot size, arm lengths, rotor inertia."),
    )
    for name, (fn, title, desc, hshift, comment) in specs.items():
        torso, meta = fn()
        xml, joints = write_mjcf(name, title, torso, comment)
        d = os.path.join(outdir, name); os.makedirs(d, exist_ok=True)
        m = mujoco.MjModel.from_xml_string(xml)
        q, P, com, x = nominal(m, meta, joints)
        key = f'  <keyframe>\n    <!-- standing at the nominal height, both soles flat on z = 0 -->\n    <key name="stand" qpos="{v(q)}"/>\n  </keyframe>\n</mujoco>\n'
        xml = xml.replace("</mujoco>\n", key)
        open(os.path.join(d, f"{name}.xml"), "w").write(xml)
        open(os.path.join(d, "scene.xml"), "w").write(write_scene(name))
        m = mujoco.MjModel.from_xml_string(xml)
        dd = mujoco.MjData(m); fk(m, dd, q)
        mass = float(m.body_subtreemass[1])
        com_h = float(com[2])
        # foot centre (mean of toe/heel) relative to the CoM in the nominal pose
        lf = P[:2].mean(0) - com; rf = P[2:].mean(0) - com
        y0 = 0.5 * (lf[1] - rf[1])
        # leg length hip pitch -> ankle (sum of the sagittal segments), for the kinematic box estimate
        hp = dd.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, {"tello": "left_thigh", "mit_humanoid": "left_upper_leg", "digit": "left_thigh"}[name])]
        ank = dd.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, {"tello": "left_foot", "mit_humanoid": "left_foot", "digit": "left_toe_pitch_link"}[name])]
        sole_below_ank = ank[2] - P[0, 2]
        hip_rel = hp[2] - com[2]
        L = {"tello": 0.2268 + 0.260, "mit_humanoid": 0.2495 + 0.2785, "digit": 0.555 + 0.408}[name]
        z_min = hip_rel - 0.97 * L - sole_below_ank
        z_max = hip_rel - 0.55 * L - sole_below_ank
        xh = 0.45 * L
        segs = {
            "tello": [("thigh", "left_thigh", "left_shank", 0.2268), ("shank", "left_shank", "left_foot", 0.260)],
            "mit_humanoid": [("thigh", "left_upper_leg", "left_lower_leg", 0.2495), ("shank", "left_lower_leg", "left_foot", 0.2785)],
            "digit": [("thigh", "left_thigh", "left_shin", 0.12), ("shin", "left_shin", "left_tarsus", 0.435),
                      ("tarsus", "left_tarsus", "left_toe_pitch_link", 0.408)],
        }[name]
        pub_mass = {"tello": 18.0, "mit_humanoid": 24.25, "digit": 47.9}[name]
        lines = [f'# {desc}: bgloco robot config (schema: robots/config.py, RobotConfig).',
                 '# Units: m, kg, rad, N m, rad/s. Frames: x forward, y left, z up. "ESTIMATE" marks a value that',
                 '# is not published (../../../shared/reference/robots.md); it was chosen to be plausible.',
                 '# Written by robots/_generate.py with the MJCF (edit there and rerun); the joint table must match',
                 '# the MJCF (checked at load and by tests/test_robots.py).',
                 f'name = "{name}"', f'description = "{desc}"',
                 f'mjcf = "{name}.xml"            # robot alone (pinocchio builds from this file)',
                 'scene = "scene.xml"            # robot + floor + light (MuJoCo)',
                 'keyframe = "stand"', 'free_joint = "root"', 'torso_body = "torso"', 'imu_site = "imu"',
                 f'mass_total = {toml_f(pub_mass)}' + ('   # ESTIMATE: whole robot not published (robots.md: 16-20 kg plausible)' if name == "tello" else '   # published'),
                 f'mass_total_is_estimate = {"true" if name == "tello" else "false"}',
                 f'base_height_nominal = {toml_f(q[2])}   # m, torso origin above the floor at the "stand" keyframe',
                 f'com_height_nominal = {toml_f(com_h)}   # m, whole-body CoM above the floor at "stand"',
                 f'foot_offset_y0 = {toml_f(y0)}   # m, p_f,y0: nominal lateral foot offset from the CoM (footstep placement)',
                 '', '[feet.left]', 'toe = "left_toe"', 'heel = "left_heel"', '[feet.right]', 'toe = "right_toe"', 'heel = "right_heel"',
                 '', '[hands]', 'left = "left_hand"', 'right = "right_hand"',
                 '', '# BG kinematic box (paper: kinematics constraint of the TO), foot centre relative to the CoM:',
                 '#   |x_foot - x_com - x_nominal| <= x_half,  z_min <= z_foot - z_com <= z_max.',
                 '# ESTIMATE: from the leg length L (hip pitch -> ankle): z between 0.97 L and 0.55 L below the hip, x_half = 0.45 L.',
                 '[kinematic_box]', f'x_nominal = {toml_f(0.5 * (lf[0] + rf[0]))}', f'x_half = {toml_f(xh)}',
                 f'z_min = {toml_f(z_min)}', f'z_max = {toml_f(z_max)}',
                 '', '[policy]', f'obs_height_shift = {toml_f(hshift)}   # m, added to the observed height before the policy (paper: Digit -0.25)',
                 *(_POLICY_WALK.get(name, [])),
                 '', '# published segment lengths, measured between body origins (the joints) by the tests']
        for sn, fb, tb, ln in segs:
            lines += ['[[segments]]', f'name = "{sn}"', f'from_body = "{fb}"', f'to_body = "{tb}"', f'length = {toml_f(ln)}']
        lines += ['', '# Actuated joints, in order: the order of MuJoCo qpos/qvel/actuators and of pinocchio q/v.',
                  '# q_nominal: the "stand" pose. q_min/q_max: joint range (= MJCF). tau_max: torque limit (= actuator',
                  '# ctrlrange). qd_max: speed limit. armature: reflected rotor inertia (= MJCF), kg m^2.',
                  '# kp/kd: gains for holding a pose (N m/rad, N m s/rad): stiff enough that plain joint PD, no\n'
                  '# gravity compensation, holds the stand (sag < ~0.03 rad); kd_damp: damping-mode gain (N m s/rad).']
        for j in joints:
            qn = q[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j.name)]]
            est = []
            if j.est_range: est.append("range")
            if j.est_tau: est.append("tau_max")
            if j.est_qd: est.append("qd_max")
            if j.est_arm: est.append("armature")
            est.append("gains")
            lines += ['[[joints]]', f'name = "{j.name}"', f'q_nominal = {toml_f(qn)}',
                      f'q_min = {toml_f(j.lo)}', f'q_max = {toml_f(j.hi)}', f'tau_max = {toml_f(j.tau)}', f'qd_max = {toml_f(j.qd)}',
                      f'armature = {toml_f(j.armature)}', f'kp = {toml_f(j.kp)}', f'kd = {toml_f(j.kd)}', f'kd_damp = {toml_f(1.5 * j.kd)}',
                      f'# ESTIMATE: {", ".join(est)}']
        open(os.path.join(d, "config.toml"), "w").write("\n".join(lines) + "\n")
        print(name, "mass", mass, "base", q[2], "com", com, "x", x, "y0", y0, "box", z_min, z_max, xh)

if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__)))
