"""The daemon's fixed-rate loop: an object that runs ticks and measures itself.

Two time modes, same measurement code:

- real time (`run_realtime`): the loop keeps its own timer on absolute deadlines
  t_k = t_0 + k T on a monotonic clock. It sleeps until t_k (the daemon's waiter services
  LCM while it waits), runs the tick, and moves to t_{k+1}. After an overrun it does not
  burst through the missed deadlines: it runs the latest deadline that has passed at once,
  drops the earlier ones (counted in `missed_deadlines`) and stays on the original grid.
- lockstep (`tick_now`): the caller ticks once per event (one per BG_JOINT_STATE); there
  is no schedule, so no jitter is measured, but runtimes and overruns are.

Measurements are fields of the object (STYLE.md 6), never static counters:
`ticks`, `last_runtime`, `max_runtime`, `last_lateness`, `max_jitter` (largest
|actual start - scheduled start|), `last_period` (actual start-to-start time),
`max_period_error` (largest |actual period - T| between consecutive on-schedule ticks),
`overruns` (ticks whose runtime exceeded T) and `missed_deadlines`. Runtimes of the last
`history` ticks are kept in a preallocated ring for percentiles.

The clock is injectable: anything with `now() -> s` and `sleep_until(t)`, so tests drive
the loop with a fake clock and exact numbers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np


class Clock(Protocol):
    """A monotonic clock in seconds that can sleep until an absolute time."""

    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class MonotonicClock:
    """time.monotonic, sleeping to an absolute deadline.

    Python's time.sleep is clock_nanosleep(CLOCK_MONOTONIC) on Linux; sleeping the
    remaining time to an absolute deadline recomputed on every wake-up has the same effect
    as TIMER_ABSTIME (no drift accumulates across ticks).
    """

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        while True:
            dt = t - time.monotonic()
            if dt <= 0:
                return
            time.sleep(dt)


@dataclass(frozen=True)
class LoopStats:
    """A snapshot of the loop's measurements (times in s)."""

    ticks: int
    period: float
    last_runtime: float
    max_runtime: float
    runtime_p50: float
    runtime_p99: float
    last_lateness: float
    max_jitter: float
    max_period_error: float
    overruns: int
    missed_deadlines: int


class FixedRateLoop:
    """A fixed-rate tick runner that measures its own timing.

    `period`: tick period T, s. `clock`: see `Clock` (default MonotonicClock).
    `history`: how many recent runtimes are kept for percentiles.
    """

    def __init__(self, period: float, clock: Clock | None = None, history: int = 1 << 17):
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period = {period!r}: must be a positive number of seconds")
        if history < 1:
            raise ValueError(f"history = {history}: must be >= 1")
        self.period = float(period)
        self.clock: Clock = clock or MonotonicClock()
        self.ticks = 0                   # ticks run
        self.last_runtime = 0.0          # runtime of the last tick, s
        self.max_runtime = 0.0           # largest tick runtime, s
        self.last_lateness = 0.0         # actual - scheduled start of the last scheduled tick, s
        self.max_jitter = 0.0            # largest |actual - scheduled start|, s
        self.last_period = 0.0           # start-to-start time of the last two ticks, s
        self.max_period_error = 0.0      # largest |start-to-start - T| over on-grid neighbours, s
        self.overruns = 0                # ticks whose runtime exceeded the period
        self.missed_deadlines = 0        # deadlines dropped (not run) after overruns
        self.last_overran = False        # the last tick's runtime exceeded the period
        self.next_deadline: float | None = None  # scheduled start of the next tick (real time), s
        self._runtimes = np.zeros(history)       # ring of recent runtimes, s
        self._last_start: float | None = None    # actual start of the last tick, s
        self._last_scheduled: float | None = None
        self._dropped_since_last = False

    # ------------------------------------------------------------------ measurement
    def _measure(self, tick: Callable[[], object], scheduled: float | None):
        clock = self.clock
        start = clock.now()
        result = tick()
        end = clock.now()
        runtime = end - start
        self.last_runtime = runtime
        if runtime > self.max_runtime:
            self.max_runtime = runtime
        self.last_overran = runtime > self.period
        if self.last_overran:
            self.overruns += 1
        self._runtimes[self.ticks % self._runtimes.shape[0]] = runtime
        if scheduled is not None:
            self.last_lateness = start - scheduled
            if abs(self.last_lateness) > self.max_jitter:
                self.max_jitter = abs(self.last_lateness)
        if self._last_start is not None:
            self.last_period = start - self._last_start
            # Only neighbours on consecutive grid points say something about period jitter;
            # across dropped deadlines the gap is k T by design.
            if scheduled is not None and not self._dropped_since_last:
                err = abs(self.last_period - self.period)
                if err > self.max_period_error:
                    self.max_period_error = err
        self._last_start = start
        self._last_scheduled = scheduled
        self._dropped_since_last = False
        self.ticks += 1
        return result

    def tick_now(self, tick: Callable[[], object]):
        """Run one unscheduled tick now (lockstep), measuring it; returns tick()'s result."""
        return self._measure(tick, None)

    # ------------------------------------------------------------------ real time
    def start(self, t0: float | None = None) -> None:
        """Set the first deadline (default: now)."""
        self.next_deadline = self.clock.now() if t0 is None else float(t0)

    def _advance(self) -> None:
        """Move to the next deadline on the grid; drop deadlines already passed but the latest."""
        nxt = self.next_deadline + self.period
        now = self.clock.now()
        if now > nxt:
            # Deadlines nxt, nxt + T, ... up to now have passed: run only the latest one
            # (at once), so a long tick never causes a burst of back-to-back ticks.
            behind = int((now - nxt) // self.period)
            if behind > 0:
                nxt += behind * self.period
                self.missed_deadlines += behind
                self._dropped_since_last = True
        self.next_deadline = nxt

    def run_realtime(self, tick: Callable[[], object], should_stop: Callable[[], bool],
                     wait_until: Callable[[float], None] | None = None) -> None:
        """Tick every period until should_stop() is true.

        `wait_until(t)` blocks until the clock reaches t (default clock.sleep_until); the
        daemon passes one that handles LCM messages while it waits.
        """
        wait = wait_until or self.clock.sleep_until
        if self.next_deadline is None:
            self.start()
        while not should_stop():
            wait(self.next_deadline)
            if should_stop():
                break
            self._measure(tick, self.next_deadline)
            self._advance()

    # ------------------------------------------------------------------ read-out
    def runtimes(self) -> np.ndarray:
        """Runtimes of the most recent ticks (up to `history`), s, oldest first."""
        n = self._runtimes.shape[0]
        if self.ticks <= n:
            return self._runtimes[: self.ticks].copy()
        i = self.ticks % n
        return np.concatenate([self._runtimes[i:], self._runtimes[:i]])

    def stats(self) -> LoopStats:
        rt = self.runtimes()
        p50, p99 = (np.percentile(rt, [50, 99]) if rt.size else (0.0, 0.0))
        return LoopStats(ticks=self.ticks, period=self.period, last_runtime=self.last_runtime,
                         max_runtime=self.max_runtime, runtime_p50=float(p50),
                         runtime_p99=float(p99), last_lateness=self.last_lateness,
                         max_jitter=self.max_jitter, max_period_error=self.max_period_error,
                         overruns=self.overruns, missed_deadlines=self.missed_deadlines)
