"""The controller process's state machine, pure (no I/O): transitions, refusals,
stop cycles before enabling and before exit, faults latched until clear."""
from __future__ import annotations

import pytest

from robot.types import Gait
from hil.state_machine import Output, State, StateMachine, StateMachineSpec
from lcmtypes.messages import ControllerState, OperatorCommand, OperatorCommandKind as K, PushParams

pytestmark = pytest.mark.timeout(30)
RATE = 500.0


def sm(**kw) -> StateMachine:
    spec = StateMachineSpec(**{"stop_cycles": 3, "init_fresh_ticks": 2, "init_timeout_s": 0.1,
                               **kw})
    return StateMachine(spec, RATE)


class Driver:
    """Feeds a state machine tick by tick like the loop does."""

    def __init__(self, m: StateMachine):
        self.m = m
        self.k = 0
        self.outputs: list[Output] = []

    def tick(self, fresh=True, latched=None, walking=False, damping=True):
        m = self.m
        m.begin_tick(self.k, self.k / RATE)
        if m.state is State.INIT:
            act = m.update_init(fresh, latched or {}, () if fresh else ("imu",))
        else:
            act = None
        if m.state in (State.SHUTDOWN, State.DAMPING):
            m.update_shutdown(damping)
        out = m.output
        if out is Output.CONTROL:
            m.take_intent()
            m.after_control(walking)
        self.outputs.append(out)
        self.k += 1
        return act

    def to_ready(self):
        for _ in range(100):
            if self.m.state is State.READY:
                return
            self.tick()
        raise AssertionError(f"not READY: {self.m.state}")


def cmd(kind: K, **kw) -> OperatorCommand:
    return OperatorCommand(kind, **kw)


def names(m: StateMachine) -> list[tuple[str, str]]:
    return [(t.src.name, t.dst.name) for t in m.transitions]


def test_init_needs_fresh_devices_then_stop_cycles_before_ready():
    m = sm()
    d = Driver(m)
    d.tick(fresh=False)
    d.tick(fresh=True)
    d.tick(fresh=False)        # a stale tick restarts the count
    assert m.state is State.INIT
    for _ in range(4):         # 2 fresh ticks (the 2nd is the first of 3 stop cycles), 2 more
        d.tick()
    assert m.state is State.INIT
    d.tick()
    assert m.state is State.READY
    assert "3 stop cycles sent" in m.transitions[-1].reason
    # every tick so far sent the safe state
    assert all(o is Output.SAFE for o in d.outputs)


def test_motors_enabled_only_after_the_stop_cycles_even_with_a_queued_stand():
    m = sm(stop_cycles=4)
    d = Driver(m)
    dec = m.command(cmd(K.STAND))
    assert dec.accepted and "queued" in dec.reason
    for _ in range(40):
        d.tick()
        if m.state is State.STAND:
            break
    assert names(m) == [("INIT", "READY"), ("READY", "STAND")]
    first_control = d.outputs.index(Output.CONTROL)
    # a fresh tick, then 4 stop cycles (the 2nd fresh tick is the first), all safe
    assert first_control == 1 + 4
    assert all(o is Output.SAFE for o in d.outputs[:first_control])


def test_stand_walk_stop_stand_sequence_and_intents():
    m = sm()
    d = Driver(m)
    d.to_ready()
    assert m.command(cmd(K.STAND)).accepted and m.state is State.STAND
    assert m.take_intent().gait == Gait.STAND
    assert m.command(cmd(K.WALK, steps=0, step_length=0.1)).accepted
    assert m.state is State.WALK
    d.tick(walking=True)
    assert m.command(cmd(K.STOP)).accepted and m.state is State.STOPPING
    i1 = m.take_intent()
    i2 = m.take_intent()
    assert i1.gait == Gait.WALK and i1.stop and i1.step_length == 0.1
    assert not i2.stop                      # the stop is a one-tick pulse
    d.tick(walking=True)
    assert m.state is State.STOPPING
    d.tick(walking=False)                   # the plan is back to stand
    assert m.state is State.STAND
    assert names(m)[-3:] == [("STAND", "WALK"), ("WALK", "STOPPING"), ("STOPPING", "STAND")]
    assert m.state_code is ControllerState.STAND


def test_walk_with_n_steps_ends_in_stand_by_itself():
    m = sm()
    d = Driver(m)
    d.to_ready()
    m.command(cmd(K.STAND))
    m.command(cmd(K.WALK, steps=2))
    d.tick(walking=False)                   # not started yet: stays WALK
    assert m.state is State.WALK
    d.tick(walking=True)
    d.tick(walking=False)
    assert m.state is State.STAND and m.transitions[-1].reason == "walk completed"


@pytest.mark.parametrize("state,kind,ok,words", [
    ("ready", K.WALK, False, "send stand first"),
    ("ready", K.STOP, False, "not walking"),
    ("ready", K.CLEAR, False, "nothing to clear"),
    ("stand", K.WALK, True, ""),
    ("stand", K.STAND, True, "already standing"),
    ("stand", K.STOP, True, "already standing"),
    ("walk", K.WALK, False, "already walk"),
    ("walk", K.STAND, False, "send stop"),
    ("fault", K.WALK, False, "FAULT"),
    ("fault", K.STAND, False, "send clear first"),
    ("fault", K.STOP, False, "FAULT"),
    ("fault", K.CLEAR, True, ""),
    ("estop", K.WALK, False, "ESTOP"),
    ("estop", K.CLEAR, True, ""),
    ("shutdown", K.STAND, False, "shutting down"),
])
def test_command_table(state, kind, ok, words):
    m = sm()
    d = Driver(m)
    d.to_ready()
    if state in ("stand", "walk"):
        m.command(cmd(K.STAND))
    if state == "walk":
        m.command(cmd(K.WALK))
    if state == "fault":
        m.fault("test fault")
    if state == "estop":
        m.command(cmd(K.ESTOP))
    if state == "shutdown":
        m.shutdown("test")
    dec = m.command(cmd(kind))
    assert dec.accepted is ok, dec
    assert words in dec.reason


