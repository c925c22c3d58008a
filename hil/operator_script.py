"""Command scripts (``hil controller --script FILE``, and ``hil run``): a TOML list of
operator commands with triggers, fired in order, each when all of its triggers hold
(``at_s`` controller time, ``after_s`` after the previous entry, ``when_state`` [held
``for_s``], ``after_steps`` steps completed, ``swing`` foot swinging for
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

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from lcmtypes.messages import LIMITS, CommandError, OperatorCommand, OperatorCommandKind, PushParams
from robot.types import SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT

SCRIPT_COMMANDS = tuple(k.value for k in OperatorCommandKind) + ("shutdown",)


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
