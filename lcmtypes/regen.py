"""Regenerate the committed Python bindings from ``lcmtypes/lcm/*.lcm``.

    python -m lcmtypes.regen           # rewrite lcmtypes/hubo_lcm/
    python -m lcmtypes.regen --check   # exit 1 if the committed files are stale

lcm-gen *appends* to an existing ``__init__.py``, so generation always goes into a
fresh temporary directory; ``--check`` compares that directory with the committed
one (file set and contents), ``regen`` replaces the committed files with it.
The ``lcm-gen X.Y.Z`` banner line of ``__init__.py`` is ignored by the comparison
(it only names the generator's version; a real change in generated code shows
up in the other lines).
"""
from __future__ import annotations

import argparse
import difflib
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make ``lcmtypes`` importable, and
    # drop lcmtypes/ itself from the path (its lcm/ folder would shadow the lcm module)
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from lcmtypes.tools import GENERATED_DIR, PYTHON_PACKAGE, find_tool, lcm_sources

_BANNER = re.compile(r"^lcm-gen \d+\.\d+\.\d+\S*$", re.M)
GEN_TIMEOUT_S = 60


def generate(out_dir: Path) -> Path:
    """Run ``lcm-gen -p`` into ``out_dir`` (must be empty); return the package dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if any(out_dir.iterdir()):
        raise RuntimeError(f"{out_dir} is not empty (lcm-gen appends to __init__.py)")
    cmd = [find_tool("lcm-gen"), "-p", "--ppath", str(out_dir), *map(str, lcm_sources())]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=GEN_TIMEOUT_S)
    if res.returncode != 0:
        raise RuntimeError(f"lcm-gen failed ({res.returncode}):\n{res.stdout}{res.stderr}")
    pkg = out_dir / PYTHON_PACKAGE
    if not (pkg / "__init__.py").is_file():
        raise RuntimeError(f"lcm-gen produced no {PYTHON_PACKAGE}/__init__.py in {out_dir}")
    return pkg


def _normalise(text: str) -> str:
    return _BANNER.sub("lcm-gen <version>", text)


def _files(d: Path) -> dict[str, str]:
    if not d.is_dir():
        return {}
    return {p.name: p.read_text() for p in sorted(d.glob("*.py"))}


def compare(generated: Path, committed: Path) -> list[str]:
    """Differences between two binding directories, as readable lines."""
    a, b = _files(generated), _files(committed)
    problems: list[str] = []
    for name in sorted(set(a) - set(b)):
        problems.append(f"missing from {committed}: {name}")
    for name in sorted(set(b) - set(a)):
        problems.append(f"stale file in {committed} (no .lcm generates it): {name}")
    for name in sorted(set(a) & set(b)):
        if _normalise(a[name]) != _normalise(b[name]):
            diff = difflib.unified_diff(b[name].splitlines(), a[name].splitlines(),
                                        f"committed/{name}", f"generated/{name}",
                                        lineterm="", n=1)
            problems.append(f"differs: {name}\n" + "\n".join(list(diff)[:40]))
    return problems


def check() -> list[str]:
    with tempfile.TemporaryDirectory(prefix="lcmgen-check-") as tmp:
        return compare(generate(Path(tmp)), GENERATED_DIR)


def regenerate() -> list[str]:
    """Replace the committed bindings; return the names written."""
    with tempfile.TemporaryDirectory(prefix="lcmgen-") as tmp:
        pkg = generate(Path(tmp))
        GENERATED_DIR.mkdir(exist_ok=True)
        for old in GENERATED_DIR.glob("*.py"):
            old.unlink()
        shutil.rmtree(GENERATED_DIR / "__pycache__", ignore_errors=True)
        names = []
        for f in sorted(pkg.glob("*.py")):
            shutil.copyfile(f, GENERATED_DIR / f.name)
            names.append(f.name)
        return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lcmtypes.regen", description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="regenerate into a clean temporary directory and compare; "
                         "exit 1 on any difference")
    args = ap.parse_args(argv)
    if args.check:
        problems = check()
        if problems:
            print(f"{GENERATED_DIR} is out of date with {GENERATED_DIR.parent / 'lcm'}:",
                  file=sys.stderr)
            for p in problems:
                print("  " + p, file=sys.stderr)
            print("run: python -m lcmtypes.regen", file=sys.stderr)
            return 1
        print(f"{GENERATED_DIR}: up to date")
        return 0
    names = regenerate()
    print(f"wrote {len(names)} files to {GENERATED_DIR}: {', '.join(names)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
