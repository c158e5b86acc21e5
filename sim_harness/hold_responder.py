"""A trivial stand-in daemon: answers every BG_JOINT_STATE with a PD hold of the
robot's nominal pose (the robot's own hold gains), per docs/sim_protocol.md.

For harness tests and for measuring the harness's lockstep speed without the
real controller:

    python -m bgloco.sim_harness.hold_responder --robot tello &
    bgloco harness --robot tello --mode lockstep --duration 10

It ticks once per new joint-state seq (a repeated seq, as the harness re-sends
its first state until answered, is ignored) and answers with
state_seq = that seq and utime = the state's utime.
"""

from __future__ import annotations

import argparse
import select
import threading

from bgloco import messages
from bgloco.messages import bglcm, channels


class HoldResponder:
    """Answers joint states on `lc` with a hold command; `record` keeps (channel, bytes) of
    every message heard on the harness's output channels (for tests)."""

    def __init__(self, robot, lc, *, record: bool = False, kp_scale: float = 1.0):
        n = len(robot.joint_names)
        self.lc = lc
        self.cmd = bglcm.joint_command_t()
        self.cmd.joint_order_hash = messages.joint_order_hash(robot.joint_names)
        self.cmd.mode = bglcm.joint_command_t.MODE_ACTIVE
        self.cmd.num_joints = n
        self.cmd.q_des = [float(x) for x in robot.q_nominal]
        self.cmd.qd_des = [0.0] * n
        self.cmd.kp = [float(x) * kp_scale for x in robot.limits.kp]
        self.cmd.kd = [float(x) for x in robot.limits.kd]
        self.cmd.tau_ff = [0.0] * n
        self.last_seq = -1
        self.answered = 0
        self.silent = False  # True: stop answering (tests of the harness's timeouts)
        self.answer_limit: int | None = None  # stop answering after this many answers (None: never)
        self.recorded: list[tuple[str, bytes]] = []
        self._record = record
        self._subs = [messages.subscribe(lc, channels.JOINT_STATE, self._on_state)]
        if record:
            for ch in (channels.OPERATOR, channels.IMU, channels.HEIGHTMAP, channels.SIM_TRUTH):
                self._subs.append(messages.subscribe(lc, ch, self._on_other))

    def _on_other(self, channel, data):
        self.recorded.append((channel, data))

    def _on_state(self, channel, data):
        if self._record:
            self.recorded.append((channel, data))
        st = messages.decode(bglcm.joint_state_t, data)
        if st.seq == self.last_seq or self.silent:
            return
        if self.answer_limit is not None and self.answered >= self.answer_limit:
            self.silent = True
            return
        self.last_seq = st.seq
        self.cmd.utime, self.cmd.seq, self.cmd.state_seq = st.utime, self.answered, st.seq
        self.answered += 1
        self.lc.publish(channels.JOINT_COMMAND, self.cmd.encode())

    def spin(self, stop: threading.Event, poll: float = 0.05) -> None:
        """Handle messages until `stop` is set."""
        fd = self.lc.fileno()
        while not stop.is_set():
            r, _, _ = select.select([fd], [], [], poll)
            if r:
                self.lc.handle()

    def close(self):
        for s in self._subs:
            self.lc.unsubscribe(s)


def main(argv=None) -> int:
    from bgloco import robots

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="tello")
    p.add_argument("--lcm-url", default=None)
    args = p.parse_args(argv)
    responder = HoldResponder(robots.load(args.robot), messages.connect(args.lcm_url))
    stop = threading.Event()
    try:
        responder.spin(stop)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
