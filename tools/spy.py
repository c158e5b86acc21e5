"""`bgloco spy`: lcm-spy with every bgloco type decodable.

lcm-spy decodes a channel only when the Java class of its type is on the
CLASSPATH. This generates the Java types from lcm_types/ with the lcm wheel's
lcm-gen, compiles them against the wheel's lcm.jar, packs them into a jar in a
cache folder and starts lcm-spy with both jars on CLASSPATH.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import lcm as _lcm

REPO = Path(__file__).resolve().parents[1]
LCM_TYPES = REPO / "lcm_types"


class SpyError(RuntimeError):
    pass


def _wheel_file(*parts: str) -> Path:
    """A file shipped inside the lcm wheel (share/java/lcm.jar, bin/lcm-gen...)."""
    site = Path(_lcm.__file__).resolve().parents[1]
    return site.joinpath(*parts)


def lcm_jar() -> Path:
    jar = _wheel_file("share", "java", "lcm.jar")
    if not jar.exists():
        raise SpyError(f"lcm.jar not found at {jar}: reinstall the lcm wheel (make .venv)")
    return jar


def tool(name: str) -> str:
    """Path of an lcm command-line tool: next to this Python first, then PATH."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    found = shutil.which(name)
    if not found:
        raise SpyError(f"{name} not found next to {sys.executable} or on PATH (make .venv)")
    return found


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bgloco" / "spy"


def types_digest() -> str:
    h = hashlib.sha256()
    for f in sorted(LCM_TYPES.glob("*.lcm")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def build_jar(out_dir: Path | None = None, *, force: bool = False) -> Path:
    """Generate, compile and pack the Java types; return the jar's path (cached by content)."""
    out_dir = Path(out_dir) if out_dir else cache_dir()
    jar_path = out_dir / f"bgloco_types_{types_digest()}.jar"
    if jar_path.exists() and not force:
        return jar_path
    javac = shutil.which("javac")
    jar_tool = shutil.which("jar")
    if not javac or not jar_tool:
        raise SpyError("javac/jar not found: install a JDK (e.g. apt-get install default-jdk-headless)")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        src, classes = Path(tmp, "src"), Path(tmp, "classes")
        src.mkdir()
        classes.mkdir()
        lcm_files = sorted(str(p) for p in LCM_TYPES.glob("*.lcm"))
        subprocess.run([tool("lcm-gen"), "-j", "--jpath", str(src), *lcm_files], check=True,
                       stdout=subprocess.DEVNULL)
        java_files = sorted(str(p) for p in src.rglob("*.java"))
        subprocess.run([javac, "-nowarn", "-cp", str(lcm_jar()), "-d", str(classes), *java_files],
                       check=True)
        tmp_jar = jar_path.with_suffix(".tmp")
        subprocess.run([jar_tool, "cf", str(tmp_jar), "-C", str(classes), "."], check=True)
        tmp_jar.replace(jar_path)
    return jar_path


def run(*, build_only: bool = False, out_dir: Path | None = None, lcm_url: str | None = None) -> int:
    try:
        jar = build_jar(out_dir)
    except SpyError as exc:
        print(f"bgloco spy: {exc}", file=sys.stderr)
        return 1
    except subprocess.CalledProcessError as exc:
        print(f"bgloco spy: building the Java types failed: {exc}", file=sys.stderr)
        return 1
    print(f"types jar: {jar}")
    if build_only:
        return 0
    env = dict(os.environ)
    env["CLASSPATH"] = os.pathsep.join([str(jar), str(lcm_jar())] + ([env["CLASSPATH"]] if env.get("CLASSPATH") else []))
    cmd = [tool("lcm-spy")]
    if lcm_url:
        cmd += ["--lcm-url", lcm_url]
    if not env.get("DISPLAY"):
        print("bgloco spy: no DISPLAY: lcm-spy needs a screen (or run it under xvfb-run)", file=sys.stderr)
    return subprocess.call(cmd, env=env)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "spy",
        help="monitor every bgloco channel with lcm-spy",
        description="Build a jar of the bgloco LCM types (cached) and start lcm-spy with it on CLASSPATH.",
    )
    p.add_argument("--build-only", action="store_true", help="stop after writing the jar")
    p.add_argument("--out-dir", type=Path, default=None, help=f"jar folder (default {cache_dir()})")
    p.add_argument("--lcm-url", default=None, help="LCM URL (default $LCM_DEFAULT_URL or the bgloco default)")
    p.set_defaults(func=lambda a: run(build_only=a.build_only, out_dir=a.out_dir, lcm_url=a.lcm_url))
