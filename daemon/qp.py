"""proxsuite for the daemon, with the build chosen for the process: lockstep runs repeat bit for bit.

proxsuite's wheel holds its solver compiled three times (plain, AVX2, AVX-512), and `import
proxsuite` loads the widest build the CPU runs. The AVX2 build's dense solver does not repeat
itself to the last bit: one QP, solved by fresh solver objects in one process, gives answers
that differ by ~5e-12 from one object to the next, depending on the process's heap (measured on
one MPC QP of a walking start, 96 variables: 2 distinct answers in 60 solves with numpy
allocations between them; seven MPC solves in a row from fresh objects, 20 times: 12 distinct
plans, forces up to 1e-4 N apart). The walk controller amplifies such differences: the same
lockstep run (platform_0.15, device seed 2) fell at 1.49 m on an idle machine and at 2.69 m
beside a busy process, where other threads' allocations had moved the heap. The plain build gave
one answer in 60 and one plan in 20; it costs ~25 % more time per QP (1.6 against 1.3 ms on that one).

So a lockstep process, whose run must repeat from its seed, loads the plain build:
$BGLOCO_PROXSUITE_BUILD = "plain" before the process first uses proxsuite (`bgloco daemon --mode
lockstep` sets it for itself; the test suite for its in-process runs). Unset or "auto":
proxsuite's own choice (real time, benchmarks: the faster build).

Every daemon module takes proxsuite from here (`from .qp import proxqp`). proxsuite itself loads
at the first use of `proxqp` (a solver built, a constant read), not when a module imports this
one: `bgloco daemon` reads its mode only after the CLI has imported every command's module
(`bgloco bench mpc` imports the MPC). `BUILD` names the build loaded ("proxsuite_pywrap" is the
plain one); reading it loads proxsuite too.
"""

from __future__ import annotations

import os
import sys
import types

BUILD_ENV = "BGLOCO_PROXSUITE_BUILD"
PLAIN = "proxsuite_pywrap"


def _load():
    want = os.environ.get(BUILD_ENV, "auto") or "auto"
    if want not in ("auto", "plain"):
        raise ValueError(f"${BUILD_ENV} = {want!r}: expected 'plain' (lockstep: bit-reproducible) or 'auto' "
                         f"(proxsuite's fastest build for this CPU)")
    if want == "plain" and "proxsuite" not in sys.modules:
        # proxsuite's package __init__ asks proxsuite.instructionset which build the CPU runs
        # (AVX-512, AVX2, else plain); a stand-in that answers "neither" makes it load the plain
        # build. `BUILD` says which one it loaded, whatever its loader does.
        stand_in = types.ModuleType("proxsuite.instructionset")
        stand_in.has_AVX512F = stand_in.has_AVX2 = lambda: False
        sys.modules["proxsuite.instructionset"] = stand_in
        try:
            import proxsuite
        finally:
            del sys.modules["proxsuite.instructionset"]
    import proxsuite
    return proxsuite.proxqp


_proxqp = None


def _module():
    """proxsuite.proxqp of the build chosen for this process, imported on the first call."""
    global _proxqp
    if _proxqp is None:
        _proxqp = _load()
    return _proxqp


class _Proxqp:
    """Stands for proxsuite.proxqp: the first attribute read imports proxsuite (`_load`)."""

    def __getattr__(self, name: str):
        return getattr(_module(), name)

    def __repr__(self) -> str:
        return f"<proxsuite.proxqp, {'not loaded yet' if _proxqp is None else _build_name(_proxqp)}>"


def _build_name(module) -> str:
    """"proxsuite_pywrap", "proxsuite_pywrap_avx2", ... of a loaded proxsuite.proxqp."""
    return module.__name__.split(".")[1]


proxqp = _Proxqp()


def __getattr__(name: str):
    if name == "BUILD":
        return _build_name(_module())
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def lockstep_warning() -> str | None:
    """A line for a lockstep run whose process has not got the plain build ($BGLOCO_PROXSUITE_BUILD
    unset or "auto" when proxsuite loaded, or proxsuite imported directly before), else None."""
    build = _build_name(_module())
    if build == PLAIN:
        return None
    return (f"proxsuite build {build} (not the plain one): this lockstep run may not repeat bit for bit "
            f"from its seed; set ${BUILD_ENV}=plain before the daemon starts")
