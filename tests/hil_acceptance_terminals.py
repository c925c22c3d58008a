"""The operator console of the HIL acceptance scenario in a real terminal: tmux when
installed (keys in with send-keys, the rendered screen out with capture-pane), else
a bare pty."""
from __future__ import annotations

import os
import signal
import subprocess
import threading
from pathlib import Path

from tests.hil_acceptance_observers import PhaseError

ROOT = Path(__file__).resolve().parents[1]


# ====================================================================== terminals
class TmuxTerminal:
    """The console in a tmux session (a real terminal emulator): keys in with
    send-keys, the rendered screen out with capture-pane."""

    def __init__(self, argv: list[str], work: Path, env: dict):
        self.sock = str(work / "tmux.sock")
        self.env = dict(env)
        self.env.setdefault("TERM", "xterm")      # the client's; the pane gets tmux's own
        self._tmux("-f", "/dev/null", "new-session", "-d", "-s", "hil", "-x", "110", "-y", "30",
                   "-c", str(ROOT), " ".join(_sh_quote(a) for a in argv))
        self._tmux("set-option", "-t", "hil", "remain-on-exit", "on")

    def _tmux(self, *args: str) -> str:
        r = subprocess.run(["tmux", "-S", self.sock, *args], capture_output=True, text=True,
                           timeout=20, env=self.env, stdin=subprocess.DEVNULL)
        if r.returncode != 0:
            raise PhaseError(f"tmux {' '.join(args[:2])}: {r.stderr.strip()}")
        return r.stdout

    def send(self, key: str) -> None:
        self._tmux("send-keys", "-t", "hil", "-l", key)

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", "hil")

    def exited(self) -> int | None:
        """The console's exit status once it has exited (pane dead), else None."""
        out = self._tmux("display-message", "-p", "-t", "hil", "#{pane_dead} #{pane_dead_status}")
        dead, _, status = out.strip().partition(" ")
        return int(status or 0) if dead == "1" else None

    def close(self) -> None:
        try:
            subprocess.run(["tmux", "-S", self.sock, "kill-server"], capture_output=True,
                           timeout=20, env=self.env)
        except (OSError, subprocess.TimeoutExpired):
            pass


class PtyTerminal:
    """The console on a bare pty (when tmux is not installed): keys written to the
    master side; the 'screen' is the output with escape sequences removed (curses
    redraws only what changed, so it is a weaker check than tmux's)."""

    def __init__(self, argv: list[str], work: Path, env: dict):
        import fcntl
        import pty
        import struct
        import termios
        self.master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 110, 0, 0))
        self.proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, cwd=ROOT,
                                     env=dict(env, TERM="xterm"), start_new_session=True)
        os.close(slave)
        self.buf = bytearray()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        while True:
            try:
                b = os.read(self.master, 65536)
            except OSError:
                return
            if not b:
                return
            self.buf += b

    def send(self, key: str) -> None:
        os.write(self.master, key.encode())

    def screen(self) -> str:
        import re
        return re.sub(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][0-9A-Za-z]|\x1b[=>]", "",
                      self.buf.decode(errors="replace"))

    def exited(self) -> int | None:
        return self.proc.poll()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(5)
        try:
            os.close(self.master)
        except OSError:
            pass


def _sh_quote(s: str) -> str:
    import shlex
    return shlex.quote(s)


def pty_problem() -> str | None:
    try:
        import pty
        m, s = pty.openpty()
        os.close(m)
        os.close(s)
    except (ImportError, OSError) as e:
        return f"no pty available: {e}"
    return None
