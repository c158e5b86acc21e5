"""`bgloco log summary`: counts, rates, gaps and duration of a log with known timestamps."""

from __future__ import annotations

import json
import subprocess
import sys

import lcm
import pytest

from bgloco.tools import log_tools


def write_log(path, events):
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for utime, channel, data in events:
        log.write_event(utime, channel, data)
    log.close()


@pytest.fixture
def known_log(tmp_path):
    t0 = 1_000_000_000
    events = []
    # A: 1 kHz for 1 s (1001 messages) with one 10 ms gap (9 messages missing after t = 0.5 s)
    for i in range(1001):
        if 501 <= i <= 509:
            continue
        events.append((t0 + i * 1000, "A", b"x" * 10))
    # B: 100 Hz, 101 messages, regular
    for i in range(101):
        events.append((t0 + i * 10_000, "B", b"yy"))
    # C: a single message
    events.append((t0 + 250_000, "C", b"z"))
    events.sort()
    path = tmp_path / "known.lcmlog"
    write_log(path, events)
    return path


def test_summary_counts_rates_gaps(known_log):
    s = log_tools.summarize_log(known_log)
    assert s.events == 992 + 101 + 1
    assert s.duration_s == pytest.approx(1.0)
    a, b, c = s.channel("A"), s.channel("B"), s.channel("C")
    assert a.count == 992 and a.bytes == 9920
    assert a.median_period_s == pytest.approx(1e-3)
    assert a.max_gap_s == pytest.approx(10e-3)
    assert a.max_gap_at_s == pytest.approx(0.510)
    assert a.gaps_over_3x_median == 1
    assert a.rate_hz == pytest.approx(991 / 1.0)
    assert b.count == 101 and b.rate_hz == pytest.approx(100.0)
    assert b.gaps_over_3x_median == 0 and b.max_gap_s == pytest.approx(0.01)
    assert c.count == 1 and c.rate_hz == 0.0 and c.first_s == pytest.approx(0.25)
    assert s.counts() == {"A": 992, "B": 101, "C": 1}


def test_summary_cli_writes_json(known_log, tmp_path):
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "bgloco.tools.log_cmd", "summary", str(known_log),
                        "--json", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "A" in r.stdout and "992" in r.stdout
    data = json.loads(out.read_text())
    assert {c["channel"]: c["count"] for c in data["channels"]} == {"A": 992, "B": 101, "C": 1}


def test_summary_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        log_tools.summarize_log(tmp_path / "nope.lcmlog")


def test_empty_log(tmp_path):
    path = tmp_path / "empty.lcmlog"
    write_log(path, [])
    s = log_tools.summarize_log(path)
    assert s.events == 0 and s.channels == ()
