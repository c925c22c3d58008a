"""The results file of a sweep: JSON, written atomically after every finished cell
(a temporary file in the same directory, then os.replace), so an interrupted sweep
resumes from it: the cells already in it are not run again. A file made with other
options is refused rather than mixed."""
from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

FORMAT = "hil-bench/1"


class ResultsFileError(ValueError):
    pass


def provenance() -> dict:
    """Commit, machine and date of a sweep."""
    repo = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, None
    return {"commit": commit, "dirty": dirty, "machine": platform.node(), "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def load(path: str | Path, kind: str, options: dict) -> dict:
    """The results so far ({} when there is no file); refuses a file of another sweep."""
    p = Path(path)
    if not p.exists():
        return {}
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ResultsFileError(f"{p}: not a readable results file ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("kind") != kind:
        raise ResultsFileError(f"{p}: not a `hil bench {kind}` results file (format {FORMAT})")
    if doc.get("options") != options:
        raise ResultsFileError(f"{p}: made with other options {doc.get('options')}; give another -o to start "
                               f"afresh or the same options to resume")
    cells = doc.get("cells")
    if not isinstance(cells, dict):
        raise ResultsFileError(f"{p}: 'cells' must be an object")
    return cells


def save(path: str | Path, doc: dict) -> None:
    """Write `doc` atomically."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=str(p.parent.resolve()))
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=1, sort_keys=False)
            f.write("\n")
        # mkstemp makes the file 0600: give it the mode any other file of the user gets
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
