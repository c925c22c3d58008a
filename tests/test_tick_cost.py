"""The tick's cost model (``hil.tick_cost``) on the in-process lock-step loop
(``tests.test_hil_loop.rig``: RobotBus on python-can ``virtual``, the CAN emulator and
MuJoCo answering inside the drain). Timings are never asserted, only the model's
bookkeeping: every part of a walking tick is seen, the parts add up to the busy time,
the fake robot's time is kept out of it, and attaching the model changes nothing the
loop computes."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hil.tick_cost import GROUPS, NOT_BUSY, PARTS, TickCost, format_table, reference_workload_us
from tests.test_hil_loop import rig

pytestmark = pytest.mark.timeout(300)
WALK = [{"command": "stand"}, {"command": "walk", "when_state": "stand", "for_s": 0.2}]
TICKS = 900


def _run(attach: bool):
    with rig(WALK) as r:
        cost = None
        if attach:
            cost = TickCost(r.proc.dt).attach(r.proc)
            cost.wrap(r.proc.robot.bus, "_poll", "fake_robot")
        q = []
        for _ in range(TICKS):
            r.proc.tick()
            r.proc.untimed = False       # what the loop's clock does after each tick
            q.append(r.proc.last_cmd.q_des.copy())
        if cost is not None:
            cost.finish()
        return r.proc.sm.state.value, r.proc.ctrl.steps_completed, np.array(q), cost


def test_walking_ticks_see_every_part_and_the_parts_add_up_to_busy():
    state, steps, _, cost = _run(True)
    assert state == "walk" and steps >= 1
    s = cost.summary()
    assert s["ticks"] == TICKS - 1        # the warm-up tick is not timed (as the loop's own)
    parts = s["parts"]
    # every part a walking tick is made of ran (mean > 0); the status is 1 tick in N and
    # the command receivers are polled every tick
    for k in ("sync_send", "commands_send", "feedback_wait", "decode", "sensors", "fk",
              "estimator", "bookkeeping", "pattern", "projection", "ik", "targets",
              "distributor", "safety", "telemetry", "status", "commands_drain", "fake_robot"):
        assert parts[k]["mean_us"] > 0, k
    # exact per tick: the nested parts exclude each other, "other" is the rest
    total = sum(cost.hist[k].total for k in PARTS if k not in NOT_BUSY)
    assert total == pytest.approx(cost.hist["busy"].total, rel=1e-9)
    assert s["calls_per_tick"] > 20 and s["overhead_ns_per_call"] >= 0
    assert len(s["reference_runs_us"]) == 2 and s["reference_workload_us"] > 0
    assert set(s["group_mean_us"]) == set(GROUPS)
    table = format_table(s)
    for k in PARTS:
        assert k in table
    json.dumps(s)                        # the summary goes into the JSON line as it is


def test_attaching_the_model_changes_no_command():
    a = _run(False)
    b = _run(True)
    assert a[:2] == b[:2]
    assert np.array_equal(a[2], b[2])


def test_reference_workload_is_a_positive_duration():
    assert reference_workload_us(repeats=3) > 0
