"""Joint ⇄ actuator maps and the motors.toml schema."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from bgloco.tools.can_bridge import JointActuatorMap, load_motor_config
from bgloco.tools.can_bridge.config import BusConfig, DifferentialConfig, MotorConfig, MotorMapConfig
from bgloco.tools.typed_config import ConfigError, from_dict

TELLO = Path(__file__).resolve().parents[1] / "robots" / "tello" / "motors.toml"

LEG = ["hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch"]
ARM = ["shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow"]
TELLO_JOINTS = tuple([f"left_{j}" for j in LEG] + [f"right_{j}" for j in LEG]
                     + [f"left_{j}" for j in ARM] + [f"right_{j}" for j in ARM])


def odd_config(k: float = 1.7) -> MotorMapConfig:
    """A small config with non-trivial signs, gears, offsets and k (exercises every term)."""
    joints = ("yaw", "roll", "pitch", "knee", "ankle", "elbow")
    return MotorMapConfig(
        robot="test",
        joints=joints,
        buses=(BusConfig("b0"),),
        motors=(
            MotorConfig("m_yaw", "b0", 1, "AK80-9", joint="yaw", gear=2.0, sign=-1, offset_rad=0.3),
            MotorConfig("m_ha", "b0", 2, "AK80-9", sign=-1),
            MotorConfig("m_hb", "b0", 3, "AK80-9"),
            MotorConfig("m_ka", "b0", 4, "AK80-9"),
            MotorConfig("m_kb", "b0", 5, "AK80-9", sign=-1),
            MotorConfig("m_el", "b0", 6, "AK80-9", joint="elbow", gear=0.5, offset_rad=-1.1),
        ),
        differentials=(
            DifferentialConfig("hip", "hip", ("roll", "pitch"), ("m_ha", "m_hb"), offsets_rad=(0.1, -0.2)),
            DifferentialConfig("ka", "knee_ankle", ("knee", "ankle"), ("m_ka", "m_kb"), k=k, offsets_rad=(0.5, 0.05)),
        ),
    )


def test_tello_config_loads_and_has_the_documented_layout():
    cfg = load_motor_config(TELLO)
    assert cfg.joints == TELLO_JOINTS
    assert len(cfg.motors) == 18
    per_bus = {b.name: len(cfg.motors_on(b.name)) for b in cfg.buses}
    assert per_bus == {"can0": 5, "can1": 5, "can2": 8}
    assert all(m.joint.startswith("left_") for m in cfg.motors_on("can0") if m.joint)
    assert {d.kind for d in cfg.differentials} == {"hip", "knee_ankle"} and len(cfg.differentials) == 4


def test_tello_linear_models_are_the_documented_ones():
    """p2 = q3 + q2, p3 = q3 − q2; p4 = q4 − k q5, p5 = q4 + k q5 (robots.md), yaw and arms direct."""
    cfg = load_motor_config(TELLO)
    m = JointActuatorMap.from_config(cfg)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, 18)
    p = m.motor_positions(q)
    names = m.motor_names
    k = {d.name: d.k for d in cfg.differentials}
    for side, base in (("left", 0), ("right", 5)):
        q1, q2, q3, q4, q5 = q[base: base + 5]
        assert p[names.index(f"{side}_hip_yaw")] == pytest.approx(q1)
        assert p[names.index(f"{side}_hip_a")] == pytest.approx(q3 + q2)
        assert p[names.index(f"{side}_hip_b")] == pytest.approx(q3 - q2)
        kk = k[f"{side}_knee_ankle"]
        assert p[names.index(f"{side}_knee_a")] == pytest.approx(q4 - kk * q5)
        assert p[names.index(f"{side}_knee_b")] == pytest.approx(q4 + kk * q5)
    for j in TELLO_JOINTS[10:]:
        assert p[names.index(j)] == pytest.approx(q[TELLO_JOINTS.index(j)])


def independent_J(cfg: MotorMapConfig) -> np.ndarray:
    """dp/dq written out from the equations in DifferentialConfig's docstring."""
    n = len(cfg.joints)
    J = np.zeros((n, n))
    jx = {j: i for i, j in enumerate(cfg.joints)}
    mx = {m.name: i for i, m in enumerate(cfg.motors)}
    s = {m.name: m.sign for m in cfg.motors}
    for mc in cfg.motors:
        if mc.joint:
            J[mx[mc.name], jx[mc.joint]] = mc.sign * mc.gear
    for d in cfg.differentials:
        a, b = d.motors
        j0, j1 = jx[d.joints[0]], jx[d.joints[1]]
        if d.kind == "hip":  # joints (roll, pitch)
            J[mx[a], j0], J[mx[a], j1] = s[a] * 1, s[a] * 1
            J[mx[b], j0], J[mx[b], j1] = s[b] * -1, s[b] * 1
        else:
            J[mx[a], j0], J[mx[a], j1] = s[a] * 1, s[a] * -d.k
            J[mx[b], j0], J[mx[b], j1] = s[b] * 1, s[b] * d.k
    return J


