"""Child processes that end with the process that started them.

`bgloco sim` (and the tests) start the daemon, the harness and the CAN bridge in sessions of
their own (so a Ctrl-C reaches the parent, which stops them in order). If the parent is killed
(SIGKILL, a test runner's timeout) it cannot stop them, and an orphaned daemon goes on
publishing over LCM beside the next run. So a parent puts its pid in the children's
environment (`child_env`), and each child asks Linux to send it SIGTERM, which it handles like
an operator's stop, when that parent dies (`exit_with_parent`, prctl PR_SET_PDEATHSIG: no
library offers it; the standard library's preexec_fn would do it in the fork, which is unsafe
with the recorder thread running). Started any other way (systemd, a shell) the variable is
absent and nothing changes.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PARENT_PID_ENV = "BGLOCO_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def child_env(env: dict | None = None) -> dict:
    """A copy of `env` (default os.environ) naming this process as the children's parent."""
    return dict(os.environ if env is None else env, **{PARENT_PID_ENV: str(os.getpid())})


def exit_with_parent(name: str) -> bool:
    """When $BGLOCO_PARENT_PID names this process's parent: SIGTERM on the parent's death.

    Returns whether the request was made. A parent already gone (no process with that pid)
    sends SIGTERM to this process at once. Between the named parent and this process a wrapper
    may sit (`timeout`, `nice`): the request then follows the wrapper, the direct parent.
    A malformed value is an error naming it. The request is this process's own: its children
    (fork clears it) and a set-user-ID exec do not keep it. On a non-Linux system: nothing."""
    text = os.environ.get(PARENT_PID_ENV)
    if not text:
        return False
    try:
        parent = int(text)
    except ValueError:
        raise ValueError(f"${PARENT_PID_ENV}={text!r}: expected the parent's process id (an integer); "
                         "unset it to run without a parent") from None
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        print(f"{name}: cannot ask to stop with the parent process ({os.strerror(err)}); runs on",
              file=sys.stderr)
        return False
    if os.getppid() != parent and not _alive(parent):    # it died before the request: stop now
        os.kill(os.getpid(), signal.SIGTERM)
    return True


def _alive(pid: int) -> bool:
    """Whether a process `pid` exists (a wrapper such as `timeout` between the named parent and
    this process is not a dead parent)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
