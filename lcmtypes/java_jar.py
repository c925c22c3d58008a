"""Build the Java jar of the project's LCM types (for lcm-spy).

    python -m lcmtypes.java_jar [--cache-dir DIR] [--force]   # prints the jar path

``lcm-gen -j`` -> ``javac -cp lcm.jar`` (the lcm.jar shipped in the lcm wheel) ->
``jar``. The jar is cached under ``$XDG_CACHE_HOME/hubo_hil/lcmtypes`` (default
``~/.cache``), named by a hash of the .lcm sources, the lcm version and the javac
version, so an unchanged tree never rebuilds and a changed one never reuses a
stale jar. lcm-spy finds the types by scanning the jars on ``CLASSPATH``.

Each build step (lcm-gen, javac, jar) is a child that dies with this process
(parent-death signal SIGKILL: a half-built jar is never used, the cache entry is
written atomically) and is reaped, also on a timeout.
"""
from __future__ import annotations

import argparse
import ctypes
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

if __package__ in (None, ""):  # run as a script (see regen.py)
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

from lcmtypes.tools import ToolNotFound, find_jar, find_tool, lcm_sources, lcm_version

STEP_TIMEOUT_S = 120
JAVA_RELEASE = "8"   # lcm.jar targets Java 8; any newer JVM runs the classes


class JavaToolMissing(ToolNotFound):
    pass


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hubo_hil" / "lcmtypes"


def _java_tool(name: str) -> str:
    exe = shutil.which(name)
    if exe is None:
        java_home = os.environ.get("JAVA_HOME")
        cand = Path(java_home, "bin", name) if java_home else None
        if cand is not None and cand.is_file():
            return str(cand)
        raise JavaToolMissing(f"{name} not found on PATH (install a JDK, e.g. "
                              f"apt-get install openjdk-17-jdk-headless)")
    return exe


def _die_with_parent():
    """preexec_fn: SIGKILL the child when this process dies (Linux prctl
    PR_SET_PDEATHSIG; lcmtypes does not import hil/, so hil.netns.die_with_parent's
    twin). None where prctl is not available."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()
    args = (ctypes.c_int(1), ctypes.c_ulong(int(signal.SIGKILL)), ctypes.c_ulong(0),
            ctypes.c_ulong(0), ctypes.c_ulong(0))        # PR_SET_PDEATHSIG = 1

    def preexec() -> None:
        prctl(*args)
        if os.getppid() != parent:         # the parent died before the prctl
            os.kill(os.getpid(), signal.SIGKILL)
    return preexec


def _run(cmd: list[str], what: str) -> str:
    # subprocess.run kills and reaps the child on the timeout
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=STEP_TIMEOUT_S,
                         stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent())
    if res.returncode != 0:
        raise RuntimeError(f"{what} failed ({res.returncode}): {' '.join(cmd)}\n"
                           f"{res.stdout}{res.stderr}")
    return res.stdout + res.stderr


def _javac_supports_release(javac: str) -> bool:
    out = _run([javac, "-version"], "javac -version")
    try:
        major = int(out.split()[1].split(".")[0])
    except (IndexError, ValueError):
        return False
    return major >= 9


def jar_key() -> str:
    """Hash of everything the jar depends on."""
    javac = _java_tool("javac")
    h = hashlib.sha256()
    for f in lcm_sources():
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    h.update(lcm_version().encode())
    h.update(_run([javac, "-version"], "javac -version").encode())
    return h.hexdigest()[:16]


def build_jar(cache_dir: str | os.PathLike | None = None, force: bool = False) -> Path:
    """Return the path of the types jar, building it if needed."""
    javac, jar = _java_tool("javac"), _java_tool("jar")
    lcm_jar = find_jar("lcm.jar")
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    out = cache / f"hubo_lcm_types-{jar_key()}.jar"
    if out.is_file() and not force:
        return out
    with tempfile.TemporaryDirectory(prefix="lcmjar-", dir=cache) as tmp:
        src, classes = Path(tmp, "src"), Path(tmp, "classes")
        src.mkdir()
        classes.mkdir()
        _run([find_tool("lcm-gen"), "-j", "--jpath", str(src), *map(str, lcm_sources())],
             "lcm-gen -j")
        java_files = sorted(str(p) for p in src.rglob("*.java"))
        if not java_files:
            raise RuntimeError(f"lcm-gen -j produced no .java files in {src}")
        cmd = [javac, "-nowarn", "-encoding", "UTF-8", "-cp", lcm_jar, "-d", str(classes)]
        if _javac_supports_release(javac):
            cmd += ["--release", JAVA_RELEASE]
        _run(cmd + java_files, "javac")
        tmp_jar = Path(tmp, out.name)
        _run([jar, "cf", str(tmp_jar), "-C", str(classes), "."], "jar")
        os.replace(tmp_jar, out)  # atomic: a concurrent reader never sees half a jar
    return out


def _cache_dir_arg(s: str) -> str:
    if not s.strip():
        raise argparse.ArgumentTypeError("must be a directory name, got ''")
    if Path(s).exists() and not Path(s).is_dir():
        raise argparse.ArgumentTypeError(f"{s!r} exists and is not a directory")
    return s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lcmtypes.java_jar", description=__doc__.splitlines()[0])
    ap.add_argument("--cache-dir", type=_cache_dir_arg, default=None,
                    help=f"default {default_cache_dir()}")
    ap.add_argument("--force", action="store_true", help="rebuild even if cached")
    args = ap.parse_args(argv)
    try:
        print(build_jar(args.cache_dir, force=args.force))
    except (ToolNotFound, RuntimeError, OSError, subprocess.TimeoutExpired) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
