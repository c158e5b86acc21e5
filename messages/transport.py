"""The one LCM connection helper, and the joint-order hash."""

from __future__ import annotations

import os
import zlib

import lcm

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"
"""Multicast on this host only (ttl=0): nothing leaves the machine."""

MULTICAST_FIX = "sudo ip route add 224.0.0.0/4 dev lo"


class LcmUnavailable(RuntimeError):
    """LCM could not be created for the requested URL."""


def lcm_url(url: str | None = None) -> str:
    """The URL to use: `url`, else $LCM_DEFAULT_URL, else DEFAULT_URL."""
    return url or os.environ.get("LCM_DEFAULT_URL") or DEFAULT_URL


def connect(url: str | None = None) -> lcm.LCM:
    """Create the LCM object for `url` (see lcm_url), with an error that says how to fix it."""
    url = lcm_url(url)
    try:
        lc = lcm.LCM(url)
    except (RuntimeError, OSError) as exc:
        hint = ""
        if url.startswith("udpm://"):
            hint = (
                " This usually means the host has no multicast route (a machine with no"
                f" network, or loopback only). Add one with:\n    {MULTICAST_FIX}\n"
                "or choose another provider with LCM_DEFAULT_URL (e.g. memq:// for one process)."
            )
        raise LcmUnavailable(f"cannot create LCM for {url!r}: {exc}.{hint}") from exc
    return lc


def subscribe(lc: lcm.LCM, channel: str, handler):
    """`lc.subscribe(channel, handler)`, or LcmUnavailable when LCM could not bind its receive socket
    (it binds at the first subscribe; on failure it prints "bind: ..." and returns no subscription,
    and the process would hear nothing): another socket holds the URL's port without
    SO_REUSEADDR (a sender's auto-bound socket on an ephemeral port, say)."""
    sub = lc.subscribe(channel, handler)
    if sub is None:
        raise LcmUnavailable(f"cannot subscribe to {channel!r}: LCM could not bind its receive socket (another "
                             "socket holds the URL's port?); use another port in LCM_DEFAULT_URL / --lcm-url")
    return sub


def joint_order_hash(joint_names) -> int:
    """A stable signed 63-bit hash of the comma-joined joint names (CRC-32 of both halves)."""
    text = ",".join(joint_names).encode()
    h = (zlib.crc32(text) << 31) ^ zlib.crc32(text[::-1])
    return h & ((1 << 62) - 1)
