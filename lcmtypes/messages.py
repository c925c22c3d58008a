"""Typed messages of the LCM interface (the wire forms are in ``hubo_lcm``; the
conversions and the wire validation are in :mod:`lcmtypes.codec`).

Telemetry itself is :class:`robot.types.Telemetry` (the control core's own
dataclass); what the core does not know (joint state, measured ankle torques,
loop timing) travels next to it, see :class:`TelemetrySample`.

Incoming commands are validated here (:meth:`OperatorCommand.validate`,
:meth:`SimCommand.validate`): an unknown command word, a NaN/inf or an
out-of-range number raises :class:`CommandError`, whose message names the field,
the value and the limit; the command receiver refuses the command with that
message as the ack's reason.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from robot.types import Gait, OperatorIntent, Telemetry


class CommandError(ValueError):
    """An invalid command. ``str(e)`` is ``"<field>=<value>: <limit>"``."""

    def __init__(self, field_name: str, value, limit: str):
        self.field = field_name
        self.value = value
        self.limit = limit
        super().__init__(f"{field_name}={value!r}: {limit}")


@dataclass(frozen=True)
class CommandLimits:
    """Admissible ranges of command parameters (what the console may ask for;
    the controller's configuration may be stricter)."""

    step_length_max_m: float = 0.35      # |step_length| <= this
    steps_max: int = 1000                 # 0 = walk until stop
    step_width_m: tuple[float, float] = (0.05, 0.50)   # when given (0 = configured)
    step_time_s: tuple[float, float] = (0.30, 3.00)    # when given (0 = configured)
    impulse_max_ns: float = 200.0         # push impulse in (0, max]
    push_duration_max_s: float = 1.0      # push duration in (0, max]
    block_height_max_m: float = 0.05      # terrain block height in [0, max]


LIMITS = CommandLimits()

INT64_MAX = 2**63 - 1


class OperatorCommandKind(str, enum.Enum):
    STAND = "stand"
    WALK = "walk"
    STOP = "stop"
    ESTOP = "estop"
    CLEAR = "clear"
    PUSH = "push"
    TAKE = "take"             # the operator lease (hil.operator_lease)
    RELEASE = "release"
    HEARTBEAT = "heartbeat"


LEASE_COMMANDS = frozenset({OperatorCommandKind.TAKE, OperatorCommandKind.RELEASE,
                            OperatorCommandKind.HEARTBEAT})
OPERATOR_NAME_MAX = 64


class SimCommandKind(str, enum.Enum):
    PUSH = "push"
    RESET = "reset"
    TERRAIN = "terrain"


# push directions, unit vectors in the world frame (x forward, y left)
PUSH_DIRECTIONS: dict[str, tuple[float, float]] = {
    "forward": (1.0, 0.0),
    "backward": (-1.0, 0.0),
    "left": (0.0, 1.0),
    "right": (0.0, -1.0),
}


def _kind(enum_cls, value, field_name: str):
    if isinstance(value, enum_cls):
        return value
    try:
        return enum_cls(str(value).strip().lower())
    except ValueError:
        words = "|".join(k.value for k in enum_cls)
        raise CommandError(field_name, value, f"unknown command, expected one of {words}") from None


def _finite(field_name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise CommandError(field_name, value, "must be a number") from None
    if not math.isfinite(v):
        raise CommandError(field_name, value, "must be finite (no NaN/inf)")
    return v


def _in_range(field_name: str, value, lo: float, hi: float, unit: str,
              lo_open: bool = False, hi_open: bool = False) -> float:
    v = _finite(field_name, value)
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if below or above:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise CommandError(field_name, value, f"must be in {lb}{lo:g}, {hi:g}{rb} {unit}")
    return v


def _int_in_range(field_name: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and math.isfinite(value) and value == int(value):
            value = int(value)
        else:
            raise CommandError(field_name, value, "must be an integer")
    v = int(value)
    if not lo <= v <= hi:
        raise CommandError(field_name, value, f"must be in [{lo}, {hi}]")
    return v


@dataclass(frozen=True)
class PushParams:
    impulse_ns: float            # N*s
    direction: str = "forward"   # key of PUSH_DIRECTIONS
    duration_s: float = 0.1      # s; the force is impulse_ns / duration_s

    def validated(self, limits: CommandLimits = LIMITS, prefix: str = "") -> "PushParams":
        imp = _in_range(prefix + "impulse_ns", self.impulse_ns, 0.0, limits.impulse_max_ns,
                        "N*s", lo_open=True)
        dur = _in_range(prefix + "duration_s", self.duration_s, 0.0,
                        limits.push_duration_max_s, "s", lo_open=True)
        d = str(self.direction).strip().lower()
        if d not in PUSH_DIRECTIONS:
            raise CommandError(prefix + "direction", self.direction,
                               "expected one of " + "|".join(PUSH_DIRECTIONS))
        return PushParams(imp, d, dur)

    def direction_vector(self) -> np.ndarray:
        """Unit vector (2,) of the push in the world frame."""
        return np.array(PUSH_DIRECTIONS[self.direction])

    def force_n(self) -> float:
        return self.impulse_ns / self.duration_s


@dataclass
class OperatorCommand:
    """Operator console -> controller."""

    command: OperatorCommandKind
    request_id: int = 0
    steps: int = 0                      # walk: 0 = until stop
    step_length: float = 0.0            # walk: m
    step_width: float | None = None     # walk: m, None = configured
    step_time: float | None = None      # walk: s, None = configured
    push: PushParams | None = None      # push only
    lease_id: int = 0                   # the operator lease (0 = none: estop only)
    operator: str = ""                  # who sent it (user@host)

    def validate(self, limits: CommandLimits = LIMITS) -> "OperatorCommand":
        """Return a normalised copy; raise :class:`CommandError` if invalid."""
        kind = _kind(OperatorCommandKind, self.command, "command")
        rid = _int_in_range("request_id", self.request_id, -INT64_MAX - 1, INT64_MAX)
        lease = _int_in_range("lease_id", self.lease_id, 0, INT64_MAX)
        who = self.operator if isinstance(self.operator, str) else None
        if who is None or len(who) > OPERATOR_NAME_MAX or not who.isprintable():
            raise CommandError("operator_name", self.operator,
                               f"must be printable text of at most {OPERATOR_NAME_MAX} characters")
        steps = _int_in_range("steps", self.steps, 0, limits.steps_max)
        sl = _in_range("step_length", self.step_length, -limits.step_length_max_m,
                       limits.step_length_max_m, "m")
        sw = st = None
        if self.step_width is not None:
            sw = _in_range("step_width", self.step_width, *limits.step_width_m, "m")
        if self.step_time is not None:
            st = _in_range("step_time", self.step_time, *limits.step_time_s, "s")
        push = None
        if kind is OperatorCommandKind.PUSH:
            if self.push is None:
                raise CommandError("impulse_ns", None, "a push needs impulse_ns, direction, duration_s")
            push = self.push.validated(limits)
        return OperatorCommand(kind, rid, steps, sl, sw, st, push, lease, who)

    def to_intent(self) -> OperatorIntent | None:
        """The control core's view of stand / walk / stop; None for the others
        (estop, clear, push are handled by the state machine / simulator)."""
        if self.command is OperatorCommandKind.STAND:
            return OperatorIntent(gait=Gait.STAND)
        if self.command is OperatorCommandKind.WALK:
            return OperatorIntent(gait=Gait.WALK, steps=self.steps, step_length=self.step_length,
                                  step_width=self.step_width, step_time=self.step_time)
        if self.command is OperatorCommandKind.STOP:
            return OperatorIntent(gait=Gait.WALK, stop=True)
        return None


@dataclass
class CommandAck:
    request_id: int
    accepted: bool
    reason: str = ""
    lease_id: int = 0


@dataclass
class SimCommand:
    """Operator / test harness -> simulator."""

    command: SimCommandKind
    request_id: int = 0
    push: PushParams | None = None      # push only
    terrain_seed: int = 0               # terrain only
    block_height: float = 0.0           # terrain only, m

    def validate(self, limits: CommandLimits = LIMITS) -> "SimCommand":
        kind = _kind(SimCommandKind, self.command, "command")
        rid = _int_in_range("request_id", self.request_id, -INT64_MAX - 1, INT64_MAX)
        seed = _int_in_range("terrain_seed", self.terrain_seed, -INT64_MAX - 1, INT64_MAX)
        bh = _in_range("block_height", self.block_height, 0.0, limits.block_height_max_m, "m")
        push = None
        if kind is SimCommandKind.PUSH:
            if self.push is None:
                raise CommandError("impulse_ns", None, "a push needs impulse_ns, direction, duration_s")
            push = self.push.validated(limits)
        return SimCommand(kind, rid, push, seed, bh)


@dataclass
class GroundTruth:
    sim_time: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    com_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    contact_left: bool = False
    contact_right: bool = False
    fallen: bool = False


class ControllerState(enum.IntEnum):
    """Coarse state codes (controller_status_t.STATE_*); the status also carries
    the state machine's own state name."""

    UNKNOWN = -1
    INIT = 0
    IDLE = 1
    STAND = 2
    WALK = 3
    STOPPING = 4
    FAULT = 5
    ESTOP = 6

    @classmethod
    def from_name(cls, name: str) -> "ControllerState":
        try:
            return cls[str(name).strip().upper()]
        except KeyError:
            return cls.UNKNOWN


@dataclass
class DeviceHealth:
    name: str
    age_ticks: int = 0        # ticks since the last fresh sample
    missed: int = 0           # cumulative missed samples
    error_frames: int = 0     # cumulative CAN error frames
    conflicts: int = 0        # frames of a second sender on the device's ids


@dataclass
class LoopStats:
    ticks: int = 0
    compute_us_p50: float = 0.0
    compute_us_p99: float = 0.0
    compute_us_max: float = 0.0
    lateness_us_p99: float = 0.0
    lateness_us_max: float = 0.0
    overruns: int = 0

    @classmethod
    def from_samples(cls, compute_us, lateness_us, overruns: int = 0) -> "LoopStats":
        c = np.asarray(compute_us, float).ravel()
        lt = np.asarray(lateness_us, float).ravel()
        if c.size == 0:
            return cls(overruns=int(overruns))
        p50, p99 = np.percentile(c, [50, 99])
        lp99 = float(np.percentile(lt, 99)) if lt.size else 0.0
        return cls(int(c.size), float(p50), float(p99), float(c.max()), lp99,
                   float(lt.max()) if lt.size else 0.0, int(overruns))


@dataclass
class ControllerStatus:
    state: str = "init"
    state_code: ControllerState | None = None   # None = derived from ``state``
    fault_reason: str = ""
    devices: list[DeviceHealth] = field(default_factory=list)
    loop: LoopStats = field(default_factory=LoopStats)
    t: float = 0.0
    tick: int = 0
    telemetry_drops: int = 0
    frames_malformed: int = 0       # CAN frames dropped at the transport boundary
    lease_id: int = 0               # 0 = no operator holds the lease
    lease_operator: str = ""
    lease_age_s: float = 0.0
    commands_refused: int = 0
    auth_failures: int = 0
    last_transition: str = ""
    read_only: bool = False         # hil controller --read-only: never enables


@dataclass
class LoopTiming:
    """Timing of one tick (what the loop records)."""

    lateness_us: float = 0.0
    compute_us: float = 0.0
    overruns: int = 0          # cumulative


@dataclass
class TelemetrySample:
    """A decoded controller_telemetry_t."""

    telemetry: Telemetry
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    ankle_tau_meas: np.ndarray
    timing: LoopTiming
    tick: int = 0
    seq: int = 0
    utime: int = 0
