"""bgloco spy --build-only: a jar with a Java class for every LCM type."""

from __future__ import annotations

import shutil
import zipfile

import pytest

from bgloco.messages.validate import ALL_TYPES
from bgloco.tools import cli

pytestmark = pytest.mark.skipif(shutil.which("javac") is None, reason="javac not installed")


def test_build_only_writes_a_jar_with_every_type(tmp_path, capsys):
    assert cli.main(["spy", "--build-only", "--out-dir", str(tmp_path)]) == 0
    jars = list(tmp_path.glob("bgloco_types_*.jar"))
    assert len(jars) == 1
    names = set(zipfile.ZipFile(jars[0]).namelist())
    for cls in ALL_TYPES:
        assert f"bglcm/{cls.__name__}.class" in names
    assert str(jars[0]) in capsys.readouterr().out
    # cached: a second build reuses it
    mtime = jars[0].stat().st_mtime_ns
    assert cli.main(["spy", "--build-only", "--out-dir", str(tmp_path)]) == 0
    assert jars[0].stat().st_mtime_ns == mtime
