"""systemd notification (sd_notify) without libsystemd.

The protocol is one datagram of `KEY=VALUE` lines to the unix socket named by
$NOTIFY_SOCKET (a leading '@' means the abstract namespace). Written by hand
because it is a dozen lines and the Python bindings (python-systemd) need
libsystemd headers at install time, which the robot image may lack.
"""

from __future__ import annotations

import os
import socket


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
