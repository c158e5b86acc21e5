"""systemd notification (sd_notify) without libsystemd.

The protocol is one datagram of `KEY=VALUE` lines to the unix socket named by
$NOTIFY_SOCKET (a leading '@' means the abstract namespace). Written by hand
because it is a dozen lines and the Python bindings (python-systemd) need
libsystemd headers at install time, which the robot image may lack.

`Heartbeat` is what a loop calls once per iteration: READY=1 on the first call,
then WATCHDOG=1 every `watchdog_period` (half of $WATCHDOG_USEC). Called from
inside the loop, a hung loop stops the pings and systemd (WatchdogSec=) kills
and restarts the service. Outside systemd it does nothing.
"""

from __future__ import annotations

import os
import socket
import time


class Notifier:
    """Sends READY=1, WATCHDOG=1, STATUS=..., STOPPING=1 to systemd when run under it.

    Outside systemd ($NOTIFY_SOCKET unset) every call is a no-op returning False.
    `watchdog_period` is half of $WATCHDOG_USEC (seconds), None without a watchdog.
    """

    def __init__(self, environ: dict | None = None):
        env = os.environ if environ is None else environ
        self._address = env.get("NOTIFY_SOCKET") or None
        if self._address and self._address.startswith("@"):
            self._address = "\0" + self._address[1:]
        self._sock = None
        if self._address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        self.watchdog_period = None
        if usec and (not pid or int(pid) == os.getpid()):
            self.watchdog_period = int(usec) / 2e6
        self.errors = 0

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, state: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(state.encode(), self._address)
            return True
        except OSError:
            self.errors += 1  # systemd gone or socket full: never take the loop down for it
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class Heartbeat:
    """READY=1 on the first `beat()`, then WATCHDOG=1 at most every `watchdog_period` s.

    `notifier`: a Notifier (default: from the environment). `clock`: monotonic seconds.
    `ready_status`: STATUS= text sent with READY=1. Counters: `readies`, `watchdogs`.
    """

    def __init__(self, notifier: Notifier | None = None, ready_status: str = "",
                 clock=time.monotonic):
        self.notifier = notifier if notifier is not None else Notifier()
        self.ready_status = ready_status
        self._clock = clock
        self.ready_sent = False
        self.readies = 0
        self.watchdogs = 0
        self._period = self.notifier.watchdog_period
        self._next = -1.0

    @property
    def enabled(self) -> bool:
        return self.notifier.enabled

    def beat(self) -> None:
        """One loop iteration happened: READY=1 the first time, WATCHDOG=1 when due."""
        if not self.ready_sent:
            if self.notifier.ready(self.ready_status):
                self.readies += 1
            self.ready_sent = True
        if self._period is None:
            return
        now = self._clock()
        if now >= self._next:
            if self.notifier.watchdog():
                self.watchdogs += 1
            self._next = now + self._period


def heartbeat(ready_status: str = ""):
    """`Heartbeat(...).beat` under systemd ($NOTIFY_SOCKET set), else a no-op callable:
    what a hot loop calls per iteration at the cost of one call when not under systemd."""
    hb = Heartbeat(ready_status=ready_status)
    if not hb.enabled:
        hb.notifier.close()
        return _noop
    return hb.beat


def _noop() -> None:
    return None
