"""Operator side: one-shot commands, the interactive console, and command scripts.

    hil cmd take [--hold-s S]              # hold the operator lease (Ctrl-C releases it)
    hil cmd stand
    hil cmd walk [--steps N] [--step-length M] [--step-width M] [--step-time S]
    hil cmd stop | estop | clear | release
    hil cmd push --impulse NS --direction left|right|forward|backward [--duration S]
    hil cmd sim-reset                      # straight to the fake robot (sim_command_t)
    hil console [--plain] [--duration S]   # curses UI (keys below); --plain: text lines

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

Console keys: s stand, w walk (N steps of the set length), x stop, e / space e-stop,
c clear, arrows push (left/right/forward/backward, the set impulse), + / - impulse
+-5 Ns, [ / ] steps -+1, r reset the fake robot, t take the lease again, q quit.
The console takes the lease when it starts and renews it while it runs.

Scripts (``hil controller --script FILE``, and ``hil.hil_run``): a TOML list of
operator commands with triggers, fired in order, each when all of its triggers
hold (``at_s`` controller time, ``after_s`` after the previous entry, ``when_state``
[held ``for_s``], ``after_steps`` steps completed, ``swing`` foot swinging for
``swing_delay_s``); ``shutdown`` ends the controller (stop cycles, damping, exit)::

    [[command]]
    command = "walk"          # stand|walk|stop|estop|clear|push|shutdown
    when_state = "stand"
    after_s = 0.5
    steps = 8
    [[command]]
    command = "push"
    after_steps = 3
    swing = "left"            # the left foot is swinging (right stance) ...
    swing_delay_s = 0.3       # ... for at least 0.3 s
    impulse_ns = 30.0
    direction = "left"
    duration_s = 0.1
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from robot.options import ArgParser, float_arg, int_arg, lcm_url_arg, text_arg
from lcmtypes import channels
from lcmtypes.messages import (LIMITS, CommandAck, CommandError, OperatorCommand,
                               OperatorCommandKind, PushParams, SimCommand, SimCommandKind)

EXIT_ACCEPTED, EXIT_REFUSED, EXIT_USAGE, EXIT_NO_ACK = 0, 1, 2, 3
SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT = 0, 1, 2      # telemetry.support
SCRIPT_COMMANDS = tuple(k.value for k in OperatorCommandKind) + ("shutdown",)


# =====================================================================  scripts
class ScriptError(ValueError):
    pass


@dataclass(frozen=True)
class Observation:
    """What a script trigger looks at (from the controller, or from its LCM output)."""

    t: float                    # s, controller time
    state: str                  # state machine state name
    steps_completed: int = 0
    support: int = SUPPORT_DOUBLE
    support_since: float = 0.0  # s, controller time the current support began
    state_since: float = 0.0    # s, controller time the current state was entered


@dataclass(frozen=True)
class ScriptEntry:
    command: str
    steps: int = 0
    step_length: float = 0.0
    step_width: float | None = None
    step_time: float | None = None
    impulse_ns: float = 0.0
    direction: str = "left"
    duration_s: float = 0.1
    # triggers (all given must hold)
    at_s: float | None = None
    after_s: float | None = None
    when_state: str | None = None
    for_s: float = 0.0                  # ... and in that state for at least this long
    after_steps: int | None = None
    swing: str | None = None            # "left" | "right"
    swing_delay_s: float = 0.0

    def operator_command(self, request_id: int = 0) -> OperatorCommand | None:
        """The validated operator command (None for ``shutdown``)."""
        if self.command == "shutdown":
            return None
        push = PushParams(self.impulse_ns, self.direction, self.duration_s) \
            if self.command == "push" else None
        return OperatorCommand(OperatorCommandKind(self.command), request_id, self.steps,
                               self.step_length, self.step_width, self.step_time,
                               push).validate(LIMITS)

    def describe(self) -> str:
        c = self.command
        if c == "walk":
            return f"walk steps={self.steps} step_length={self.step_length:g}"
        if c == "push":
            return f"push {self.impulse_ns:g} Ns {self.direction} over {self.duration_s:g} s"
        return c


_ENTRY_FIELDS = {f.name: f for f in dataclasses.fields(ScriptEntry)}


def parse_script(data: dict, source: str = "<script>") -> list[ScriptEntry]:
    if set(data) - {"command"}:
        raise ScriptError(f"{source}: unknown top-level key(s) {sorted(set(data) - {'command'})}"
                          " (expected [[command]] tables)")
    raw = data.get("command", [])
    if not isinstance(raw, list):
        raise ScriptError(f"{source}: command must be an array of tables ([[command]])")
    out = []
    for i, d in enumerate(raw):
        w = f"{source}: command[{i}]"
        if not isinstance(d, dict):
            raise ScriptError(f"{w}: must be a table")
        extra = sorted(set(d) - set(_ENTRY_FIELDS))
        if extra:
            raise ScriptError(f"{w}.{extra[0]}: unknown field (allowed: {', '.join(sorted(_ENTRY_FIELDS))})")
        if d.get("command") not in SCRIPT_COMMANDS:
            raise ScriptError(f"{w}.command = {d.get('command')!r}: must be one of "
                              f"{'|'.join(SCRIPT_COMMANDS)}")
        for k, v in d.items():
            if k in ("command", "when_state", "swing", "direction"):
                if not isinstance(v, str):
                    raise ScriptError(f"{w}.{k} = {v!r}: must be a string")
            elif k in ("steps", "after_steps"):
                if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                    raise ScriptError(f"{w}.{k} = {v!r}: must be an integer >= 0")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ScriptError(f"{w}.{k} = {v!r}: must be a finite number")
            elif k in ("at_s", "after_s", "swing_delay_s", "for_s") and v < 0:
                raise ScriptError(f"{w}.{k} = {v!r}: must be >= 0 s")
        if d.get("swing") not in (None, "left", "right"):
            raise ScriptError(f"{w}.swing = {d['swing']!r}: must be left or right")
        e = ScriptEntry(**{k: (float(v) if isinstance(v, int) and _ENTRY_FIELDS[k].type
                               in ("float", "float | None") else v) for k, v in d.items()})
        try:
            e.operator_command()
        except CommandError as exc:
            raise ScriptError(f"{w}: {exc}") from None
        out.append(e)
    return out


def load_script(path: str | Path) -> list[ScriptEntry]:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ScriptError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScriptError(f"{path}: invalid TOML: {exc}") from None
    return parse_script(data, str(path))


class Script:
    """Fires the entries in order, each when its triggers hold, one per poll."""

    def __init__(self, entries: Sequence[ScriptEntry]):
        self.entries = list(entries)
        self.index = 0
        self._last_fire_t: float | None = None
        self._steps_base = 0
        self.fired: list[tuple[float, ScriptEntry]] = []

    @property
    def done(self) -> bool:
        return self.index >= len(self.entries)

    def _ready(self, e: ScriptEntry, o: Observation) -> bool:
        if e.at_s is not None and o.t < e.at_s:
            return False
        if e.after_s is not None and o.t < (self._last_fire_t or 0.0) + e.after_s:
            return False
        if e.when_state is not None and (o.state != e.when_state
                                         or o.t - o.state_since < e.for_s - 1e-9):
            return False
        if e.after_steps is not None and o.steps_completed < e.after_steps:
            return False
        if e.swing is not None:
            want = SUPPORT_RIGHT if e.swing == "left" else SUPPORT_LEFT
            if o.support != want or o.t - o.support_since < e.swing_delay_s:
                return False
        return True

    def poll(self, o: Observation) -> list[ScriptEntry]:
        """The entry due now (at most one per call: the next one is judged on an
        observation taken after this one has been acted on)."""
        if self.done or not self._ready(self.entries[self.index], o):
            return []
        e = self.entries[self.index]
        self.index += 1
        self._last_fire_t = o.t
        self.fired.append((o.t, e))
        return [e]


# =====================================================================  hil cmd
def _lcm(url: str | None):
    import lcm
    return lcm.LCM(channels.resolve_url(url))


def send_command(lc, cmd: OperatorCommand | SimCommand, timeout_s: float = 1.0,
                 retries: int = 2, client=None) -> CommandAck:
    """Publish ``cmd`` and return its ack (TimeoutError when none comes)."""
    from lcmtypes.command_channel import CommandClient
    if client is not None:
        return client.send(cmd, timeout_s=timeout_s, retries=retries)
    kind = "operator" if isinstance(cmd, OperatorCommand) else "sim"
    client = CommandClient(lc, kind=kind)
    try:
        return client.send(cmd, timeout_s=timeout_s, retries=retries)
    finally:
        client.close()


def _key_file(s: str) -> bytes:
    from robot.config import ConfigError
    from hil.process_config import read_hmac_key
    try:
        return read_hmac_key(s, "key file")
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None





def build_cmd_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog="hil cmd", description="send one operator command and "
                   "wait for its ack (exit 0 accepted, 1 refused, 3 no ack)")
    ap.add_argument("--url", type=lcm_url_arg(1), default=None, help=f"LCM URL (default "
                    f"$LCM_DEFAULT_URL or {channels.DEFAULT_HIL_URL}; ttl at most 1)")
    ap.add_argument("--timeout", type=float_arg(0.0, 60.0, "s", lo_open=True), default=1.0,
                    help="seconds to wait for the ack per attempt (default 1)")
    ap.add_argument("--retries", type=int_arg(0, 100), default=2,
                    help="resends after a timeout (default 2)")
    ap.add_argument("--lease", type=int_arg(1, 2**63 - 1), default=None,
                    help="use this operator lease (default: the one `hil cmd take` holds, "
                         "else a lease of its own for this command)")
    ap.add_argument("--key", type=_key_file, default=None, metavar="FILE",
                    help="HMAC key file: sign the commands (controllers with lcm.hmac_key_file)")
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
    p.add_argument("--impulse", type=float_arg(0.0, LIMITS.impulse_max_ns, "N*s", lo_open=True),
                   required=True, metavar="NS")
    p.add_argument("--direction", required=True, choices=["left", "right", "forward", "backward"])
    p.add_argument("--duration", type=float_arg(0.0, LIMITS.push_duration_max_s, "s",
                                                lo_open=True), default=0.1, metavar="S")
    return ap


def command_from_args(a: argparse.Namespace) -> OperatorCommand | SimCommand:
    """The validated command of parsed ``hil cmd`` arguments (CommandError if invalid)."""
    if a.command == "sim-reset":
        return SimCommand(SimCommandKind.RESET).validate(LIMITS)
    kind = OperatorCommandKind(a.command)
    push = None
    if kind is OperatorCommandKind.PUSH:
        push = PushParams(a.impulse, a.direction, a.duration)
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
    url = channels.resolve_url(a.url)
    try:
        lc = lc if lc is not None else _lcm(a.url)
    except (RuntimeError, OSError) as e:
        print(f"hil cmd: error: --url {url!r}: cannot open LCM: {e}", file=sys.stderr)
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


# =====================================================================  console
@dataclass
class ConsoleModel:
    """Everything the console shows, updated from LCM messages."""

    status: Any = None              # ControllerStatus
    status_wall: float = 0.0
    telemetry: Any = None           # TelemetrySample
    truth: Any = None               # GroundTruth
    acks: list[str] = field(default_factory=list)
    steps: int = 4
    step_length: float = 0.0
    impulse_ns: float = 30.0
    push_duration_s: float = 0.1
    message: str = ""

    def note(self, text: str) -> None:
        self.acks.append(text)
        del self.acks[:-6]


KEYS_HELP = ("s stand  w walk  x stop  e/space E-STOP  c clear  arrows push  "
             "+/- impulse  [/] steps  r reset sim  t take lease  q quit")


def key_to_command(key: str, m: ConsoleModel) -> OperatorCommand | SimCommand | str | None:
    """The command of a key press ('quit' for q, None for unbound keys); parameter keys
    change the model and return None."""
    K = OperatorCommandKind
    push_dirs = {"KEY_LEFT": "left", "KEY_RIGHT": "right", "KEY_UP": "forward",
                 "KEY_DOWN": "backward", "h": "left", "l": "right", "k": "forward",
                 "j": "backward"}
    if key in ("q", "Q"):
        return "quit"
    if key == "s":
        return OperatorCommand(K.STAND)
    if key == "w":
        return OperatorCommand(K.WALK, steps=m.steps, step_length=m.step_length)
    if key == "x":
        return OperatorCommand(K.STOP)
    if key in ("e", " "):
        return OperatorCommand(K.ESTOP)
    if key == "c":
        return OperatorCommand(K.CLEAR)
    if key == "r":
        return SimCommand(SimCommandKind.RESET)
    if key == "t":
        return "take"
    if key in push_dirs:
        return OperatorCommand(K.PUSH, push=PushParams(m.impulse_ns, push_dirs[key],
                                                       m.push_duration_s))
    if key in ("+", "="):
        m.impulse_ns = min(LIMITS.impulse_max_ns, m.impulse_ns + 5.0)
    elif key == "-":
        m.impulse_ns = max(5.0, m.impulse_ns - 5.0)
    elif key == "]":
        m.steps = min(LIMITS.steps_max, m.steps + 1)
    elif key == "[":
        m.steps = max(0, m.steps - 1)
    return None


def _v(a, n=2) -> str:
    return "(" + ", ".join(f"{float(x):+.3f}" for x in list(a)[:n]) + ")"


def render_lines(m: ConsoleModel, now: float | None = None, width: int = 100) -> list[str]:
    """The console's text, one string per line (curses and --plain draw the same)."""
    now = time.monotonic() if now is None else now
    out = []
    st = m.status
    if st is None:
        out.append("controller: no status received yet (is `hil controller` running on this URL?)")
    else:
        age = now - m.status_wall
        stale = f"   [status {age:.1f} s old]" if age > 1.0 else ""
        out.append(f"state: {st.state.upper():9s} t={st.t:8.3f} s  tick {st.tick}{stale}")
        out.append(f"fault: {st.fault_reason or '-'}")
        out.append(f"last:  {st.last_transition or '-'}")
        lease = (f"held by {st.lease_operator or '?'} (lease {st.lease_id}, heartbeat "
                 f"{st.lease_age_s:.2f} s ago)" if st.lease_id else "nobody holds it")
        out.append(f"lease: {lease}; refused commands {st.commands_refused}, "
                   f"auth failures {st.auth_failures}, malformed CAN frames {st.frames_malformed}")
        lp = st.loop
        pct = 100.0 * lp.overruns / lp.ticks if lp.ticks else 0.0
        out.append(f"loop:  tick (read..LCM) p50 {lp.compute_us_p50:5.0f} us p99 {lp.compute_us_p99:5.0f}"
                   f"  max {lp.compute_us_max:6.0f} | lateness p99 {lp.lateness_us_p99:5.0f}"
                   f"  max {lp.lateness_us_max:6.0f} us | overruns {lp.overruns} ({pct:.2f} %)"
                   f" | telemetry drops {st.telemetry_drops}")
        worst = sorted(st.devices, key=lambda d: -d.age_ticks)[:3]
        dev = ", ".join(f"{d.name} age {d.age_ticks} missed {d.missed}" for d in worst)
        out.append(f"devices: {len(st.devices)}; oldest: {dev or '-'}")
    ts = m.telemetry
    if ts is not None:
        tel = ts.telemetry
        sup = {0: "double", 1: "left stance", 2: "right stance"}.get(tel.support, "?")
        out.append(f"gait:  phase {tel.phase} {sup:12s} step {tel.step_index}  "
                   f"steps completed {tel.steps_completed}")
        out.append(f"CP     {_v(tel.cp)}  ref {_v(tel.cp_ref)}  ZMP {_v(tel.zmp)}")
        out.append(f"cZMP   {_v(tel.czmp)}  raw {_v(tel.czmp_raw)}  dP {_v(tel.dp_czmp)}")
        out.append(f"adjust d_xi_eos {_v(tel.delta_xi_eos)}  d_t {tel.delta_t:+.3f} s  "
                   f"COM {_v(tel.com, 3)}")
    else:
        out.append("telemetry: none (the core runs only in STAND / WALK)")
    g = m.truth
    if g is not None:
        out.append(f"sim:   t={g.sim_time:.2f} s  fallen={'YES' if g.fallen else 'no'}  "
                   f"true CP {_v(g.cp)}  contacts L={int(g.contact_left)} R={int(g.contact_right)}")
    out.append(f"settings: walk {m.steps} steps x {m.step_length:g} m   push {m.impulse_ns:g} Ns"
               f" over {m.push_duration_s:g} s")
    out.append("acks:")
    out += [f"  {a}" for a in m.acks] or ["  -"]
    if m.message:
        out.append(m.message)
    out.append(KEYS_HELP)
    return [line[:width] for line in out]


