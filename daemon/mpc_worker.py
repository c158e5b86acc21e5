"""MPC solves off the control tick: a synchronous solver (lockstep) and a worker process (real time).

Both take the same request, `MpcRequest` (solve time t0, measured SRB state, contact
window, reference), and hand back time-stamped `MpcPlan`s that the WBIC reads by time
(`plan.sample(t)`), so a late plan never stalls a tick: until a new plan arrives the
controller keeps sampling the newest one it has.

- `SyncMpc`: solves inside `submit` (lockstep: "any MPC solve due at this time happens
  inside this tick, in step with simulated time"; bit-reproducible).
- `DelayedMpc`: solves inside `submit`, hands the plan out two polls later, as the worker does
  (lockstep runs of the real-time controller's code path).
- `ProcessMpc`: one worker process (`python -m bgloco.daemon.mpc_worker`: a fresh
  interpreter, no fork of the daemon's threads or LCM sockets) owning its own `ConvexMpc`;
  requests and plans travel over a socket pair (multiprocessing Connection: pickled frozen
  dataclasses, a few kB). At most one request is in flight; `poll` never blocks. The
  worker's first message is "ready" (its imports done and its MPC built: about a second after
  the start on a 2-core machine); `wait_ready` waits for it, which the daemon does before its
  loop (`WalkController.prepare`), so no tick waits on a start-up. `reset` never blocks
  either: an answer still in flight is dropped when it arrives. BLAS and OpenMP are limited
  to one thread in the worker (env vars set before numpy loads there, and
  `limit_blas_threads(1)` once it runs): multithreaded OpenBLAS on these small matrices is
  10-50x slower on shared cores and would steal the tick's core.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from dataclasses import dataclass

import numpy as np

from .mpc import ConvexMpc, MpcPlan, MpcReference, MpcSettings, SrbState, make_reference
from .schedule import ContactWindow


@dataclass(frozen=True)
class ReferenceSpec:
    """The arguments of `mpc.make_reference` (its docstring), for the solver's side to build the
    reference: in real time that is the worker process, off the control tick (building it takes
    a few tenths of a millisecond of Python per solve, and the request pickles smaller)."""

    t_knots: np.ndarray
    state: SrbState
    v_des: np.ndarray | float
    yaw_rate: float
    com_height: float
    ground_z: np.ndarray
    f_max: np.ndarray | None = None
    mu: np.ndarray | None = None
    q_f: np.ndarray | None = None
    v_z: np.ndarray | None = None

    def build(self) -> MpcReference:
        return make_reference(self.t_knots, self.state, self.v_des, self.yaw_rate, self.com_height,
                              self.ground_z, self.f_max, self.mu, self.q_f, self.v_z)


@dataclass(frozen=True)
class MpcRequest:
    """One solve: at absolute time t0 (s) from `state`, over `window` with `reference` (built, or
    a ReferenceSpec the solver builds; the plan carries the built one)."""

    t0: float
    state: SrbState
    window: ContactWindow
    reference: MpcReference | ReferenceSpec
    mass_properties: tuple | None = None   # (mass kg, inertia_B (9,) row-major): the body's for this solve
                                           # (a carried box); None: as the solver has them

    def solve_with(self, mpc: ConvexMpc) -> MpcPlan:
        if self.mass_properties is not None:
            mpc.set_mass_properties(self.mass_properties[0], self.mass_properties[1])
        ref = self.reference.build() if isinstance(self.reference, ReferenceSpec) else self.reference
        return mpc.solve(self.t0, self.state, self.window, ref)


@dataclass(frozen=True)
class MpcModel:
    """What builds a ConvexMpc (picklable): mass kg, inertia (3,3) kg m^2 body frame about the
    CoM, friction mu, normal-force bounds f_min / f_max N per point, settings."""

    mass: float
    inertia_B: tuple
    mu: float
    f_min: float
    f_max: float
    settings: MpcSettings

    def build(self) -> ConvexMpc:
        import numpy as np
        return ConvexMpc(self.mass, np.array(self.inertia_B, float).reshape(3, 3), self.mu, self.f_min,
                         self.f_max, self.settings)


class SyncMpc:
    """Solve in the caller's thread (lockstep)."""

    asynchronous = False

    def __init__(self, model: MpcModel):
        self.mpc = model.build()
        self._plan: MpcPlan | None = None
        self.error: str | None = None
        self.busy = False

    def knot_times(self, t0: float):
        return self.mpc.knot_times(t0)

    def wait_ready(self, timeout: float = 0.0) -> bool:
        return True                   # (solves in the caller: nothing to wait for)

    def reset(self) -> None:
        self.mpc.reset()
        self._plan = None
        self.error = None

    def submit(self, req: MpcRequest) -> bool:
        try:
            self._plan = req.solve_with(self.mpc)
            self.error = None
        except ValueError as exc:    # the body is outside the model's range: fallen
            self.error = str(exc)
        return True

    def poll(self) -> MpcPlan | None:
        """The plan solved since the last poll, else None."""
        plan, self._plan = self._plan, None
        return plan

    def close(self) -> None:
        pass


