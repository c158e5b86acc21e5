"""The MuJoCo side of the CAN motor bus: emulated MIT-mode motor firmware driving the joints.

`bgloco harness --via-can` (HarnessConfig.via_can) replaces the harness's joint-space
firmware law (emulator.py: one affine MuJoCo actuator per joint, set from the LCM joint
command) with the robot's real motor-driver chain:

    daemon --LCM BG_JOINT_COMMAND--> bgloco can-bridge --MIT-mode CAN frames--> CanMotorBus
    CanMotorBus --replies--> bgloco can-bridge --LCM BG_JOINT_STATE--> daemon

One `bgloco.tools.can_bridge.emulated_motor.EmulatedMotor` per motor of the robot's motor
map (robots/<name>/motors.toml), served on python-can buses (`udp_multicast` across
processes: bus i of the map is group `udp_group`, UDP port `udp_port + i`, TTL 0, exactly
what `bgloco can-bridge --interface udp_multicast` opens; `virtual` for one process). Each
motor is the firmware as the bus sees it: it answers every frame addressed to it with a
reply (p, v, applied torque, 16/12-bit quantised), enters / leaves motor mode on the
special frames, holds the decoded (quantised) command, and zeroes it when no frame came for
`firmware_timeout` (25 ms).

Physics side, at every physics step (sim time t, s), in `torques`:

    p  = J (q − q_off)      (motor output-shaft angles, rad; motor zero = calibration pose)
    pd = J qd               (rad/s)
    τ_p[i] = clamp(kp_i (p_des_i − p_i) + kd_i (v_des_i − pd_i) + t_ff_i)   (each motor's own law,
                                                                              its model's torque range)
    τ_q = Jᵀ τ_p            (joint torques, N·m, virtual work)

with J, q_off the same joint ⇄ actuator map the bridge uses (`maps.JointActuatorMap`:
Tello's hip and knee–ankle differentials, first-order model). The motors see the TRUE
joint state, as a motor's own encoder does; the replies quantise it. The emulator applies
τ_q through its joint actuators (gain = τ_q / gear, no bias terms), so MuJoCo's
`forcerange` (the robot's joint tau_max) is still the last clamp.

Time: the motors' clock is sim time (the emulator's step × dt), like the direct mode's
20 ms command timeout: frames are handed to the firmware at the physics step at which the
harness reads them. Frames are read once per physics step (and whenever the harness waits),
at most `max_frames_per_motor` per motor per bus per read, so a queue that refills as fast
as it is read cannot starve the physics (emulated_motor.EmulatedMotorNode.poll).

python-can is imported only when a CanMotorBus is made: non-CAN harness runs never load it.
"""

from __future__ import annotations

import select
from dataclasses import dataclass
from typing import Literal, Mapping

import numpy as np

__all__ = ["CanMotorsConfig", "CanMotorBus"]

UDP_GROUP = "239.74.163.2"  # = bgloco.tools.can_bridge.process.UDP_GROUP (python-can's default group)
UDP_PORT = 43113  # = bgloco.tools.can_bridge.process.UDP_PORT (python-can's default port)


@dataclass(frozen=True)
class CanMotorsConfig:
    """The harness's emulated CAN motors (used with HarnessConfig.via_can)."""

    motors: str = ""  # motor map file (the bridge's); "" = robots/<robot>/motors.toml
    interface: Literal["udp_multicast", "virtual", "socketcan"] = "udp_multicast"  # python-can interface of every bus
    udp_group: str = UDP_GROUP  # udp_multicast: IPv4 multicast group of every bus
    udp_port: int = UDP_PORT  # udp_multicast: UDP port of bus 0; bus i uses udp_port + i (keeps runs apart)
    channel_prefix: str = ""  # virtual / socketcan: prepended to the channel names
    firmware_timeout: float = 0.025  # s, motor mode: the firmware zeroes its command after this long without a frame
    max_frames_per_motor: int = 4  # frames read per motor per bus per read (bounded: see the module docstring)

    def __post_init__(self):
        if not 1 <= self.udp_port <= 65535:
            raise ValueError(f"can.udp_port {self.udp_port} is not a UDP port")
        if not self.firmware_timeout > 0:
            raise ValueError("can.firmware_timeout must be > 0")
        if self.max_frames_per_motor < 1:
            raise ValueError("can.max_frames_per_motor must be >= 1")


