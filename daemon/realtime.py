"""Real-time process set-up: SCHED_FIFO, CPU affinity, mlockall; one BLAS thread (`limit_blas_threads`).

Each request is optional (from the daemon config) and reported: when the
process is not permitted (no CAP_SYS_NICE / RLIMIT_RTPRIO, RLIMIT_MEMLOCK too
small) the report says so and how to allow it, and the daemon goes on without.

SCHED_FIFO is asked for with SCHED_RESET_ON_FORK: a worker process the daemon starts
afterwards (the MPC solver) begins at the normal scheduler instead of inheriting a
real-time priority equal to the loop's, which on a shared core would let a long solve
block the tick.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import glob
import os
from dataclasses import dataclass

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass(frozen=True)
class RealtimeConfig:
    """Real-time requests of the daemon process (each optional; see `apply`)."""

    fifo_priority: int = 0      # SCHED_FIFO priority 1..99; 0 = leave the scheduler alone
    cpus: tuple[int, ...] = ()  # CPU affinity; () = leave it alone
    lock_memory: bool = False   # mlockall(MCL_CURRENT | MCL_FUTURE): no page faults in the loop

    def __post_init__(self):
        if not 0 <= self.fifo_priority <= 99:
            raise ValueError(f"realtime.fifo_priority = {self.fifo_priority}: must be 0 (off) or 1..99")
        if any(c < 0 for c in self.cpus):
            raise ValueError(f"realtime.cpus = {self.cpus}: CPU numbers are >= 0")


def apply(config: RealtimeConfig) -> list[str]:
    """Apply `config`; return one human-readable line per request (granted or why not)."""
    lines = []
    if config.fifo_priority:
        try:
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, policy, os.sched_param(config.fifo_priority))
            lines.append(f"SCHED_FIFO priority {config.fifo_priority}: granted")
        except PermissionError:
            lines.append(
                f"SCHED_FIFO priority {config.fifo_priority}: NOT permitted (needs CAP_SYS_NICE or "
                "LimitRTPRIO= in the systemd unit / `ulimit -r`); running with the default scheduler"
            )
        except (OSError, ValueError) as exc:
            lines.append(f"SCHED_FIFO priority {config.fifo_priority}: failed: {exc}")
    if config.cpus:
        try:
            os.sched_setaffinity(0, set(config.cpus))
            lines.append(f"CPU affinity {list(config.cpus)}: granted")
        except (OSError, ValueError) as exc:
            lines.append(f"CPU affinity {list(config.cpus)}: NOT applied ({exc}); cpus here: "
                         f"{sorted(os.sched_getaffinity(0))}")
    if config.lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            lines.append("mlockall: granted")
        else:
            err = ctypes.get_errno()
            lines.append(
                f"mlockall: NOT permitted ({os.strerror(err)}; needs LimitMEMLOCK=infinity in the "
                "systemd unit or `ulimit -l unlimited`)"
            )
    return lines


def limit_blas_threads(n: int = 1) -> bool:
    """Set numpy's OpenBLAS and OpenMP (proxsuite's Eigen) thread counts in this process.

    Best effort; True when OpenBLAS's was set. Same effect as OPENBLAS_NUM_THREADS=n
    OMP_NUM_THREADS=n before the libraries load (what the MPC worker process does).
    """
    import numpy as np

    try:
        ctypes.CDLL("libgomp.so.1").omp_set_num_threads(ctypes.c_int(n))
    except (OSError, AttributeError):
        pass
    libdir = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
    for path in glob.glob(os.path.join(libdir, "libscipy_openblas*.so*")):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads_64_",
                     "openblas_set_num_threads"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                return True
    return False


def freeze_heap() -> None:
    """Collect, then move the whole heap out of the cyclic collector's generations (gc.freeze):
    a full collection later scans only the objects made since, not the start-up heap (modules,
    robot models, the MPC's QP pool). What the MPC worker does before its loop and the benches do
    before their timed loops (`gc.unfreeze()` undoes it); the daemon freezes in `Daemon.run`."""
    gc.collect()
    gc.freeze()
