"""`bgloco sim`: run a course in simulation: harness + daemon as separate processes over LCM.

    bgloco sim --robot tello --course flat --seed 0 --mode lockstep --duration 10 \\
        --log runs/flat.lcmlog --summary-json runs/flat.json

Starts, on a private LCM URL (udpm on a random port 20000-60000 with ttl=0, handed to every
child as $LCM_DEFAULT_URL, so parallel runs never hear each other; --lcm-url overrides):

  1. a recorder thread in this process, writing --log in the lcm-logger format
     (lcm.EventLog; see _Recorder for why not an lcm-logger child);
  2. the daemon: `python -m bgloco.tools.daemon_cmd` (waits for its first BG_STATUS);
  3. the harness: `bgloco harness ...` (bgloco.tools.harness_cmd), which runs the course for
     --duration and writes its judge's verdict;
  4. with --via-can: `bgloco can-bridge --interface udp_multicast --enable` (and --lockstep in lockstep)
     (bgloco.tools.can_bridge_cmd; --enable is SIMULATION ONLY: motor mode without an operator
     request), and the harness gets --via-can with the same private CAN group and ports
     (bus i on UDP port P + i, P random and apart from the LCM port, TTL 0). The chain is then
     daemon -> BG_JOINT_COMMAND -> can-bridge -> MIT-mode CAN frames -> emulated motor firmware
     in the harness (sim_harness/can_motors.py) -> MuJoCo joints; the replies come back to the
     bridge, which publishes BG_JOINT_STATE (the harness does not). The bridge's summary is
     `can_bridge` in the merged summary. In lockstep the bridge cycles once per joint command
     in simulated time (--lockstep), so a run through CAN is reproducible like a direct one.

While it runs, a status line (sim time, distance, tick p99, overruns) is built from
BG_STATUS and BG_SIM_TRUTH (on a terminal; --quiet turns it off). When the harness ends
(or on Ctrl-C / SIGTERM) the harness, then the daemon are stopped in that order, each with
SIGINT/SIGTERM and a timeout; then the recorder drains and closes the log. The two
processes' JSON summaries are merged into one (--summary-json) and printed as a block, and
the log's message counts are checked against what the processes say they published
(`log_check`). The log's first event (channel BGLOCO_RUN_CONFIG, log-only) is the run's
effective config as JSON.

Exit status: 0 when the run completed (whatever the judge's verdict: read the summary),
1 when a process failed, 3 when LCM is unavailable, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from bgloco.tools.lifetime import child_env
from bgloco.tools.typed_config import to_dict


EPHEMERAL_PORTS_FILE = "/proc/sys/net/ipv4/ip_local_port_range"


def private_port_range() -> tuple[int, int]:
    """Ports a run's private buses (LCM, CAN over UDP) are drawn from: [20000, the kernel's first
    ephemeral port). A socket that another process bound to an ephemeral port without
    SO_REUSEADDR (a sender's auto-bound socket) blocks LCM's bind of the same port ("bind: Address
    already in use", after which LCM subscribes nothing): seen once in 48 runs of `bgloco eval
    --jobs 2` with the old range [20000, 60000]. Where the ephemeral range starts too low to leave
    1000 ports below it, the old range."""
    try:
        first = int(Path(EPHEMERAL_PORTS_FILE).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        first = 32768
    return (20000, first - 1) if first > 21000 else (20000, 60000)


def private_url(rng: random.Random | None = None) -> str:
    """A udpm URL on a random port of `private_port_range` that stays on this host (ttl=0)."""
    port = (rng or random.SystemRandom()).randint(*private_port_range())
    return f"udpm://239.255.76.67:{port}?ttl=0"


def url_port(lcm_url: str) -> int:
    """The port of a udpm URL ("udpm://239.255.76.67:7667?ttl=0" -> 7667); 0 for other providers."""
    tail = lcm_url.rsplit(":", 1)[-1].split("?")[0] if lcm_url.startswith("udpm://") else ""
    return int(tail) if tail.isdigit() else 0


PRIVATE_URL_TRIES = 5
"""Private URLs tried for one run before its LCM error is raised (`run`)."""


RECORDER_RECV_BUF = 4 << 20
"""Socket receive buffer asked for by the recorder, bytes (the kernel caps it at rmem_max):
seconds of slack at lockstep message rates, so a recorder starved of CPU by the harness and
the daemon on a small machine catches up instead of dropping."""


RUN_CONFIG_CHANNEL = "BGLOCO_RUN_CONFIG"
"""Log-only channel of the first event of every `bgloco sim` log: the effective config (JSON)."""

RECORDER_QUEUE = 200_000
"""Messages the recorder's subscription may queue unhandled (~100 MB at most; tens of
seconds of lockstep traffic) before LCM drops."""


def with_recv_buffer(url: str, size: int = RECORDER_RECV_BUF) -> str:
    """`url` with a udpm receive-buffer size (other providers unchanged)."""
    if not url.startswith("udpm://") or "recv_buf_size=" in url:
        return url
    return url + ("&" if "?" in url else "?") + f"recv_buf_size={size}"


@dataclass(frozen=True)
class SimConfig:
    """One `bgloco sim` run."""

    robot: str = "tello"                                 # robot name (robots/<name>/)
    course: str = "flat"                                 # flat | random | course name | course file
    seed: int = 0                                        # course / device RNG seed
    mode: Literal["lockstep", "realtime"] = "lockstep"   # time mode (docs/sim_protocol.md)
    duration_s: float = 10.0                             # simulated time to run, s
    controller: str = "hold"                             # daemon controller
    planner: str = ""                                    # walk controller's planner (scripted | bg_policy; "" = its config's)
    log: str = ""                                        # lcm-logger file ("" = no log)
    summary_json: str = ""                               # merged summary JSON ("" = none)
    lcm_url: str = ""                                    # "" = a private random udpm port
    viewer: bool = False                                 # ask the harness for a live viewer
    video: str = ""                                      # ask the harness for a video file ("" = none)
    push: tuple[str, ...] = ()                           # --push values forwarded to the harness
    carry_box_kg: float | None = None                    # --carry-box forwarded to the harness
    speed: float | None = None                           # operator nominal speed from t = 0, m/s
    yaw_rate: float | None = None                        # operator yaw-rate command from t = 0, rad/s
    operator: tuple[str, ...] = ()                       # further scripted operator requests (harness --operator)
    goal: str = "auto"                                   # cross | survive | auto (survive for hold/stand)
    harness_args: tuple[str, ...] = ()                   # further harness arguments, verbatim
    harness_prefix: tuple[str, ...] = ()                 # command that starts the harness ("" = `bgloco harness`)
    daemon_args: tuple[str, ...] = ()                    # further daemon arguments, verbatim
    startup_timeout_s: float = 30.0                      # wait for the daemon's first BG_STATUS, s
    stop_timeout_s: float = 10.0                         # wait for each process to exit after a signal, s
    progress: bool = True                                # live status line on stderr (only on a tty)
    via_can: bool = False                                # daemon -> can-bridge -> CAN -> emulated motors
    can_udp_group: str = ""                              # --via-can: udp_multicast group ("" = a random private one)
    can_udp_port: int = 0                                # --via-can: UDP port of bus 0 (0 = random, apart from LCM's)
    can_reply_fault_cycles: int = 100                    # --via-can: the bridge's missed-replies fault threshold (0 = the map's)
    bridge_args: tuple[str, ...] = ()                    # further can-bridge arguments, verbatim

    def __post_init__(self):
        if self.planner:
            from bgloco.daemon.walk import WALK_PLANNERS
            if self.planner not in WALK_PLANNERS:
                raise ValueError(f"--planner {self.planner!r}: unknown; known planners: {list(WALK_PLANNERS)}")
            if self.controller != "walk":
                raise ValueError(f"--planner {self.planner!r} needs --controller walk (got --controller "
                                 f"{self.controller!r}: only the walk controller has a planner)")
        if self.can_udp_port and not 1 <= self.can_udp_port <= 65533:
            raise ValueError(f"--can-udp-port {self.can_udp_port}: bus i uses PORT + i, so PORT must be 1..65533")
        if self.can_reply_fault_cycles < 0:
            raise ValueError("--can-reply-fault-cycles must be >= 0")


@dataclass
class _Live:
    """What the sim process hears on BG_STATUS / BG_SIM_TRUTH (from the recorder thread)."""

    status_count: int = 0
    truth_count: int = 0
    status: object = None
    truth_utime: int = 0
    distance: float = 0.0
    judge: int = 0
    reason: str = ""
    runtimes: list = field(default_factory=list)   # sampled BG_STATUS.last_runtime, s


class _Recorder:
    """A thread that hears every message of the run: writes the log and keeps the live view.

    One LCM object subscribed to ".*": each message is written to the log (lcm.EventLog, the
    lcm-logger file format, stamped with the receive wall time in microseconds, as
    lcm-logger does) and only BG_STATUS / BG_SIM_TRUTH are looked at (the newest truth is
    decoded on demand), so the receive loop stays tight. An in-process writer rather than an
    lcm-logger child: lcm-logger leaves the last messages of a run unwritten until more
    arrive, which loses the tail of every log.
    """

    def __init__(self, url: str, log_path: Path | None):
        import lcm

        from bgloco.messages import bglcm, channels
        from bgloco.messages.transport import LcmUnavailable, connect, subscribe

        self._bglcm = bglcm
        self._status_ch, self._truth_ch = channels.STATUS, channels.SIM_TRUTH
        self.lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.status_count = 0
        self.truth_count = 0
        self._status = None
        self._truth_data: bytes | None = None
        self.runtimes: list[float] = []
        url = with_recv_buffer(url)
        self.lc = connect(url)
        self.log = None
        try:
            if log_path is not None:
                subs = [subscribe(self.lc, ".*", self._on_any)]
            else:
                subs = [subscribe(self.lc, self._status_ch, self._on_any),
                        subscribe(self.lc, self._truth_ch, self._on_any)]
        except LcmUnavailable as exc:
            raise LcmUnavailable(f"on {url!r}: {exc}") from None
        if log_path is not None:
            log_path.parent.mkdir(parents=True, exist_ok=True)
            self.log = lcm.EventLog(str(log_path), "w", overwrite=True)
        for sub in subs:
            # LCM drops a subscription's messages beyond its queue capacity (default 30): a
            # recorder starved for a few periods would lose them. Bounded, not unlimited.
            sub.set_queue_capacity(RECORDER_QUEUE)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-recorder", daemon=True)

    def write_config(self, config: dict) -> None:
        """Write the run's effective config as the log's first event (channel RUN_CONFIG_CHANNEL,
        JSON; written to the file only, never published)."""
        if self.log is not None:
            self.log.write_event(time.time_ns() // 1000, RUN_CONFIG_CHANNEL,
                                 json.dumps(config, sort_keys=True).encode())

    def _on_any(self, channel, data):
        if self.log is not None:
            self.log.write_event(time.time_ns() // 1000, channel, data)
        self.counts[channel] = self.counts.get(channel, 0) + 1
        if channel == self._truth_ch:
            self._truth_data = data
            self.truth_count += 1
        elif channel == self._status_ch:
            try:
                m = self._bglcm.status_t.decode(data)
            except Exception:
                return
            with self.lock:
                self.status_count += 1
                self._status = m
                if m.tick > 0:
                    self.runtimes.append(m.last_runtime)

    def _run(self):
        handle = self.lc.handle_timeout
        while not self._stop.is_set():
            try:
                handle(50)
            except OSError:
                pass

    def start(self):
        self._thread.start()

    def stop(self):
        """Drain what is queued, stop the thread and close the log."""
        self._stop.set()
        self._thread.join(5.0)
        try:
            while self.lc.handle_timeout(0) > 0:
                pass
        except OSError:
            pass
        if self.log is not None:
            self.log.close()

    def snapshot(self) -> _Live:
        with self.lock:
            live = _Live(status_count=self.status_count, truth_count=self.truth_count,
                         status=self._status, runtimes=list(self.runtimes))
        data = self._truth_data
        if data is not None:
            try:
                m = self._bglcm.sim_truth_t.decode(data)
                live.truth_utime, live.distance, live.judge, live.reason = (
                    m.utime, m.distance, m.judge, m.reason)
            except Exception:
                pass
        return live


def status_line(live: _Live, wall_s: float) -> str:
    st = live.status
    p99 = f"{float(np.percentile(live.runtimes, 99)) * 1e3:6.3f}" if live.runtimes else "   n/a"
    overruns = st.overruns if st is not None else 0
    rejects = st.rejects if st is not None else 0
    ticks = st.tick if st is not None else 0
    return (f"sim {live.truth_utime*1e-6:7.2f} s  wall {wall_s:6.1f} s  dist {live.distance:6.2f} m  "
            f"ticks {ticks:7d}  tick p99 {p99} ms  overruns {overruns}  rejects {rejects}")


def subcommand_launcher(module: str, name: str) -> list[str]:
    """Argv that runs `bgloco <name>` from `module`'s register(), whether or not tools/cli.py
    lists it yet (the same parser and func as the console script)."""
    code = ("import argparse, sys, importlib; p = argparse.ArgumentParser(prog='bgloco'); "
            "s = p.add_subparsers(dest='command'); "
            f"importlib.import_module({module!r}).register(s); "
            f"a = p.parse_args([{name!r}] + sys.argv[1:]); sys.exit(int(a.func(a) or 0))")
    return [sys.executable, "-c", code]


def private_can_bus(lcm_url: str, rng: random.Random | None = None) -> tuple[str, int]:
    """(udp_multicast group, port of bus 0) for one run's CAN buses: a random group in
    239.74.163.0/24 and a random port in [20000, 59990] whose three buses (port .. port + 2,
    with a margin) keep clear of the LCM URL's port. Python-can binds each bus to its port
    on every address, so it is the port that keeps runs apart."""
    rng = rng or random.SystemRandom()
    lcm_port = url_port(lcm_url)
    lo, hi = private_port_range()
    while True:
        port = rng.randint(lo, hi - 10)
        if not port - 5 <= lcm_port <= port + 10:
            return f"239.74.163.{rng.randint(2, 254)}", port


def relaxed_motor_map(robot: str, reply_fault_cycles: int, out: Path) -> Path:
    """robots/<robot>/motors.toml with `reply_fault_cycles` replaced, written to `out`.

    Simulation only: the emulated firmware lives in the harness, a Python process that stalls
    for tens of ms on a shared host (real firmware does not), and a fault latches and damps
    every motor; 100 cycles (200 ms) is what tests/test_can_process.py uses for the same reason.
    """
    import re

    from bgloco.tools.can_bridge_cmd import default_motor_map

    text = default_motor_map(robot).read_text()
    line = f"reply_fault_cycles = {int(reply_fault_cycles)}  # bgloco sim --via-can (see tools/sim_cmd.py)"
    new, n = re.subn(r"(?m)^reply_fault_cycles\s*=\s*\d+[^\n]*$", line, text)
    if n == 0:  # not in the file: a top-level key before the first table
        head, sep, rest = text.partition("\n[")
        new = head.rstrip("\n") + "\n" + line + "\n" + (sep + rest if sep else "")
    out.write_text(new)
    return out


def bridge_command(config: SimConfig, summary_path: Path, url: str, group: str, port: int,
                   motor_map: Path | None) -> list[str]:
    """`bgloco can-bridge` for --via-can (udp_multicast, --enable: simulation only)."""
    cmd = [sys.executable, "-m", "bgloco.tools.can_bridge_cmd", "--robot", config.robot,
           "--interface", "udp_multicast", "--udp-group", group, "--udp-port", str(port),
           "--enable", "--lcm-url", url, "--summary-json", str(summary_path)]
    if config.mode == "lockstep":
        cmd.append("--lockstep")
    if motor_map is not None:
        cmd += ["--config", str(motor_map)]
    return cmd + list(config.bridge_args)


def harness_command(config: SimConfig, summary_path: Path, can_bus: tuple[str, int] | None = None) -> list[str]:
    prefix = list(config.harness_prefix) or subcommand_launcher("bgloco.tools.harness_cmd", "harness")
    cmd = prefix + ["--robot", config.robot, "--course", config.course,
                   "--seed", str(config.seed), "--mode", config.mode,
                   "--duration", repr(float(config.duration_s)), "--summary-json", str(summary_path)]
    for p in config.push:
        cmd += ["--push", p]
    if config.carry_box_kg is not None:
        cmd += ["--carry-box", repr(float(config.carry_box_kg))]
    events = list(config.operator)
    if config.speed is not None or config.yaw_rate is not None or (config.carry_box_kg or 0) > 0:
        carry = 1 if (config.carry_box_kg or 0) > 0 else 0
        events.insert(0, f"t=0,mode=walk,speed={config.speed or 0.0!r},yaw_rate={config.yaw_rate or 0.0!r},"
                         f"carry={carry}")
    for ev in events:
        cmd += ["--operator", ev]
    goal = config.goal if config.goal != "auto" else ("survive" if config.controller in ("hold", "stand") else "cross")
    cmd += ["--goal", goal]
    if config.viewer:
        cmd += ["--viewer"]
    if config.video:
        cmd += ["--video", config.video]
    if config.via_can and can_bus is not None:
        cmd += ["--via-can", "--udp-group", can_bus[0], "--udp-port", str(can_bus[1])]
    return cmd + list(config.harness_args)


def daemon_command(config: SimConfig, summary_path: Path, url: str) -> list[str]:
    return [sys.executable, "-m", "bgloco.tools.daemon_cmd", "--robot", config.robot,
            "--mode", config.mode, "--controller", config.controller, "--lcm-url", url,
            "--summary-json", str(summary_path), "--quiet", *config.daemon_args]


class SimError(RuntimeError):
    """A process of the run failed to start or died."""


def _tail(path: Path, n: int = 20) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in lines[-n:])


def _children_cpu() -> float:
    """User + system CPU seconds of all reaped children so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _stop_process(proc: subprocess.Popen | None, sig: int, timeout: float) -> int | None:
    """Signal `proc`, wait up to `timeout`, kill if still alive; returns its exit code."""
    if proc is None:
        return None
    if proc.poll() is None:
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _first(d: dict, *keys, default=None):
    for k in keys:
        if k in d and d[k] is not None:
            return d[k]
    return default


def merge_summaries(config: SimConfig, url: str, harness: dict, daemon: dict, live: _Live,
                    wall_s: float, exit_codes: dict, interrupted: bool, log_check: dict | None) -> dict:
    """One summary from the harness's and the daemon's (harness verdict first, truth as fallback)."""
    from bgloco.messages import bglcm

    truth_success = live.judge == bglcm.sim_truth_t.JUDGE_SUCCESS
    success = _first(harness, "success", default=truth_success if live.truth_count else False)
    reason = _first(harness, "reason", default=None)
    if reason is None:
        if live.judge == bglcm.sim_truth_t.JUDGE_FAILURE:
            reason = live.reason
        elif interrupted:
            reason = "interrupted"
        elif not live.truth_count:
            reason = "no ground truth heard"
        else:
            reason = "" if truth_success else "course not finished"
    sim_time = _first(harness, "sim_time_s", "sim_time", default=live.truth_utime * 1e-6)
    distance = _first(harness, "distance_m", "distance", default=live.distance)
    out = {
        "robot": config.robot,
        "course": config.course,
        "seed": config.seed,
        "mode": config.mode,
        "controller": config.controller,
        "goal": (harness.get("config") or {}).get("goal", "cross"),
        "success": bool(success),
        "reason": reason,
        "pushes": harness.get("pushes", 0),
        "carry_box_kg": harness.get("carry_box_kg", 0.0),
        "distance_m": float(distance),
        "sim_time_s": float(sim_time),
        "wall_time_s": wall_s,
        "real_time_factor": float(sim_time) / wall_s if wall_s > 0 else 0.0,
        "tick_runtime_p50_s": daemon.get("tick_runtime_p50_s"),
        "tick_runtime_p99_s": daemon.get("tick_runtime_p99_s"),
        "tick_runtime_max_s": daemon.get("tick_runtime_max_s"),
        "overruns": daemon.get("overruns"),
        "missed_deadlines": daemon.get("missed_deadlines"),
        "rejects": daemon.get("rejects"),
        "ticks": daemon.get("ticks"),
        "interrupted": interrupted,
        "exit_codes": exit_codes,
        "lcm_url": url,
        "log": config.log,
        "log_check": log_check,
        "config": to_dict(config),
        "harness": harness,
        "daemon": daemon,
    }
    return out


def check_log(log_path: str, daemon: dict, harness: dict, live: _Live, bridge: dict | None = None) -> dict:
    """Compare the log's per-channel counts with what the processes published / heard
    (with --via-can the can-bridge's BG_JOINT_STATE / BG_MOTOR_STATE too)."""
    from bgloco.messages import channels
    from bgloco.tools.log_tools import summarize_log

    s = summarize_log(log_path)
    counts = s.counts()
    expected: dict[str, int] = {}
    if "commands" in daemon:
        expected[channels.JOINT_COMMAND] = int(daemon["commands"]) + int(daemon.get("repeated_answers", 0))
    if "status_published" in daemon:
        expected[channels.STATUS] = int(daemon["status_published"])
    at_least: dict[str, int] = {}
    published = harness.get("published")
    if isinstance(published, dict):
        for ch, n in published.items():
            if isinstance(n, int):
                expected[ch] = n
    if bridge:
        for ch, key in ((channels.JOINT_STATE, "joint_states_published"),
                        (channels.MOTOR_STATE, "motor_states_published")):
            if isinstance(bridge.get(key), int):
                expected[ch] = bridge[key]
    elif isinstance(harness.get("states_published"), int):
        # the harness re-sends its first state until the daemon answers: logged >= counted
        at_least[channels.JOINT_STATE] = harness["states_published"]
    heard = {channels.SIM_TRUTH: live.truth_count}
    rows = {}
    complete = True
    for ch in sorted(set(expected) | set(heard) | set(at_least) | set(counts)):
        row = {"logged": counts.get(ch, 0)}
        if ch in at_least:
            row["published_at_least"] = at_least[ch]
            complete &= row["logged"] >= at_least[ch]
        if ch in expected:
            row["published"] = expected[ch]
            complete &= row["logged"] == expected[ch]
        if ch in heard:
            row["heard_by_sim"] = heard[ch]
            complete &= row["logged"] >= heard[ch]
        rows[ch] = row
    gaps = _command_seq_gaps(log_path)
    if gaps:
        rows.setdefault(channels.JOINT_COMMAND, {})["missing_seq"] = gaps[:10]
    return {"complete": bool(complete), "events": s.events, "duration_s": s.duration_s,
            "channels": rows}


def _command_seq_gaps(log_path: str) -> list[list[int]]:
    """[first, last] seq ranges missing from the logged BG_JOINT_COMMANDs (the daemon counts
    them up from 0 without holes), so a lossy log says where it lost."""
    import lcm

    from bgloco.messages import bglcm, channels

    seqs = []
    log = lcm.EventLog(log_path, "r")
    try:
        for e in log:
            if e.channel == channels.JOINT_COMMAND:
                try:
                    seqs.append(bglcm.joint_command_t.decode(e.data).seq)
                except Exception:
                    pass
    finally:
        log.close()
    seqs.sort()
    gaps, expect = [], 0
    for q in seqs:
        if q > expect:
            gaps.append([expect, q - 1])
        expect = max(expect, q + 1)
    return gaps


def format_block(summary: dict) -> str:
    def ms(x):
        return f"{x*1e3:.3f} ms" if isinstance(x, (int, float)) else "n/a"

    verdict = "SUCCESS" if summary["success"] else "FAILURE"
    reason = f" ({summary['reason']})" if summary.get("reason") else ""
    if summary.get("goal") == "survive":
        extra = []
        if summary.get("pushes"):
            extra.append(f"survived {summary['pushes']} push(es)")
        if summary.get("carry_box_kg"):
            extra.append(f"carrying {summary['carry_box_kg']:g} kg")
        what = f", {', '.join(extra)}" if extra else ""
        reason = (f" (stood {summary['sim_time_s']:.1f} s{what})" if summary["success"]
                  else f" (fell or failed: {summary['reason']})")
    elif summary.get("success"):
        reason = " (course crossed)"
    lines = [
        "── bgloco sim " + "─" * 50,
        f"  robot      {summary['robot']}   course {summary['course']}   seed {summary['seed']}   "
        f"mode {summary['mode']}   controller {summary['controller']}",
        f"  verdict    {verdict}{reason}",
        f"  distance   {summary['distance_m']:.3f} m",
        f"  time       sim {summary['sim_time_s']:.3f} s   wall {summary['wall_time_s']:.3f} s   "
        f"({summary['real_time_factor']:.2f}x real time)",
        f"  tick       p50 {ms(summary['tick_runtime_p50_s'])}   p99 {ms(summary['tick_runtime_p99_s'])}   "
        f"max {ms(summary['tick_runtime_max_s'])}   ticks {summary['ticks']}",
        f"  overruns   {summary['overruns']}   missed deadlines {summary['missed_deadlines']}   "
        f"rejects {summary['rejects']}",
    ]
    cb = summary.get("can_bridge")
    if cb is not None:
        lp = cb.get("loop") or {}
        can = (summary.get("harness") or {}).get("can") or {}
        lines.append(
            f"  can        bridge {cb.get('cycles', 0)} cycles, {cb.get('commands_accepted', 0)} commands, "
            f"{cb.get('joint_states_published', 0)} joint states, overruns {lp.get('overruns', 'n/a')}, "
            f"faults {len(cb.get('faults') or {})}; motors {can.get('frames_handled', 0)} frames, "
            f"firmware timeouts {can.get('firmware_timeouts', 'n/a')}")
    lc = summary.get("log_check")
    if summary.get("log"):
        state = ("complete" if lc and lc["complete"] else "INCOMPLETE") if lc else "not checked"
        lines.append(f"  log        {summary['log']}   ({lc['events'] if lc else '?'} messages, {state})")
    if summary.get("interrupted"):
        lines.append("  interrupted by the user")
    lines.append("─" * 64)
    return "\n".join(lines)


def _unsupported_harness_flags(config: SimConfig, env: dict) -> list[str]:
    """The requested pass-through flags (--viewer, --video) the harness's --help does not list."""
    wanted = [f for f, on in (("--viewer", config.viewer), ("--video", bool(config.video))) if on]
    if not wanted:
        return []
    prefix = list(config.harness_prefix) or subcommand_launcher("bgloco.tools.harness_cmd", "harness")
    try:
        text = subprocess.run(prefix + ["--help"], env=env, capture_output=True, text=True,
                              timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return wanted
    return [f for f in wanted if f not in text]


def _recorder_for(config: SimConfig) -> tuple[str, "_Recorder"]:
    """The run's LCM URL and its recorder on it: `config.lcm_url`, else a private URL, drawn
    again (up to PRIVATE_URL_TRIES) when LCM cannot bind the one drawn."""
    from bgloco.messages.transport import LcmUnavailable

    log = Path(config.log) if config.log else None
    if config.lcm_url:
        return config.lcm_url, _Recorder(config.lcm_url, log)
    for _ in range(PRIVATE_URL_TRIES - 1):
        url = private_url()
        try:
            return url, _Recorder(url, log)
        except LcmUnavailable:
            pass
    url = private_url()
    return url, _Recorder(url, log)


def run(config: SimConfig, *, stop: threading.Event | None = None, out=None) -> dict:
    """Run one simulation (see the module docstring); returns the merged summary. Progress goes to
    `out` (None: sys.stderr as it is at the call)."""
    out = sys.stderr if out is None else out
    stop = stop or threading.Event()
    url, recorder = _recorder_for(config)
    env = child_env(dict(os.environ, LCM_DEFAULT_URL=url))   # the children stop if this process dies
    if config.planner:
        env["BGLOCO_WALK_PLANNER"] = config.planner     # daemon/walk.py: walk_config_from_env
    work = Path(tempfile.mkdtemp(prefix="bgloco_sim_"))
    harness_json, daemon_json, bridge_json = work / "harness.json", work / "daemon.json", work / "can_bridge.json"
    names = ("daemon", "harness") + (("bridge",) if config.via_can else ())
    files = {name: open(work / f"{name}.out", "wb") for name in names}
    procs: dict[str, subprocess.Popen | None] = {name: None for name in names}
    can_bus = None
    bridge_cmd: list[str] = []
    if config.via_can:
        if config.can_udp_port:
            can_bus = (config.can_udp_group or "239.74.163.2", config.can_udp_port)
        else:
            group, port = private_can_bus(url)
            can_bus = (config.can_udp_group or group, port)
        motor_map = (relaxed_motor_map(config.robot, config.can_reply_fault_cycles, work / "motors.toml")
                     if config.can_reply_fault_cycles else None)
        bridge_cmd = bridge_command(config, bridge_json, url, can_bus[0], can_bus[1], motor_map)
    from bgloco.sim_harness.courses import resolve as resolve_course

    run_config = {"sim": to_dict(config), "lcm_url": url,
                  "course_json": resolve_course(config.course, config.seed).to_json(),
                  "daemon_command": daemon_command(config, daemon_json, url)[1:],
                  "harness_command": harness_command(config, harness_json, can_bus)}
    if config.via_can:
        run_config.update(can_bridge_command=bridge_cmd[1:], can_udp_group=can_bus[0], can_udp_port=can_bus[1])
    recorder.write_config(run_config)
    recorder.start()
    show = config.progress and hasattr(out, "isatty") and out.isatty()
    interrupted = False
    failure = ""
    t_start = time.monotonic()
    cpu0 = 0.0
    cpu_self0 = time.process_time()

    def spawn(name, cmd):
        procs[name] = subprocess.Popen(cmd, env=env, stdout=files[name], stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, start_new_session=True)

    try:
        missing = _unsupported_harness_flags(config, env)
        if missing:
            raise SimError(f"the harness does not offer {', '.join(missing)} (not in `bgloco harness "
                           "--help`); the viewer and video are the harness's to provide")
        cpu0 = _children_cpu()
        spawn("daemon", daemon_command(config, daemon_json, url))
        deadline = time.monotonic() + config.startup_timeout_s
        while recorder.snapshot().status_count == 0:
            if procs["daemon"].poll() is not None:
                raise SimError(f"the daemon exited with {procs['daemon'].returncode} before it "
                               "was up:\n" + _tail(work / "daemon.out"))
            if time.monotonic() > deadline or stop.is_set():
                raise SimError(f"no BG_STATUS from the daemon within {config.startup_timeout_s} s:\n"
                               + _tail(work / "daemon.out"))
            time.sleep(0.02)
        spawn("harness", harness_command(config, harness_json, can_bus))
        if config.via_can:
            spawn("bridge", bridge_cmd)
        last_line = 0.0
        while procs["harness"].poll() is None:
            if stop.is_set():
                interrupted = True
                break
            if procs["daemon"].poll() is not None:
                failure = f"the daemon exited with {procs['daemon'].returncode} during the run"
                break
            if config.via_can and procs["bridge"].poll() is not None:
                failure = (f"the can-bridge exited with {procs['bridge'].returncode} during the run:\n"
                           + _tail(work / "bridge.out"))
                break
            now = time.monotonic()
            if show and now - last_line > 0.25:
                out.write("\r" + status_line(recorder.snapshot(), now - t_start) + "\x1b[K")
                out.flush()
                last_line = now
            time.sleep(0.05)
    except SimError as exc:
        failure = str(exc)
    finally:
        wall = time.monotonic() - t_start
        if show:
            out.write("\r" + status_line(recorder.snapshot(), wall) + "\x1b[K\n")
        codes = {"harness": _stop_process(procs["harness"], signal.SIGINT, config.stop_timeout_s)}
        cpu1 = _children_cpu()
        cpu_bridge = 0.0
        if config.via_can:  # SIGINT: its safe exit sequence (all-zero command, exit motor mode), summary
            codes["bridge"] = _stop_process(procs["bridge"], signal.SIGINT, config.stop_timeout_s)
            cpu_bridge = _children_cpu() - cpu1
            cpu1 += cpu_bridge
        time.sleep(0.2)  # the last commands reach the recorder
        codes["daemon"] = _stop_process(procs["daemon"], signal.SIGTERM, config.stop_timeout_s)
        cpu2 = _children_cpu()
        time.sleep(0.3)
        recorder.stop()
        for f in files.values():
            f.close()
    harness = _read_json(harness_json)
    daemon = _read_json(daemon_json)
    bridge = _read_json(bridge_json) if config.via_can else {}
    live = recorder.snapshot()
    if not failure and codes["harness"] not in (0, None) and not interrupted:
        failure = f"the harness exited with {codes['harness']}:\n" + _tail(work / "harness.out")
    if not failure and config.via_can and not bridge:
        failure = "the can-bridge wrote no summary:\n" + _tail(work / "bridge.out")
    if not failure and not daemon:
        failure = "the daemon wrote no summary:\n" + _tail(work / "daemon.out")
    log_check = None
    if config.log and Path(config.log).is_file():
        log_check = check_log(config.log, daemon, harness, live, bridge)
    summary = merge_summaries(config, url, harness, daemon, live, wall, codes, interrupted, log_check)
    if config.via_can:
        summary["can_bridge"] = bridge
        summary["can_udp_group"], summary["can_udp_port"] = can_bus
    # CPU time of each process (children are reaped one at a time: harness, [bridge,] then daemon)
    summary["cpu_s"] = {"harness": cpu1 - cpu0 - cpu_bridge, "daemon": cpu2 - cpu1,
                        "sim": time.process_time() - cpu_self0}  # this process: recorder, status line
    if config.via_can:
        summary["cpu_s"]["can_bridge"] = cpu_bridge
    summary["error"] = failure
    if failure:
        summary["work_dir"] = str(work)  # process outputs kept for a post-mortem
    else:
        shutil.rmtree(work, ignore_errors=True)
    if config.summary_json:
        p = Path(config.summary_json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _config(args) -> SimConfig:
    return SimConfig(
        robot=args.robot, course=args.course, seed=args.seed, mode=args.mode,
        duration_s=args.duration, controller=args.controller, planner=args.planner or "", log=args.log or "",
        summary_json=args.summary_json or "", lcm_url=args.lcm_url or "", viewer=args.viewer,
        video=args.video or "", push=tuple(args.push or ()), carry_box_kg=args.carry_box,
        speed=args.speed, yaw_rate=args.yaw_rate, operator=tuple(args.operator or ()), goal=args.goal,
        harness_args=tuple(shlex.split(args.harness_args or "")),
        daemon_args=tuple(shlex.split(args.daemon_args or "")),
        harness_prefix=tuple(shlex.split(args.harness_cmd or "")), progress=not args.quiet,
        via_can=args.via_can, can_udp_group=args.can_udp_group or "", can_udp_port=args.can_udp_port or 0,
        can_reply_fault_cycles=args.can_reply_fault_cycles,
        bridge_args=tuple(shlex.split(args.bridge_args or "")))


def main(args) -> int:
    from bgloco.messages.transport import LcmUnavailable

    try:
        config = _config(args)
    except ValueError as exc:
        print(f"bgloco sim: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {}

    def on_signal(_signum, _frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
        summary = run(config, stop=stop)
    except LcmUnavailable as exc:
        print(f"bgloco sim: {exc}", file=sys.stderr)
        return 3
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(format_block(summary))
    if (not summary["success"] and summary.get("reason") == "timeout" and config.controller == "walk"
            and config.speed is None and not config.operator):
        print("bgloco sim: no --speed (nor --operator) was given, so the operator asked for 0 m/s and the "
              "walk controller stepped in place; to cross the course ask for a speed, e.g. --speed 0.5",
              file=sys.stderr)
    if summary["error"]:
        print(f"bgloco sim: {summary['error']}", file=sys.stderr)
        if summary.get("work_dir"):
            print(f"bgloco sim: process outputs kept in {summary['work_dir']}", file=sys.stderr)
        return 1
    if summary["log_check"] is not None and not summary["log_check"]["complete"]:
        print("bgloco sim: the log is missing messages: "
              + json.dumps(summary["log_check"]["channels"]), file=sys.stderr)
    return 130 if summary["interrupted"] else 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="tello", help="robot name (default tello)")
    p.add_argument("--course", default="flat", help="flat | random | course name | course file")
    p.add_argument("--seed", type=int, default=0, help="course / device seed (default 0)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="time mode (default lockstep)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    p.add_argument("--controller", default="hold", help="daemon controller (default hold)")
    p.add_argument("--planner", help="walk controller's high-level planner: scripted (rules) or bg_policy (the "
                                     "ONNX BG-policy, $BGLOCO_POLICY or policies/bg_policy.onnx); default scripted")
    p.add_argument("--log", help="write an lcm-logger log here")
    p.add_argument("--summary-json", dest="summary_json", help="write the merged summary JSON here")
    p.add_argument("--lcm-url", dest="lcm_url",
                   help="LCM URL for all processes (default: private udpm on a random port, ttl=0)")
    p.add_argument("--viewer", action="store_true", help="live viewer (forwarded to the harness)")
    p.add_argument("--video", help="record a video (forwarded to the harness)")
    p.add_argument("--push", action="append", help="forwarded to the harness (repeatable)")
    p.add_argument("--carry-box", dest="carry_box", type=float, metavar="KG",
                   help="forwarded to the harness")
    p.add_argument("--speed", type=float, help="operator's nominal forward speed from t = 0, m/s (not given, "
                   "and no --operator: no request, the walk controller steps in place)")
    p.add_argument("--yaw-rate", dest="yaw_rate", type=float, help="operator's yaw-rate command from t = 0, rad/s")
    p.add_argument("--operator", action="append", metavar="SPEC",
                   help='scripted operator request "t=S,mode=walk,speed=V,yaw_rate=W,carry=0|1" (repeatable)')
    p.add_argument("--goal", choices=("auto", "cross", "survive"), default="auto",
                   help="cross: success at the course end; survive: success if nothing fails before "
                        "--duration; auto (default): survive for the hold/stand controllers, else cross")
    p.add_argument("--harness-args", dest="harness_args", metavar="ARGS",
                   help="further harness arguments, one shell-quoted string")
    p.add_argument("--daemon-args", dest="daemon_args", metavar="ARGS",
                   help="further daemon arguments, one shell-quoted string")
    p.add_argument("--harness-cmd", dest="harness_cmd", metavar="CMD",
                   help="command that starts the harness (default: `bgloco harness`)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--via-can", dest="via_can", action="store_true",
                   help="run the CAN motor-driver chain: daemon -> `bgloco can-bridge` (udp_multicast, --enable: "
                        "simulation only) -> MIT-mode frames -> emulated motor firmware in the harness; the bridge "
                        "publishes BG_JOINT_STATE. Lockstep (the default) or --mode realtime")
    p.add_argument("--can-udp-group", dest="can_udp_group", metavar="G",
                   help="--via-can: udp_multicast group of the CAN buses (default: a random private one)")
    p.add_argument("--can-udp-port", dest="can_udp_port", type=int, metavar="P",
                   help="--via-can: UDP port of CAN bus 0, bus i on P + i (default: random, apart from LCM's)")
    p.add_argument("--can-reply-fault-cycles", dest="can_reply_fault_cycles", type=int, default=100, metavar="N",
                   help="--via-can: missed replies in a row before the bridge faults a motor (default 100: the "
                        "emulated firmware shares a loaded host; 0 = the motor map's, Tello 10)")
    p.add_argument("--bridge-args", dest="bridge_args", metavar="ARGS",
                   help="--via-can: further can-bridge arguments, one shell-quoted string")


def register(subparsers) -> None:
    p = subparsers.add_parser("sim", help="run a course: harness + daemon over LCM, log, summary",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=main)


def _standalone(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bgloco sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(_standalone())
