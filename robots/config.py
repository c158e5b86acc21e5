"""Typed per-robot configuration: the schema of `robots/<name>/config.toml`.

Frozen dataclasses loaded with `bgloco.tools.typed_config` (unknown keys rejected,
errors name the field). Units: m, kg, rad, N m, rad/s. Frames: x forward, y left,
z up. Values that are not published (../shared/reference/robots.md) are marked
`ESTIMATE` in the TOML.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bgloco.tools import typed_config


@dataclass(frozen=True)
class FootSites:
    """Site names of one line foot: the paper's two point contacts, both on the sole."""

    toe: str  # site at the sole under the toe (front contact point)
    heel: str  # site at the sole under the heel (rear contact point)


@dataclass(frozen=True)
class Feet:
    """Per-foot site names."""

    left: FootSites
    right: FootSites


@dataclass(frozen=True)
class Hands:
    """Hand site names (for carrying a box with both hands)."""

    left: str
    right: str


@dataclass(frozen=True)
class KinematicBox:
    """BG kinematic box for step reach, foot centre relative to the CoM (m).

    |x_foot - x_com - x_nominal| <= x_half and z_min <= z_foot - z_com <= z_max
    (the seed paper's kinematics constraint of the trajectory optimisation).
    """

    x_nominal: float = 0.0  # m, nominal x offset of the foot from the CoM
    x_half: float = 0.2  # m, half width of the box in x
    z_min: float = -0.7  # m, lowest foot z relative to the CoM (leg extended)
    z_max: float = -0.4  # m, highest foot z relative to the CoM (leg tucked)


@dataclass(frozen=True)
class PolicyObs:
    """Adjustments of the BG-policy observation for this robot, and of its walk while the policy plans."""

    obs_height_shift: float = 0.0  # m, added to the observed CoM height (paper: Digit -0.25)
    walk_com_height_drop: float | None = None  # m, the walk's height below standing while the BG-policy
                                   # plans (WalkConfig.com_height_drop; None: the walk config's): the
                                   # policy walks at ~0.9-1 m/s, where a straightening trailing knee
                                   # reaches its stop at the usual height
    mpc_kinematic_box: bool = False  # while the BG-policy plans, the MPC keeps the CoM within the policy's
                                   # 2D kinematic box of every foot in contact (MpcSettings.kin_x_half;
                                   # the box from the policy's metadata)


@dataclass(frozen=True)
class Segment:
    """A published segment length, between the origins of two bodies (their joints)."""

    name: str  # e.g. "thigh"
    from_body: str  # body whose origin starts the segment
    to_body: str  # body whose origin ends it
    length: float  # m


@dataclass(frozen=True)
class JointConfig:
    """One actuated joint (the table order is the joint order everywhere)."""

    name: str  # joint name = actuator name in the MJCF
    q_nominal: float  # rad, the standing pose
    q_min: float  # rad, lower range (= MJCF range)
    q_max: float  # rad, upper range (= MJCF range)
    tau_max: float  # N m, torque limit (= actuator ctrlrange)
    qd_max: float  # rad/s, speed limit
    armature: float  # kg m^2, reflected rotor inertia (= MJCF armature)
    kp: float  # N m/rad, gain for holding a pose
    kd: float  # N m s/rad, gain for holding a pose
    kd_damp: float  # N m s/rad, damping-mode gain

    def __post_init__(self) -> None:
        if not self.q_min < self.q_max:
            raise ValueError(f"joint {self.name}: q_min {self.q_min} must be < q_max {self.q_max}")
        if not self.q_min <= self.q_nominal <= self.q_max:
            raise ValueError(f"joint {self.name}: q_nominal {self.q_nominal} outside [{self.q_min}, {self.q_max}]")
        for field in ("tau_max", "qd_max"):
            if not getattr(self, field) > 0:
                raise ValueError(f"joint {self.name}: {field} must be > 0")
        for field in ("armature", "kp", "kd", "kd_damp"):
            if getattr(self, field) < 0:
                raise ValueError(f"joint {self.name}: {field} must be >= 0")


@dataclass(frozen=True)
class RobotConfig:
    """Everything per robot that the controller, the harness and the 2D world read."""

    name: str  # robot name = folder name under robots/
    description: str  # one line for people
    mjcf: str  # robot MJCF, relative to the config file (pinocchio builds from it)
    scene: str  # MJCF with robot + floor + light, relative to the config file (MuJoCo)
    free_joint: str  # name of the torso's free joint
    torso_body: str  # the free (base) body
    imu_site: str  # IMU site on the torso
    feet: Feet  # toe/heel sites per foot
    hands: Hands  # hand sites
    mass_total: float  # kg, published total mass (or the estimate, see mass_total_is_estimate)
    base_height_nominal: float  # m, torso origin above the floor in the standing keyframe
    com_height_nominal: float  # m, CoM above the floor in the standing keyframe
    foot_offset_y0: float  # m, p_f,y0: nominal lateral foot offset from the CoM
    kinematic_box: KinematicBox  # BG step-reach box
    segments: tuple[Segment, ...]  # published lengths, checked by the tests
    joints: tuple[JointConfig, ...]  # actuated joints in order
    mass_total_is_estimate: bool = False  # true where the total mass is not published
    keyframe: str = "stand"  # MJCF keyframe of the nominal standing pose
    policy: PolicyObs = PolicyObs()  # policy observation adjustments

    def __post_init__(self) -> None:
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.name}: duplicate joint names in the joint table")
        if not names:
            raise ValueError(f"{self.name}: the joint table is empty")

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Actuated joint names in order."""
        return tuple(j.name for j in self.joints)


def load_config(file: str | Path) -> RobotConfig:
    """Read and validate a `config.toml` (raises typed_config.ConfigError naming the field)."""
    return typed_config.load(RobotConfig, file)
