"""Real-time process set-up: SCHED_FIFO, CPU affinity, mlockall, a CPU wake-up latency limit; one BLAS
thread (`limit_blas_threads`).

Each request is optional (from the daemon config) and reported: when the
process is not permitted (no CAP_SYS_NICE / RLIMIT_RTPRIO, RLIMIT_MEMLOCK too
small) the report says so and how to allow it, and the daemon goes on without.

SCHED_FIFO is asked for with SCHED_RESET_ON_FORK: a worker process the daemon starts
afterwards (the MPC solver) begins at the normal scheduler instead of inheriting a
real-time priority equal to the loop's, which on a shared core would let a long solve
block the tick.

The CPU latency limit is the kernel's PM QoS request (Documentation/power/pm_qos_interface.rst):
a 32-bit number of microseconds written to /dev/cpu_dma_latency, in force while the file stays
open. With 0 an idle core polls instead of entering a sleep state, so a tick that follows 1-2 ms
of sleep does not start on a core that must first wake up (cyclictest makes the same request).
Measured on a 2-core VM (`cpuidle` driver haltpoll): the paced Tello stand tick's median went from
0.60-0.67 to 0.35-0.48 ms with it (`bgloco bench tick --rt-priority 80 --lock-memory --cpu-latency-us 0`),
the real-time walk tick's from 0.84-0.98 to 0.64-0.81 ms (`bgloco bench walk-tick`, alternated runs).
No library wraps this request; it is a write and an open file, so it is done here.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import glob
import os
import struct
from dataclasses import dataclass

MCL_CURRENT, MCL_FUTURE = 1, 2
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"    # the PM QoS CPU latency request (module docstring)
CPU_LATENCY_MAX_US = 2_000_000_000              # the kernel's bound on a request (s32)
_cpu_latency_fd: int | None = None              # open while the request holds (release_cpu_latency)


@dataclass(frozen=True)
class RealtimeConfig:
    """Real-time requests of the daemon process (each optional; see `apply`)."""

    fifo_priority: int = 0      # SCHED_FIFO priority 1..99; 0 = leave the scheduler alone
    cpus: tuple[int, ...] = ()  # CPU affinity; () = leave it alone
    lock_memory: bool = False   # mlockall(MCL_CURRENT | MCL_FUTURE): no page faults in the loop
    cpu_latency_us: int = -1    # PM QoS CPU wake-up latency limit, us (0: idle cores poll); -1 = leave it alone

    def __post_init__(self):
        if not 0 <= self.fifo_priority <= 99:
            raise ValueError(f"realtime.fifo_priority = {self.fifo_priority}: must be 0 (off) or 1..99")
        if any(c < 0 for c in self.cpus):
            raise ValueError(f"realtime.cpus = {self.cpus}: CPU numbers are >= 0")
        if not -1 <= self.cpu_latency_us <= CPU_LATENCY_MAX_US:
            raise ValueError(f"realtime.cpu_latency_us = {self.cpu_latency_us}: must be -1 (leave it alone) "
                             f"or 0..{CPU_LATENCY_MAX_US} us (0: idle cores poll, the lowest wake-up latency)")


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
    if config.cpu_latency_us >= 0:
        lines.append(request_cpu_latency(config.cpu_latency_us))
    return lines


def request_cpu_latency(us: int, device: str | None = None) -> str:
    """Hold a PM QoS CPU latency request of `us` microseconds (module docstring) until
    `release_cpu_latency()` or the process ends; a newer request replaces the one held. Returns
    the outcome as one line: granted, or NOT permitted / not available and what to change."""
    global _cpu_latency_fd
    device = device or CPU_LATENCY_DEVICE
    what = f"CPU latency limit {us} us ({device})"
    try:
        fd = os.open(device, os.O_WRONLY)
    except PermissionError:
        return (f"{what}: NOT permitted (the device is root's: give the daemon's group write access with "
                "a udev rule, systemd/99-bgloco-cpu-latency.rules); running without it")
    except FileNotFoundError:
        return f"{what}: NOT available (no PM QoS device on this kernel); running without it"
    try:
        os.write(fd, struct.pack("i", int(us)))
    except OSError as exc:
        os.close(fd)
        return f"{what}: failed: {exc}"
    release_cpu_latency()
    _cpu_latency_fd = fd
    return f"{what}: granted"


def release_cpu_latency() -> None:
    """End the CPU latency request held by `request_cpu_latency` (if any): closing the file does."""
    global _cpu_latency_fd
    if _cpu_latency_fd is not None:
        os.close(_cpu_latency_fd)
        _cpu_latency_fd = None


def cpu_latency_held() -> bool:
    """Whether this process holds a CPU latency request."""
    return _cpu_latency_fd is not None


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
