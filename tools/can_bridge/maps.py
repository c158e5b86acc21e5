"""Joint space ⇄ actuator space for CAN-driven robots (Tello's differentials).

Frames and units
----------------
q  (n,)  joint angles (rad), config joint order, the MJCF's joint convention.
p  (n,)  motor angles (rad) at each actuator's OUTPUT SHAFT, i.e. after the
         actuator's internal reduction (Tello: after the 6:1), in the motor's
         zeroed encoder frame, config motor order. This is where the MIT-mode
         ranges (±12.5 rad, ±65 rad/s, torque) apply and what replies report.
qd, pd   their rates (rad/s); tau_q joint torques (N·m), tau_p motor
         output-shaft torques (N·m).

Model (first order, exact for the linear models robots.md allows)
-----------------------------------------------------------------
Every transmission is affine:  p = J (q − q_off),  J = dp/dq constant,
block diagonal with 1×1 (direct) and 2×2 (differential) blocks:

  direct drive   p = s·g·(q − o)                       J = [s·g]
  hip            p_a = q_pitch + q_roll                 J = [[ 1, 1],
                 p_b = q_pitch − q_roll                      [−1, 1]]  (cols roll, pitch)
  knee–ankle     p_a = q_knee − k·q_ankle               J = [[1, −k],
                 p_b = q_knee + k·q_ankle                    [1,  k]]  (cols knee, ankle)

(with motor signs s multiplying each motor's row). These are FIRST-ORDER
models: Tello's hip is a spatial mechanism and its ankle pitch a four-bar
function of (p_b − p_a)/2; the linear model is their tangent at the
calibration pose, as ../shared/reference/robots.md allows.

Velocities: pd = J qd.  Torques by virtual work: tau_q·qd = tau_p·pd for all
qd ⇒ tau_q = Jᵀ tau_p, tau_p = J⁻ᵀ tau_q.

Gains (the choice this package makes)
-------------------------------------
A joint PD law tau_q = Kq (q_des − q) + Dq (qd_des − qd) maps exactly to
tau_p = J⁻ᵀ Kq J⁻¹ (p_des − p) + J⁻ᵀ Dq J⁻¹ (pd_des − pd). Each motor runs
its PD on its own p only, so the mapped law can be sent to the motors only
when Kp_m = J⁻ᵀ Kq J⁻¹ and Kd_m = J⁻ᵀ Dq J⁻¹ are diagonal. Direct drives are
always diagonal (Kp_m = Kq/g²). For a differential they are diagonal only for
matched gains (hip: kp_roll = kp_pitch; knee–ankle: kp_ankle = k²·kp_knee).
`motor_gains` therefore returns, per motor, whether the exact law is
realisable in the motor ("local"); where it is not, the bridge sends pure
torque (kp = kd = 0) that the host computes from the last measured state
(exact law, one cycle of delay). We never send the diagonal part of a
non-diagonal matrix: that would be a different, silently wrong law.
Why: the motor's own PD runs at tens of kHz with no bus latency, which is the
better loop whenever it is exact; host torque is the exact fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import MotorMapConfig

__all__ = ["Transmission", "JointActuatorMap"]

_DIAG_RTOL = 1e-9


@dataclass(frozen=True)
class Transmission:
    """One block of the map: p[motor_idx] = J (q[joint_idx] − q_off)."""

    name: str  # motor name (direct) or differential name
    kind: str  # "direct", "hip" or "knee_ankle"
    joint_idx: tuple[int, ...]  # indices into the joint vector
    motor_idx: tuple[int, ...]  # indices into the motor vector (row i of J ↔ motor_idx[i])
    J: np.ndarray  # (len(motor_idx), len(joint_idx)) dp/dq, dimensionless
    J_inv: np.ndarray  # its inverse
    q_off: np.ndarray  # (len(joint_idx),) joint angles (rad) where these motors read 0


class JointActuatorMap:
    """Linear joint ⇄ motor map (see module docstring for frames and model).

    All methods take and return (n,) float arrays and allocate nothing heavy;
    they leave the map unchanged.
    """

    def __init__(self, joint_names: tuple[str, ...], motor_names: tuple[str, ...], blocks: tuple[Transmission, ...]):
        self.joint_names = tuple(joint_names)
        self.motor_names = tuple(motor_names)
        self.blocks = tuple(blocks)
        n = len(self.joint_names)
        if len(self.motor_names) != n:
            raise ValueError(f"{len(self.motor_names)} motors for {n} joints: the map must be square")
        J = np.zeros((n, n))
        q_off = np.zeros(n)
        for b in self.blocks:
            J[np.ix_(b.motor_idx, b.joint_idx)] = b.J
            q_off[list(b.joint_idx)] = b.q_off
        if abs(np.linalg.det(J)) < 1e-12:
            raise ValueError("joint⇄motor Jacobian is singular")
        self.J = J  # (n_motor, n_joint) dp/dq
        self.J_inv = np.linalg.inv(J)  # (n_joint, n_motor) dq/dp
        self.J_inv_T = self.J_inv.T.copy()  # maps tau_q → tau_p
        self.q_off = q_off  # (n,) rad
        self.motor_block = np.zeros(n, dtype=int)  # block index of each motor
        self.joint_block = np.zeros(n, dtype=int)
        off_r, off_c, off_b = [], [], []
        for i, b in enumerate(self.blocks):
            self.motor_block[list(b.motor_idx)] = i
            self.joint_block[list(b.joint_idx)] = i
            for r in b.motor_idx:
                for c in b.motor_idx:
                    if r != c:
                        off_r.append(r), off_c.append(c), off_b.append(i)
        # off-diagonal motor-space entries inside blocks: where a mapped gain can fail to be diagonal
        self._off_r = np.array(off_r, dtype=int)
        self._off_c = np.array(off_c, dtype=int)
        self._off_block = np.array(off_b, dtype=int)

    @classmethod
    def from_config(cls, config: MotorMapConfig) -> "JointActuatorMap":
        jidx = {j: i for i, j in enumerate(config.joints)}
        midx = {m.name: i for i, m in enumerate(config.motors)}
        sign = {m.name: float(m.sign) for m in config.motors}
        blocks = []
        for m in config.motors:
            if m.joint:
                J = np.array([[m.sign * m.gear]])
                blocks.append(
                    Transmission(m.name, "direct", (jidx[m.joint],), (midx[m.name],), J, 1.0 / J, np.array([m.offset_rad]))
                )
        for d in config.differentials:
            if d.kind == "hip":  # joints (roll, pitch): p_a = pitch + roll, p_b = pitch − roll
                J = np.array([[1.0, 1.0], [-1.0, 1.0]])
            else:  # knee_ankle, joints (knee, ankle): p_a = knee − k·ankle, p_b = knee + k·ankle
                J = np.array([[1.0, -d.k], [1.0, d.k]])
            J = np.diag([sign[d.motors[0]], sign[d.motors[1]]]) @ J
            blocks.append(
                Transmission(
                    d.name,
                    d.kind,
                    (jidx[d.joints[0]], jidx[d.joints[1]]),
                    (midx[d.motors[0]], midx[d.motors[1]]),
                    J,
                    np.linalg.inv(J),
                    np.array(d.offsets_rad, dtype=float),
                )
            )
        return cls(config.joints, tuple(m.name for m in config.motors), tuple(blocks))

    @property
    def n(self) -> int:
        return len(self.joint_names)

    # --- positions, velocities, torques -------------------------------------

    def motor_positions(self, q: np.ndarray) -> np.ndarray:
        """p = J (q − q_off): joint angles (rad) → motor output-shaft angles (rad)."""
        return self.J @ (np.asarray(q, dtype=float) - self.q_off)

    def joint_positions(self, p: np.ndarray) -> np.ndarray:
        """q = J⁻¹ p + q_off."""
        return self.J_inv @ np.asarray(p, dtype=float) + self.q_off

    def motor_velocities(self, qd: np.ndarray) -> np.ndarray:
        """pd = J qd (rad/s)."""
        return self.J @ np.asarray(qd, dtype=float)

    def joint_velocities(self, pd: np.ndarray) -> np.ndarray:
        """qd = J⁻¹ pd (rad/s)."""
        return self.J_inv @ np.asarray(pd, dtype=float)

    def motor_torques(self, tau_q: np.ndarray) -> np.ndarray:
        """tau_p = J⁻ᵀ tau_q (N·m at the motor output shaft)."""
        return self.J_inv_T @ np.asarray(tau_q, dtype=float)

    def joint_torques(self, tau_p: np.ndarray) -> np.ndarray:
        """tau_q = Jᵀ tau_p (N·m at the joint)."""
        return self.J.T @ np.asarray(tau_p, dtype=float)

    # --- gains ----------------------------------------------------------------

    def motor_gains(self, kp_q: np.ndarray, kd_q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint PD gains → motor PD gains, exactly, where the motors can run them.

        kp_q (n,) N·m/rad, kd_q (n,) N·m·s/rad, diagonal joint gains.
        Returns (kp_p, kd_p, local): kp_p (n,) N·m/rad and kd_p (n,) N·m·s/rad
        at the motor output shaft; local (n,) bool, True where the block's
        J⁻ᵀ K J⁻¹ is diagonal for both gains (so the motors can run the joint
        law themselves). Where local is False, kp_p = kd_p = 0 and the caller
        must compute the torque on the host (see module docstring).
        """
        kp_q = np.asarray(kp_q, dtype=float)
        kd_q = np.asarray(kd_q, dtype=float)
        # Block-diagonal J, so the dense products are the per-block J⁻ᵀ K J⁻¹
        # (cross-block entries are exactly zero); one 18×18 product each.
        Kp = self.J_inv_T @ (kp_q[:, None] * self.J_inv)
        Kd = self.J_inv_T @ (kd_q[:, None] * self.J_inv)
        local = np.ones(self.n, dtype=bool)
        if self._off_r.size:
            bad = np.zeros(self._off_r.size, dtype=bool)
            for K in (Kp, Kd):
                d = np.abs(np.diagonal(K))
                scale = np.maximum(np.maximum(d[self._off_r], d[self._off_c]), 1e-300)
                bad |= np.abs(K[self._off_r, self._off_c]) > _DIAG_RTOL * scale
            if bad.any():
                bad_blocks = np.bincount(self._off_block[bad], minlength=len(self.blocks))
                local = bad_blocks[self.motor_block] == 0
        kp_p = np.where(local, np.diagonal(Kp), 0.0)
        kd_p = np.where(local, np.diagonal(Kd), 0.0)
        return kp_p, kd_p, local

    def check_joint_order(self, names) -> None:
        """ValueError unless `names` (e.g. the robot config's joint order) equals this map's joint order."""
        names = tuple(names)
        if names != self.joint_names:
            diff = [f"{i}: {a!r} vs {b!r}" for i, (a, b) in enumerate(zip(names, self.joint_names)) if a != b]
            raise ValueError(
                f"joint order differs from the motor map's ({len(names)} vs {self.n} joints; {diff[:4]})"
            )
