"""``hil cmd``: one operator command, sent and waited for.

    hil cmd take [--hold-s S]              # hold the operator lease (Ctrl-C releases it)
    hil cmd stand
    hil cmd walk [--steps N] [--step-length M] [--step-width M] [--step-time S]
    hil cmd stop | estop | clear | release
    hil cmd push --impulse NS --direction left|right|forward|backward [--push-duration S]
    hil cmd sim-reset                      # straight to the fake robot (sim_command_t)

``hil cmd`` publishes one ``operator_command_t`` and waits (bounded, ``--timeout``
per attempt, resent with the same request id) for its ``command_ack_t``: exit 0
when accepted, 1 with the reason when refused, 3 when no ack came, 2 on bad
arguments. Every option is checked locally against ``lcmtypes.messages.LIMITS``
before anything is sent.

The operator lease (``hil.operator_lease``): anyone may ``estop``; every other
command needs the lease. ``hil cmd take`` takes it and keeps it alive with
heartbeats while it runs (the dead-man: when it dies, a walking robot stops and
stands); other ``hil cmd`` invocations of the same user and URL use that lease (a
lease file in ``$XDG_RUNTIME_DIR``). Without a held lease, ``hil cmd`` takes one
for its own command: ``walk`` then stays, heartbeating, until the walk is over
(Ctrl-C sends stop first), the others release it at once. ``--key FILE`` signs
the commands (HMAC-SHA256) for a controller that requires it.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from robot.options import ArgParser, float_arg, int_arg, text_arg
from lcmtypes import channels
from lcmtypes.messages import (LIMITS, CommandError, OperatorCommand, OperatorCommandKind, PushParams,
                               SimCommand, SimCommandKind)

from hil import operator_client
from hil.cli_vocabulary import add_push_options, renamed
from hil.operator_client import (EXIT_ACCEPTED, EXIT_NO_ACK, EXIT_REFUSED, EXIT_USAGE, add_key,
                                 add_lcm_url, send_command)


def build_cmd_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog="hil cmd", description="send one operator command and "
                   "wait for its ack (exit 0 accepted, 1 refused, 3 no ack)")
    add_lcm_url(ap)
    ap.add_argument("--timeout", type=float_arg(0.0, 60.0, "s", lo_open=True), default=1.0,
                    help="seconds to wait for the ack per attempt (default 1)")
    ap.add_argument("--retries", type=int_arg(0, 100), default=2,
                    help="resends after a timeout (default 2)")
    ap.add_argument("--lease", type=int_arg(1, 2**63 - 1), default=None,
                    help="use this operator lease (default: the one `hil cmd take` holds, "
                         "else a lease of its own for this command)")
    add_key(ap)
    ap.add_argument("--operator", type=text_arg(64), default=None,
                    help="operator name shown in the status (default user@host)")
    sub = ap.add_subparsers(dest="command", required=True)
    for name in ("stand", "stop", "estop", "clear", "release", "sim-reset"):
        sub.add_parser(name)
    t = sub.add_parser("take", help="take the operator lease and hold it while running")
    t.add_argument("--hold-s", type=float_arg(0.0, 1e6, "s", lo_open=True), default=None, metavar="S",
                   help="release after S seconds (default: until Ctrl-C / SIGTERM)")
    w = sub.add_parser("walk")
    w.add_argument("--steps", type=int_arg(0, LIMITS.steps_max), default=0,
                   help="number of steps (0 = until stop)")
    w.add_argument("--step-length", type=float_arg(-LIMITS.step_length_max_m,
                                                   LIMITS.step_length_max_m, "m"),
                   default=0.0, metavar="M")
    w.add_argument("--step-width", type=float_arg(*LIMITS.step_width_m, "m"), default=None,
                   metavar="M")
    w.add_argument("--step-time", type=float_arg(*LIMITS.step_time_s, "s"), default=None,
                   metavar="S")
    p = sub.add_parser("push")
    add_push_options(p, float_arg(0.0, LIMITS.impulse_max_ns, "N*s", lo_open=True),
                     duration_type=float_arg(0.0, LIMITS.push_duration_max_s, "s", lo_open=True))
    renamed(p, "--duration", "--push-duration")
    return ap


def command_from_args(a: argparse.Namespace) -> OperatorCommand | SimCommand:
    """The validated command of parsed ``hil cmd`` arguments (CommandError if invalid)."""
    if a.command == "sim-reset":
        return SimCommand(SimCommandKind.RESET).validate(LIMITS)
    kind = OperatorCommandKind(a.command)
    push = None
    if kind is OperatorCommandKind.PUSH:
        push = PushParams(a.impulse, a.direction, a.push_duration)
    return OperatorCommand(kind, 0, getattr(a, "steps", 0), getattr(a, "step_length", 0.0),
                           getattr(a, "step_width", None), getattr(a, "step_time", None),
                           push, operator=a.operator or "").validate(LIMITS)


# --------------------------------------------------------------- the lease file
def lease_file(url: str) -> Path:
    """Where ``hil cmd take`` tells the user's other ``hil cmd`` which lease it holds."""
    import hashlib
    import tempfile
    base = Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir())
    tag = hashlib.sha256(url.encode()).hexdigest()[:12]
    return base / f"hubo-hil-lease-{os.getuid()}-{tag}.json"


