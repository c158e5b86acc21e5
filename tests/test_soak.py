"""Soak: 30 minutes of lockstep standing; no fall, no memory growth in either process.

    make test-slow                                      # the 30-minute run (-m slow)
    BGLOCO_SOAK_MINUTES=2 pytest -m slow tests/test_soak.py -s   # a short check of the test

A `bgloco daemon` (lockstep, the stand controller when daemon/controller.py registers it,
else hold) and a `bgloco harness` (lockstep, flat course, stop on the judge's verdict)
run on a private LCM URL for BGLOCO_SOAK_MINUTES of wall time (default 30), then the
harness is stopped with SIGINT. Pass:
- no fall: the harness ran until stopped (its verdict is not a failure: a fall ends the
  run at once with "torso too low" / "body touched terrain");
- the daemon answered every state (its summary: ticks == states answered, no rejects);
- memory: VmRSS of each process (from /proc/PID/status, sampled every few seconds)
  grows by less than 5 % from the end of the warm-up (the first 15 % of the run, at
  least 20 s: imports, first allocations, caches) to the end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bgloco.daemon.controller import CONTROLLERS
from bgloco.tools.lifetime import child_env

BGLOCO = Path(sys.executable).with_name("bgloco")
SOAK_MINUTES = float(os.environ.get("BGLOCO_SOAK_MINUTES", "30"))
CONTROLLER = "stand" if "stand" in CONTROLLERS else "hold"
RSS_GROWTH_LIMIT = 0.05


def vm_rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@pytest.mark.slow
@pytest.mark.timeout(int(SOAK_MINUTES * 60) + 300)  # the suite's 600 s cap would cut the soak short
def test_soak_lockstep_standing_no_fall_no_rss_growth(tmp_path):
    from bgloco.tools.sim_cmd import private_url

    url = private_url()
    wall_s = SOAK_MINUTES * 60.0
    env = child_env(dict(os.environ, LCM_DEFAULT_URL=url))   # the children stop if pytest is killed
    d_out, h_out = open(tmp_path / "daemon.out", "wb"), open(tmp_path / "harness.out", "wb")
    daemon = subprocess.Popen([sys.executable, "-m", "bgloco.tools.daemon_cmd", "--robot", "tello",
                               "--mode", "lockstep", "--controller", CONTROLLER, "--lcm-url", url,
                               "--summary-json", str(tmp_path / "daemon.json")],
                              env=env, stdout=d_out, stderr=subprocess.STDOUT, start_new_session=True)
    harness = None
    samples: list[tuple[float, int, int]] = []   # (wall s since start, daemon kB, harness kB)
    try:
        time.sleep(1.0)
        harness = subprocess.Popen([str(BGLOCO), "harness", "--robot", "tello", "--course", "flat",
                                    "--mode", "lockstep", "--duration", "1000000", "--lcm-url", url,
                                    "--summary-json", str(tmp_path / "harness.json"), "--quiet"],
                                   env=env, stdout=h_out, stderr=subprocess.STDOUT, start_new_session=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < wall_s:
            if harness.poll() is not None or daemon.poll() is not None:
                break
            rd, rh = vm_rss_kb(daemon.pid), vm_rss_kb(harness.pid)
            if rd and rh:
                samples.append((time.monotonic() - t0, rd, rh))
            time.sleep(min(5.0, max(0.5, wall_s / 200)))
        ran_s = time.monotonic() - t0
        harness_alive = harness.poll() is None
        if harness_alive:
            harness.send_signal(signal.SIGINT)
        harness.wait(60)
        time.sleep(0.3)
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(60)
    finally:
        for p in (harness, daemon):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
        d_out.close()
        h_out.close()
    h = json.loads((tmp_path / "harness.json").read_text())
    d = json.loads((tmp_path / "daemon.json").read_text())
    tail = (tmp_path / "harness.out").read_text(errors="replace")[-2000:]
    assert harness_alive, f"the harness ended by itself after {ran_s:.0f} s: {h['reason']}\n{tail}"
    assert h["reason"].startswith("interrupted"), h["reason"]       # not a fall
    assert h["command_timeouts"] == 0 and h["commands_rejected"] == 0
    assert d["rejects"] == 0 and d["ticks"] >= h["states_published"] - 1
    warm = max(20.0, 0.15 * ran_s)
    after = [s for s in samples if s[0] >= warm]
    assert len(after) >= 5, f"too few RSS samples after the warm-up ({len(after)})"
    growth = {}
    for k, name in ((1, "daemon"), (2, "harness")):
        base, end = after[0][k], after[-1][k]
        growth[name] = (end - base) / base
    print(f"\nsoak {ran_s / 60:.1f} min wall ({CONTROLLER} controller): sim {h['sim_time']:.1f} s, "
          f"{d['ticks']} ticks, tick p99 {d['tick_runtime_p99_s'] * 1e3:.2f} ms, max "
          f"{d['tick_runtime_max_s'] * 1e3:.1f} ms, overruns {d['overruns']}; RSS after warm-up "
          f"({warm:.0f} s) -> end: daemon {after[0][1] / 1024:.1f} -> {after[-1][1] / 1024:.1f} MiB "
          f"({growth['daemon'] * 100:+.2f} %), harness {after[0][2] / 1024:.1f} -> "
          f"{after[-1][2] / 1024:.1f} MiB ({growth['harness'] * 100:+.2f} %); "
          f"CoM distance {h['distance']:.3f} m")
    for name, g in growth.items():
        assert g < RSS_GROWTH_LIMIT, f"{name} RSS grew {g * 100:.1f} % (limit {RSS_GROWTH_LIMIT * 100:.0f} %)"
