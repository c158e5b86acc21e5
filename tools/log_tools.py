"""Log analysis of lcm-logger files (read with `lcm.EventLog`).

`summarize_log(path)` gives, per channel: message count, rate, median period, the largest
gap between consecutive messages (and when), how many gaps exceed 3x the median period,
and bytes; plus the log's duration. Times are the logger's receive timestamps
(`event.timestamp`, microseconds of the logging host's wall clock), so in lockstep the
rates are wall-clock rates, not simulated-time rates.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GAP_FACTOR = 3.0
"""A gap is counted when an inter-message interval exceeds GAP_FACTOR x the median period."""


@dataclass(frozen=True)
class ChannelStats:
    """One channel of a log (times in s from the log's first event)."""

    channel: str
    count: int                  # messages
    bytes: int                  # payload bytes
    first_s: float              # first message time
    last_s: float               # last message time
    rate_hz: float              # (count - 1) / (last - first); 0 for fewer than 2 messages
    median_period_s: float      # median inter-message interval; 0 for fewer than 2 messages
    max_gap_s: float            # largest inter-message interval
    max_gap_at_s: float         # time of the message that ended the largest gap
    gaps_over_3x_median: int    # intervals > GAP_FACTOR x median period


@dataclass(frozen=True)
class LogSummary:
    """A whole log."""

    path: str
    events: int                 # messages on all channels
    duration_s: float           # last - first event time
    start_utime: int            # first event's timestamp, microseconds
    channels: tuple[ChannelStats, ...]   # sorted by channel name

    def channel(self, name: str) -> ChannelStats | None:
        for c in self.channels:
            if c.channel == name:
                return c
        return None

    def counts(self) -> dict[str, int]:
        return {c.channel: c.count for c in self.channels}

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _channel_stats(name: str, t_us: np.ndarray, nbytes: int, t0: int) -> ChannelStats:
    t = (t_us - t0) * 1e-6
    count = t.shape[0]
    if count < 2:
        return ChannelStats(name, count, nbytes, float(t[0]), float(t[-1]), 0.0, 0.0, 0.0,
                            float(t[0]), 0)
    dt = np.diff(t)
    span = t[-1] - t[0]
    median = float(np.median(dt))
    i = int(np.argmax(dt))
    gaps = int(np.count_nonzero(dt > GAP_FACTOR * median)) if median > 0 else int(np.count_nonzero(dt > 0))
    return ChannelStats(
        channel=name, count=count, bytes=nbytes, first_s=float(t[0]), last_s=float(t[-1]),
        rate_hz=(count - 1) / span if span > 0 else 0.0, median_period_s=median,
        max_gap_s=float(dt[i]), max_gap_at_s=float(t[i + 1]), gaps_over_3x_median=gaps)


def summarize_log(path: str | Path) -> LogSummary:
    """Read an lcm-logger file and summarise it per channel."""
    import lcm

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no log file {path}")
    times: dict[str, list[int]] = {}
    sizes: dict[str, int] = {}
    log = lcm.EventLog(str(path), "r")
    try:
        for event in log:
            times.setdefault(event.channel, []).append(event.timestamp)
            sizes[event.channel] = sizes.get(event.channel, 0) + len(event.data)
    finally:
        log.close()
    if not times:
        return LogSummary(str(path), 0, 0.0, 0, ())
    arrays = {c: np.asarray(v, dtype=np.int64) for c, v in times.items()}
    t0 = min(int(a.min()) for a in arrays.values())
    t1 = max(int(a.max()) for a in arrays.values())
    stats = tuple(_channel_stats(c, np.sort(arrays[c]), sizes[c], t0) for c in sorted(arrays))
    return LogSummary(path=str(path), events=sum(s.count for s in stats),
                      duration_s=(t1 - t0) * 1e-6, start_utime=t0, channels=stats)


def format_summary(summary: LogSummary) -> str:
    """A readable table of a LogSummary."""
    lines = [f"log {summary.path}: {summary.events} messages, {summary.duration_s:.3f} s, "
             f"{len(summary.channels)} channels"]
    header = (f"  {'channel':<18} {'count':>8} {'rate Hz':>9} {'median ms':>10} "
              f"{'max gap ms':>11} {'at s':>8} {'gaps>3x':>8} {'kB':>9}")
    lines.append(header)
    for c in summary.channels:
        lines.append(f"  {c.channel:<18} {c.count:>8d} {c.rate_hz:>9.1f} {c.median_period_s*1e3:>10.3f} "
                     f"{c.max_gap_s*1e3:>11.3f} {c.max_gap_at_s:>8.3f} {c.gaps_over_3x_median:>8d} "
                     f"{c.bytes/1e3:>9.1f}")
    return "\n".join(lines)


def write_json(summary: LogSummary, out: str | Path) -> None:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
