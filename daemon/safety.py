"""The safety layer: pre-checks before a controller runs, post-checks before a command leaves,
and the one damping path.

`damping_command(robot)` is THE safe command (kp = 0, kd = the robot's damping gains,
tau_ff = 0, mode DAMP). The daemon sends it whenever the controller cannot run: no state
yet, stale state or IMU, a fall, an operator damp request, an E-stop, or a command the
post-check vetoed. It is built once per robot (it never changes) and is what every one of
those cases publishes, so there is one tested path, not one per fault.

Fault bits are status_t.FAULT_* (repeated here so the daemon's logic needs no LCM import).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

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
    """Limits of the safety layer."""

    state_timeout_s: float = 0.02   # joint state or IMU older than this (receive time) -> damping, s
    max_tilt_rad: float = 1.0       # torso tilt from upright (IMU) beyond this -> fall -> damping, rad
    q_margin_rad: float = 0.05      # q_des may exceed the joint limits by this much, rad


def tilt_from_quat(quat) -> float:
    """Angle between the body z axis and world z, rad, from a unit quaternion (w, x, y, z).

    R_WB[2, 2] = 1 - 2 (x^2 + y^2) = cos(tilt).
    """
    w, x, y, z = quat
    c = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, c)))


class SafetyChecker:
    """Decides, per tick, whether the controller may run and whether its command may leave.

    Latches: an E-stop stays until the daemon restarts; a fall stays until the operator
    asks for STAND (or DAMP then STAND). A damp request holds until STAND or WALK.
    Stale inputs clear by themselves when fresh messages arrive.
    """

    def __init__(self, robot: RobotFacts, config: SafetyConfig = SafetyConfig()):
        self.robot = robot
        self.config = config
        self.damping = damping_command(robot)
        self.estop_latched = False
        self.fall_latched = False
        self.damp_requested = False
        self.vetoes = 0                  # commands replaced by damping after the post-check
        self.last_veto = ""              # why the last veto happened
        self._q_lo = robot.q_min - config.q_margin_rad
        self._q_hi = robot.q_max + config.q_margin_rad

    def operator_request(self, request: ModeRequest) -> None:
        """Apply an operator mode request to the latches."""
        if request == ModeRequest.ESTOP:
            self.estop_latched = True
        elif request == ModeRequest.DAMP:
            self.damp_requested = True
        elif request in (ModeRequest.STAND, ModeRequest.WALK):
            self.damp_requested = False
            self.fall_latched = False

    def pre_check(self, now: float, state_rx: float | None, imu_rx: float | None,
                  imu_quat, check_age: bool) -> Fault:
        """Faults that stop the controller from running this tick (Fault.NONE: it may run).

        `now`, `state_rx`, `imu_rx`: the daemon's clock and the receive times of the newest
        joint state and IMU, s (None: none yet). `check_age`: False in lockstep, where the
        state is fresh by construction.
        """
        faults = Fault.NONE
        if self.estop_latched:
            faults |= Fault.ESTOP
        if state_rx is None or imu_rx is None:
            return faults | Fault.STALE_STATE
        if check_age and (now - state_rx > self.config.state_timeout_s
                          or now - imu_rx > self.config.state_timeout_s):
            faults |= Fault.STALE_STATE
        if tilt_from_quat(imu_quat) > self.config.max_tilt_rad:
            self.fall_latched = True
        if self.fall_latched:
            faults |= Fault.FALL
        return faults

    def post_check(self, cmd: JointCommand) -> str:
        """"" if `cmd` may leave, else why not (the daemon then sends damping)."""
        robot = self.robot
        if cmd.num_joints != robot.num_joints:
            return f"command has {cmd.num_joints} joints, robot has {robot.num_joints}"
        rows = cmd.rows  # (5, n): q_des, qd_des, kp, kd, tau_ff
        if not np.isfinite(rows).all():
            for i, name in enumerate(JointCommand.FIELDS):
                if not np.isfinite(rows[i]).all():
                    return f"{name} is not finite"
        if rows[2:4].min() < 0:
            return "negative gain"
        if (np.abs(cmd.tau_ff) > robot.tau_max).any():
            over = np.abs(cmd.tau_ff) > robot.tau_max
            j = int(np.argmax(over))
            return f"tau_ff[{robot.joint_names[j]}] = {cmd.tau_ff[j]:.3g} exceeds {robot.tau_max[j]:.3g}"
        if cmd.mode == CommandMode.ACTIVE:
            if (cmd.q_des < self._q_lo).any() or (cmd.q_des > self._q_hi).any():
                out = ((cmd.q_des < self._q_lo) | (cmd.q_des > self._q_hi)) & (cmd.kp > 0)
            else:
                out = None
            if out is not None and np.any(out):
                j = int(np.argmax(out))
                return (f"q_des[{robot.joint_names[j]}] = {cmd.q_des[j]:.3g} outside "
                        f"[{robot.q_min[j]:.3g}, {robot.q_max[j]:.3g}]")
        return ""

    def veto(self, reason: str) -> JointCommand:
        """Record a post-check veto and return the damping command."""
        self.vetoes += 1
        self.last_veto = reason
        return self.damping
