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
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).resolve().parents[1], timeout=5).stdout.strip()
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


__all__ = ["machine", "stats_ms", "write_json", "statistics"]
