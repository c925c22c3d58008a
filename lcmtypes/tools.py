"""Where the lcm wheel's tools live.

The pip wheel installs small Python wrappers (``.venv/bin/lcm-gen`` etc.) that run
the real programs from ``site-packages/bin`` with ``subprocess.call``. We call the
real programs directly: one process fewer, and a signal reaches the program
itself (the wrapper would die and leave the real ``lcm-logger`` running).
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import lcm

LCMTYPES_DIR = Path(__file__).resolve().parent
LCM_SOURCE_DIR = LCMTYPES_DIR / "lcm"          # the .lcm files
PYTHON_PACKAGE = "hubo_lcm"                    # package declared in every .lcm
GENERATED_DIR = LCMTYPES_DIR / PYTHON_PACKAGE  # committed generated Python

_WHEEL_ROOT = Path(lcm.__file__).resolve().parent.parent  # site-packages


class ToolNotFound(FileNotFoundError):
    pass


def lcm_sources() -> list[Path]:
    files = sorted(LCM_SOURCE_DIR.glob("*.lcm"))
    if not files:
        raise ToolNotFound(f"no .lcm files in {LCM_SOURCE_DIR}")
    return files


def find_tool(name: str) -> str:
    """Absolute path of the real lcm program ``name`` (lcm-gen, lcm-logger,
    lcm-spy, ...): the wheel's ``site-packages/bin`` first, then PATH."""
    cand = _WHEEL_ROOT / "bin" / name
    if cand.is_file() and os.access(cand, os.X_OK):
        return str(cand)
    found = shutil.which(name)
    if found:
        return found
    raise ToolNotFound(f"{name} not found in {cand.parent} nor on PATH "
                       "(install the lcm wheel: pip install 'lcm>=1.5.1,<1.6')")


def find_jar(name: str = "lcm.jar") -> str:
    """A jar shipped with the wheel (lcm.jar, jchart2d-3.2.2.jar, ...)."""
    for cand in (_WHEEL_ROOT / "share" / "java" / name, Path("/usr/share/java") / name,
                 Path("/usr/local/share/java") / name):
        if cand.is_file():
            return str(cand)
    raise ToolNotFound(f"{name} not found (looked in {_WHEEL_ROOT / 'share' / 'java'})")


def lcm_version() -> str:
    try:
        from importlib.metadata import version
        return version("lcm")
    except Exception:  # pragma: no cover - metadata missing in odd installs
        return "unknown"
