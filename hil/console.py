"""``hil console``: the interactive operator console (curses; ``--plain``: text lines).

    hil console [--plain] [--duration S] [--lcm-url URL] [--observe]

Keys: s stand, w walk (N steps of the set length), x stop, e / space e-stop,
c clear, arrows push (left/right/forward/backward, the set impulse), + / - impulse
+-5 Ns, [ / ] steps -+1, r reset the fake robot, t take the lease again, q quit.
The console takes the operator lease when it starts and renews it while it runs
(``--observe``: watch only).
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

from robot.options import ArgParser, float_arg
from lcmtypes import channels
from lcmtypes.messages import (LIMITS, CommandError, OperatorCommand, OperatorCommandKind, PushParams,
                               SimCommand, SimCommandKind)

from hil import operator_client
from hil.operator_client import EXIT_USAGE, add_key, add_lcm_url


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
        mode = "   READ-ONLY (never enables)" if st.read_only else ""
        out.append(f"state: {st.state.upper():9s} t={st.t:8.3f} s  tick {st.tick}{mode}{stale}")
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
    add_lcm_url(ap)
    ap.add_argument("--plain", action="store_true",
                    help="no curses: print the screen as text every --interval seconds")
    ap.add_argument("--interval", type=float_arg(0.0, 3600.0, "s", lo_open=True), default=1.0)
    ap.add_argument("--duration", type=float_arg(0.0, 1e6, "s", lo_open=True), default=None,
                    help="exit after this many seconds (default: until q / Ctrl-C)")
    add_key(ap)
    ap.add_argument("--observe", action="store_true",
                    help="watch only: do not take the operator lease")
    try:
        a = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as e:
        return EXIT_USAGE if e.code else 0
    try:
        lc = lc if lc is not None else operator_client.open_lcm(a.lcm_url)
    except (RuntimeError, OSError) as e:
        print(f"hil console: error: --lcm-url: cannot open LCM: {e}", file=sys.stderr)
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
