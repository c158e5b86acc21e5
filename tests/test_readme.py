"""The README's channel table matches lcm_types/ and the channel constants."""

from __future__ import annotations

import re
from pathlib import Path

from bgloco.messages import CHANNELS

REPO = Path(__file__).resolve().parents[1]


def readme_channel_rows() -> dict[str, str]:
    rows = {}
    for line in (REPO / "README.md").read_text().splitlines():
        m = re.match(r"^\| `(BG_[A-Z_]+)` \| `([a-z_]+_t)` \|", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_readme_channel_table_matches_lcm_types():
    rows = readme_channel_rows()
    assert rows == {name: c.type.__name__ for name, c in CHANNELS.items()}
    lcm_files = {p.stem for p in (REPO / "lcm_types").glob("*.lcm")}
    assert set(rows.values()) == lcm_files
