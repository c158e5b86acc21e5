"""The safety supervisor: pre-checks before a controller runs, post-checks before a command
leaves, and the one damping path.

`damping_command(robot)` is THE safe command (kp = 0, kd = the robot's damping gains,
tau_ff = 0, mode DAMP). The daemon sends it whenever the controller cannot run: no state
yet, stale state or IMU, a fall, an operator damp request, an E-stop, a rejected lockstep
state, or a command the post-check vetoed. It is built once per robot (it never changes)
and is what every one of those cases publishes, so there is one tested path, not one per
fault (tests/test_faults.py drives each case end to end and checks the bytes that leave).

Pre-checks (`pre_check`, every tick, before the controller):
- inputs: no joint state or no IMU yet; no NEW joint state or IMU for `stale_ticks`
  consecutive ticks (3 by default: at 500 Hz the third command after the last state is
  already damping); in real time also a receive age above `state_timeout_s` (a backstop
  for a loop that was itself late);
- fall: torso tilt from upright (IMU orientation) above `max_tilt_rad`. The IMU of the
  tick is checked before the controller runs, so damping starts at the first tick that
  sees the tilt: within one tick period (2 ms), well inside the 50 ms the design allows;
- E-stop (operator).

Post-checks (`post_check`, before any controller command leaves):
- joint count, finite values, gains >= 0 and at most `gain_factor_max` x the robot's
  hold gains (per joint);
- torque: |tau_ff| <= the actuator limit tau_max (per joint);
- position: q_des inside the joint limits (+ `q_margin_rad`) wherever kp > 0;
- foot targets, where a controller exposes them (a `foot_targets` attribute holding a
  `FootTargets`, see below): each target inside the robot's kinematic box about the CoM
  (robots/<name>/config.toml [kinematic_box]) + `foot_box_margin_m`.
A failed post-check is a veto: the command is replaced by the damping command.

Latches (`operator_request`, from BG_OPERATOR):
- E-stop: a request ESTOP latches at once (damping, BG_STATUS mode ESTOP). The E-stop
  "clears" with the first BG_OPERATOR message that does not request ESTOP (the operator
  released the button: consoles then send NONE). The latch is released only by a DAMP or
  STAND request in a LATER message, i.e. after the E-stop cleared; the message that clears
  it never releases it, so a console that jumps from ESTOP straight to STAND must send
  STAND twice. WALK never releases it. Release by DAMP stays in damping (damp request);
  release by STAND resumes the controller (from its reset).
- fall: latched until a STAND (or WALK) request; if the robot is still tilted it latches
  again at the next tick.
- damp request: holds until STAND or WALK.
Stale inputs clear by themselves when fresh messages arrive (the controller restarts from
its `reset`).

Fault bits are status_t.FAULT_* (repeated here so the daemon's logic needs no LCM import).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from .controller import CommandMode, JointCommand, ModeRequest, RobotFacts


class Fault(enum.IntFlag):
    """Fault bits, the values of status_t.FAULT_*."""

    NONE = 0
    STALE_STATE = 1
    FALL = 2
    ESTOP = 4
    LIMIT = 8
    OVERRUN = 16
    NO_COMMAND = 32
    MOTOR = 64


def fault_names(faults: Fault) -> str:
    """Comma-joined names of the bits set in `faults` ("" if none)."""
    return ",".join(f.name for f in Fault if f and f in Fault(faults))


def damping_command(robot: RobotFacts) -> JointCommand:
    """The safe command for `robot`: damp every joint with its damping gain, hold nothing."""
    zeros = np.zeros(robot.num_joints)
    return JointCommand(q_des=zeros, qd_des=zeros, kp=zeros, kd=robot.kd_damp, tau_ff=zeros,
                        mode=CommandMode.DAMP)


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety supervisor."""

    state_timeout_s: float = 0.02   # real time: joint state or IMU older than this (receive time) -> damping, s
    stale_ticks: int = 3            # no new joint state or IMU for this many consecutive ticks -> damping
    max_tilt_rad: float = 1.0       # torso tilt from upright (IMU) beyond this -> fall -> damping, rad
    q_margin_rad: float = 0.05      # q_des may exceed the joint limits by this much, rad
    gain_factor_max: float = 4.0    # kp, kd may be at most this x the robot's hold gains (per joint)
    foot_box_margin_m: float = 0.05  # foot targets may leave the kinematic box by this much, m

    def __post_init__(self):
        if self.stale_ticks < 1:
            raise ValueError(f"stale_ticks = {self.stale_ticks}: must be >= 1")
        if not self.state_timeout_s > 0 or not self.max_tilt_rad > 0:
            raise ValueError("state_timeout_s and max_tilt_rad must be > 0")
        if not self.gain_factor_max >= 1.0:
            raise ValueError(f"gain_factor_max = {self.gain_factor_max}: must be >= 1")