def read_lease_file(url: str) -> int | None:
    """The lease id held by a live ``hil cmd take`` of this user on ``url``, else None."""
    import json
    path = lease_file(url)
    try:
        d = json.loads(path.read_text())
        pid, lease = int(d["pid"]), int(d["lease_id"])
        if d.get("url") != url or lease <= 0:
            return None
        os.kill(pid, 0)                      # the holder still runs
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return lease


def _write_lease_file(url: str, lease_id: int) -> Path:
    import json
    path = lease_file(url)
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        json.dump({"pid": os.getpid(), "lease_id": lease_id, "url": url}, fh)
    os.replace(tmp, path)
    return path


def _hold(client, lc, a, url: str) -> int:
    """``hil cmd take``: hold the lease until Ctrl-C / SIGTERM / ``--hold-s``."""
    import signal
    stop = []

    def on_signal(signum, frame):
        stop.append(signum)
    old = {sg: signal.signal(sg, on_signal) for sg in (signal.SIGINT, signal.SIGTERM)}
    path = _write_lease_file(url, client.lease_id)
    print(f"hil cmd: take: holding lease {client.lease_id} (Ctrl-C releases it; other "
          f"`hil cmd` use it)", flush=True)
    client.start_heartbeat(0.1)
    end = None if a.hold_s is None else time.monotonic() + a.hold_s
    try:
        while not stop and (end is None or time.monotonic() < end):
            lc.handle_timeout(100)
    finally:
        for sg, h in old.items():
            signal.signal(sg, h)
        try:
            path.unlink()
        except OSError:
            pass
    try:
        ack = client.release(a.timeout, a.retries)
        print(f"hil cmd: release: {'accepted' if ack.accepted else 'refused: ' + ack.reason}")
    except TimeoutError:
        print("hil cmd: release: no answer (the lease lapses by itself)", file=sys.stderr)
    return EXIT_ACCEPTED


def _follow_walk(client, lc) -> None:
    """Keep the lease (heartbeats) until the controller's status says the walk is over;
    Ctrl-C sends stop and waits for it."""
    from lcmtypes.command_channel import MessageCollector
    col = MessageCollector(lc, channels.STATUS, maxlen=4)
    client.start_heartbeat(0.1)
    seen_walk, stopping = False, False
    print("hil cmd: walk: holding the lease until the walk is over (Ctrl-C: stop)", flush=True)
    try:
        while True:
            try:
                lc.handle_timeout(100)
            except KeyboardInterrupt:
                if not stopping:
                    stopping = True
                    ack = client.send(OperatorCommand(OperatorCommandKind.STOP), 1.0, 2)
                    print(f"hil cmd: stop: {'accepted' if ack.accepted else 'refused: ' + ack.reason}",
                          flush=True)
                continue
            for st in col.messages:
                if st.state in ("walk", "stopping"):
                    seen_walk = True
                elif seen_walk or st.state in ("fault", "estop", "shutdown", "damping"):
                    print(f"hil cmd: walk: over (state {st.state})", flush=True)
                    return
            col.messages.clear()
    finally:
        col.close()


def cmd_main(argv: Sequence[str] | None = None, lc=None) -> int:
    ap = build_cmd_parser()
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["--"]:
        args = args[1:]
    try:
        a = ap.parse_args(args)
    except SystemExit as e:
        return EXIT_USAGE if e.code else 0
    try:
        cmd = command_from_args(a) if a.command != "take" else None
    except CommandError as e:
        print(f"hil cmd: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    from lcmtypes.command_channel import CommandClient
    url = channels.resolve_url(a.lcm_url)
    try:
        lc = lc if lc is not None else operator_client.open_lcm(a.lcm_url)
    except (RuntimeError, OSError) as e:
        print(f"hil cmd: error: --lcm-url {url!r}: cannot open LCM: {e}", file=sys.stderr)
        return EXIT_USAGE
    sim = isinstance(cmd, SimCommand)
    client = CommandClient(lc, kind="sim" if sim else "operator", hmac_key=a.key,
                           operator=a.operator)
    own = False                 # this invocation took a lease of its own
    try:
        if not sim and (cmd is None or cmd.command is not OperatorCommandKind.ESTOP):
            held = a.lease or (read_lease_file(url) if cmd is not None else None)
            if held:
                client.lease_id = held
            else:
                ack = client.take(a.timeout, a.retries)
                if not ack.accepted:
                    print(f"hil cmd: take: refused: {ack.reason}", file=sys.stderr)
                    return EXIT_REFUSED
                own = True
            if cmd is None:
                return _hold(client, lc, a, url)
        ack = send_command(lc, cmd, a.timeout, a.retries, client=client)
        if ack.accepted and own and cmd.command is OperatorCommandKind.WALK:
            _follow_walk(client, lc)
    except TimeoutError as e:
        print(f"hil cmd: {a.command}: no answer: {e} (is the controller / simulator running "
              "on this LCM URL?)", file=sys.stderr)
        return EXIT_NO_ACK
    finally:
        if own and cmd is not None and cmd.command is not OperatorCommandKind.RELEASE:
            try:
                client.release(a.timeout, 0)
            except TimeoutError:
                pass                          # the lease lapses by itself
        client.close()
    if ack.accepted:
        print(f"hil cmd: {a.command}: accepted" + (f" ({ack.reason})" if ack.reason else ""))
        return EXIT_ACCEPTED
    print(f"hil cmd: {a.command}: refused: {ack.reason}", file=sys.stderr)
    return EXIT_REFUSED
