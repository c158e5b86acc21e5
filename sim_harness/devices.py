"""Emulated devices: joint encoders, torso IMU, perception height map.

Each device is explicit and seeded (STYLE.md 9): its rate, latency, noise and
quantisation are fields of a typed config, and its randomness comes from an
injected `numpy.random.Generator`. A device turns the true quantity into one
measurement (`measure`); *when* it samples and when the sample is delivered is
the job of a `SampleClock` (integer physics steps, so the schedule is exact and
identical from run to run).

The harness feeds the devices from MuJoCo; the devices take plain arrays (only
MuJoCo's quaternion helper is used), so their statistics are tested on
synthetic input.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from bgloco.sim_harness.courses import Course


# --------------------------------------------------------------------------- configs


@dataclass(frozen=True)
class EncoderConfig:
    """Joint encoders and motor-current torque sensing (one per joint)."""

    rate: float = 1000.0  # Hz, sample rate (BG_JOINT_STATE in real-time mode)
    latency: float = 0.0  # s, sample -> delivered on the bus
    bits: int = 14  # position resolution 2*pi / 2**bits rad per count (14-bit: 0.38 mrad)
    q_noise: float = 0.0  # rad, white-noise std added before quantisation (0: quantisation only)
    qd_noise: float = 0.02  # rad/s, white-noise std of the velocity estimate
    qd_resolution: float = 0.001  # rad/s, velocity quantum (0: none)
    tau_noise: float = 0.05  # N*m, white-noise std of the torque from motor current
    tau_resolution: float = 0.01  # N*m, torque quantum (0: none)

    @property
    def q_resolution(self) -> float:
        """Position quantum, rad."""
        return 2.0 * np.pi / 2**self.bits


@dataclass(frozen=True)
class ImuConfig:
    """Torso IMU; all vectors in the IMU site frame."""

    rate: float = 1000.0  # Hz
    latency: float = 0.0  # s
    quat_noise: float = 0.002  # rad, std of each component of a small body-frame rotation applied to the true orientation
    gyro_noise: float = 0.005  # rad/s, white-noise std
    gyro_bias: float = 0.002  # rad/s, std of the constant per-axis bias drawn at each reset
    accel_noise: float = 0.05  # m/s^2, white-noise std
    accel_bias: float = 0.05  # m/s^2, std of the constant per-axis bias drawn at each reset


@dataclass(frozen=True)
class HeightMapConfig:
    """Perception: terrain heights on a line along the torso heading."""

    rate: float = 40.0  # Hz
    latency: float = 0.025  # s, camera + processing delay
    num_samples: int = 30  # samples (the policy reads the first 20: 1 m ahead)
    resolution: float = 0.05  # m between samples
    offset: float = 0.0  # m ahead of the CoM's ground projection of the first sample
    noise: float = 0.005  # m, white-noise std of each height
    quantum: float = 0.0  # m, height quantum (0: none)
    # frame the scans are placed in: "world" (the course's frame: perfect localisation) or
    # "odometry" (the frame of the robot's own estimate, as a mapping node on the robot places its
    # scans with the state estimate: what the sensor sees relative to the body is true, where the
    # robot thinks it is is the estimator's; `Emulator.note_estimate` feeds the estimate)
    frame: str = "world"

    def __post_init__(self):
        if self.frame not in ("world", "odometry"):
            raise ValueError(f"devices.heightmap.frame = {self.frame!r}: choose 'world' or 'odometry'")


@dataclass(frozen=True)
class DevicesConfig:
    """All emulated devices of the harness."""

    encoders: EncoderConfig = EncoderConfig()
    imu: ImuConfig = ImuConfig()
    heightmap: HeightMapConfig = HeightMapConfig()


# --------------------------------------------------------------------------- samples


@dataclass(frozen=True)
class EncoderSample:
    """One encoder reading; arrays (num_joints,) in the robot's joint order."""

    t: float  # s, sample time
    q: np.ndarray  # rad
    qd: np.ndarray  # rad/s
    tau: np.ndarray  # N*m


@dataclass(frozen=True)
class ImuSample:
    t: float  # s
    quat: np.ndarray  # (4,) w x y z, IMU frame in world
    gyro: np.ndarray  # (3,) rad/s, IMU frame
    accel: np.ndarray  # (3,) specific force, m/s^2, IMU frame


@dataclass(frozen=True)
class HeightMapSample:
    t: float  # s
    origin: np.ndarray  # (3,) first sample (x, y) and sensor height z, m, world
    yaw: float  # rad, heading of the line, world
    resolution: float  # m
    heights: np.ndarray  # (num_samples,) m, world z


