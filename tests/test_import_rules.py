"""The package layering, read from the imports of every module (also the ones inside
functions):

- `robot` (the shared vocabulary) imports nothing else of the project;
- `hil.control` (the control core) imports only `robot`;
- `drivers` and `lcmtypes` import only `robot`;
- `sim_target` may import `robot`, `drivers`, `lcmtypes`, never `hil`;
- nothing imports `sim_target` but the simulation entry points of the CLI and the
  direct-mode scenarios, and they do it inside a function (lazily), so the
  controller process never loads the simulator.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robot", "hil", "drivers", "lcmtypes", "sim_target")
# module -> the top-level project packages it may import
ALLOWED = {"robot": {"robot"}, "hil.control": {"robot", "hil.control"}, "drivers": {"robot", "drivers"},
           "lcmtypes": {"robot", "lcmtypes"}, "sim_target": {"robot", "drivers", "lcmtypes", "sim_target"},
           "hil": {"robot", "hil", "hil.control", "drivers", "lcmtypes", "sim_target"}}
SIM_IMPORTERS = {"hil.cli", "hil.scenarios", "hil.identify", "hil.can_loop"}


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path):
    """(imported module, line, inside a function) for every import of the file."""
    tree = ast.parse(path.read_text(), str(path))
    mod = _module(path)
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    lazy = {id(m) for f in funcs for m in ast.walk(f)}
    type_only = {id(m) for n in ast.walk(tree) if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
                 for m in ast.walk(n)}
    for n in ast.walk(tree):
        if id(n) in type_only:
            continue
        if isinstance(n, ast.Import):
            names = [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                base = pkg.split(".")[: len(pkg.split(".")) - (n.level - 1)]
                names = [".".join(base + ([n.module] if n.module else []))]
            else:
                names = [n.module or ""]
        else:
            continue
        for name in names:
            yield name, n.lineno, id(n) in lazy


def _in_core(name: str) -> bool:
    return name == "hil.control" or name.startswith("hil.control.")


def _rule(mod: str) -> str:
    return "hil.control" if _in_core(mod) else mod.split(".")[0]


def _project(name: str) -> str | None:
    top = name.split(".")[0]
    if top not in PACKAGES:
        return None
    return "hil.control" if _in_core(name) else top


SOURCES = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def test_every_package_has_modules():
    assert {p.relative_to(ROOT).parts[0] for p in SOURCES} == set(PACKAGES)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_layering(path):
    mod = _module(path)
    allowed = ALLOWED[_rule(mod)]
    bad = []
    for name, line, lazy in _imports(path):
        target = _project(name)
        if target is None:
            continue
        if target not in allowed:
            bad.append(f"{path.relative_to(ROOT)}:{line}: {mod} imports {name} ({_rule(mod)} may import only "
                       f"{', '.join(sorted(allowed))})")
        elif target == "sim_target" and _rule(mod) != "sim_target" and not (mod in SIM_IMPORTERS and lazy):
            bad.append(f"{path.relative_to(ROOT)}:{line}: {mod} imports {name} (only {sorted(SIM_IMPORTERS)} "
                       "may, inside a function)")
    assert not bad, "\n".join(bad)


def test_the_rule_sees_relative_and_lazy_imports():
    # the checker itself: a relative import resolves to its package, a lazy one is seen
    found = {(n, lazy) for n, _, lazy in _imports(ROOT / "hil" / "cli.py")}
    assert ("sim_target.hil_sim", True) in found
    assert any(n.startswith("hil.") for n, _ in found)


@pytest.mark.parametrize("entry", ["hil.controller_process", "hil.cli", "hil.operator", "drivers.robot_bus"])
def test_the_robot_pc_path_does_not_load_the_simulator(entry):
    code = (f"import sys, {entry}; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'sim_target')))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout
