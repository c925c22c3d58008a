"""The child processes of ``hil run`` (fake robot, controller): started in their own
process group, dying with the run (``hil.netns.die_with_parent``), their output pumped
into lines a run can wait on, stopped by signal with a bounded wait, then SIGKILL."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from hil import netns

ROOT = Path(__file__).resolve().parents[1]


class RunError(RuntimeError):
    pass


def child_env(url: str) -> dict:
    """Environment of the child processes: the LCM URL, single-threaded BLAS, the project
    on PYTHONPATH."""
    return dict(os.environ, LCM_DEFAULT_URL=url, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    lines: list[str] = field(default_factory=list)
    err: list[str] = field(default_factory=list)
    echo: bool = False
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._cond = threading.Condition()
        self._threads = [threading.Thread(target=self._pump, args=(self.proc.stdout, self.lines, True),
                                          daemon=True),
                         threading.Thread(target=self._pump, args=(self.proc.stderr, self.err, False),
                                          daemon=True)]
        for t in self._threads:
            t.start()

    def _pump(self, stream, sink: list[str], is_out: bool) -> None:
        for line in iter(stream.readline, ""):
            with self._cond:
                sink.append(line.rstrip("\n"))
                self._cond.notify_all()
            if self.echo and is_out and not line.startswith("{"):
                print(f"  [{self.name}] {line.rstrip()}", flush=True)
        stream.close()

    def wait_line(self, needle: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        with self._cond:
            i = 0
            while True:
                while i < len(self.lines):
                    if needle in self.lines[i]:
                        return self.lines[i]
                    i += 1
                if self.proc.poll() is not None:
                    self._cond.wait(0.2)       # let the pumps finish
                    if not any(needle in ln for ln in self.lines[i:]):
                        raise RunError(f"{self.name} exited ({self.proc.returncode}) before "
                                       f"{needle!r}: {self.tail()}")
                    continue
                rem = end - time.monotonic()
                if rem <= 0:
                    raise RunError(f"{self.name}: no {needle!r} within {timeout_s:g} s: {self.tail()}")
                self._cond.wait(min(rem, 0.5))

    def tail(self, n: int = 8) -> str:
        return " | ".join((self.lines + self.err)[-n:])

    def last_json(self) -> dict | None:
        for ln in reversed(self.lines):
            if ln.startswith("{"):
                try:
                    return json.loads(ln)
                except ValueError:
                    return None
        return None

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int | None:
        """Signal the child's process group, SIGKILL after ``timeout_s``."""
        p = self.proc
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        for t in self._threads:
            t.join(2.0)
        return p.returncode

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            pass


def spawn(name: str, argv: list[str], env: dict, echo: bool, cpu: int | None = None,
           fifo: int = 0) -> Child:
    p = subprocess.Popen(argv, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=netns.die_with_parent(signal.SIGTERM))
    c = Child(name, p, echo=echo)
    if cpu is not None:
        try:
            os.sched_setaffinity(p.pid, {cpu})
            c.notes.append(f"cpu {cpu}")
        except OSError as e:
            c.notes.append(f"cpu {cpu}: {e.strerror}")
    if fifo:
        try:
            os.sched_setscheduler(p.pid, os.SCHED_FIFO, os.sched_param(fifo))
            c.notes.append(f"SCHED_FIFO {fifo}")
        except OSError as e:
            c.notes.append(f"SCHED_FIFO {fifo}: not permitted ({e.strerror})")
    return c
