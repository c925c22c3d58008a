"""The controller process's units on their own (the split of issue 16): the overrun
attribution of ``LoopTimer``, the sleeper's EINTR retry, push forwarding and its
timeout, the operator-command gate, and the command line's refusals (exit 2, no
traceback)."""
from __future__ import annotations

import errno
import subprocess
import sys
import time
from pathlib import Path

import lcm
import pytest

from hil.loop_clock import AbsoluteSleeper
from hil.loop_timing import (DESCHEDULED_NS, LATE_WAKEUP_NS, OVERRUN_FOLLOW_ON, OVERRUN_NOT_RUN,
                             LoopTimer)
from hil.operator_commands import OperatorCommands
from hil.operator_lease import LeaseGate
from hil.sim_push import PushForwarder
from lcmtypes import channels
from lcmtypes.messages import OperatorCommand, OperatorCommandKind as K, PushParams

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- loop timing
def test_overruns_are_attributed_by_cause_and_counted_once():
    t = LoopTimer()
    t.attribute(1, LATE_WAKEUP_NS + 1, slept=True, off_cpu_ns=0, overrun=True)       # late wake-up
    t.attribute(2, 0, slept=True, off_cpu_ns=DESCHEDULED_NS + 1, overrun=True)       # descheduled
    t.attribute(3, LATE_WAKEUP_NS + 1, slept=True, off_cpu_ns=DESCHEDULED_NS + 1, overrun=True)
    t.attribute(4, LATE_WAKEUP_NS + 1, slept=False, off_cpu_ns=0, overrun=True)      # follow-on
    t.attribute(5, LATE_WAKEUP_NS + 1, slept=True, off_cpu_ns=0, overrun=False)      # late, in time
    assert t.overruns == 4
    assert (t.late_wakeups, t.late_overruns) == (3, 2)
    assert (t.descheduled, t.descheduled_overruns) == (2, 2)
    assert t.not_run_overruns == 3                     # tick 3: both causes, counted once
    assert t.overrun_at == [(1, OVERRUN_NOT_RUN), (2, OVERRUN_NOT_RUN), (3, OVERRUN_NOT_RUN),
                            (4, OVERRUN_FOLLOW_ON)]


def test_add_tick_feeds_the_histograms_and_the_slowest_ticks():
    t = LoopTimer()
    for k, busy in enumerate((100.0, 900.0, 50.0, 700.0, 10.0, 20.0, 30.0)):
        t.add_tick(busy, 2.0, k)
    assert t.ticks == 7 and t.busy.n == 7 and t.lateness.max == 2.0
    assert [k for _, k in t.worst] == [1, 3, 0, 2, 6]


def test_the_sleeper_retries_an_interrupted_sleep():
    s = AbsoluteSleeper()
    if s._fn is None:
        pytest.fail("clock_nanosleep is not available through ctypes")
    calls = []

    def interrupted_once(clock, flags, ts, rem):
        calls.append(flags)
        return errno.EINTR if len(calls) == 1 else 0

    s._fn = interrupted_once
    s.sleep_until(time.monotonic_ns() + 10_000_000_000)   # far away: only the fake sleeps
    assert len(calls) == 2


# ---------------------------------------------------------------- commands
class _Acks:
    def __init__(self):
        self.sent = []

    def ack(self, cmd_or_id, accepted, reason=""):
        self.sent.append((getattr(cmd_or_id, "request_id", cmd_or_id), accepted, reason))


def test_a_push_the_simulator_does_not_answer_is_refused_after_the_timeout():
    lc = lcm.LCM("memq://")
    acks, lines = _Acks(), []
    seen = []
    lc.subscribe(channels.SIM_COMMAND, lambda ch, data: seen.append(data))
    f = PushForwarder(lc, 0.01, acks.ack, lines.append, lambda: "[tick 0 t=0.000]")
    rid = f.forward(OperatorCommand(K.PUSH, request_id=7, push=PushParams(20.0, "left", 0.1)), "lcm")
    lc.handle_timeout(0)
    assert len(seen) == 1 and rid in f.pending
    time.sleep(0.02)
    f.expire()
    assert not f.pending
    assert acks.sent == [(7, False, f"push refused: no simulator answered on {channels.SIM_ACK} "
                                    "within 0.01 s")]
    f.close()


class _Robot:
    def __init__(self):
        self.estops = 0

    def estop(self):
        self.estops += 1

    def clear_faults(self, joints=None):
        pass


def _commands(sm_decision):
    from hil.state_machine import Decision

    class SM:
        state = type("S", (), {"value": "stand"})()

        def command(self, oc):
            return Decision(*sm_decision)

        def lease_lost(self, why, action):
            return True

    acks, lines = _Acks(), []
    now = [0.0]
    gate = LeaseGate(0.5, lambda: now[0])
    c = OperatorCommands(SM(), _Robot(), gate, acks, None, "stop", lines.append,
                         lambda: "[tick 0 t=0.000]")
    return c, acks, lines, now


def test_commands_without_the_lease_are_refused_and_acked_but_the_script_bypasses_it():
    c, acks, lines, _ = _commands((True, ""))
    d = c.handle(OperatorCommand(K.STAND, request_id=5, lease_id=99, operator="eve"), "lcm")
    assert not d.accepted and c.refused == 1 and acks.sent[0][:2] == (5, False)
    assert "REFUSED" in lines[-1] and "eve" in lines[-1]
    d = c.handle(OperatorCommand(K.STAND), "script")
    assert d.accepted and len(acks.sent) == 1 and c.handled == 1


def test_a_walk_under_an_expired_lease_is_stopped_and_logged():
    c, acks, lines, now = _commands((True, ""))
    c.handle(OperatorCommand(K.TAKE, request_id=1, lease_id=42, operator="bob"), "lcm")
    c.handle(OperatorCommand(K.WALK, request_id=2, lease_id=42, steps=4), "lcm")
    assert c.walk_lease == 42
    now[0] = 1.0
    c.expire_lease()
    assert len(c.lease_events) == 1 and c.lease_events[0].endswith(": stopping")
    assert "no heartbeat from bob (lease 42)" in c.lease_events[0]


# ---------------------------------------------------------------- command line
@pytest.mark.parametrize("argv,words", [
    (["--clock", "fast"], "invalid choice"),
    (["--max-ticks", "-1"], "--max-ticks"),
    (["--duration", "nan"], "--duration"),
    (["--lcm-url", "tcp://x"], "--lcm-url"),
])
def test_controller_cli_refuses_bad_options_with_status_2_and_no_traceback(argv, words):
    r = subprocess.run([sys.executable, "-m", "hil.controller_process", *argv], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert words in r.stderr and "Traceback" not in r.stderr
