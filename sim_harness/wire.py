"""Fast wire encoding of the harness's messages, and a validated-command cache.

The harness publishes IMU, joint state, height map and ground truth every control
period and receives one command per period; in lockstep the serial cost of each period
bounds the real-time factor, so the per-message Python cost matters.

- `Encoders` packs `imu_t`, `joint_state_t`, `heightmap_t` and `sim_truth_t` with
  precompiled `struct.Struct`s and numpy big-endian conversion, straight from the device
  samples (no message object, no per-element `struct.pack`). The bytes are exactly those
  of the generated `encode()` (tests/test_harness.py checks it field by field on random
  values), fingerprint included.
- `CommandCache` decodes and validates a `joint_command_t` with
  `bgloco.messages.decode` (the one validation path), and remembers the last valid
  message's bytes with its three leading int64 fields (utime, seq, state_seq) masked
  out. A controller holding its gains and targets sends the same bytes every period but
  for those three fields, and validation does not depend on them (any int64 is valid,
  and no rule relates them to other fields), so such a message is valid exactly when the
  remembered one was: the cache then only unpacks the three fields. Anything else goes
  through `decode` again. `key` (the masked bytes) also tells the emulator that the gains
  did not change (`Emulator.apply_command(..., law_key=)`).
"""

from __future__ import annotations

import struct

import numpy as np

from bgloco import messages
from bgloco.messages import bglcm

_BE = np.dtype(">f8")


def _fp(cls) -> bytes:
    return cls._get_packed_fingerprint()


class Encoders:
    """Byte-exact encoders of the four harness output types (see the module docstring)."""

    def __init__(self):
        self._imu = struct.Struct(">8sqq10d")
        self._imu_fp = _fp(bglcm.imu_t)
        self._js = struct.Struct(">8sqqqi")
        self._js_fp = _fp(bglcm.joint_state_t)
        self._hm = struct.Struct(">8sqq5di")
        self._hm_fp = _fp(bglcm.heightmap_t)
        self._tr_head = struct.Struct(">8sqqi")
        self._tr_fp = _fp(bglcm.sim_truth_t)
        self._i32 = struct.Struct(">i")
        self._tr_tail = struct.Struct(">6d2bbI")
        self._f64 = struct.Struct(">d")

    def imu(self, utime: int, seq: int, quat, gyro, accel) -> bytes:
        """= imu_t with these fields, encoded; quat (4,), gyro (3,), accel (3,) arrays."""
        return self._imu.pack(self._imu_fp, utime, seq, *quat.tolist(), *gyro.tolist(), *accel.tolist())

    def joint_state(self, utime: int, seq: int, joint_order_hash: int, q, qd, tau) -> bytes:
        """= joint_state_t (num_joints = len(q)) encoded; q, qd, tau (n,) arrays."""
        head = self._js.pack(self._js_fp, utime, seq, joint_order_hash, len(q))
        return head + np.concatenate((q, qd, tau)).astype(_BE).tobytes()

    def heightmap(self, utime: int, seq: int, origin, yaw: float, resolution: float, heights) -> bytes:
        """= heightmap_t (num_samples = len(heights)) encoded; origin (3,), heights (k,) arrays."""
        x, y, z = origin.tolist()
        head = self._hm.pack(self._hm_fp, utime, seq, x, y, z, float(yaw), float(resolution), len(heights))
        return head + np.asarray(heights, dtype=float).astype(_BE).tobytes()

    def truth(self, utime: int, seq: int, qpos, qvel, p_WCoM, v_WCoM, contact_left: bool,
              contact_right: bool, judge: int, reason: str, distance: float) -> bytes:
        """= sim_truth_t (nq = len(qpos), nv = len(qvel)) encoded."""
        r = reason.encode("utf-8")
        return b"".join((
            self._tr_head.pack(self._tr_fp, utime, seq, len(qpos)),
            np.asarray(qpos, dtype=float).astype(_BE).tobytes(),
            self._i32.pack(len(qvel)),
            np.asarray(qvel, dtype=float).astype(_BE).tobytes(),
            self._tr_tail.pack(*p_WCoM.tolist(), *v_WCoM.tolist(), bool(contact_left), bool(contact_right),
                               judge, len(r) + 1),
            r, b"\0",
            self._f64.pack(float(distance)),
        ))


class CommandCache:
    """Decode + validate `joint_command_t` bytes, skipping both for a repeat of the last valid
    message but for utime, seq and state_seq (see the module docstring)."""

    _VARYING = slice(8, 32)  # utime, seq, state_seq: three int64 after the 8-byte fingerprint
    _HEAD = struct.Struct(">qqq")

    def __init__(self):
        self._key: bytes | None = None
        self._last = None
        self.hits = 0

    def decode(self, data: bytes):
        """(command, key): the validated joint_command_t and its masked bytes; raises
        messages.ValidationError like messages.decode."""
        key = data[:8] + data[32:]
        if key == self._key and len(data) >= 32:
            last = self._last
            cmd = object.__new__(bglcm.joint_command_t)  # every field is set below: no __init__ defaults
            cmd.utime, cmd.seq, cmd.state_seq = self._HEAD.unpack_from(data, 8)
            cmd.joint_order_hash, cmd.mode, cmd.num_joints = last.joint_order_hash, last.mode, last.num_joints
            cmd.q_des, cmd.qd_des, cmd.kp, cmd.kd, cmd.tau_ff = last.q_des, last.qd_des, last.kp, last.kd, last.tau_ff
            self.hits += 1
            return cmd, key
        cmd = messages.decode(bglcm.joint_command_t, data)  # raises ValidationError
        self._key, self._last = key, cmd
        return cmd, key


__all__ = ["Encoders", "CommandCache"]