@pytest.mark.parametrize("which", ["tello", "odd"])
def test_round_trips_and_power(which):
    cfg = load_motor_config(TELLO) if which == "tello" else odd_config()
    m = JointActuatorMap.from_config(cfg)
    np.testing.assert_allclose(m.J, independent_J(cfg), atol=0)
    rng = np.random.default_rng(42)
    n = m.n
    for _ in range(500):
        q = rng.uniform(-3, 3, n)
        qd = rng.uniform(-20, 20, n)
        tau_q = rng.uniform(-30, 30, n)
        tau_p = rng.uniform(-18, 18, n)
        assert np.max(np.abs(m.joint_positions(m.motor_positions(q)) - q)) < 1e-9
        p = rng.uniform(-12, 12, n)
        assert np.max(np.abs(m.motor_positions(m.joint_positions(p)) - p)) < 1e-9
        assert np.max(np.abs(m.joint_velocities(m.motor_velocities(qd)) - qd)) < 1e-9
        pd = m.motor_velocities(qd)
        # virtual work: τ_q·q̇ = τ_p·ṗ, both directions of the torque map
        tp = m.motor_torques(tau_q)
        assert np.dot(tau_q, qd) == pytest.approx(np.dot(tp, pd), rel=1e-12, abs=1e-9)
        tq = m.joint_torques(tau_p)
        assert np.dot(tq, qd) == pytest.approx(np.dot(tau_p, pd), rel=1e-12, abs=1e-9)
        assert np.max(np.abs(m.joint_torques(m.motor_torques(tau_q)) - tau_q)) < 1e-9


def test_velocity_map_is_derivative_of_position_map():
    m = JointActuatorMap.from_config(odd_config())
    rng = np.random.default_rng(3)
    q, qd = rng.uniform(-1, 1, m.n), rng.uniform(-1, 1, m.n)
    h = 1e-6
    fd = (m.motor_positions(q + h * qd) - m.motor_positions(q - h * qd)) / (2 * h)
    np.testing.assert_allclose(m.motor_velocities(qd), fd, atol=1e-7)


def test_offsets_mean_motor_zero_at_calibration_pose():
    cfg = odd_config()
    m = JointActuatorMap.from_config(cfg)
    q_cal = np.array([0.3, 0.1, -0.2, 0.5, 0.05, -1.1])
    np.testing.assert_allclose(m.motor_positions(q_cal), 0.0, atol=1e-15)


def test_gains_diagonal_cases_are_exact_and_local():
    """Matched gains map to motor gains that reproduce the joint PD law exactly."""
    k = 1.7
    m = JointActuatorMap.from_config(odd_config(k))
    kp_q = np.array([40.0, 25.0, 25.0, 30.0, 30.0 * k**2, 12.0])  # hip matched, ankle = k² knee
    kd_q = np.array([1.0, 0.5, 0.5, 0.8, 0.8 * k**2, 0.2])
    kp_p, kd_p, local = m.motor_gains(kp_q, kd_q)
    assert local.all()
    rng = np.random.default_rng(5)
    q_des, q = rng.uniform(-1, 1, m.n), rng.uniform(-1, 1, m.n)
    qd_des, qd = rng.uniform(-1, 1, m.n), rng.uniform(-1, 1, m.n)
    tau_motor = kp_p * (m.motor_positions(q_des) - m.motor_positions(q)) + kd_p * (
        m.motor_velocities(qd_des) - m.motor_velocities(qd))
    tau_joint_expected = kp_q * (q_des - q) + kd_q * (qd_des - qd)
    np.testing.assert_allclose(m.joint_torques(tau_motor), tau_joint_expected, atol=1e-12)
    # direct drive: Kp_m = Kq / g²
    assert kp_p[0] == pytest.approx(40.0 / 4.0) and kp_p[5] == pytest.approx(12.0 / 0.25)