class ConsoleLink:
    """LCM side of the console: subscriptions, the operator lease (taken at start,
    renewed from ``pump``) and non-blocking command sending."""

    HEARTBEAT_S = 0.1

    def __init__(self, lc, model: ConsoleModel, ack_timeout_s: float = 3.0,
                 hmac_key: bytes | None = None, operator: str | None = None):
        from lcmtypes.command_channel import CommandClient, MessageCollector
        from lcmtypes import codec
        from lcmtypes.hubo_lcm import command_ack_t
        self.lc, self.m, self.codec = lc, model, codec
        self._status = MessageCollector(lc, channels.STATUS, maxlen=1)
        self._tel = MessageCollector(lc, channels.TELEMETRY, maxlen=1)
        self._truth = MessageCollector(lc, channels.GROUND_TRUTH, maxlen=1)
        # stamping and signing only: the console never blocks on an ack
        self.client = CommandClient(lc, hmac_key=hmac_key, operator=operator)
        self.client.close()            # (its ack subscription: the console has its own)
        self._pending: dict[tuple[int, int], tuple[str, float]] = {}
        self._ack_t = command_ack_t
        self.ack_timeout_s = ack_timeout_s
        self._last_beat = -math.inf
        self.have_lease = False
        self._subs = [lc.subscribe(channels.OPERATOR_ACK, self._on_ack),
                      lc.subscribe(channels.SIM_ACK, self._on_ack)]

    def take(self) -> None:
        """Ask for the lease (a new random id); the ack says whether it was granted."""
        import secrets
        self.client.lease_id = secrets.randbits(62) + 1
        self.have_lease = False
        self.send(OperatorCommand(OperatorCommandKind.TAKE, lease_id=self.client.lease_id))

    def _on_ack(self, channel: str, data: bytes) -> None:
        try:
            a = self.codec.ack_from_lcm(self._ack_t.decode(data))
        except Exception:  # noqa: BLE001 - garbage on the ack channel
            return
        key = (a.lease_id, a.request_id)
        p = self._pending.pop(key, None)
        if p is None:
            if a.lease_id == self.client.lease_id and a.lease_id and not a.accepted:
                self.have_lease = False            # a refused heartbeat: the lease is gone
                self.m.note(f"lease lost: {a.reason} (t: take it again)")
            return
        if p[0] == "take":
            self.have_lease = a.accepted
        self.m.note(f"{p[0]}: {'accepted' if a.accepted else 'REFUSED'}"
                    + (f" - {a.reason}" if a.reason else ""))

    def send(self, cmd: OperatorCommand | SimCommand) -> None:
        try:
            cmd = self.client._stamp(cmd) if isinstance(cmd, OperatorCommand) else \
                dataclasses.replace(cmd, request_id=self.client.next_request_id())
            data = self.client._encode(cmd)
        except CommandError as e:
            self.m.note(f"not sent: {e}")
            return
        if isinstance(cmd, OperatorCommand):
            ch, name = channels.OPERATOR_COMMAND, cmd.command.value
            if cmd.push is not None:
                name += f" {cmd.push.impulse_ns:g} Ns {cmd.push.direction}"
            key = (cmd.lease_id, cmd.request_id)
        else:
            ch, name, key = channels.SIM_COMMAND, f"sim {cmd.command.value}", (0, cmd.request_id)
        self._pending[key] = (name, time.monotonic() + self.ack_timeout_s)
        if isinstance(cmd, OperatorCommand) and cmd.command is OperatorCommandKind.ESTOP:
            self.lc.publish(channels.ESTOP, data)      # its own channel first
        self.lc.publish(ch, data)

    def release(self) -> None:
        """Give the lease back (best effort: unanswered, it lapses by itself)."""
        if self.have_lease:
            self.send(OperatorCommand(OperatorCommandKind.RELEASE))
            self.have_lease = False

    def heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if self.have_lease and now - self._last_beat >= self.HEARTBEAT_S:
            self._last_beat = now
            self.client.heartbeat()

    def pump(self, timeout_ms: int) -> None:
        """Handle LCM for up to ``timeout_ms`` (then everything pending); renew the
        lease on the way."""
        end = time.monotonic() + timeout_ms / 1000.0
        while True:
            self.heartbeat_if_due()
            rem = int((end - time.monotonic()) * 1000)
            if self.lc.handle_timeout(max(0, rem)) <= 0:
                break
            if time.monotonic() >= end:
                for _ in range(1000):
                    if self.lc.handle_timeout(0) <= 0:
                        break
                break
        now = time.monotonic()
        if self._status.messages:
            self.m.status, self.m.status_wall = self._status.messages[-1], now
            self._status.messages.clear()
        if self._tel.messages:
            self.m.telemetry = self._tel.messages[-1]
            self._tel.messages.clear()
        if self._truth.messages:
            self.m.truth = self._truth.messages[-1]
            self._truth.messages.clear()
        self.heartbeat_if_due()
        for key, (name, deadline) in list(self._pending.items()):
            if now > deadline:
                del self._pending[key]
                self.m.note(f"{name}: no ack within {self.ack_timeout_s:g} s")