class CanMotorBus:
    """Emulated firmware of every motor of a motor map, on python-can buses, driving joint torques.

    `robot_joint_names`: the robot's joint order (checked against the motor map's).
    `buses` (bus name → python-can bus) may be injected (in-process tests); otherwise they
    are opened from `config` and shut down by `close()`.
    """

    def __init__(self, robot_name: str, robot_joint_names, config: CanMotorsConfig = CanMotorsConfig(), *,
                 buses: Mapping[str, object] | None = None):
        from bgloco.tools.can_bridge import JointActuatorMap, load_motor_config
        from bgloco.tools.can_bridge.emulated_motor import EmulatedMotor, EmulatedMotorNode, EmulatedMotorParams
        from bgloco.tools.can_bridge.process import open_process_buses
        from bgloco.tools.can_bridge_cmd import default_motor_map

        self.config = config
        self.path = config.motors or str(default_motor_map(robot_name))
        mc = load_motor_config(self.path)
        self.motor_config = mc
        self.map = JointActuatorMap.from_config(mc)
        self.map.check_joint_order(robot_joint_names)  # ValueError names the first differences
        models = mc.model_table()
        self.names = tuple(m.name for m in mc.motors)
        self.motors = [
            EmulatedMotor(EmulatedMotorParams(m.can_id, models[m.model], host_id=mc.bus(m.bus).host_id,
                                              timeout_s=config.firmware_timeout))
            for m in mc.motors
        ]
        self._own_buses = buses is None
        if buses is None:
            buses = open_process_buses(mc, interface=config.interface, channel_prefix=config.channel_prefix,
                                       udp_group=config.udp_group, udp_port=config.udp_port)
        self.buses = dict(buses)
        self.bus_names = tuple(b.name for b in mc.buses)
        self.nodes = [
            EmulatedMotorNode(self.buses[b.name], [self.motors[i] for i, m in enumerate(mc.motors) if m.bus == b.name])
            for b in mc.buses
        ]
        self._max_frames = [config.max_frames_per_motor * len(node.motors) for node in self.nodes]
        fds = []
        for b in mc.buses:
            try:
                fds.append(int(self.buses[b.name].fileno()))
            except (AttributeError, NotImplementedError, OSError):
                fds.append(-1)
        # select() on every bus's socket at once where each has one (udp_multicast, socketcan);
        # otherwise (virtual) every bus is polled
        self._fds = fds if all(fd >= 0 for fd in fds) else None
        self._node_of_fd = {fd: k for k, fd in enumerate(fds)}
        # physics-side state (preallocated)
        self._J = self.map.J  # (n_motor, n_joint) dp/dq
        self._JT = self.map.J.T.copy()  # tau_q = Jᵀ tau_p
        self._q_off = self.map.q_off
        self.tau_p = np.zeros(len(self.motors))  # N·m at the output shafts, last step
        self.frames_handled = 0
        self.reads = 0

    # ------------------------------------------------------------------ bus side

    def fileno_list(self) -> list[int]:
        """The buses' socket descriptors (empty where a bus has none, e.g. python-can virtual)."""
        return list(self._fds) if self._fds is not None else []

    def serve(self, now_s: float) -> int:
        """Answer the frames waiting on every bus (non-blocking, bounded); frames handled."""
        n = 0
        if self._fds is not None:
            ready, _, _ = select.select(self._fds, [], [], 0.0)
            for fd in ready:
                k = self._node_of_fd[fd]
                n += self.nodes[k].poll(now_s, max_frames=self._max_frames[k])
        else:
            for k, node in enumerate(self.nodes):
                n += node.poll(now_s, max_frames=self._max_frames[k])
        self.reads += 1
        self.frames_handled += n
        return n

    # ------------------------------------------------------------------ physics side

    def torques(self, q: np.ndarray, qd: np.ndarray, now_s: float) -> np.ndarray:
        """(n,) joint torques (N·m, joint order) the motors apply at the true joint state q (rad), qd (rad/s).

        Each motor measures its own output-shaft angle and speed (p = J (q − q_off), pd = J qd)
        and runs its held, quantised command (EmulatedMotor.step: MIT law, timeout, torque clamp).
        """
        p = (self._J @ (q - self._q_off)).tolist()
        v = (self._J @ qd).tolist()
        tau_p = self.tau_p
        for i, m in enumerate(self.motors):
            tau_p[i] = m.step(p[i], v[i], now_s)
        return self._JT @ tau_p

    # ------------------------------------------------------------------ reporting

    @property
    def timeouts(self) -> int:
        """Firmware command timeouts (every motor, every time one zeroed its command)."""
        return sum(m.timeouts for m in self.motors)

    def in_motor_mode(self) -> int:
        return sum(1 for m in self.motors if m.motor_mode)

    def stats(self) -> dict:
        """Per-run counters for the harness summary."""
        return {
            "motor_map": self.path,
            "interface": self.config.interface,
            "udp_group": self.config.udp_group if self.config.interface == "udp_multicast" else "",
            "udp_port": self.config.udp_port if self.config.interface == "udp_multicast" else 0,
            "frames_handled": self.frames_handled,
            "reads": self.reads,
            "firmware_timeouts": self.timeouts,
            "motors_in_motor_mode": self.in_motor_mode(),
            "motors": {
                name: {"rx_frames": m.rx_frames, "rx_dropped": m.rx_dropped, "timeouts": m.timeouts,
                       "motor_mode": m.motor_mode, "p": m.p, "v": m.v, "torque": m.torque_nm}
                for name, m in zip(self.names, self.motors)
            },
        }

    def close(self) -> None:
        if self._own_buses:
            for bus in self.buses.values():
                try:
                    bus.shutdown()
                except Exception:  # noqa: BLE001 - shutting down
                    pass