class DelayedMpc(SyncMpc):
    """Solves inside `submit` as SyncMpc does, and hands the plan out as the real-time worker
    does: asynchronous (one request in flight; `busy` until its plan is taken), at the
    `release`-th `poll` after the request. The walk controller polls once per tick, so 2 is the
    tick after next, where a request sent at the end of a tick and solved in the worker's ~2 ms
    arrives. In lockstep this runs the real-time controller's code path (the plan work after
    the command, in slices; the stance held until the first plan) in step with simulated time,
    bit-reproducible (`mpc_worker = "delayed"`). Not for real time: the solve runs inside the
    tick that submits."""

    asynchronous = True

    def __init__(self, model: MpcModel, release: int = 2):
        if release < 1:
            raise ValueError(f"DelayedMpc: release = {release}: the plan comes at poll 1 or later")
        super().__init__(model)
        self.release = int(release)
        self._held: MpcPlan | None = None
        self._polls = 0

    def reset(self) -> None:
        super().reset()
        self.busy, self._held = False, None

    def submit(self, req: MpcRequest) -> bool:
        if self.busy:
            return False
        super().submit(req)
        self._held, self._plan = self._plan, None
        self.busy, self._polls = True, 0
        return True

    def poll(self) -> MpcPlan | None:
        """The plan of the request in flight at its `release`-th poll, else None."""
        if not self.busy:
            return None
        self._polls += 1
        if self._polls < self.release:
            return None
        self.busy = False
        plan, self._held = self._held, None
        return plan


def _worker_main(conn, model: MpcModel) -> None:
    """Worker loop: receive MpcRequest (or "reset" / None to stop), send MpcPlan or an error str."""
    from bgloco.daemon.realtime import freeze_heap, limit_blas_threads

    limit_blas_threads(1)
    mpc = model.build()
    # as the daemon does before its loop: a full collection during a solve then scans only what was
    # made since (bench mpc in the `bgloco` command's heap: solves of 14-20 ms at each full collection)
    freeze_heap()
    conn.send("ready")
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        if req is None:
            return
        if isinstance(req, str) and req == "reset":
            mpc.reset()
            continue
        cpu0 = time.thread_time()
        try:
            plan = req.solve_with(mpc)
            conn.send((plan, time.thread_time() - cpu0))
        except ValueError as exc:
            conn.send((str(exc), time.thread_time() - cpu0))