def console_main(argv: Sequence[str] | None = None, lc=None) -> int:
    ap = ArgParser(prog="hil console", description="interactive operator console "
                   "(live state, faults, CP / cZMP, loop timing; keys send commands)")
    ap.add_argument("--url", type=lcm_url_arg(1), default=None, help=f"LCM URL (default "
                    f"$LCM_DEFAULT_URL or {channels.DEFAULT_HIL_URL}; ttl at most 1)")
    ap.add_argument("--plain", action="store_true",
                    help="no curses: print the screen as text every --interval seconds")
    ap.add_argument("--interval", type=float_arg(0.0, 3600.0, "s", lo_open=True), default=1.0)
    ap.add_argument("--duration", type=float_arg(0.0, 1e6, "s", lo_open=True), default=None,
                    help="exit after this many seconds (default: until q / Ctrl-C)")
    ap.add_argument("--key", type=_key_file, default=None, metavar="FILE",
                    help="HMAC key file: sign the commands (controllers with lcm.hmac_key_file)")
    ap.add_argument("--observe", action="store_true",
                    help="watch only: do not take the operator lease")
    try:
        a = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as e:
        return EXIT_USAGE if e.code else 0
    try:
        lc = lc if lc is not None else _lcm(a.url)
    except (RuntimeError, OSError) as e:
        print(f"hil console: error: --url: cannot open LCM: {e}", file=sys.stderr)
        return EXIT_USAGE
    model = ConsoleModel()
    link = ConsoleLink(lc, model, hmac_key=a.key)
    if not a.observe:
        link.take()
    end = None if a.duration is None else time.monotonic() + a.duration
    if a.plain or not sys.stdout.isatty():
        try:
            while end is None or time.monotonic() < end:
                link.pump(int(1000 * min(a.interval, max(0.0, (end or math.inf) - time.monotonic()))))
                print("\n".join(render_lines(model)), flush=True)
                print("-" * 40, flush=True)
        except (KeyboardInterrupt, BrokenPipeError):
            try:
                sys.stdout = open(os.devnull, "w")   # no second error at exit
            except OSError:
                pass
        finally:
            link.release()
        return 0
    import curses

    def ui(scr) -> None:
        curses.curs_set(0)
        scr.nodelay(True)
        scr.keypad(True)
        while end is None or time.monotonic() < end:
            link.pump(50)
            while True:
                try:
                    key = scr.getkey()
                except curses.error:
                    break
                cmd = key_to_command(key, model)
                if cmd == "quit":
                    return
                if cmd == "take":
                    link.take()
                    continue
                if cmd is not None:
                    link.send(cmd)
            h, w = scr.getmaxyx()
            scr.erase()
            for i, line in enumerate(render_lines(model, width=max(10, w - 1))[:h]):
                attr = curses.A_BOLD if i == 0 or "FAULT" in line or "ESTOP" in line else 0
                try:
                    scr.addstr(i, 0, line, attr)
                except curses.error:
                    pass
            scr.refresh()

    try:
        curses.wrapper(ui)
    except KeyboardInterrupt:
        pass
    finally:
        link.release()
    return 0


if __name__ == "__main__":   # python -m hil.operator cmd|console ...
    _sub = sys.argv[1] if len(sys.argv) > 1 else ""
    if _sub == "cmd":
        sys.exit(cmd_main(sys.argv[2:]))
    if _sub == "console":
        sys.exit(console_main(sys.argv[2:]))
    print("usage: python -m hil.operator {cmd|console} ...", file=sys.stderr)
    sys.exit(EXIT_USAGE)
