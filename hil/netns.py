"""``hil netns -- CMD ...``: run CMD in a private network namespace.

``unshare -rn`` (a user namespace mapping the caller to root, and a new network
namespace), then ``ip link set lo up multicast on`` and ``ip route add 224.0.0.0/4
dev lo``. Run by root, ``unshare -n`` alone (no user namespace): the command keeps
the real capabilities, so the controller's SCHED_FIFO and mlockall still work
inside (in a user namespace they are refused). Inside, the only interface is the
loopback, multicast works on it, and no udp_multicast CAN frame or udpm LCM
datagram can leave the machine (nor collide with another run's ports: each
namespace has its own). The command replaces this
process (exec), so signals reach it directly and its exit status is ours.

Exit status 126 with a one-line reason when the namespace cannot be made (unshare
or ip missing, user namespaces disabled, seccomp in a container, ...), 2 for a
usage error. ``HIL_NETNS=1`` is set inside.

`die_with_parent` is the ``preexec_fn`` the project's launchers give their child
processes so none outlives its parent.
"""
from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import sys
from typing import Callable, Sequence

SETUP = "ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo"
ENV_FLAG = "HIL_NETNS"
EXIT_UNAVAILABLE = 126


PR_SET_PDEATHSIG = 1     # <linux/prctl.h>


def die_with_parent(sig: int = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` for ``subprocess.Popen``: the child receives ``sig`` when its
    parent dies, also by SIGKILL (Linux ``prctl(PR_SET_PDEATHSIG)``; it survives the
    exec). Without it a killed launcher leaves its children running: an lcm-logger
    recording forever, a fake robot holding its ports. The "parent" is the *thread*
    that starts the child, so start children from a thread that lives as long as they
    should. None (no preexec_fn) where prctl is not available.

    The child checks that its parent is still the one that forked it: had the parent
    died between the fork and the prctl, the signal would never come."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl     # resolved before the fork
    except (OSError, AttributeError):
        return None
    parent = os.getpid()
    args = (ctypes.c_int(PR_SET_PDEATHSIG), ctypes.c_ulong(int(sig)), ctypes.c_ulong(0),
            ctypes.c_ulong(0), ctypes.c_ulong(0))

    def preexec() -> None:
        prctl(*args)
        if os.getppid() != parent:
            os.kill(os.getpid(), sig)
    return preexec


def inside() -> bool:
    """True in a namespace made by this module (HIL_NETNS=1)."""
    return os.environ.get(ENV_FLAG) == "1"


def unshare_args(user_ns: bool | None = None) -> list[str]:
    """``unshare -n`` for root (keeps real-time privileges), ``unshare -rn`` otherwise
    (``user_ns`` forces the choice; ``HIL_NETNS_USERNS=1`` forces -rn)."""
    if user_ns is None:
        user_ns = os.geteuid() != 0 or os.environ.get("HIL_NETNS_USERNS") == "1"
    return ["unshare", "-rn"] if user_ns else ["unshare", "-n"]


def unavailable_reason(timeout_s: float = 20.0, user_ns: bool | None = None) -> str | None:
    """None if a private namespace with multicast on lo can be made here, else why not."""
    for tool, pkg in (("unshare", "util-linux"), ("ip", "iproute2")):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (package {pkg})"
    cmd = unshare_args(user_ns)
    try:
        r = subprocess.run([*cmd, "sh", "-c", SETUP], capture_output=True, text=True,
                           timeout=timeout_s, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return f"{' '.join(cmd)} did not finish within {timeout_s:g} s"
    except OSError as e:
        return f"cannot run unshare: {e}"
    if r.returncode != 0:
        err = (r.stderr or "").strip().splitlines()
        msg = err[-1] if err else f"exit status {r.returncode}"
        hint = ""
        if "Operation not permitted" in msg or "Permission denied" in msg:
            hint = (" (unprivileged user namespaces disabled? try sysctl "
                    "kernel.unprivileged_userns_clone=1 / user.max_user_namespaces, or run in a "
                    "container with CAP_SYS_ADMIN)")
        return f"{' '.join(cmd)} not permitted here: {msg}{hint}"
    return None


def wrap(argv: Sequence[str], user_ns: bool | None = None) -> list[str]:
    """The command line that runs ``argv`` inside a fresh private namespace."""
    if not argv:
        raise ValueError("no command given")
    return [*unshare_args(user_ns), "sh", "-c", f'{SETUP} && export {ENV_FLAG}=1 && exec "$0" "$@"',
            *argv]


def exec_inside(argv: Sequence[str], who: str) -> int:
    """Replace this process by ``argv`` run inside a fresh private namespace (signals and
    exit status pass through). Returns EXIT_UNAVAILABLE, with the reason on stderr
    prefixed by ``who``, when a namespace cannot be made here."""
    why = unavailable_reason()
    if why:
        print(f"{who}: error: {why}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    sys.stdout.flush()
    sys.stderr.flush()
    os.execvp("unshare", wrap(argv))
    return 0  # pragma: no cover - exec does not return


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "--":
        args = args[1:]
    if not args or args[0] in ("-h", "--help"):
        print("usage: hil netns -- CMD [ARGS...]\n\n" + __doc__.split("\n\n", 1)[1].strip())
        return 0 if args else 2
    if args[0].startswith("-") or not args[0].strip():
        # an option of ours that does not exist, not a command: CMD is never an option
        print(f"usage: hil netns -- CMD [ARGS...]\nhil netns: error: {args[0] or repr(args[0])}: "
              "unknown option (the command follows --)", file=sys.stderr)
        return 2
    return exec_inside(args, "hil netns")


if __name__ == "__main__":   # python -m hil.netns -- CMD ...
    sys.exit(main())
