"""Monitoring tools: lcm-spy with our types, and recording runs with lcm-logger.

    hil spy [--lcm-url URL]                   # lcm-spy, hubo_lcm types decoded
    hil log -o run.lcmlog [--lcm-url URL] [--duration S] [--plot run.png]

Recording (DESIGN §7): the pip ``lcm-logger`` is a Python wrapper that runs the
real program as a child, so signalling the wrapper alone leaves the logger
running. :class:`LcmLogger` runs the wheel's real ``lcm-logger`` binary in its own
session (process group) and stops it by signalling the whole group (SIGINT,
then SIGKILL after a bounded wait), and only then is the file read.

UDP gives no delivery receipt, so :func:`sync_log` makes a barrier: it publishes
a unique token on :data:`~lcmtypes.channels.LOG_SYNC` until the token is seen
in the log file. Done once after start (the logger is subscribed) and once
before stop (everything published earlier on the same host has been written),
it makes recordings complete without sleeping for a guessed time.

No orphan: the logger gets SIGTERM when the process (thread) that started it dies,
even by SIGKILL (parent-death signal, ``hil.netns.die_with_parent``); it closes its
file then, and a file cut short reads back to its last complete event.

``hil log`` exit status: 0 recorded (stopped by SIGINT/SIGTERM or ``--duration``),
1 the logger failed (not found, exited, no sync), 2 bad arguments.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from pathlib import Path
from typing import Sequence

from robot.config import ConfigError, check_lcm_url
from robot.options import IMAGE_SUFFIXES, ArgParser, dir_arg, float_arg, out_path_arg, regex_arg
from hil.cli_vocabulary import renamed
from hil.netns import die_with_parent
from lcmtypes import channels
from lcmtypes.tools import ToolNotFound, find_tool

__all__ = ["LcmLogger", "sync_log", "log_summary", "spy_command", "spy_main", "log_main"]

SYNC_PREFIX = b"HUBO_LOG_SYNC:"


class _FileScanner:
    """Incremental search for a byte string in a growing file."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._pos = 0
        self._tail = b""

    def contains(self, needle: bytes) -> bool:
        try:
            with open(self.path, "rb") as f:
                size = f.seek(0, os.SEEK_END)
                if size < self._pos:
                    # the file was truncated (lcm-logger --force on an old log): rescan
                    self._pos, self._tail = 0, b""
                f.seek(self._pos)
                chunk = f.read()
        except FileNotFoundError:
            return False
        if not chunk:
            return False
        self._pos += len(chunk)
        buf = self._tail + chunk
        self._tail = buf[-(len(needle) - 1):] if len(needle) > 1 else b""
        return needle in buf


def sync_log(lc, path: str | os.PathLike, timeout_s: float = 5.0, period_s: float = 0.01,
             channel: str = channels.LOG_SYNC) -> int:
    """Publish a unique token on ``lc`` until a logger recording the same network
    has written it to ``path``; return the number of tokens sent. TimeoutError
    after ``timeout_s``."""
    token = SYNC_PREFIX + uuid.uuid4().hex.encode()
    scan = _FileScanner(Path(path))
    end = time.monotonic() + timeout_s
    sent = 0
    while True:
        lc.publish(channel, token)
        sent += 1
        wait_until = time.monotonic() + period_s
        while time.monotonic() < wait_until:
            if scan.contains(token):
                return sent
            time.sleep(period_s / 5)
        if scan.contains(token):
            return sent
        if time.monotonic() > end:
            raise TimeoutError(f"the logger did not record a sync token in {path} within "
                               f"{timeout_s:g} s (is it running on the same LCM URL?)")


