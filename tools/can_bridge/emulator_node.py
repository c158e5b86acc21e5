"""Emulated motors in their own process, for cross-process tests of the CAN chain.

    python -m bgloco.tools.can_bridge.emulator_node --config robots/tello/motors.toml \\
        --interface udp_multicast --udp-port 43200 [--silent left_knee_a --silent-after 1.0]

Serves one `emulated_motor.EmulatedMotor` (the firmware as seen from the bus) per
motor of the motor map, on the same buses the bridge opens (udp_multicast: bus i
on group --udp-group, port --udp-port + i; see process.py). Each motor drives a
1-DoF load at its output shaft, integrated at --physics-hz (2 kHz):

    J p̈ = τ_motor(p, ṗ) − K p − B ṗ,    J = J_rotor + J_load

(τ_motor: the firmware's t = kp·(p_des − p) + kd·(v_des − v) + t_ff from its
held command, clamped to its model's range; K: a weak spring holding the
shaft near zero when nothing drives it; B: viscous friction; semi-implicit
Euler). So replies carry positions that move in response to the commands.
This is a test rig, not a model of the robot: the MuJoCo-driven emulated
motors belong to the sim harness. Nothing here is random.

--silent NAME (repeatable) makes those motors stop replying --silent-after
seconds after start (a dead transceiver: they still receive), so the bridge's
reply watchdog can be tested. SIGINT/SIGTERM (or --duration) stop it; with
--summary-json it writes per-motor counters and its timing at exit.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import MotorMapConfig, load_motor_config
from .emulated_motor import EmulatedMotor, EmulatedMotorNode, EmulatedMotorParams
from .process import UDP_GROUP, UDP_PORT, open_process_buses

__all__ = ["EmulatorNodeConfig", "EmulatorNode", "main"]


@dataclass(frozen=True)
class EmulatorNodeConfig:
    """One emulator process (the CLI flags)."""

    motors: str  # motor map file (the same the bridge uses)
    interface: str = "udp_multicast"  # udp_multicast (one host) or socketcan (e.g. vcan)
    channel_prefix: str = ""  # socketcan channel prefix
    udp_group: str = UDP_GROUP  # udp_multicast group
    udp_port: int = UDP_PORT  # udp_multicast port of bus 0 (bus i: + i)
    physics_hz: float = 2000.0  # integration rate of every motor's load (Hz)
    rotor_inertia: float = 0.00216  # kg·m², rotor inertia reflected to the output shaft (Tello hip yaw armature)
    load_inertia: float = 0.02  # kg·m², load on the output shaft
    spring: float = 1.0  # N·m/rad, spring to shaft angle 0
    viscous: float = 0.01  # N·m·s/rad, viscous friction
    silent: tuple[str, ...] = ()  # motors that stop replying
    silent_after_s: float = 0.0  # s after start at which they do
    duration_s: float = 0.0  # stop after this long; 0 = until SIGINT/SIGTERM

    def __post_init__(self) -> None:
        if self.interface not in ("udp_multicast", "socketcan"):
            raise ValueError(f"interface {self.interface!r}: the emulator node serves udp_multicast or socketcan "
                             "buses (python-can 'virtual' buses do not cross processes)")
        if not self.physics_hz > 0 or self.rotor_inertia + self.load_inertia <= 0:
            raise ValueError("physics_hz and the total inertia must be > 0")
        if self.spring < 0 or self.viscous < 0 or self.silent_after_s < 0 or self.duration_s < 0:
            raise ValueError("spring, viscous, silent_after_s and duration_s must be >= 0")


class EmulatorNode:
    """Emulated firmware + 1-DoF loads for every motor of a motor map, served on python-can buses."""

    def __init__(self, config: EmulatorNodeConfig, motor_config: MotorMapConfig | None = None):
        self.config = config
        mc = motor_config or load_motor_config(config.motors)
        self.motor_config = mc
        names = [m.name for m in mc.motors]
        unknown = [s for s in config.silent if s not in names]
        if unknown:
            raise ValueError(f"--silent names unknown motor(s) {unknown}; motors are {names}")
        models = mc.model_table()
        self.motors = [
            EmulatedMotor(EmulatedMotorParams(m.can_id, models[m.model], host_id=mc.bus(m.bus).host_id))
            for m in mc.motors
        ]
        self.names = names
        self._silent_idx = [names.index(s) for s in config.silent]
        self.buses = open_process_buses(mc, interface=config.interface, channel_prefix=config.channel_prefix,
                                        udp_group=config.udp_group, udp_port=config.udp_port)
        self.nodes = [
            EmulatedMotorNode(self.buses[b.name], [self.motors[i] for i, m in enumerate(mc.motors) if m.bus == b.name])
            for b in mc.buses
        ]
        n = len(self.motors)
        self.dt = 1.0 / config.physics_hz
        self.J = config.rotor_inertia + config.load_inertia  # kg·m²
        self.p = np.zeros(n)  # rad, raw shaft angle of each motor
        self.v = np.zeros(n)  # rad/s
        self.tau = np.zeros(n)  # N·m, last motor torque
        self.steps = 0
        self.late_steps = 0  # physics steps skipped because the process fell behind
        self.max_lateness = 0.0  # s
        self.silenced = False

    def step(self, now_s: float) -> None:
        """One physics step of every motor's load (semi-implicit Euler)."""
        c, J, dt = self.config, self.J, self.dt
        for i, m in enumerate(self.motors):
            self.tau[i] = m.step(self.p[i], self.v[i], now_s)
        self.v += dt * (self.tau - c.spring * self.p - c.viscous * self.v) / J
        self.p += dt * self.v
        self.steps += 1

    def serve(self, now_s: float) -> int:
        """Answer the frames waiting on every bus (non-blocking), at most 4 per motor per bus; frames handled.

        The bound keeps the buses fair and the physics stepping when the host is short of
        CPU (a queue that refills as fast as it is read would otherwise hold one bus's poll
        for ever); frames beyond it wait for the next step.
        """
        return sum(node.poll(now_s, max_frames=4 * len(node.motors)) for node in self.nodes)

    def run(self, stop: threading.Event) -> dict:
        t0 = time.monotonic()
        t_end = t0 + self.config.duration_s if self.config.duration_s else math.inf
        t_silent = t0 + self.config.silent_after_s
        k = 0
        while not stop.is_set():
            deadline = t0 + (k + 1) * self.dt
            dt = deadline - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            now = time.monotonic()
            # Frames are answered once per physics step (reply latency <= 1/physics_hz, 0.5 ms):
            # one wake-up per step instead of one per frame keeps this test rig light on shared cores.
            self.serve(now)
            if now >= t_end:
                break
            if self._silent_idx and not self.silenced and now >= t_silent:
                for i in self._silent_idx:
                    self.motors[i].responsive = False
                self.silenced = True
                print(f"emulator_node: motors {list(self.config.silent)} stop replying", file=sys.stderr, flush=True)
            self.step(now)
            k += 1
            lateness = now - deadline
            self.max_lateness = max(self.max_lateness, lateness)
            behind = int(lateness // self.dt)
            if behind > 0:  # fell behind: stay on the grid, drop the missed steps
                k += behind
                self.late_steps += behind
        return self.summary(time.monotonic() - t0)

    def summary(self, wall_s: float) -> dict:
        return {
            "config": dataclasses.asdict(self.config),
            "wall_time_s": wall_s,
            "physics_steps": self.steps,
            "late_steps": self.late_steps,
            "max_lateness_s": self.max_lateness,
            "motors": {
                name: {"rx_frames": m.rx_frames, "rx_dropped": m.rx_dropped, "timeouts": m.timeouts,
                       "motor_mode": m.motor_mode, "responsive": m.responsive, "p": float(self.p[i]),
                       "v": float(self.v[i]), "torque": m.torque_nm}
                for i, (name, m) in enumerate(zip(self.names, self.motors))
            },
        }

    def close(self) -> None:
        for bus in self.buses.values():
            try:
                bus.shutdown()
            except Exception:
                pass


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bgloco.tools.can_bridge.emulator_node", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, help="motor map file (the bridge's)")
    p.add_argument("--interface", default="udp_multicast", choices=("udp_multicast", "socketcan"))
    p.add_argument("--channel-prefix", dest="channel_prefix", default="")
    p.add_argument("--udp-group", dest="udp_group", default=UDP_GROUP)
    p.add_argument("--udp-port", dest="udp_port", type=int, default=UDP_PORT)
    p.add_argument("--physics-hz", dest="physics_hz", type=float, default=2000.0)
    p.add_argument("--rotor-inertia", dest="rotor_inertia", type=float, default=0.00216, help="kg m^2")
    p.add_argument("--load-inertia", dest="load_inertia", type=float, default=0.02, help="kg m^2")
    p.add_argument("--spring", type=float, default=1.0, help="N m/rad to shaft angle 0")
    p.add_argument("--viscous", type=float, default=0.01, help="N m s/rad")
    p.add_argument("--silent", action="append", default=[], help="motor that stops replying (repeatable)")
    p.add_argument("--silent-after", dest="silent_after_s", type=float, default=0.0, help="s after start")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: until a signal)")
    p.add_argument("--summary-json", dest="summary_json", help="write counters and timing here at exit")
    a = p.parse_args(argv)
    try:
        cfg = EmulatorNodeConfig(
            motors=a.config, interface=a.interface, channel_prefix=a.channel_prefix, udp_group=a.udp_group,
            udp_port=a.udp_port, physics_hz=a.physics_hz, rotor_inertia=a.rotor_inertia,
            load_inertia=a.load_inertia, spring=a.spring, viscous=a.viscous, silent=tuple(a.silent),
            silent_after_s=a.silent_after_s, duration_s=a.duration)
        node = EmulatorNode(cfg)
    except (ValueError, OSError) as exc:
        print(f"emulator_node: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"emulator_node: {len(node.motors)} motors on {len(node.buses)} buses ({cfg.interface}), "
          f"J = {node.J:.4g} kg m^2, K = {cfg.spring} N m/rad, {cfg.physics_hz:g} Hz", file=sys.stderr, flush=True)
    try:
        summary = node.run(stop)
    finally:
        node.close()
    if a.summary_json:
        Path(a.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    print(f"emulator_node: {summary['physics_steps']} steps, {summary['late_steps']} late, max lateness "
          f"{summary['max_lateness_s'] * 1e3:.2f} ms", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