_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class ProcessMpc:
    """Solve in a worker process (real time); the module docstring."""

    asynchronous = True

    def __init__(self, model: MpcModel):
        self.mpc_local = model.build()          # for knot_times only (cheap, no solves)
        # A fresh interpreter running this module (not multiprocessing's spawn, which would
        # re-import the caller's __main__), talking over a socket pair wrapped as a
        # multiprocessing Connection (length-prefixed pickles).
        parent_sock, child_sock = socket.socketpair()
        env = dict(os.environ)
        for k in _THREAD_ENV:
            env[k] = "1"
        self._proc = subprocess.Popen([sys.executable, "-m", "bgloco.daemon.mpc_worker", str(child_sock.fileno())],
                                      pass_fds=(child_sock.fileno(),), env=env, stdin=subprocess.DEVNULL)
        child_sock.close()
        self._conn = Connection(parent_sock.detach())
        self._conn.send(model)
        self.busy = False
        self.error: str | None = None
        self.solve_cpu_s: list[float] = []       # worker CPU time per solve, s (bounded)
        self._ready = False          # the worker's "ready" has been read
        self._stale = 0              # answers to requests sent before a reset, still to be dropped

    def knot_times(self, t0: float):
        return self.mpc_local.knot_times(t0)

    def wait_ready(self, timeout: float = 0.0) -> bool:
        """True once the worker has said "ready" (waits up to `timeout` s for it). A worker that
        died in its start-up (an import error: its traceback is on stderr) is a RuntimeError."""
        if not self._ready:
            try:
                got = self._conn.poll(timeout)
                msg = self._conn.recv() if got else None
            except (EOFError, OSError):
                got, msg = True, None
            if got:
                if msg != "ready":
                    raise RuntimeError(f"MPC worker process (pid {self._proc.pid}) did not start: "
                                       f"exit code {self._proc.poll()}, first message {msg!r}; "
                                       "its error is on stderr")
                self._ready = True
        return self._ready

    def _drop_stale(self, t_end: float | None = None) -> bool:
        """Drop the answers to requests sent before a reset that have arrived (by the monotonic time
        t_end, waiting; None: without waiting); True when none is left."""
        while self._stale and self._conn.poll(0.0 if t_end is None else max(t_end - time.monotonic(), 0.0)):
            self._conn.recv()
            self._stale -= 1
        return self._stale == 0

    def reset(self) -> None:
        """Cold-start the worker's MPC (it takes the reset after the request in flight, whose
        answer is then dropped on arrival: no wait here)."""
        if self.busy:
            self._stale += 1
        self.busy = False
        self._conn.send("reset")
        self.error = None

    def submit(self, req: MpcRequest) -> bool:
        """Send `req` unless one is in flight (then False: try again next tick)."""
        if self.busy:
            return False
        self._conn.send(req)
        self.busy = True
        return True

    def poll(self) -> MpcPlan | None:
        """The newest plan if one has arrived (never blocks)."""
        if not self.busy or not self.wait_ready(0.0) or not self._drop_stale() or not self._conn.poll():
            return None
        ans, cpu = self._conn.recv()
        self.busy = False
        if len(self.solve_cpu_s) < 100000:
            self.solve_cpu_s.append(cpu)
        if isinstance(ans, str):
            self.error = ans
            return None
        self.error = None
        return ans

    def wait(self, timeout: float = 5.0) -> MpcPlan | None:
        """Block until the plan in flight arrives, at most `timeout` s (tests and tools; the
        controller only polls)."""
        if self.busy:
            t_end = time.monotonic() + timeout
            self.wait_ready(timeout)
            self._drop_stale(t_end)
            self._conn.poll(max(t_end - time.monotonic(), 0.0))
        return self.poll()

    def close(self) -> None:
        if self._proc.poll() is not None:
            return
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        try:
            self._proc.wait(2.0)
        except subprocess.TimeoutExpired:
            self._proc.terminate()
            self._proc.wait(2.0)

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def main(argv=None) -> int:
    """Worker entry: `python -m bgloco.daemon.mpc_worker FD` (FD: the socket from ProcessMpc)."""
    argv = sys.argv[1:] if argv is None else argv
    conn = Connection(int(argv[0]))
    model = conn.recv()
    _worker_main(conn, model)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