@dataclass(frozen=True)
class KinematicBox:
    """Reach of a foot about the CoM, heading frame (the robot config's [kinematic_box]):
    |x_foot - x_com - x_nominal| <= x_half and z_min <= z_foot - z_com <= z_max, m."""

    x_nominal: float
    x_half: float
    z_min: float
    z_max: float


@dataclass(frozen=True, eq=False)
class FootTargets:
    """Foot targets a controller is about to act on (swing targets, planned footholds).

    A controller that plans feet exposes `foot_targets: FootTargets | None` (updated by
    `step`); the post-check holds every target inside the kinematic box about `p_WCoM`.
    p_W: (k, 3) foot centre targets, m, world. p_WCoM: (3,) the CoM they are relative to
    (the controller's reference or estimate), m, world. yaw: heading of the box's x axis
    about world +z, rad. names: k labels for messages (e.g. "left", "right").
    """

    p_W: np.ndarray
    p_WCoM: np.ndarray
    yaw: float = 0.0
    names: tuple[str, ...] = field(default=())


def tilt_from_quat(quat) -> float:
    """Angle between the body z axis and world z, rad, from a unit quaternion (w, x, y, z).

    R_WB[2, 2] = 1 - 2 (x^2 + y^2) = cos(tilt).
    """
    w, x, y, z = quat
    c = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, c)))


