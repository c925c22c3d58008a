"""Sizes the structure keeps (issue 16): no module of the project over 500 lines (the
generated LCM bindings excepted; the tests and their helpers included), and in the
control core no function over 60 lines, so each concept stays readable on its own."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robot", "hil", "drivers", "lcmtypes", "sim_target", "bench", "tests")
GENERATED = ROOT / "lcmtypes" / "hubo_lcm"     # written by python -m lcmtypes.regen
MODULE_MAX_LINES = 500
CORE_FUNCTION_MAX_LINES = 60

MODULES = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py")) if GENERATED not in p.parents]


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_module_size(path):
    n = len(path.read_text().splitlines())
    assert n <= MODULE_MAX_LINES, f"{path.relative_to(ROOT)}: {n} lines (at most {MODULE_MAX_LINES})"


CORE = sorted((ROOT / "hil" / "control").rglob("*.py"))


@pytest.mark.parametrize("path", CORE, ids=lambda p: str(p.relative_to(ROOT)))
def test_core_function_size(path):
    tree = ast.parse(path.read_text(), str(path))
    long = [f"{path.relative_to(ROOT)}:{f.lineno} {f.name}: {f.end_lineno - f.lineno + 1} lines"
            for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
            and f.end_lineno - f.lineno + 1 > CORE_FUNCTION_MAX_LINES]
    assert not long, "\n".join(long) + f"\n(at most {CORE_FUNCTION_MAX_LINES} lines per function)"


def test_the_limits_see_the_tree():
    assert len(MODULES) > 50 and len(CORE) > 10
    assert Path(__file__).resolve() in MODULES and ROOT / "tests" / "netns_harness.py" in MODULES