# --------------------------------------------------------------------------- helpers


def quantise(x: np.ndarray, quantum: float) -> np.ndarray:
    """Round to the nearest multiple of `quantum` (identity for quantum <= 0)."""
    if quantum <= 0.0:
        return x
    return np.round(x / quantum) * quantum


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector (axis * angle, rad)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, *(0.5 * rotvec)]) / np.sqrt(1.0 + 0.25 * angle**2)
    axis = rotvec / angle
    return np.array([np.cos(0.5 * angle), *(np.sin(0.5 * angle) * axis)])


def quat_error(q_meas: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, true-body frame) taking q_true to q_meas."""
    d = quat_mul(np.array([q_true[0], -q_true[1], -q_true[2], -q_true[3]]), q_meas)
    if d[0] < 0:
        d = -d
    s = np.linalg.norm(d[1:])
    if s < 1e-12:
        return 2.0 * d[1:]
    return 2.0 * np.arctan2(s, d[0]) * d[1:] / s


# --------------------------------------------------------------------------- schedule


class SampleClock:
    """When a device samples and when each sample is delivered, in physics steps.

    Sampling happens every `period_steps` steps (step 0 included); a sample taken
    at step k is delivered at step k + `latency_steps`. The rate must divide the
    physics rate and the latency must be a whole number of steps (checked).
    """

    def __init__(self, name: str, rate: float, latency: float, timestep: float):
        period = 1.0 / (rate * timestep)
        self.period_steps = int(round(period))
        if self.period_steps < 1 or abs(period - self.period_steps) > 1e-6:
            raise ValueError(
                f"{name}.rate = {rate} Hz does not divide the physics rate {1.0 / timestep:g} Hz"
            )
        lat = latency / timestep
        self.latency_steps = int(round(lat))
        if latency < 0 or abs(lat - self.latency_steps) > 1e-6:
            raise ValueError(f"{name}.latency = {latency} s is not a whole number of {timestep} s steps")
        self._pending: deque = deque()

    def reset(self):
        self._pending.clear()

    def due(self, step: int) -> bool:
        """True when the device samples at physics step `step`."""
        return step % self.period_steps == 0

    def needed(self, step: int, take_every: int | None) -> bool:
        """Whether the sample at `step` can ever be read when samples are read only every
        `take_every` steps (lockstep: once per control period; the newest delivered sample
        wins): samples superseded before the next read are never observable, so the
        harness skips computing them. None: every sample is read (real-time mode)."""
        if take_every is None:
            return True
        delivered = step + self.latency_steps
        read = -(-delivered // take_every) * take_every  # first read at or after delivery
        return delivered + self.period_steps > read

    def next_needed(self, step: int, take_every: int | None) -> int:
        """The first sample step after `step` that is needed (see `needed`)."""
        p = self.period_steps
        k = (step // p + 1) * p
        while not self.needed(k, take_every):
            k += p
        return k

    def push(self, step: int, sample) -> None:
        self._pending.append((step + self.latency_steps, sample))

    def deliver_all_now(self, step: int) -> None:
        """Make every pending sample deliverable at `step` (the start of a run: the devices
        were running before it, so the first samples are already on the bus)."""
        self._pending = deque((min(due, step), s) for due, s in self._pending)

    def next_delivery(self) -> int | None:
        """Step at which the oldest pending sample is delivered (None: nothing pending)."""
        return self._pending[0][0] if self._pending else None

    def deliver(self, step: int):
        """The newest sample delivered by `step` (older undelivered ones are dropped), or None."""
        out = None
        while self._pending and self._pending[0][0] <= step:
            out = self._pending.popleft()[1]
        return out


# --------------------------------------------------------------------------- devices


class NormalStream:
    """Standard-normal draws of one shape from `rng`, taken `block` draws at a time.

    numpy's Generator fills an array element by element from one stream, so the draws are
    the same numbers, in the same order, as one `rng.standard_normal(shape)` per draw (and
    `scale`, broadcast against `shape`, multiplies them exactly as the caller would), at a
    fraction of the per-call cost. The stream owns `rng` from here on: nobody else may draw
    from it (the block draws ahead)."""

    def __init__(self, rng: np.random.Generator, shape: tuple[int, ...], scale=1.0, block: int = 512):
        self.rng = rng
        self._shape = tuple(shape)
        self._scale = scale
        self._block = block
        self._buf = np.empty((0, *self._shape))
        self._i = 0

    def next(self) -> np.ndarray:
        """The next draw, shape `shape` (a read-only view: the block is never reused)."""
        if self._i == len(self._buf):
            self._buf = self.rng.standard_normal((self._block, *self._shape)) * self._scale
            self._buf.flags.writeable = False
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


class JointEncoders:
    """q, qd and torque of every joint: white noise, then quantisation."""

    def __init__(self, config: EncoderConfig, num_joints: int, rng: np.random.Generator):
        self.config = config
        self.num_joints = num_joints
        c, n = config, num_joints
        self._sigma = np.repeat([c.q_noise, c.qd_noise, c.tau_noise], n)
        quantum = np.repeat([c.q_resolution, c.qd_resolution, c.tau_resolution], n)
        self._raw = quantum <= 0.0  # no quantisation for these
        self._quantum = np.where(self._raw, 1.0, quantum)
        self._inv_quantum = np.where(self._raw, 1.0, 1.0 / self._quantum)
        self._any_raw = bool(self._raw.any())
        self.reset(rng)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._noise = NormalStream(rng, (3 * self.num_joints,), self._sigma)  # sigma * N(0, 1), (3 n,)

    def measure(self, t: float, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> EncoderSample:
        """q (rad), qd (rad/s), tau (N*m): true values, shape (num_joints,)."""
        n = self.num_joints
        x = np.concatenate((q, qd, tau))
        x += self._noise.next()
        if self._any_raw:
            xq = np.round(x * self._inv_quantum) * self._quantum  # quantise
            x = np.where(self._raw, x, xq)
        else:  # quantise, in place: round(x / quantum) * quantum
            x *= self._inv_quantum
            np.rint(x, out=x)  # (= np.round, decimals 0: half to even, without its Python wrapper)
            x *= self._quantum
        return EncoderSample(t, x[:n], x[n:2 * n], x[2 * n:])


class Imu:
    """Orientation with a small random rotation, gyro and accelerometer with a
    per-reset constant bias and white noise; vectors in the IMU frame."""

    def __init__(self, config: ImuConfig, rng: np.random.Generator):
        self.config = config
        self.reset(rng)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        c = self.config
        self.gyro_bias = c.gyro_bias * rng.standard_normal(3)
        self.accel_bias = c.accel_bias * rng.standard_normal(3)
        # then per sample rows (quat rotation, gyro, accel) of scaled white noise
        self._noise = NormalStream(rng, (3, 3), np.array([[c.quat_noise], [c.gyro_noise], [c.accel_noise]]))

    def measure(self, t: float, quat_WI: np.ndarray, w_I: np.ndarray, f_I: np.ndarray) -> ImuSample:
        """quat_WI (4,) w x y z; w_I (3,) rad/s; f_I (3,) specific force m/s^2 (IMU frame)."""
        noise = self._noise.next()  # (3, 3): rows already scaled by quat_noise, gyro_noise, accel_noise
        quat = np.array(quat_WI, dtype=float)
        mujoco.mju_quatIntegrate(quat, noise[0], 1.0)  # quat_WI * exp(noise / 2): body-frame rotation
        if quat[0] < 0:
            quat = -quat
        gyro = w_I + self.gyro_bias
        gyro += noise[1]
        accel = f_I + self.accel_bias
        accel += noise[2]
        return ImuSample(t, quat, gyro, accel)


class HeightScanner:
    """Terrain heights along the heading from the true course geometry, plus noise."""

    def __init__(self, config: HeightMapConfig, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self._s = config.offset + config.resolution * np.arange(config.num_samples)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def measure(self, t: float, course: Course, p_W_com: np.ndarray, yaw: float, z_sensor: float) -> HeightMapSample:
        """p_W_com (2 or 3,) CoM position, world, m; yaw heading, rad; z_sensor, m.

        Sample i lies at p_W_com[:2] + (offset + i * resolution) * (cos yaw, sin yaw).
        The course is a function of x only: a sample reads height_at(its x).
        """
        c = self.config
        cy, sy = np.cos(yaw), np.sin(yaw)
        x0 = p_W_com[0] + c.offset * cy
        y0 = p_W_com[1] + c.offset * sy
        xs = p_W_com[0] + self._s * cy
        h = course.height_at(xs) + c.noise * self.rng.standard_normal(c.num_samples)
        h = quantise(h, c.quantum)
        return HeightMapSample(t, np.array([x0, y0, z_sensor]), float(yaw), c.resolution, h)


__all__ = [
    "EncoderConfig", "ImuConfig", "HeightMapConfig", "DevicesConfig",
    "EncoderSample", "ImuSample", "HeightMapSample",
    "SampleClock", "JointEncoders", "Imu", "HeightScanner",
    "quantise", "quat_mul", "quat_exp", "quat_error",
]
