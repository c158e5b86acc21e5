"""The emulated robot: physics, motor firmware, devices and judge, with no transport.

`Emulator` owns one MuJoCo model/data built from a robot and a course. The
harness (harness.py) moves it forward and turns what its devices deliver into
LCM messages; tests drive it directly.

Time is counted in integer physics steps (`step`, timestep `dt`), so device
schedules, command timeouts and pushes are exact and repeat from run to run.

Motor firmware (docs/sim_protocol.md): the newest command is held (zero-order
hold) and at every physics step each motor applies

    tau = clamp(kp (q_des - q) + kd (qd_des - qd) + tau_ff, -tau_max, tau_max)

with the true joint state (the motor's own encoder). It is evaluated inside
MuJoCo: each robot motor is an affine actuator (scene.py) with, for gear g,

    force = gain0 * ctrl + bias1 * length + bias2 * velocity,   ctrl = 1,
    gain0 = (kp q_des + kd qd_des + tau_ff) / g,  bias1 = -kp / g^2,  bias2 = -kd / g^2,

since length = g q and velocity = g qd; `forcerange` = +-tau_max / g is the
clamp. MODE_DAMP commands apply tau = -kd qd. No accepted command for
`command_timeout` s: damping, tau = -kd_damp qd (the robot's damping gains),
counted in `command_timeouts`.

Via CAN (`motors`, a `can_motors.CanMotorBus`; `bgloco harness --via-can`): the joint
command never reaches the actuators. Instead, at every physics step, the emulated motor
firmware (MIT law on the decoded, quantised CAN frames, per-motor torque clamp, 25 ms
firmware timeout) gives the motor torques from the true state mapped to the motors
(p = J (q - q_off), pd = J qd), and the joint torques tau_q = J^T tau_p are applied as
pure actuator forces (gain0 = tau_q / g, no bias terms; `forcerange` still clamps at
tau_max). The physics then advances one step at a time (the law changes every step), the
CAN buses are served before each step, and the joint encoders are not sampled (the motor
replies are the joint state, published by `bgloco can-bridge`). No harness-level command
timeout runs: the firmware's own does.

Device timing: encoders read q, qd at the sample step exactly and the torque
of the firmware law at that state; the IMU and the CoM (for the height map
and the judge) come from MuJoCo's sensors of the last physics step, i.e. one
step (0.5 ms) old, which is part of the IMU's latency.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from bgloco.messages import bglcm, joint_order_hash
from bgloco.sim_harness import devices as dev
from bgloco.sim_harness.courses import Course
from bgloco.sim_harness.judge import Judge, JudgeConfig
from bgloco.sim_harness.scene import SceneConfig, build_scene


def yaw_of_quat(w: float, x: float, y: float, z: float) -> float:
    """Heading about world +z, rad, of the unit quaternion (w, x, y, z)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class Deliveries:
    """The newest sample of each device delivered since the last `take` (None: nothing new)."""

    encoders: dev.EncoderSample | None
    imu: dev.ImuSample | None
    heightmap: dev.HeightMapSample | None


