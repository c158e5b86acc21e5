"""The controller interface: what the daemon's loop hands a controller, and what it gets back.

The loop (`bgloco.daemon.loop`, driven by `bgloco.daemon.app`) owns timing, LCM, validation
and safety; a controller owns only the control law. Per tick the loop builds one frozen
`ControllerInputs` snapshot from the newest validated messages and calls
`controller.step(inputs)`, which returns one frozen `JointCommand`. Replacing the hold
controller by the whole-body controller (estimator + policy + MPC + WBIC) means writing
another class with the three members of `Controller`; the loop does not change.

Everything here is pure numpy: no LCM types, so a controller can be unit-tested without a bus.
Joint arrays are always in the robot config's joint order (robots/<name>/config.toml).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np


class CommandMode(enum.IntEnum):
    """What the motor firmware does with a command (values of joint_command_t.MODE_*)."""

    DAMP = 0     # kp = 0, kd only: the safe state
    ACTIVE = 1   # apply q_des, qd_des, kp, kd, tau_ff


class ControllerMode(enum.IntEnum):
    """What the daemon reports on BG_STATUS.mode (values of status_t.MODE_*)."""

    INIT = 0
    DAMP = 1
    STAND = 2
    WALK = 3
    ESTOP = 4


class ModeRequest(enum.IntEnum):
    """Operator mode requests (values of operator_t.MODE_REQUEST_*)."""

    NONE = 0
    DAMP = 1
    STAND = 2
    WALK = 3
    ESTOP = 4


def _frozen_array(value, shape: tuple[int, ...] | None, name: str) -> np.ndarray:
    """A read-only float64 array: `value` itself if it already is one (read-only arrays are
    treated as immutable, e.g. RobotFacts' gains), else a private read-only copy."""
    if (type(value) is np.ndarray and not value.flags.writeable and value.dtype == np.float64
            and (shape is None or value.shape == shape)):
        return value
    arr = np.array(value, dtype=float)  # a private copy
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True)
class HeightMap:
    """The newest terrain scan (BG_HEIGHTMAP): heights on a line along the heading.

    Sample i lies at origin[:2] + i * resolution * (cos(yaw), sin(yaw)), world frame.
    """

    utime: int               # scan time, microseconds (publisher's clock)
    origin: np.ndarray       # (3,) first sample's x, y and the sensor height z, m, world frame
    yaw: float               # heading of the line, rad, about world +z
    resolution: float        # spacing between samples, m
    heights: np.ndarray      # (n,) terrain height per sample, m, world z

    def __post_init__(self):
        object.__setattr__(self, "origin", _frozen_array(self.origin, (3,), "origin"))
        object.__setattr__(self, "heights", _frozen_array(self.heights, None, "heights"))


@dataclass(frozen=True)
class OperatorRequest:
    """The newest operator request (BG_OPERATOR)."""

    mode_request: ModeRequest = ModeRequest.NONE  # requested controller mode
    nominal_speed: float = 0.0                    # nominal forward speed, m/s, along the heading
    yaw_rate: float = 0.0                         # commanded yaw rate, rad/s, about world +z
    carry: bool = False                           # hands hold a box
    carry_kg: float = 0.0                         # ... of this mass, kg (0: not modelled)


