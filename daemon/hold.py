"""The first controller: hold the robot's nominal pose with joint PD.

    q_des(t) = q_0 + s(t) (q_nom - q_0),   s(t) = min(1, (t - t_0) / T_ramp)
    qd_des = 0, kp = kp_hold, kd = kd_hold, tau_ff = 0

where q_0 is the measured pose at `reset` (time t_0), so resuming from damping never
snaps the joints: the target slides from where the robot is to the nominal pose in
T_ramp. Gains are the robot config's hold gains; no per-robot code.
"""

from __future__ import annotations

import numpy as np

from .controller import (CommandMode, ControllerInputs, ControllerMode, JointCommand,
                         RobotFacts)


class HoldController:
    """Joint PD to the nominal pose (with a linear ramp from the pose at reset)."""

    name = "hold"

    def __init__(self, robot: RobotFacts, ramp_s: float = 0.5):
        """`ramp_s`: time to slide the target from the pose at reset to the nominal pose, s (>= 0)."""
        if ramp_s < 0:
            raise ValueError(f"ramp_s = {ramp_s}: must be >= 0")
        self.robot = robot
        self.ramp_s = float(ramp_s)
        n = robot.num_joints
        self._q_start = robot.q_nominal.copy()   # pose at reset, rad
        self._t_start = 0.0                      # time of reset, s
        self._q_des = np.empty(n)                # scratch, rad (allocated once)
        self._zeros = np.zeros(n)
        self._clip_lo = robot.q_min
        self._clip_hi = robot.q_max

    @property
    def mode(self) -> ControllerMode:
        return ControllerMode.STAND

    def reset(self, inputs: ControllerInputs) -> None:
        if inputs.num_joints != self.robot.num_joints:
            raise ValueError(f"hold: {inputs.num_joints} joints in the inputs, robot has "
                             f"{self.robot.num_joints}")
        np.clip(inputs.q, self._clip_lo, self._clip_hi, out=self._q_start)
        self._t_start = inputs.t

    def step(self, inputs: ControllerInputs) -> JointCommand:
        if self.ramp_s > 0:
            s = min(1.0, max(0.0, (inputs.t - self._t_start) / self.ramp_s))
        else:
            s = 1.0
        q_nom = self.robot.q_nominal
        np.subtract(q_nom, self._q_start, out=self._q_des)
        self._q_des *= s
        self._q_des += self._q_start
        return JointCommand(q_des=self._q_des, qd_des=self._zeros, kp=self.robot.kp_hold,
                            kd=self.robot.kd_hold, tau_ff=self._zeros, mode=CommandMode.ACTIVE)