def test_gains_non_diagonal_pairs_are_flagged_not_approximated():
    m = JointActuatorMap.from_config(odd_config())
    kp_q = np.array([40.0, 10.0, 60.0, 30.0, 5.0, 12.0])  # hip and knee-ankle unmatched
    kp_p, kd_p, local = m.motor_gains(kp_q, np.zeros(6))
    assert list(local) == [True, False, False, False, False, True]
    assert np.all(kp_p[1:5] == 0) and np.all(kd_p[1:5] == 0)
    # only kd unmatched on the hip also forces the pair to host torque
    kp_q2 = np.array([40.0, 20.0, 20.0, 30.0, 30.0 * 1.7**2, 12.0])
    _, _, local2 = m.motor_gains(kp_q2, np.array([0, 1.0, 2.0, 0, 0, 0]))
    assert list(local2) == [True, False, False, True, True, True]


def config_dict() -> dict:
    return {
        "robot": "t",
        "joints": ["a", "b"],
        "buses": [{"name": "can0"}],
        "motors": [
            {"name": "ma", "bus": "can0", "can_id": 1, "model": "AK80-9", "joint": "a"},
            {"name": "mb", "bus": "can0", "can_id": 2, "model": "AK80-9", "joint": "b"},
        ],
    }


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d["motors"][1].update(can_id=1), "CAN id"),
        (lambda d: d["motors"][1].update(bus="can9"), "bus 'can9'"),
        (lambda d: d["motors"][1].update(model="AK99"), "model 'AK99'"),
        (lambda d: d["motors"][1].update(joint="a"), "driven exactly once"),
        (lambda d: d["motors"][1].update(sign=2), "sign"),
        (lambda d: d["motors"][1].update(can_id=300), "can_id"),
        (lambda d: d["motors"][1].update(color="red"), "unknown key"),
        (lambda d: d["motors"][1].update(joint=""), "drives no joint"),
        (lambda d: d.update(differentials=[{"name": "x", "kind": "hip", "joints": ["a", "b"],
                                            "motors": ["ma", "mb"]}]), "direct drive"),
    ],
)
def test_config_errors_name_the_problem(mutate, match):
    d = config_dict()
    from_dict(MotorMapConfig, d)  # the unmutated one is fine
    mutate(d)
    with pytest.raises(ConfigError, match=match):
        from_dict(MotorMapConfig, d)


def test_custom_model_in_config():
    d = config_dict()
    d["models"] = [{"name": "tello_leg", "t_min": -25.0, "t_max": 25.0}]
    d["motors"][0]["model"] = "tello_leg"
    cfg = from_dict(MotorMapConfig, d)
    assert cfg.model_table()["tello_leg"].t_max == 25.0


def test_check_joint_order():
    m = JointActuatorMap.from_config(load_motor_config(TELLO))
    m.check_joint_order(TELLO_JOINTS)
    with pytest.raises(ValueError, match="joint order"):
        m.check_joint_order(TELLO_JOINTS[::-1])


def test_queries_leave_map_untouched():
    m = JointActuatorMap.from_config(odd_config())
    J0 = m.J.copy()
    q = np.ones(m.n)
    m.motor_positions(q), m.motor_gains(q, q), m.motor_torques(q)
    np.testing.assert_array_equal(m.J, J0)
    np.testing.assert_array_equal(q, 1.0)
    assert dataclasses.is_dataclass(m.blocks[0])


def test_tello_motor_map_agrees_with_robot_config():
    """Joint order equals robots/tello/config.toml's; each joint's tau_max and qd_max fit the motor ranges."""
    import tomllib

    robot_cfg = TELLO.parent / "config.toml"
    if not robot_cfg.exists():
        pytest.skip(f"{robot_cfg} not present")
    joints = tomllib.loads(robot_cfg.read_text()).get("joints")
    if not joints:
        pytest.skip(f"{robot_cfg} has no [[joints]] table")
    cfg = load_motor_config(TELLO)
    m = JointActuatorMap.from_config(cfg)
    m.check_joint_order([j["name"] for j in joints])
    models = cfg.model_table()
    t_max = np.array([models[mc.model].t_max for mc in cfg.motors])
    v_max = np.array([models[mc.model].v_max for mc in cfg.motors])
    for i, j in enumerate(joints):
        e = np.zeros(m.n)
        e[i] = 1.0
        if "tau_max" in j:
            need = np.abs(m.motor_torques(e * j["tau_max"]))
            assert np.all(need <= t_max + 1e-9), (j["name"], need.max())
        if "qd_max" in j:
            need = np.abs(m.motor_velocities(e * j["qd_max"]))
            assert np.all(need <= v_max + 1e-9), (j["name"], need.max())


def test_effective_config_round_trips_through_to_dict():
    from bgloco.tools.typed_config import to_dict

    cfg = load_motor_config(TELLO)
    assert from_dict(MotorMapConfig, to_dict(cfg)) == cfg