class LcmLogger:
    """The wheel's real ``lcm-logger`` as a child process in its own process group."""

    def __init__(self, path: str | os.PathLike, url: str | None = None, *,
                 channel: str = ".*", flush_interval_ms: int = 10, overwrite: bool = True,
                 quiet: bool = True):
        self.path = Path(path)
        self.url = channels.resolve_url(url)
        self.channel = channel
        self.flush_interval_ms = int(flush_interval_ms)
        self.overwrite = overwrite
        self.quiet = quiet
        self.proc: subprocess.Popen | None = None

    def command(self) -> list[str]:
        cmd = [find_tool("lcm-logger"), f"--lcm-url={self.url}", f"--channel={self.channel}",
               f"--flush-interval={self.flush_interval_ms}"]
        if self.overwrite:
            cmd.append("--force")
        if self.quiet:
            cmd.append("--quiet")
        return cmd + [str(self.path)]

    def start(self) -> "LcmLogger":
        if self.proc is not None:
            raise RuntimeError("logger already started")
        if self.url.startswith("memq"):
            raise RuntimeError(f"{self.url} is in-process only: lcm-logger is another process, "
                               "record a udpm:// URL")
        if self.path.exists() and not self.overwrite:
            raise FileExistsError(f"{self.path} exists (use overwrite / --force)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL if self.quiet else None,
                                     start_new_session=True,
                                     preexec_fn=die_with_parent(signal.SIGTERM))
        return self

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def sync(self, lc, timeout_s: float = 5.0) -> int:
        """Barrier, see :func:`sync_log`. ``lc`` must be on the logger's URL."""
        if not self.running:
            rc = None if self.proc is None else self.proc.returncode
            raise RuntimeError(f"lcm-logger is not running (exit code {rc})")
        return sync_log(lc, self.path, timeout_s)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGINT to the logger's process group, SIGKILL if it has not exited
        within ``timeout_s``; returns the exit code. Idempotent."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
                try:
                    p.wait(timeout=wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        else:  # the leader is gone; make sure nothing of its group survives
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        return p.returncode

    def __enter__(self) -> "LcmLogger":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def log_summary(path: str | os.PathLike) -> Counter:
    """Events per channel of an LCM log (sync tokens excluded)."""
    import lcm
    counts: Counter = Counter()
    log = lcm.EventLog(str(path), "r")
    try:
        for ev in log:
            if ev.channel != channels.LOG_SYNC:
                counts[ev.channel] += 1
    finally:
        log.close()
    return counts


# ---------------------------------------------------------------- hil log
# The recorder and lcm-spy send (sync tokens) or listen on the robot's LAN at most:
# ttl 1, as controller_process_robot.toml allows; nothing routes farther.
TOOL_MAX_TTL = 1
LOGGER_CHECK_S = 0.2      # s between checks that the logger still runs while recording


def _url_arg(recordable: bool):
    """argparse type: an LCM URL the tools may use (``recordable``: another process
    can hear it, i.e. not memq://)."""
    def conv(s: str) -> str:
        try:
            check_lcm_url(s, TOOL_MAX_TTL, "URL")
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        if recordable and s.startswith("memq"):
            raise argparse.ArgumentTypeError(f"{s!r} is in-process only: lcm-logger is another "
                                             "process, record a udpm:// URL")
        return s
    conv.__name__ = "URL"
    return conv


def _resolved_url(ap: argparse.ArgumentParser, url: str | None, recordable: bool) -> str:
    """``--lcm-url`` or, without it, $LCM_DEFAULT_URL / the default, checked the same way."""
    if url is not None:
        return url
    resolved = channels.resolve_url(None)
    try:
        return _url_arg(recordable)(resolved)
    except argparse.ArgumentTypeError as e:
        ap.error(f"--lcm-url not given, and $LCM_DEFAULT_URL: {e}")
        raise  # pragma: no cover - ap.error exits


def _record_until(logger: LcmLogger, stop: threading.Event, duration_s: float | None) -> bool:
    """Wait for ``stop`` (a signal) or ``duration_s``; False if the logger exited first."""
    end = None if duration_s is None else time.monotonic() + duration_s
    while not stop.is_set():
        if not logger.running:
            return False
        rem = LOGGER_CHECK_S if end is None else min(LOGGER_CHECK_S, end - time.monotonic())
        if rem <= 0:
            break
        stop.wait(rem)
    return True


def log_main(argv: Sequence[str] | None = None) -> int:
    ap = ArgParser(prog="hil log", description="Record an LCM run to a log file "
                   "(the wheel's lcm-logger), optionally plot it (Fig. 8).")
    ap.add_argument("-o", "--output", type=out_path_arg(), default=None,
                    help="log file (default hil-YYYYmmdd-HHMMSS.lcmlog)")
    ap.add_argument("--lcm-url", type=_url_arg(True), default=None,
                    help=f"LCM URL (default {channels.DEFAULT_HIL_URL}, or $LCM_DEFAULT_URL)")
    renamed(ap, "--url", "--lcm-url")
    ap.add_argument("--channel", type=regex_arg, default=".*",
                    help="channel regex to record (default all)")
    ap.add_argument("--duration", type=float_arg(0.0, 1e7, "s", lo_open=True), default=None,
                    help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    ap.add_argument("--no-force", action="store_true", help="refuse to overwrite the file")
    ap.add_argument("--plot", type=out_path_arg(IMAGE_SUFFIXES), default=None, metavar="PNG",
                    help="plot the log when done")
    ap.add_argument("--sync-timeout", type=float_arg(0.0, 600.0, "s", lo_open=True), default=5.0,
                    help="seconds to wait for the logger to record the sync token")
    args = ap.parse_args(argv)
    url = _resolved_url(ap, args.lcm_url, True)

    import lcm
    out = Path(args.output or time.strftime("hil-%Y%m%d-%H%M%S.lcmlog"))
    stop = threading.Event()
    old = {}

    def on_signal(signum, frame):
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        old[s] = signal.signal(s, on_signal)
    logger = LcmLogger(out, url, channel=args.channel, overwrite=not args.no_force)
    try:
        try:
            logger.start()
            lc = lcm.LCM(url)
            logger.sync(lc, args.sync_timeout)
        except (ToolNotFound, FileExistsError, RuntimeError, TimeoutError, OSError) as e:
            print(f"hil log: error: {e}", file=sys.stderr)
            return 1
        print(f"hil log: recording {url} ({args.channel}) -> {out} "
              f"(lcm-logger pid {logger.proc.pid})", flush=True)
        if not _record_until(logger, stop, args.duration):
            print(f"hil log: error: lcm-logger exited ({logger.proc.returncode})",
                  file=sys.stderr)
            return 1
        try:  # everything published before the stop is in the file
            logger.sync(lc, min(args.sync_timeout, 2.0))
        except (RuntimeError, TimeoutError) as e:
            print(f"hil log: warning: final sync failed: {e}", file=sys.stderr)
    finally:
        rc = logger.stop()
        for s, h in old.items():
            signal.signal(s, h)
    counts = log_summary(out)
    total = sum(counts.values())
    detail = ", ".join(f"{ch}: {n}" for ch, n in sorted(counts.items())) or "nothing"
    print(f"hil log: {out}: {total} events ({detail}); logger exit code {rc}")
    if args.plot:
        from hil import plot
        return plot.main([str(out), "-o", args.plot])
    return 0


# ---------------------------------------------------------------- hil spy
def spy_command(url: str | None = None, cache_dir: str | None = None) -> tuple[list[str], dict]:
    """The lcm-spy command and environment (CLASSPATH with our types jar)."""
    from lcmtypes.java_jar import build_jar
    jar = build_jar(cache_dir)
    env = dict(os.environ)
    env["CLASSPATH"] = os.pathsep.join(p for p in (str(jar), env.get("CLASSPATH", "")) if p)
    return [find_tool("lcm-spy"), f"--lcm-url={channels.resolve_url(url)}"], env


def spy_main(argv: Sequence[str] | None = None) -> int:
    ap = ArgParser(prog="hil spy", description="lcm-spy with the hubo_lcm types on CLASSPATH.")
    ap.add_argument("--lcm-url", type=_url_arg(True), default=None,
                    help=f"LCM URL (default {channels.DEFAULT_HIL_URL}, or $LCM_DEFAULT_URL)")
    renamed(ap, "--url", "--lcm-url")
    ap.add_argument("--cache-dir", type=dir_arg(), default=None,
                    help="where the types jar is cached")
    ap.add_argument("--print-command", action="store_true",
                    help="build the jar, print the command and CLASSPATH, do not launch")
    args = ap.parse_args(argv)
    url = _resolved_url(ap, args.lcm_url, True)
    try:
        cmd, env = spy_command(url, args.cache_dir)
    except (ToolNotFound, RuntimeError, subprocess.TimeoutExpired) as e:
        print(f"hil spy: error: {e}", file=sys.stderr)
        return 1
    if args.print_command:
        print(f"CLASSPATH={env['CLASSPATH']}")
        print(" ".join(cmd))
        return 0
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print("hil spy: error: lcm-spy is a GUI and no display is set (DISPLAY); use "
              "`ssh -X`, or record with `hil log` and plot with `hil plot`", file=sys.stderr)
        return 1
    try:
        return subprocess.call(cmd, env=env, preexec_fn=die_with_parent(signal.SIGTERM))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sub = sys.argv[1] if len(sys.argv) > 1 else ""
    if sub == "spy":
        sys.exit(spy_main(sys.argv[2:]))
    if sub == "log":
        sys.exit(log_main(sys.argv[2:]))
    print("usage: python -m hil.monitoring {spy|log} ...", file=sys.stderr)
    sys.exit(2)
