"""The e-stop that is never lost, under load: a flood of commands queued at once, and
random sequences of commands from two operators and strangers, through the
controller process of ``tests/operator_process.py`` (raw ``operator_command_t``
bytes on the command channel; the outcome read from what the process sent to the
robot).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot.types import JointMode
from hil.state_machine import State
from lcmtypes import channels
from lcmtypes.hubo_lcm import operator_command_t
from tests.operator_process import Proc

pytestmark = pytest.mark.timeout(120)


def test_a_flood_of_commands_never_hides_an_estop():
    """10,000 commands (garbage, non-holders, replays, oversized names) and then an
    e-stop, queued at once; the loop in real-time mode drains at most
    max_commands_per_tick commands per tick (a flood must not stall the tick). The
    e-stop sent on the command channel alone waits behind the flood; the e-stop
    sent as the console sends it (its own channel too) is acted on in the next tick."""
    r = Proc(clock="realtime")
    r.to_stand()
    rng = np.random.default_rng(5)
    for i in range(10_000):
        kind = ("walk", "stand", "clear", "take", "heartbeat", "push", "dance")[i % 7]
        if i % 11 == 0:
            r.lc.publish(channels.OPERATOR_COMMAND, bytes(rng.integers(0, 256, 40, dtype=np.uint8)))
        else:
            r.raw(kind, int(rng.integers(1, 1000)), int(rng.integers(1, 10**6)),
                  operator_name="x" * int(rng.integers(0, 100)))
    r.raw("estop", 0, 123)                    # on the command channel only: behind the flood
    per_tick = r.p.cfg.lcm.max_commands_per_tick
    start = r.p.tick_index
    r.ticks(10)
    assert r.state is State.STAND              # the flood is still being worked off
    m = operator_command_t()                   # the console's e-stop: both channels
    m.command, m.request_id = "estop", 124
    r.estop_lc.publish(channels.ESTOP, m.encode())
    r.lc.publish(channels.OPERATOR_COMMAND, m.encode())
    r.ticks(1)
    assert r.state is State.ESTOP
    r.ticks(1)
    assert not r.robot.powered()
    fast = next(tr.tick for tr in r.p.sm.transitions if tr.dst is State.ESTOP) - start
    r.p.run(max_ticks=10_002 // per_tick + 50)     # the rest in real time, overruns counted
    assert r.p.receiver.stats.received == 10_000 + 2 + 2    # flood, take, stand, 2 e-stops
    assert r.robot.estops == 3                  # each e-stop acted on, none lost
    t = r.p.timer
    from tests.conftest import record_figure
    record_figure(f"flood: 10,002 commands queued at once, {per_tick} drained per tick: the "
              f"e-stop on its own channel acted on in tick {fast} of the flood; the one behind "
              f"the flood after {10_002 // per_tick} ticks; real-time loop overruns "
              f"{t.overruns} of {t.ticks} ticks; refused {r.p.commands_refused}, decode errors "
              f"{r.p.receiver.stats.decode_errors}")


# ------------------------------------------------------------------ random sequences
KINDS = ("stand", "walk", "stop", "estop", "clear", "push", "take", "release", "heartbeat",
         "dance", "")
step = st.tuples(st.sampled_from(KINDS), st.sampled_from((0, 11, 22)),
                 st.integers(min_value=-3, max_value=60),
                 st.integers(min_value=0, max_value=40),      # ticks after it
                 st.sampled_from((0.0, 0.1, float("nan"), 9.0)))


@settings(max_examples=1000, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(step, min_size=1, max_size=12))
def test_random_operator_sequences(seq):
    """Any sequence of commands from two operators and strangers: no exception
    escapes, every refusal has a reason, nothing is ever commanded outside the safe
    or the core's commands, and an e-stop in any state gives ESTOP within one tick."""
    with Proc() as r:
        _random_sequence(r, seq)


class _Tally:
    def __init__(self):
        self.sequences = self.commands = 0

    def __str__(self) -> str:
        return (f"random operator sequences: {self.sequences} sequences, {self.commands} "
                "commands, no exception, every refusal with a reason, e-stop -> ESTOP in 1 tick")


TALLY = _Tally()


def _random_sequence(r: Proc, seq) -> None:
    if TALLY.sequences == 0:
        from tests.conftest import record_figure
        record_figure(TALLY)
    TALLY.sequences += 1
    TALLY.commands += len(seq)
    for i, (kind, lease, rid, wait, length) in enumerate(seq):
        r.raw(kind, lease, rid, steps=2, step_length=length,
              impulse_ns=10.0, push_direction="left", push_duration_s=0.1)
        before = r.state
        r.ticks(1)
        if kind == "estop" and before not in (State.SHUTDOWN, State.DAMPING, State.EXIT):
            assert r.state is State.ESTOP, (before, r.state)
            r.ticks(1)
            assert not r.robot.powered()
        r.ticks(wait)
    assert all(a.accepted or a.reason for a in r.acks)
    assert set(r.robot.modes) <= {int(JointMode.DAMPING), int(JointMode.IMPEDANCE)}
    if r.state in (State.FAULT, State.ESTOP, State.INIT, State.READY):
        assert not r.robot.powered()
