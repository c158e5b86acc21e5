"""Channel names and the LCM type each carries (DESIGN.md "Channels")."""

from __future__ import annotations

from dataclasses import dataclass

from . import bglcm


@dataclass(frozen=True)
class Channel:
    """One LCM channel: its name, message type, direction and content."""

    name: str
    type: type
    direction: str
    content: str


_TABLE = [
    Channel("BG_JOINT_STATE", bglcm.joint_state_t, "hardware → daemon",
            "q, qd, measured torque per joint, joint-order hash"),
    Channel("BG_IMU", bglcm.imu_t, "hardware → daemon",
            "orientation quaternion, gyro, accelerometer (body frame)"),
    Channel("BG_HEIGHTMAP", bglcm.heightmap_t, "perception → daemon",
            "terrain heights along the heading, origin, resolution"),
    Channel("BG_JOINT_COMMAND", bglcm.joint_command_t, "daemon → hardware",
            "q_des, qd_des, kp, kd, tau_ff per joint, mode (damp / active)"),
    Channel("BG_OPERATOR", bglcm.operator_t, "person → daemon",
            "mode request, motor request, nominal speed, yaw rate, carry flag"),
    Channel("BG_STATUS", bglcm.status_t, "daemon → all",
            "mode, loop timing, estimator health, faults, rejects"),
    Channel("BG_ESTIMATE", bglcm.estimate_t, "daemon → monitoring",
            "base and CoM position/velocity, orientation, contacts"),
    Channel("BG_POLICY", bglcm.policy_t, "daemon → monitoring",
            "planner observation and action"),
    Channel("BG_MPC_PLAN", bglcm.mpc_plan_t, "daemon → monitoring",
            "time-stamped MPC plan: states, forces, contact schedule"),
    Channel("BG_WBC", bglcm.wbc_t, "daemon → monitoring",
            "WBC task errors, torques, reaction forces"),
    Channel("BG_SIM_TRUTH", bglcm.sim_truth_t, "sim only",
            "ground truth for evaluation; judge verdict"),
    Channel("BG_SIM_CONTROL", bglcm.sim_control_t, "sim only",
            "reset / course / push / stop"),
    Channel("BG_MOTOR_STATE", bglcm.motor_state_t, "can-bridge → all",
            "per-motor raw reply: position, velocity, torque, temperature, error"),
]

CHANNELS: dict[str, Channel] = {c.name: c for c in _TABLE}
"""Channel name → Channel, in DESIGN.md's order."""

JOINT_STATE = "BG_JOINT_STATE"
IMU = "BG_IMU"
HEIGHTMAP = "BG_HEIGHTMAP"
JOINT_COMMAND = "BG_JOINT_COMMAND"
OPERATOR = "BG_OPERATOR"
STATUS = "BG_STATUS"
ESTIMATE = "BG_ESTIMATE"
POLICY = "BG_POLICY"
MPC_PLAN = "BG_MPC_PLAN"
WBC = "BG_WBC"
SIM_TRUTH = "BG_SIM_TRUTH"
SIM_CONTROL = "BG_SIM_CONTROL"
MOTOR_STATE = "BG_MOTOR_STATE"

assert set(CHANNELS) == {JOINT_STATE, IMU, HEIGHTMAP, JOINT_COMMAND, OPERATOR, STATUS,
                         ESTIMATE, POLICY, MPC_PLAN, WBC, SIM_TRUTH, SIM_CONTROL, MOTOR_STATE}