@dataclass(frozen=True)
class ControllerInputs:
    """One tick's snapshot of everything the daemon knows (copies: later ticks never change it).

    Arrays are private read-only copies. `t` is the joint state's time (simulated time in
    lockstep, the hardware clock in real time).
    """

    t: float                  # time of the joint state, s
    state_seq: int            # seq of the BG_JOINT_STATE used
    q: np.ndarray             # (n,) joint positions, rad, config joint order
    qd: np.ndarray            # (n,) joint velocities, rad/s
    tau: np.ndarray           # (n,) measured joint torques, N*m
    imu_quat: np.ndarray      # (4,) IMU orientation in world, unit quaternion (w, x, y, z)
    imu_gyro: np.ndarray      # (3,) angular velocity, rad/s, IMU (body) frame
    imu_accel: np.ndarray     # (3,) specific force, m/s^2, IMU (body) frame
    heightmap: HeightMap | None = None             # newest height map, None before the first
    operator: OperatorRequest = field(default_factory=OperatorRequest)  # newest request

    def __post_init__(self):
        q = self.q
        if type(q) is np.ndarray and q.ndim == 1:
            n = q.shape[0]
        else:
            n = np.shape(q)[0] if np.ndim(q) == 1 else -1
        if n < 0:
            raise ValueError(f"q: expected a 1-D array, got shape {np.shape(self.q)}")
        for name, shape in (("q", (n,)), ("qd", (n,)), ("tau", (n,)), ("imu_quat", (4,)),
                            ("imu_gyro", (3,)), ("imu_accel", (3,))):
            value = getattr(self, name)
            frozen = _frozen_array(value, shape, name)
            if frozen is not value:  # (already a read-only float64 array: kept as it is)
                object.__setattr__(self, name, frozen)

    @property
    def num_joints(self) -> int:
        return self.q.shape[0]


