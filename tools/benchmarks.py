"""Shared pieces of every `bgloco bench …` / `bgloco eval…` sub-command.

Each writes its figures as JSON with a `machine` entry describing where they
were measured (the machines here are shared and noisy: always compare against
a baseline measured in the same process/run).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
from datetime import datetime, timezone
from pathlib import Path

import numpy as np


def machine() -> dict:
    """A description of this machine and its load, for benchmark JSON files."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    # the checkout's commit, "+changes" when tracked files differ from it (a figure measured on a
    # patched tree says so); "" outside a git checkout
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=root, timeout=5).stdout.strip()
        if commit and subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                     capture_output=True, text=True, cwd=root, timeout=5).stdout.strip():
            commit += "+changes"
    except (OSError, subprocess.SubprocessError):
        commit = ""
    load = os.getloadavg()
    return {
        "description": f"{cpu or 'unknown CPU'}, {os.cpu_count()} cores, load {load[0]:.1f}, "
                       f"Python {platform.python_version()}, {platform.system()} {platform.release()}",
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average": list(load),
        "python": platform.python_version(),
        "commit": commit,
        "time_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def stats_ms(samples_s) -> dict:
    """median / p99 / max / mean of a list of durations in seconds, reported in ms."""
    a = np.asarray(list(samples_s), dtype=float) * 1e3
    if a.size == 0:
        return {"n": 0}
    return {
        "n": int(a.size),
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "mean_ms": float(a.mean()),
    }


def write_json(path: str | Path | None, figures: dict) -> dict:
    """Add the machine line and write `figures` to `path` (if given); return them."""
    figures = dict(figures)
    figures.setdefault("machine", machine())
    if path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(figures, indent=2) + "\n")
    return figures


def wait_until(t: float, clock=None) -> None:
    """Block until `clock()` (default time.perf_counter) reaches t, s: sleep to 0.1 ms before it,
    then spin (the paced benches' loop wait: a plain sleep wakes up to ~0.1 ms late)."""
    import time

    clock = clock or time.perf_counter
    while True:
        rest = t - clock()
        if rest <= 0.0:
            return
        if rest > 2e-4:
            time.sleep(rest - 1e-4)


class RealtimeRequests:
    """`with RealtimeRequests(rt_priority, lock_memory, cpu_latency_us) as lines:` the daemon's
    real-time requests (`bgloco daemon --rt-priority N --lock-memory --cpu-latency-us US`,
    daemon.realtime.apply) for a timed loop; `lines` says what was granted (for the figures). On
    exit a granted SCHED_FIFO goes back to the normal scheduler and a CPU latency request ends (the
    memory lock stays: the process ends soon after). A priority other than 0 (off) or 1..99, or a
    latency other than -1 (off) or 0.., is a ValueError naming the option, when made (before the
    bench's set-up)."""

    def __init__(self, rt_priority: int = 0, lock_memory: bool = False, cpu_latency_us: int = -1):
        if not 0 <= rt_priority <= 99:
            raise ValueError(f"--rt-priority {rt_priority}: must be 0 (off) or 1..99")
        from bgloco.daemon.realtime import CPU_LATENCY_MAX_US

        if not -1 <= cpu_latency_us <= CPU_LATENCY_MAX_US:
            raise ValueError(f"--cpu-latency-us {cpu_latency_us}: must be -1 (off) or 0..{CPU_LATENCY_MAX_US} us")
        self.rt_priority, self.lock_memory, self.cpu_latency_us = rt_priority, lock_memory, cpu_latency_us
        self.lines: list[str] = []

    def __enter__(self) -> list[str]:
        if self.rt_priority or self.lock_memory or self.cpu_latency_us >= 0:
            from bgloco.daemon.realtime import RealtimeConfig, apply

            self.lines[:] = apply(RealtimeConfig(fifo_priority=self.rt_priority, lock_memory=self.lock_memory,
                                                 cpu_latency_us=self.cpu_latency_us))
        return self.lines

    def __exit__(self, *exc) -> None:
        if self.rt_priority and any("SCHED_FIFO" in ln and "granted" in ln for ln in self.lines):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if self.cpu_latency_us >= 0:
            from bgloco.daemon.realtime import release_cpu_latency

            release_cpu_latency()


__all__ = ["machine", "stats_ms", "write_json", "statistics", "wait_until", "RealtimeRequests"]
