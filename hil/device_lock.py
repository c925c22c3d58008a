"""The buses' lock: one process at a time sends SYNCs and commands on a bus config.

``hil controller`` holds an exclusive ``fcntl.flock`` on a lock file for its whole
life (the kernel releases it when the process dies, however it dies) with its pid
written in it; ``hil device`` takes the same lock non-blocking before it sends
anything and names that pid when it is held.

The file is ``$XDG_RUNTIME_DIR/hubo-hil/<key>.lock`` (``/tmp/hubo-hil-<uid>/`` when
XDG_RUNTIME_DIR is unset; the directory mode 0700), ``<key>`` the SHA-1 of the bus
config's absolute path, the network namespace (SocketCAN interfaces and udp_multicast
groups belong to one: the same file in another namespace names other buses) and the
``--port-base`` if one is given (other udp_multicast ports are other buses).
"""
from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path


class BusesHeld(Exception):
    """The lock is held by another process (``pid``: what it wrote, None if unknown)."""

    def __init__(self, path: Path, pid: int | None):
        self.path, self.pid = path, pid
        who = f"pid {pid}" if pid is not None else "another process"
        super().__init__(f"buses held by {who} (lock {path})")


def lock_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR")
    return Path(base) / "hubo-hil" if base else Path(f"/tmp/hubo-hil-{os.getuid()}")


def _netns() -> str:
    try:
        return os.readlink("/proc/self/ns/net")
    except OSError:          # no procfs: one namespace is all there is
        return ""


def lock_path(bus_config: str | Path, port_base: int | None = None) -> Path:
    key = f"{Path(bus_config).resolve()}\n{_netns()}\n{'' if port_base is None else port_base}"
    return lock_dir() / f"{hashlib.sha1(key.encode()).hexdigest()}.lock"


def holder(path: Path) -> int | None:
    """The pid written in the lock file (None: none / unreadable)."""
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def acquire(bus_config: str | Path, port_base: int | None = None) -> int:
    """Take the lock non-blocking and write this pid into it; the open fd, which
    holds the lock until it is closed or the process ends. ``BusesHeld`` if another
    process holds it; ``OSError`` if the directory or file cannot be made."""
    path = lock_path(bus_config, port_base)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = path.parent.stat()
    if st.st_uid != os.getuid() or st.st_mode & 0o077:
        # a directory in /tmp made by someone else could hand us their lock file
        raise PermissionError(f"{path.parent}: must be this user's with mode 0700, is uid "
                              f"{st.st_uid} mode {st.st_mode & 0o777:o}")
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise BusesHeld(path, holder(path)) from None
    except BaseException:
        os.close(fd)
        raise
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def release(fd: int) -> None:
    os.close(fd)