class SafetyChecker:
    """Decides, per tick, whether the controller may run and whether its command may leave
    (module docstring: checks and latches)."""

    def __init__(self, robot: RobotFacts, config: SafetyConfig = SafetyConfig(),
                 kinematic_box: KinematicBox | None = None):
        self.robot = robot
        self.config = config
        self.kinematic_box = kinematic_box
        self.damping = damping_command(robot)
        self.estop_latched = False       # E-stop latch (released by DAMP/STAND after it cleared)
        self.estop_asserted = False      # the newest operator message requests ESTOP
        self.fall_latched = False
        self.damp_requested = False
        self.vetoes = 0                  # commands replaced by damping after the post-check
        self.last_veto = ""              # why the last veto happened
        self.falls = 0                   # times the fall latch was set
        self.estops = 0                  # ESTOP requests received
        self._q_lo = robot.q_min - config.q_margin_rad
        self._q_hi = robot.q_max + config.q_margin_rad
        f = config.gain_factor_max
        self._kp_max = f * np.where(robot.kp_hold > 0, robot.kp_hold, robot.kp_hold.max())
        self._kd_max = f * np.where(robot.kd_hold > 0, robot.kd_hold,
                                    max(robot.kd_hold.max(), robot.kd_damp.max()))
        self._kd_max = np.maximum(self._kd_max, robot.kd_damp)   # damping is always allowed
        # (5, n) bounds of a command's rows that pass every command check at once (post_check's
        # fast path): q_des in the position limits, qd_des finite, 0 <= kp, kd <= their maxima,
        # |tau_ff| <= tau_max. NaN fails every comparison. A command outside them (or a q_des
        # outside with kp = 0, which is allowed) goes through the checks one by one.
        big = np.finfo(float).max
        n = robot.num_joints
        self._rows_lo = np.vstack((self._q_lo, np.full(n, -big), np.zeros(n), np.zeros(n), -robot.tau_max))
        self._rows_hi = np.vstack((self._q_hi, np.full(n, big), self._kp_max, self._kd_max, robot.tau_max))

    # ------------------------------------------------------------------ operator
    def operator_request(self, request: ModeRequest) -> None:
        """Apply one BG_OPERATOR mode request (every message, NONE included) to the latches."""
        if request == ModeRequest.ESTOP:
            self.estop_latched = True
            self.estop_asserted = True
            self.estops += 1
            return
        if self.estop_asserted:
            # the first message without ESTOP: the E-stop cleared; it does not release the latch
            self.estop_asserted = False
            return
        if self.estop_latched:
            if request not in (ModeRequest.DAMP, ModeRequest.STAND):
                return
            self.estop_latched = False
        if request == ModeRequest.DAMP:
            self.damp_requested = True
        elif request in (ModeRequest.STAND, ModeRequest.WALK):
            self.damp_requested = False
            self.fall_latched = False

    # ------------------------------------------------------------------ pre
    def pre_check(self, now: float, state_rx: float | None, imu_rx: float | None,
                  imu_quat, check_age: bool, state_idle_ticks: int = 0,
                  imu_idle_ticks: int = 0) -> Fault:
        """Faults that stop the controller from running this tick (Fault.NONE: it may run).

        `now`, `state_rx`, `imu_rx`: the daemon's clock and the receive times of the newest
        joint state and IMU, s (None: none yet). `check_age`: compare receive ages with
        state_timeout_s (real time; in lockstep the state is fresh by construction).
        `state_idle_ticks`, `imu_idle_ticks`: consecutive ticks (this one included) that
        saw no new joint state / IMU.
        """
        faults = Fault.NONE
        if self.estop_latched:
            faults |= Fault.ESTOP
        if state_rx is None or imu_rx is None:
            return faults | Fault.STALE_STATE
        n = self.config.stale_ticks
        if state_idle_ticks >= n or imu_idle_ticks >= n:
            faults |= Fault.STALE_STATE
        if check_age and (now - state_rx > self.config.state_timeout_s
                          or now - imu_rx > self.config.state_timeout_s):
            faults |= Fault.STALE_STATE
        if tilt_from_quat(imu_quat) > self.config.max_tilt_rad:
            if not self.fall_latched:
                self.falls += 1
            self.fall_latched = True
        if self.fall_latched:
            faults |= Fault.FALL
        return faults

    # ------------------------------------------------------------------ post
    def post_check(self, cmd: JointCommand, foot_targets: FootTargets | None = None) -> str:
        """"" if `cmd` may leave, else why not (the daemon then sends damping)."""
        robot = self.robot
        names = robot.joint_names
        if cmd.num_joints != robot.num_joints:
            return f"command has {cmd.num_joints} joints, robot has {robot.num_joints}"
        rows = cmd.rows  # (5, n): q_des, qd_des, kp, kd, tau_ff
        if ((rows >= self._rows_lo) & (rows <= self._rows_hi)).all():  # every check below passes
            return self.check_foot_targets(foot_targets) if foot_targets is not None else ""
        if not np.isfinite(rows).all():
            for i, name in enumerate(JointCommand.FIELDS):
                if not np.isfinite(rows[i]).all():
                    j = int(np.argmax(~np.isfinite(rows[i])))
                    return f"{name}[{names[j]}] is not finite"
        if rows[2:4].min() < 0:
            return "negative gain"
        over = cmd.kp > self._kp_max
        if over.any():
            j = int(np.argmax(over))
            return f"kp[{names[j]}] = {cmd.kp[j]:.3g} exceeds {self._kp_max[j]:.3g}"
        over = cmd.kd > self._kd_max
        if over.any():
            j = int(np.argmax(over))
            return f"kd[{names[j]}] = {cmd.kd[j]:.3g} exceeds {self._kd_max[j]:.3g}"
        over = np.abs(cmd.tau_ff) > robot.tau_max
        if over.any():
            j = int(np.argmax(over))
            return f"tau_ff[{names[j]}] = {cmd.tau_ff[j]:.3g} exceeds {robot.tau_max[j]:.3g}"
        if cmd.mode == CommandMode.ACTIVE:
            out = ((cmd.q_des < self._q_lo) | (cmd.q_des > self._q_hi)) & (cmd.kp > 0)
            if out.any():
                j = int(np.argmax(out))
                return (f"q_des[{names[j]}] = {cmd.q_des[j]:.3g} outside "
                        f"[{robot.q_min[j]:.3g}, {robot.q_max[j]:.3g}]")
        if foot_targets is not None:
            return self.check_foot_targets(foot_targets)
        return ""

    def check_foot_targets(self, ft: FootTargets) -> str:
        """"" if every foot target lies in the kinematic box (+ margin), else why not."""
        box = self.kinematic_box
        p = np.asarray(ft.p_W, dtype=float).reshape(-1, 3)
        c = np.asarray(ft.p_WCoM, dtype=float).reshape(3)
        if not (np.isfinite(p).all() and np.isfinite(c).all() and math.isfinite(ft.yaw)):
            return "foot target is not finite"
        if box is None:
            return ""
        m = self.config.foot_box_margin_m
        d = p - c
        cy, sy = math.cos(ft.yaw), math.sin(ft.yaw)
        dx = cy * d[:, 0] + sy * d[:, 1] - box.x_nominal
        dz = d[:, 2]
        bad = (np.abs(dx) > box.x_half + m) | (dz < box.z_min - m) | (dz > box.z_max + m)
        if bad.any():
            k = int(np.argmax(bad))
            name = ft.names[k] if k < len(ft.names) else str(k)
            return (f"foot target {name} at dx = {dx[k] + box.x_nominal:.3f} m, dz = {dz[k]:.3f} m "
                    f"from the CoM is outside the kinematic box (x {box.x_nominal:.3f} ± "
                    f"{box.x_half:.3f}, z [{box.z_min:.3f}, {box.z_max:.3f}], margin {m:.3f})")
        return ""

    def veto(self, reason: str) -> JointCommand:
        """Record a post-check veto and return the damping command."""
        self.vetoes += 1
        self.last_veto = reason
        return self.damping