def test_walk_refused_in_fault_names_the_fault():
    m = sm()
    Driver(m).to_ready()
    m.fault("stale device: imu (6 ticks)")
    dec = m.command(cmd(K.WALK, steps=3))
    assert not dec.accepted
    assert "FAULT" in dec.reason and "stale device: imu" in dec.reason


def test_fault_is_latched_first_reason_kept_and_cleared_only_by_clear():
    m = sm()
    d = Driver(m)
    d.to_ready()
    m.command(cmd(K.STAND))
    assert m.fault("fall: IMU tilt 0.9 rad")
    assert not m.fault("stale device: imu")          # already faulted
    assert m.fault_reason == "fall: IMU tilt 0.9 rad"
    assert m.extra_faults == ["stale device: imu"]
    for _ in range(50):
        d.tick()
    assert m.state is State.FAULT and m.output is Output.SAFE
    dec = m.command(cmd(K.CLEAR))
    assert dec.accepted and dec.clear_faults
    assert m.state is State.INIT and m.fault_reason == ""
    assert "was: fall" in m.transitions[-1].reason


def test_estop_from_anywhere_and_clear_back_through_init():
    for setup in ("init", "ready", "stand", "walk", "fault"):
        m = sm()
        d = Driver(m)
        if setup != "init":
            d.to_ready()
        if setup in ("stand", "walk"):
            m.command(cmd(K.STAND))
        if setup == "walk":
            m.command(cmd(K.WALK))
        if setup == "fault":
            m.fault("x")
        dec = m.command(cmd(K.ESTOP))
        assert dec.accepted and dec.estop_frame, setup
        assert m.state is State.ESTOP and m.output is Output.SAFE
        assert m.command(cmd(K.CLEAR)).accepted
        assert m.state is State.INIT
        d.to_ready()


def test_push_forwarded_in_any_state_unless_disabled():
    p = PushParams(30.0, "left", 0.1)
    m = sm()
    Driver(m).to_ready()
    m.fault("x")
    dec = m.command(cmd(K.PUSH, push=p))
    assert dec.accepted and dec.forward_push
    m2 = StateMachine(StateMachineSpec(), RATE, sim_commands=False)
    dec2 = m2.command(cmd(K.PUSH, push=p))
    assert not dec2.accepted and "sim_commands" in dec2.reason


def test_init_timeout_names_missing_devices():
    m = sm(init_timeout_s=0.02)       # 10 ticks
    d = Driver(m)
    for _ in range(12):
        d.tick(fresh=False)
    assert m.state is State.FAULT
    assert "not fresh within 0.02 s" in m.fault_reason and "imu" in m.fault_reason


def test_init_clears_only_watchdog_timeouts():
    m = sm(clear_grace_ticks=5)
    d = Driver(m)
    act = d.tick(latched={"l_knee": "TIMEOUT"})
    assert act.clear == ("l_knee",)
    act = d.tick(latched={"l_knee": "TIMEOUT"})    # within the grace: wait, no resend
    assert act.clear == () and m.state is State.INIT
    d.to_ready()
    m2 = sm()
    Driver(m2).tick(latched={"r_knee": "OVER_CURRENT"})
    assert m2.state is State.FAULT and "r_knee=OVER_CURRENT" in m2.fault_reason


def test_operator_clear_gives_latched_faults_a_grace_period():
    m = sm(clear_grace_ticks=5)
    d = Driver(m)
    d.to_ready()
    m.command(cmd(K.ESTOP))
    m.command(cmd(K.CLEAR))
    for _ in range(3):                  # the drivers still report ESTOP for a few ticks
        d.tick(latched={"l_knee": "ESTOP"})
    assert m.state is State.INIT
    d.to_ready()


def test_shutdown_sends_stop_cycles_then_waits_for_damping_bounded():
    m = sm(stop_cycles=4, shutdown_timeout_s=0.01)
    d = Driver(m)
    d.to_ready()
    m.command(cmd(K.STAND))
    d.tick()
    m.shutdown("signal SIGTERM")
    n0 = len(d.outputs)
    while m.state is State.SHUTDOWN:
        d.tick()
    assert len(d.outputs) - n0 == 4 + 1          # 4 stop cycles, then the DAMPING tick
    assert m.state is State.DAMPING
    d.tick(damping=False)
    assert m.state is State.DAMPING
    for _ in range(10):
        d.tick(damping=False)
    assert m.state is State.EXIT and "did not all confirm" in m.transitions[-1].reason
    assert all(o is Output.SAFE for o in d.outputs[n0:])
    m2 = sm(stop_cycles=2)
    d2 = Driver(m2)
    m2.shutdown("x")
    for _ in range(4):
        d2.tick(damping=True)
    assert m2.state is State.EXIT and m2.done


def test_transitions_are_logged_with_tick_time_and_reason():
    logged = []
    m = StateMachine(StateMachineSpec(stop_cycles=1, init_fresh_ticks=1), RATE, log=logged.append)
    d = Driver(m)
    d.to_ready()
    assert logged and logged[0].dst is State.READY
    s = str(logged[0])
    assert s.startswith("[tick ") and "INIT -> READY" in s and "t=0.00" in s
