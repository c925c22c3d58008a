"""The controller process's state machine: pure logic, no I/O (the loop in
``hil.controller_process`` feeds it and acts on what it says).

States and transitions (every transition is logged with tick, time and reason)::

    INIT ──all devices fresh for init_fresh_ticks, no latched fault,──► READY
         │ then stop_cycles ticks of safe commands sent
         └─init_timeout_s without that──────────────────────────────► FAULT
    READY ──stand (also queued in INIT, or auto_stand)──────────────► STAND
    STAND ──walk──► WALK ──stop──► STOPPING ──plan back to stand──► STAND
                    WALK ─────────────plan back to stand (N steps)──► STAND
    any (but SHUTDOWN/DAMPING) ──estop──► ESTOP      (e-stop frame on every bus)
    any (but ESTOP/SHUTDOWN/DAMPING) ──safety fault──► FAULT   (first reason kept)
    FAULT / ESTOP ──clear (operator only)──► INIT    (CLEAR_FAULT to every driver)
    any ──SIGINT/SIGTERM/exception──► SHUTDOWN ──stop_cycles ticks──► DAMPING
        ──every driver reports DAMPING, or shutdown_timeout_s──► EXIT

Only STAND, WALK and STOPPING run the control core (``output == CONTROL``); every
other state sends the safe state (``JointCommands.safe()``: damping, zero torque).
STAND is reachable only from READY, READY only after the stop cycles: the motors
are enabled (IMPEDANCE) only after ``stop_cycles`` safe ticks.

Read-only (``read_only=True``, ``hil controller --read-only``): the machine never
leaves the safe states. READY is the end of INIT (``auto_stand`` and a queued stand
do not apply); stand, walk and push are refused with the reason ``READ_ONLY``;
e-stop, clear (back to INIT, which is safe) and stop are decided as usual.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Callable

from robot.types import Gait, OperatorIntent
from lcmtypes.messages import ControllerState, OperatorCommand, OperatorCommandKind as K


class State(str, enum.Enum):
    INIT = "init"
    READY = "ready"
    STAND = "stand"
    WALK = "walk"
    STOPPING = "stopping"
    FAULT = "fault"
    ESTOP = "estop"
    SHUTDOWN = "shutdown"
    DAMPING = "damping"
    EXIT = "exit"


# coarse codes of controller_status_t (the status also carries the exact name)
STATE_CODES = {
    State.INIT: ControllerState.INIT, State.READY: ControllerState.IDLE,
    State.STAND: ControllerState.STAND, State.WALK: ControllerState.WALK,
    State.STOPPING: ControllerState.STOPPING, State.FAULT: ControllerState.FAULT,
    State.ESTOP: ControllerState.ESTOP, State.SHUTDOWN: ControllerState.STOPPING,
    State.DAMPING: ControllerState.IDLE, State.EXIT: ControllerState.IDLE,
}

CONTROL_STATES = frozenset({State.STAND, State.WALK, State.STOPPING})
# states in which the devices are expected fresh and fault-free (after INIT)
MONITORED_STATES = frozenset({State.READY, State.STAND, State.WALK, State.STOPPING})


READ_ONLY = "read-only mode"      # the reason every enabling command is refused with
ENABLING_COMMANDS = frozenset({K.STAND, K.WALK, K.PUSH})   # refused in read-only mode


class Output(enum.Enum):
    SAFE = "safe"          # JointCommands.safe()
    CONTROL = "control"    # WalkingController.step(sensors, intent)


@dataclass(frozen=True)
class StateMachineSpec:
    stop_cycles: int = 10              # safe ticks before enabling and before exit (1..10000)
    init_timeout_s: float = 5.0        # INIT: devices healthy within this, else FAULT
    init_fresh_ticks: int = 5          # INIT: consecutive all-fresh ticks required
    clear_timeout_on_init: bool = True  # INIT: clear latched watchdog TIMEOUTs (a previous
    #                                    session's exit), never other faults
    clear_grace_ticks: int = 25        # INIT: after a CLEAR_FAULT, wait this long for it
    auto_stand: bool = False           # READY -> STAND without a command
    read_only: bool = False            # never enable (as hil controller --read-only)
    shutdown_timeout_s: float = 1.0    # DAMPING: wait this long for every driver to confirm


@dataclass(frozen=True)
class Transition:
    tick: int
    t: float
    src: State
    dst: State
    reason: str

    def __str__(self) -> str:
        return (f"[tick {self.tick} t={self.t:.3f}] {self.src.name} -> {self.dst.name}: "
                f"{self.reason}")


@dataclass
class Decision:
    """The answer to an operator command."""

    accepted: bool
    reason: str = ""
    estop_frame: bool = False         # send the CAN e-stop now
    clear_faults: bool = False        # send CLEAR_FAULT to every driver now
    forward_push: bool = False        # forward to the simulator


@dataclass
class InitAction:
    clear: tuple[str, ...] = ()       # joints to send CLEAR_FAULT to


class StateMachine:
    def __init__(self, spec: StateMachineSpec, rate_hz: float, *,
                 sim_commands: bool = True, read_only: bool = False,
                 log: Callable[[Transition], None] | None = None):
        self.spec = spec
        self.rate_hz = rate_hz
        self.sim_commands = sim_commands
        self.read_only = read_only
        self._log = log
        self.state = State.INIT           # (sets output / monitored, asked every tick)
        self.fault_reason = ""
        self.transitions: list[Transition] = []
        self.extra_faults: list[str] = []   # reasons seen while already faulted
        self.tick = 0
        self.t = 0.0
        self._entered = 0                 # tick the current state was entered
        self.entered_t = 0.0              # controller time the current state was entered
        self._fresh_run = 0
        self._stop_sent = 0
        self._stand_queued = False
        self._clear_tick: int | None = None
        self._clear_pending_all = False
        self._walk: OperatorIntent | None = None
        self._stop_pulse = False
        self.controller_reset = True      # the core must re-initialise before its next step
        self.walk_started = False
        self._damping_since: int | None = None

    # ------------------------------------------------------------ helpers
    @property
    def state(self) -> State:
        return self._state

    @state.setter
    def state(self, s: State) -> None:
        self._state = s
        self._output = Output.CONTROL if s in CONTROL_STATES else Output.SAFE
        self._monitored = s in MONITORED_STATES
        self._done = s is State.EXIT

    @property
    def output(self) -> Output:
        return self._output

    @property
    def monitored(self) -> bool:
        return self._monitored

    @property
    def state_code(self) -> ControllerState:
        return STATE_CODES[self.state]

    @property
    def done(self) -> bool:
        return self._done

    def ticks_in_state(self) -> int:
        return self.tick - self._entered

    def begin_tick(self, tick: int, t: float) -> None:
        self.tick, self.t = tick, t

    def _go(self, dst: State, reason: str) -> None:
        src = self.state
        if dst is src:
            return
        if self.read_only and dst in CONTROL_STATES:   # unreachable: the commands are refused
            raise RuntimeError(f"{READ_ONLY}: refusing {src.name} -> {dst.name} ({reason})")
        tr = Transition(self.tick, self.t, src, dst, reason)
        self.transitions.append(tr)
        self.state = dst
        self._entered = self.tick
        self.entered_t = self.t
        if dst is State.INIT:
            self._fresh_run = 0
            self._stop_sent = 0
            self.controller_reset = True
        if dst in (State.STAND,) and src is State.READY:
            self.controller_reset = True
        if self._log is not None:
            self._log(tr)

    # ------------------------------------------------------------ operator
    def command(self, cmd: OperatorCommand) -> Decision:
        """Decide on a validated operator command (accepted, or refused with why)."""
        s = self.state
        k = cmd.command
        if s in (State.SHUTDOWN, State.DAMPING, State.EXIT):
            if k is K.ESTOP:
                return Decision(True, "e-stop frame sent; shutting down", estop_frame=True)
            return Decision(False, f"{k.value} refused: the controller is shutting down "
                                   f"(state {s.value})")
        if k is K.ESTOP:
            self._go(State.ESTOP, "operator e-stop")
            self._stand_queued = False
            self._walk = None
            return Decision(True, "", estop_frame=True)
        if k is K.CLEAR:
            if s not in (State.FAULT, State.ESTOP):
                return Decision(False, f"clear refused: nothing to clear (state {s.value})")
            why = self.fault_reason if s is State.FAULT else "e-stop"
            self.fault_reason = ""
            self.extra_faults.clear()
            self._clear_tick = self.tick
            self._go(State.INIT, f"operator clear (was: {why})")
            return Decision(True, "", clear_faults=True)
        if self.read_only and k in ENABLING_COMMANDS:
            return Decision(False, f"{k.value} refused: {READ_ONLY} (hil controller "
                                   "--read-only never enables the motors)")
        if k is K.PUSH:
            if not self.sim_commands:
                return Decision(False, "push refused: sim commands are disabled on this "
                                       "robot (lcm.sim_commands = false)")
            return Decision(True, "", forward_push=True)
        if s in (State.FAULT, State.ESTOP):
            detail = self.fault_reason if s is State.FAULT else "e-stop latched"
            return Decision(False, f"{k.value} refused in {s.value.upper()} ({detail}); "
                                   "send clear first")
        if k is K.STAND:
            return self._stand(s)
        if k is K.WALK:
            return self._walk_command(s, cmd)
        if k is K.STOP:
            return self._stop(s)
        return Decision(False, f"unknown command {k!r}")  # pragma: no cover

    def _stand(self, s: State) -> Decision:
        if s is State.INIT:
            self._stand_queued = True
            return Decision(True, "queued: stands when READY")
        if s is State.READY:
            self._go(State.STAND, "operator stand")
            return Decision(True, "")
        if s is State.STAND:
            return Decision(True, "already standing")
        return Decision(False, f"stand refused while {s.value}: send stop (the robot "
                               "finishes its step and stands)")

    def _walk_command(self, s: State, cmd: OperatorCommand) -> Decision:
        if s is State.STAND:
            self._walk = OperatorIntent(Gait.WALK, cmd.steps, cmd.step_length,
                                        cmd.step_width, cmd.step_time)
            self.walk_started = False
            self._go(State.WALK, f"operator walk (steps {cmd.steps or 'until stop'}, "
                                 f"step length {cmd.step_length:g} m)")
            return Decision(True, "")
        if s in (State.WALK, State.STOPPING):
            return Decision(False, f"walk refused: already {s.value}")
        return Decision(False, f"walk refused in {s.value.upper()}: send stand first")

    def _stop(self, s: State) -> Decision:
        if s is State.WALK:
            self._stop_pulse = True
            self._go(State.STOPPING, "operator stop")
            return Decision(True, "")
        if s is State.STOPPING:
            return Decision(True, "already stopping")
        if s is State.STAND:
            return Decision(True, "already standing")
        return Decision(False, f"stop refused in {s.value.upper()}: not walking")

    # ------------------------------------------------------------ faults
    def fault(self, reason: str) -> bool:
        """A safety fault; returns True if it changed the state to FAULT."""
        if self.state in (State.FAULT, State.ESTOP, State.SHUTDOWN, State.DAMPING, State.EXIT):
            if self.state is State.FAULT and reason != self.fault_reason \
                    and reason not in self.extra_faults and len(self.extra_faults) < 16:
                self.extra_faults.append(reason)
            return False
        self.fault_reason = reason
        self._stand_queued = False
        self._walk = None
        self._go(State.FAULT, reason)
        return True

    def lease_lost(self, reason: str, action: str = "stop") -> bool:
        """The operator's lease expired (or was released) while the robot walks: the
        dead-man. ``action`` "stop": finish the step and stand (STOPPING); "damping":
        FAULT (safe commands at once). Standing, nothing changes. True if the state
        changed."""
        if self.state is State.WALK and action == "stop":
            self._stop_pulse = True
            self._go(State.STOPPING, reason)
            return True
        if self.state in (State.WALK, State.STOPPING) and action == "damping":
            return self.fault(reason)
        return False

    def shutdown(self, reason: str) -> None:
        if self.state in (State.SHUTDOWN, State.DAMPING, State.EXIT):
            return
        self._stop_sent = 0
        self._go(State.SHUTDOWN, reason)

    # ------------------------------------------------------------ per tick
    def update_init(self, all_fresh: bool, latched: dict[str, str],
                    missing: tuple[str, ...] = ()) -> InitAction:
        """INIT progress. ``latched``: joint -> fault name of latched driver faults;
        ``missing``: devices without a fresh sample this tick (for the timeout reason)."""
        act = InitAction()
        if self.state is not State.INIT:
            return act
        sp = self.spec
        elapsed = self.ticks_in_state()
        in_grace = self._clear_tick is not None and \
            self.tick - self._clear_tick <= sp.clear_grace_ticks
        if latched:
            self._fresh_run = 0
            self._stop_sent = 0
            if not in_grace:
                only_timeout = all(v == "TIMEOUT" for v in latched.values())
                if only_timeout and sp.clear_timeout_on_init:
                    act.clear = tuple(sorted(latched))
                    self._clear_tick = self.tick
                else:
                    desc = ", ".join(f"{j}={f}" for j, f in sorted(latched.items()))
                    self.fault(f"driver fault latched: {desc}")
                    return act
        elif all_fresh:
            self._fresh_run += 1
        else:
            self._fresh_run = 0
            self._stop_sent = 0
        if self._fresh_run >= sp.init_fresh_ticks:
            if self._stop_sent >= sp.stop_cycles:   # sent in the previous ticks
                self._go(State.READY, f"all devices fresh and fault-free, "
                                      f"{self._stop_sent} stop cycles sent"
                         + (f" ({READ_ONLY}: stays READY, never enables)"
                            if self.read_only else ""))
                self._clear_tick = None
                if (self._stand_queued or sp.auto_stand) and not self.read_only:
                    why = "queued stand" if self._stand_queued else "auto_stand"
                    self._stand_queued = False
                    self._go(State.STAND, why)
                return act
            self._stop_sent += 1            # this tick's safe command is a stop cycle
        if elapsed >= sp.init_timeout_s * self.rate_hz and self.state is State.INIT:
            if latched:
                desc = ", ".join(f"{j}={f}" for j, f in sorted(latched.items()))
                self.fault(f"init: driver faults still latched after "
                           f"{sp.init_timeout_s:g} s: {desc}")
            else:
                who = ", ".join(missing[:6]) + (" ..." if len(missing) > 6 else "")
                self.fault(f"init: devices not fresh within {sp.init_timeout_s:g} s"
                           + (f": {who}" if who else ""))
        return act

    def take_intent(self) -> OperatorIntent:
        """The core's intent for this tick (a stop is a one-tick pulse)."""
        state = self._state                 # (per tick: the attribute, not the property)
        if state is State.STAND:
            return _STAND
        if (state is State.WALK or state is State.STOPPING) and self._walk is not None:
            w = self._walk
            stop = self._stop_pulse
            self._stop_pulse = False
            if not stop:
                return w
            return OperatorIntent(w.gait, w.steps, w.step_length, w.step_width, w.step_time,
                                  stop=True, first_swing=w.first_swing)
        return _STAND

    def after_control(self, walking: bool) -> None:
        """After the core's step: WALK/STOPPING end when the plan is back to stand."""
        state = self._state
        if state is State.WALK or state is State.STOPPING:
            if walking:
                self.walk_started = True
            elif self.walk_started:
                why = "stop completed" if self.state is State.STOPPING else "walk completed"
                self._walk = None
                self._go(State.STAND, why)
        self.controller_reset = False

    def force_exit(self, reason: str) -> None:
        """End a SHUTDOWN / DAMPING that takes too long in wall-clock time (e.g. the
        robot stopped answering: every tick then waits for the full receive deadline)."""
        if self.state in (State.SHUTDOWN, State.DAMPING):
            self._go(State.EXIT, reason)

    def update_shutdown(self, all_damping: bool) -> None:
        """Before this tick's write. SHUTDOWN: count stop cycles (this tick's safe
        command is one); DAMPING: wait for the drivers to confirm, bounded."""
        if self.state is State.SHUTDOWN:
            if self._stop_sent >= self.spec.stop_cycles:   # sent in the previous ticks
                self._go(State.DAMPING, f"{self._stop_sent} stop cycles sent")
            else:
                self._stop_sent += 1        # this tick's safe command is a stop cycle
        elif self.state is State.DAMPING:
            if all_damping:
                self._go(State.EXIT, "every driver reports DAMPING")
            elif self.ticks_in_state() >= self.spec.shutdown_timeout_s * self.rate_hz:
                self._go(State.EXIT, f"drivers did not all confirm DAMPING within "
                                     f"{self.spec.shutdown_timeout_s:g} s")


_STAND = OperatorIntent(Gait.STAND)
