"""Shared test helpers."""

from __future__ import annotations

import os

import pytest

# Offscreen rendering (robots render, videos) must be chosen before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")
# The tests' in-process lockstep runs must repeat bit for bit: proxsuite's plain build
# (bgloco.daemon.qp loads proxsuite at its first use, with the build this names). Daemons the
# tests start as processes inherit it.
from bgloco.daemon.qp import BUILD_ENV as _PROXSUITE_BUILD_ENV  # noqa: E402

os.environ.setdefault(_PROXSUITE_BUILD_ENV, "plain")


@pytest.fixture
def private_lcm_url(monkeypatch):
    """A udpm URL on a random port, so parallel runs on this host do not hear each other."""
    from bgloco.tools.sim_cmd import private_url

    url = private_url()      # a port below the ephemeral range (sim_cmd.private_port_range)
    monkeypatch.setenv("LCM_DEFAULT_URL", url)
    return url


def ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")