@dataclass(frozen=True, eq=False)
class JointCommand:
    """Per-joint impedance command: the firmware applies tau = kp(q_des - q) + kd(qd_des - qd) + tau_ff.

    The five arrays are read-only rows of one (5, n) block (`rows`, in field order), so the
    safety post-check and the LCM encoding handle a command in one numpy call each.
    """

    q_des: np.ndarray         # (n,) desired joint position, rad
    qd_des: np.ndarray        # (n,) desired joint velocity, rad/s
    kp: np.ndarray            # (n,) position gain, N*m/rad, >= 0
    kd: np.ndarray            # (n,) velocity gain, N*m*s/rad, >= 0
    tau_ff: np.ndarray        # (n,) feed-forward torque, N*m
    mode: CommandMode = CommandMode.ACTIVE
    rows: np.ndarray = field(init=False, repr=False)  # (5, n) q_des, qd_des, kp, kd, tau_ff

    FIELDS = ("q_des", "qd_des", "kp", "kd", "tau_ff")

    def __post_init__(self):
        # common case: five (n,) arrays stack into (5, n) in one call; anything else (ragged,
        # scalars, other ranks) goes the field-by-field way, which names the bad field
        try:
            rows = np.array((self.q_des, self.qd_des, self.kp, self.kd, self.tau_ff), dtype=float)
        except (TypeError, ValueError):
            rows = None
        if rows is None or rows.ndim != 2:
            rows = self._rows_checked()
        rows.flags.writeable = False
        object.__setattr__(self, "rows", rows)
        for i, name in enumerate(self.FIELDS):
            object.__setattr__(self, name, rows[i])
        if type(self.mode) is not CommandMode:
            object.__setattr__(self, "mode", CommandMode(self.mode))

    def _rows_checked(self) -> np.ndarray:
        n = np.shape(self.q_des)[0] if np.ndim(self.q_des) == 1 else -1
        if n < 0:
            raise ValueError(f"q_des: expected a 1-D array, got shape {np.shape(self.q_des)}")
        rows = np.empty((5, n))
        for i, name in enumerate(self.FIELDS):
            value = getattr(self, name)
            if np.shape(value) != (n,):
                raise ValueError(f"{name}: expected shape {(n,)}, got {np.shape(value)}")
            rows[i] = value
        return rows

    @property
    def num_joints(self) -> int:
        return self.q_des.shape[0]

    def torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(n,) joint torque, N*m, that the firmware law gives at measured q, qd (no clamping)."""
        return self.kp * (self.q_des - q) + self.kd * (self.qd_des - qd) + self.tau_ff


@runtime_checkable
class Controller(Protocol):
    """A control law the daemon's loop runs once per tick.

    `reset(inputs)` is called before the first `step` and again whenever the controller
    resumes after the damping path ran (stale state, fall, operator damp request); it must
    not allocate per tick afterwards. `step(inputs)` returns the command for this tick and
    must not block: anything slow (an MPC solve in real time) belongs in a worker.
    `mode` is what the daemon reports on BG_STATUS while this controller is in charge.
    Optional: `prepare() -> float`, called once before the loop starts, finishes a start-up that
    must not fall into a tick (the walk controller's MPC worker process) and returns the seconds
    it waited. Optional, together: `step_command(inputs) -> JointCommand` and `after_command()`:
    the loop then calls `step_command` in place of `step`, publishes the command, and calls
    `after_command` for the tick's work the command does not wait for (the walk controller's
    planning in real time); not after a vetoed command. `step` must still be both in one.
    """

    name: str

    @property
    def mode(self) -> ControllerMode: ...

    def reset(self, inputs: ControllerInputs) -> None: ...

    def step(self, inputs: ControllerInputs) -> JointCommand: ...


@dataclass(frozen=True)
class RobotFacts:
    """The per-robot facts the daemon and its controllers need, in config joint order.

    Built from `bgloco.robots.load(name)` by `robot_facts`; tests build one directly.
    """

    name: str                       # robot name (folder under robots/)
    joint_names: tuple[str, ...]    # joint order of every joint array
    q_nominal: np.ndarray           # (n,) nominal standing pose, rad
    kp_hold: np.ndarray             # (n,) hold (stand) position gains, N*m/rad
    kd_hold: np.ndarray             # (n,) hold (stand) velocity gains, N*m*s/rad
    kd_damp: np.ndarray             # (n,) damping gains of the safe state, N*m*s/rad
    tau_max: np.ndarray             # (n,) actuator torque limits, N*m (> 0)
    q_min: np.ndarray               # (n,) lower joint limits, rad
    q_max: np.ndarray               # (n,) upper joint limits, rad

    def __post_init__(self):
        n = len(self.joint_names)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        for name in ("q_nominal", "kp_hold", "kd_hold", "kd_damp", "tau_max", "q_min", "q_max"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), (n,), name))
        if np.any(self.kp_hold < 0) or np.any(self.kd_hold < 0) or np.any(self.kd_damp < 0):
            raise ValueError(f"{self.name}: gains must be >= 0")
        if np.any(self.tau_max <= 0):
            raise ValueError(f"{self.name}: torque limits must be > 0")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)


def robot_facts_from_robot(robot) -> RobotFacts:
    """RobotFacts from a `bgloco.robots.Robot` (what `bgloco.robots.load(name)` returns).

    Uses its joint order (`joint_names`), nominal pose (`q_nominal`) and `limits`
    (kp, kd: hold gains; kd_damp: damping gains; tau_max, q_min, q_max), all in joint order.
    """
    lim = robot.limits
    return RobotFacts(name=robot.name, joint_names=tuple(robot.joint_names),
                      q_nominal=robot.q_nominal, kp_hold=lim.kp, kd_hold=lim.kd,
                      kd_damp=lim.kd_damp, tau_max=lim.tau_max, q_min=lim.q_min, q_max=lim.q_max)


def robot_facts(name: str) -> RobotFacts:
    """Load robot `name` with `bgloco.robots.load` and extract the daemon's facts."""
    from bgloco import robots  # imported here: the loader builds the MuJoCo and pinocchio models

    return robot_facts_from_robot(robots.load(name))


ControllerFactory = Callable[[RobotFacts], Controller]

CONTROLLERS: dict[str, tuple[str, str]] = {
    "hold": ("bgloco.daemon.hold", "HoldController"),
    "stand": ("bgloco.daemon.stand", "StandController"),
    "walk": ("bgloco.daemon.walk", "WalkController"),
}
"""Controller name -> (module, factory name); a factory takes the RobotFacts. Only the chosen
controller's module is imported, so one controller's heavy or broken import never stops another.
A controller that needs the MuJoCo/pinocchio models loads `bgloco.robots.load(robot.name)`
once in its constructor."""


def controller_factory(name: str) -> ControllerFactory:
    """The factory of controller `name`; the error lists the known names."""
    import importlib

    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}")
    module, attr = CONTROLLERS[name]
    return getattr(importlib.import_module(module), attr)


def make_controller(name: str, robot: RobotFacts) -> Controller:
    """Build the controller called `name` for `robot`."""
    return controller_factory(name)(robot)