def _as_slice(idx: np.ndarray):
    """A contiguous index array as a slice (indexing is then a cheap view), else the array."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class Emulator:
    """Physics + firmware + devices + judge of one robot on one course."""

    def __init__(
        self,
        robot,
        course: Course,
        *,
        seed: int = 0,
        scene_config: SceneConfig = SceneConfig(),
        devices_config: dev.DevicesConfig = dev.DevicesConfig(),
        judge_config: JudgeConfig = JudgeConfig(),
        command_timeout: float = 0.02,
        carry_box_kg: float = 0.0,
        take_every: int | None = None,
        motors=None,
    ):
        """`take_every`: in lockstep, the control period in physics steps (`take` is called only
        then, so device samples superseded before it are not computed); None: every sample.
        `motors`: a `can_motors.CanMotorBus` driving the joints instead of the joint command
        (see the module docstring); None: the joint-space firmware law."""
        self.motors = motors
        self.robot = robot
        self.scene_config = scene_config
        self.devices_config = devices_config
        self.judge_config = judge_config
        self.carry_box_kg = carry_box_kg
        self.take_every = take_every
        self.dt = scene_config.timestep
        self.timeout_steps = int(round(command_timeout / self.dt))
        self.joint_hash = joint_order_hash(robot.joint_names)
        self.n = len(robot.joint_names)
        self.tau_max = np.array(robot.limits.tau_max, dtype=float)
        self._neg_tau_max = -self.tau_max
        self.kd_damp = np.array(robot.limits.kd_damp, dtype=float)
        dc = devices_config
        self.clocks = {
            "encoders": dev.SampleClock("encoders", dc.encoders.rate, dc.encoders.latency, self.dt),
            "imu": dev.SampleClock("imu", dc.imu.rate, dc.imu.latency, self.dt),
            "heightmap": dev.SampleClock("heightmap", dc.heightmap.rate, dc.heightmap.latency, self.dt),
        }
        # counters over the emulator's life (kept across resets)
        self.command_timeouts = 0  # times the firmware fell back to damping for lack of commands
        self.damping_steps = 0  # physics steps spent in timeout damping
        self.commands_accepted = 0
        self.commands_rejected = 0
        self.reject_reasons: dict[str, int] = {}
        self.course = None
        self.reset(course, seed)

    # ------------------------------------------------------------------ setup

    def reset(self, course: Course | None = None, seed: int | None = None) -> None:
        """Back to the start pose (a new course rebuilds the scene); devices re-seeded from `seed`."""
        if course is not None and course != self.course:
            self.course = course
            self.scene = build_scene(self.robot, course, self.scene_config, carry_box_kg=self.carry_box_kg)
            self.model = self.scene.model
            self.data = mujoco.MjData(self.model)
            s = self.scene
            self._qi, self._vi, self._ai = s.joint_qpos_idx, s.joint_dof_idx, s.actuator_idx
            self._gear = s.actuator_gear
            self._gear_one = bool(np.all(self._gear == 1.0))
            self._qi, self._vi, self._ai = (_as_slice(i) for i in (self._qi, self._vi, self._ai))
            self._free_qadr = int(self.model.jnt_qposadr[self.model.body_jntadr[s.torso_body]])
            # views into the MjData buffers (which never move), made once: the joint state when
            # the joints are contiguous (else indexed at each use) and the IMU's sensor slices
            d = self.data
            self._q_view = d.qpos[self._qi] if isinstance(self._qi, slice) else None
            self._qd_view = d.qvel[self._vi] if isinstance(self._vi, slice) else None
            sd = d.sensordata
            self._imu_views = (sd[s.imu_quat_adr:s.imu_quat_adr + 4], sd[s.imu_gyro_adr:s.imu_gyro_adr + 3],
                               sd[s.imu_accel_adr:s.imu_accel_adr + 3])
            self.judge = Judge(course, s, self.robot.config.base_height_nominal, self.judge_config)
        if seed is not None:
            self.seed = int(seed)
        ss = np.random.SeedSequence(self.seed % 2**64)  # any int64 (sim_control_t.seed may be negative)
        r_enc, r_imu, r_hm = (np.random.default_rng(s) for s in ss.spawn(3))
        dc = self.devices_config
        self.encoders = dev.JointEncoders(dc.encoders, self.n, r_enc)
        self.imu = dev.Imu(dc.imu, r_imu)
        self.scanner = dev.HeightScanner(dc.heightmap, r_hm)
        # odometry-frame perception: true (t, CoM, yaw) at the device samples of the last 0.5 s, and
        # the newest estimate against the truth at its time (None: none yet, scans in the world frame)
        self._odometry = dc.heightmap.frame == "odometry"
        self._truth_at: deque = deque(maxlen=max(16, int(round(0.5 / self.dt))))
        self._odom: tuple | None = None
        for c in self.clocks.values():
            c.reset()
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = self.scene.qpos_start
        d.ctrl[self._ai] = 1.0
        self.step = 0
        self.last_command_step: int | None = None  # step of the newest accepted command
        self.timed_out = False  # True while in timeout damping
        self.command = None  # newest accepted joint_command_t
        self._push_end = -1  # step at which the current push ends (-1: none)
        d.xfrc_applied[:] = 0.0
        if self.motors is None:
            self._set_damping()
        else:
            self.use_motor_torques()
        mujoco.mj_forward(m, d)
        self.judge.reset(d)
        if self.motors is not None:  # the motors' encoders read the start pose (for their replies)
            self.motors.torques(d.qpos[self._qi], d.qvel[self._vi], self.t)
        self._sample(0)
        for c in self.clocks.values():  # the devices ran before t = 0: first samples already delivered
            c.deliver_all_now(0)

    # ------------------------------------------------------------------ time

    @property
    def t(self) -> float:
        """Simulation time, s."""
        return self.step * self.dt

    def utime(self, step: int | None = None) -> int:
        """Simulation time in microseconds (exact integer arithmetic)."""
        return int(round((self.step if step is None else step) * self.dt * 1e6))

    # ------------------------------------------------------------------ firmware

    def _set_gains(self, q_des, qd_des, kp, kd, tau_ff) -> None:
        m, g = self.model, self._gear
        a = self._ai
        c = kp * q_des + kd * qd_des + tau_ff
        if self._gear_one:
            m.actuator_gainprm[a, 0] = c
            m.actuator_biasprm[a, 1] = -kp
            m.actuator_biasprm[a, 2] = -kd
        else:
            m.actuator_gainprm[a, 0] = c / g
            m.actuator_biasprm[a, 1] = -kp / g**2
            m.actuator_biasprm[a, 2] = -kd / g**2
        self._law = (c, kp, kd)
        self._law_key = None  # what set the gains, if a caller said (apply_command's law_key)

    def _set_damping(self, kd=None) -> None:
        z = np.zeros(self.n)
        self._set_gains(z, z, z, self.kd_damp if kd is None else kd, z)

    def _joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) of the robot's joints, (n,) each: views of the true state where possible."""
        q, qd = self._q_view, self._qd_view
        d = self.data
        return (d.qpos[self._qi] if q is None else q), (d.qvel[self._vi] if qd is None else qd)

    def joint_torque(self) -> np.ndarray:
        """(n,) N*m: the firmware law's torque at the current state (what the motors apply)."""
        c, kp, kd = self._law
        q, qd = self._joint_state()
        tau = c - kp * q - kd * qd
        # = np.clip(tau, -tau_max, tau_max), without np.clip's Python-level overhead
        return np.minimum(np.maximum(tau, self._neg_tau_max), self.tau_max)

    def apply_command(self, cmd, law_key: bytes | None = None) -> bool:
        """Hold `cmd` (a validated joint_command_t) from now on; False (and counted) if it does
        not fit this robot (joint-order hash or joint count).

        `law_key`: optional bytes that determine the command's mode, gains and targets (the
        harness passes the command's bytes without utime/seq/state_seq); when it equals the
        key of the law in force (the last command applied with a key, not replaced since by
        damping or a reset), the actuator parameters are already right and are not rewritten."""
        if cmd.joint_order_hash != self.joint_hash:
            return self._reject("joint_order_hash")
        if cmd.num_joints != self.n:
            return self._reject("num_joints")
        if law_key is not None and law_key == self._law_key:
            pass  # same mode, gains and targets as the law in force
        elif cmd.mode == bglcm.joint_command_t.MODE_DAMP:
            self._set_damping(np.array(cmd.kd, dtype=float))
            self._law_key = law_key
        else:
            q_des, qd_des, kp, kd, tau_ff = np.array((cmd.q_des, cmd.qd_des, cmd.kp, cmd.kd, cmd.tau_ff), dtype=float)
            self._set_gains(q_des, qd_des, kp, kd, tau_ff)
            self._law_key = law_key
        self.command = cmd
        self.last_command_step = self.step
        self.timed_out = False
        self.commands_accepted += 1
        return True

    def note_command(self, cmd) -> bool:
        """Via CAN: check and count a joint command heard on LCM without applying it (the CAN
        bridge turns it into motor frames; the harness only uses it to start physics).
        False (and counted) if it does not fit this robot."""
        if cmd.joint_order_hash != self.joint_hash:
            return self._reject("joint_order_hash")
        if cmd.num_joints != self.n:
            return self._reject("num_joints")
        self.command = cmd
        self.commands_accepted += 1
        return True

    def _reject(self, why: str) -> bool:
        self.commands_rejected += 1
        self.reject_reasons[why] = self.reject_reasons.get(why, 0) + 1
        return False

    # ------------------------------------------------------------------ pushes

    def push(self, wrench_W: np.ndarray, duration: float) -> None:
        """Apply force (3, N) and torque (3, N*m), world frame, on the torso for `duration` s from now."""
        self.data.xfrc_applied[self.scene.torso_body] = np.asarray(wrench_W, dtype=float)
        self._push_end = self.step + max(1, int(round(duration / self.dt)))

    # ------------------------------------------------------------------ stepping

    def _next_event(self, limit: int) -> int:
        k = self.step
        nxt = limit
        for c in self.clocks.values():
            nxt = min(nxt, c.next_needed(k, self.take_every))
            due = c.next_delivery()
            if due is not None and due > k:
                nxt = min(nxt, due)
        if self._push_end > k:
            nxt = min(nxt, self._push_end)
        if self.last_command_step is not None and not self.timed_out:
            nxt = min(nxt, max(k + 1, self.last_command_step + self.timeout_steps + 1))
        return nxt

    def advance(self, num_steps: int, on_step=None, *, serve_can: bool = True) -> None:
        """Step physics `num_steps` times, sampling devices, ending pushes and timing out
        commands at their exact steps. `on_step(emulator)` is called at every event step
        (via CAN: at every step). Via CAN, `serve_can` answers the buses' frames before each
        step (real time); a lockstep harness passes False: no frame can come while a period
        steps (the bridge waits for the next period's BG_IMU), so the buses are not polled."""
        if self.motors is not None:
            self._advance_can(num_steps, on_step, serve_can)
            return
        target = self.step + num_steps
        m, d = self.model, self.data
        while self.step < target:
            nxt = self._next_event(target)
            n = nxt - self.step
            if self.timed_out:
                self.damping_steps += n
            mujoco.mj_step(m, d, n)
            self.step = nxt
            if self.step == self._push_end:
                d.xfrc_applied[self.scene.torso_body] = 0.0
                self._push_end = -1
            if (self.last_command_step is not None and not self.timed_out
                    and self.step - self.last_command_step > self.timeout_steps):
                self.timed_out = True
                self.command_timeouts += 1
                self._set_damping()
            self._sample(self.step)
            if on_step is not None:
                on_step(self)

    def _advance_can(self, num_steps: int, on_step=None, serve: bool = True) -> None:
        """Via CAN: per physics step, serve the buses (with `serve`), run every motor's firmware
        law at the true state, apply tau_q = J^T tau_p through the joint actuators, step MuJoCo once."""
        m, d, mb = self.model, self.data, self.motors
        a, qi, vi = self._ai, self._qi, self._vi
        gain = m.actuator_gainprm
        g = None if self._gear_one else self._gear
        target = self.step + num_steps
        while self.step < target:
            t = self.step * self.dt
            if serve:
                mb.serve(t)
            tau = mb.torques(d.qpos[qi], d.qvel[vi], t)
            gain[a, 0] = tau if g is None else tau / g
            mujoco.mj_step(m, d, 1)
            self.step += 1
            if self.step == self._push_end:
                d.xfrc_applied[self.scene.torso_body] = 0.0
                self._push_end = -1
            self._sample(self.step)
            if on_step is not None:
                on_step(self)

    def use_motor_torques(self) -> None:
        """Via CAN: actuators become pure torque sources (force = gain0 * ctrl, no bias terms)."""
        z = np.zeros(self.n)
        self._set_gains(z, z, z, z, z)

    # ------------------------------------------------------------------ devices

    def _sample(self, k: int) -> None:
        t = k * self.dt
        ck, te = self.clocks, self.take_every
        c = ck["encoders"]
        if self.motors is None and c.due(k) and c.needed(k, te):
            # (views: measure copies them into its sample)
            c.push(k, self.encoders.measure(t, *self._joint_state(), self.joint_torque()))
        c = ck["imu"]
        if c.due(k) and c.needed(k, te):
            c.push(k, self.imu.measure(t, *self._imu_views))  # (views: measure computes new arrays from them)
        if self._odometry:
            s = self.scene
            self._truth_at.append((t, self.data.sensordata[s.com_adr:s.com_adr + 3].copy(), self.torso_yaw()))
        c = ck["heightmap"]
        if c.due(k) and c.needed(k, te):
            d, s = self.data, self.scene
            scan = self.scanner.measure(
                t, self.course, d.sensordata[s.com_adr:s.com_adr + 3], self.torso_yaw(),
                float(d.qpos[self._free_qadr + 2]))
            c.push(k, scan if self._odom is None else self._in_odometry_frame(scan))

    def note_estimate(self, t: float, p_W_com, yaw: float) -> bool:
        """The robot's own estimate at time t (s): CoM position (3,), m, and heading, rad, in its
        odometry frame. With `devices.heightmap.frame = "odometry"` later scans are placed in that
        frame: the rigid motion (about z) that takes the true CoM and heading at t onto the
        estimated ones carries each scan's line and heights. True when it was taken (odometry
        frame on and a true state recorded within 20 ms of t)."""
        if not self._odometry or not self._truth_at:
            return False
        best = None
        for rec in reversed(self._truth_at):           # newest first: t is recent
            if best is not None and abs(rec[0] - t) > abs(best[0] - t):
                break
            best = rec
        if abs(best[0] - t) > 0.02:
            return False
        self._odom = (best[1], best[2], np.array(p_W_com, dtype=float).reshape(3), float(yaw))
        return True

    def _in_odometry_frame(self, scan: dev.HeightMapSample) -> dev.HeightMapSample:
        c_t, yaw_t, c_e, yaw_e = self._odom
        dyaw = yaw_e - yaw_t
        cz, sz = math.cos(dyaw), math.sin(dyaw)
        dx, dy = scan.origin[0] - c_t[0], scan.origin[1] - c_t[1]
        dz = c_e[2] - c_t[2]
        origin = np.array([c_e[0] + cz * dx - sz * dy, c_e[1] + sz * dx + cz * dy, scan.origin[2] + dz])
        return dev.HeightMapSample(scan.t, origin, scan.yaw + dyaw, scan.resolution, scan.heights + dz)

    def take(self) -> Deliveries:
        """The newest delivered sample of each device (each None if nothing new since last take)."""
        k = self.step
        ck = self.clocks
        return Deliveries(ck["encoders"].deliver(k), ck["imu"].deliver(k), ck["heightmap"].deliver(k))

    def torso_yaw(self) -> float:
        """Torso heading about world +z, rad (from the true orientation)."""
        return yaw_of_quat(*self.data.qpos[self._free_qadr + 3:self._free_qadr + 7])

    # ------------------------------------------------------------------ truth

    def com(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_WCoM, v_WCoM) of the robot (torso subtree), world, m and m/s."""
        sd, s = self.data.sensordata, self.scene
        return sd[s.com_adr:s.com_adr + 3].copy(), sd[s.com_vel_adr:s.com_vel_adr + 3].copy()

    def judge_update(self):
        return self.judge.update(self.t, self.data)


class InputsReader:
    """The daemon's controller inputs from an Emulator's deliveries, in one process: what the
    daemon assembles from BG_JOINT_STATE / BG_IMU / BG_HEIGHTMAP (each device's newest sample held
    until the next; the height map as its message carries it). For in-process closed loops
    (tests, `bgloco bench walk-tick`): `inputs(operator)` takes the emulator's deliveries."""

    def __init__(self, emu: "Emulator"):
        self.emu = emu
        self.enc = self.imu = self.hm = None

    def inputs(self, operator):
        from bgloco.daemon.controller import ControllerInputs, HeightMap

        d = self.emu.take()
        self.enc, self.imu = d.encoders or self.enc, d.imu or self.imu
        if d.heightmap is not None:
            h = d.heightmap
            self.hm = HeightMap(utime=int(round(h.t * 1e6)), origin=h.origin, yaw=h.yaw, resolution=h.resolution,
                                heights=h.heights)
        enc, imu = self.enc, self.imu
        return ControllerInputs(t=enc.t, state_seq=0, q=enc.q, qd=enc.qd, tau=enc.tau, imu_quat=imu.quat,
                                imu_gyro=imu.gyro, imu_accel=imu.accel, heightmap=self.hm, operator=operator)


__all__ = ["Emulator", "Deliveries", "InputsReader", "yaw_of_quat"]
