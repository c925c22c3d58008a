"""Who may command the robot: the operator lease (one holder at a time, only its
holder commands, lost without heartbeats -- the dead-man) and its request-id window,
on the lease gate alone and through the controller process.

Attacks are made as an attacker would make them: raw ``operator_command_t`` bytes
published on the command channel by a second publisher. The outcome is read from
what the process sent to the robot (the ``RobotIO``'s writes and e-stops), not from
the controller's belief. The process runs with a stand-in for the control core
(``tests/operator_process.py``), so thousands of command sequences stay fast; the real
core over CAN is in tests/test_hil_loop.py. Replays and authentication are attacked
in tests/test_operator_auth.py, the e-stop under floods and random sequences in
tests/test_operator_flood.py.
"""
from __future__ import annotations

import pytest

from robot.types import JointMode
from hil.operator_lease import ID_WINDOW, LeaseGate
from hil.state_machine import State
from lcmtypes.messages import OperatorCommand, OperatorCommandKind as K
from tests.operator_process import Proc

pytestmark = pytest.mark.timeout(120)


# ------------------------------------------------------------------ the gate alone
class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def oc(kind, lease=0, rid=0, **kw):
    return OperatorCommand(kind, request_id=rid, lease_id=lease, **kw)


def test_one_lease_at_a_time_and_only_its_holder_commands():
    c = Clock()
    g = LeaseGate(0.5, c)
    assert not g.admit(oc(K.STAND, 0, 1)).ok                    # nobody holds it
    assert g.admit(oc(K.TAKE, 11, 1, operator="alice")).ok
    v = g.admit(oc(K.TAKE, 22, 1, operator="mallory"))
    assert not v.ok and "held by alice (lease 11" in v.reason
    for k in (K.STAND, K.WALK, K.CLEAR, K.PUSH, K.STOP, K.RELEASE, K.HEARTBEAT):
        v = g.admit(oc(k, 22, 5))
        assert not v.ok and "does not hold control; alice does" in v.reason
    assert g.admit(oc(K.ESTOP, 22, 5)).ok and g.admit(oc(K.ESTOP)).ok   # anyone, always
    assert g.admit(oc(K.STAND, 11, 2)).ok


def test_the_lease_expires_without_heartbeat_and_is_reported_once():
    c = Clock()
    g = LeaseGate(0.5, c)
    g.admit(oc(K.TAKE, 11, 1))
    c.t = 0.4
    assert g.admit(oc(K.HEARTBEAT, 11, 2)).ok and g.expire() is None
    c.t = 0.89
    assert g.expire() is None
    c.t = 0.91
    lost = g.expire()
    assert lost is not None and lost.lease_id == 11 and g.expire() is None
    v = g.admit(oc(K.STAND, 11, 3))
    assert not v.ok and "no operator holds the lease" in v.reason
    assert g.admit(oc(K.TAKE, 22, 1)).ok                        # free again


def test_a_take_over_an_expired_lease_still_reports_its_loss():
    c = Clock()
    g = LeaseGate(0.5, c)
    g.admit(oc(K.TAKE, 11, 1))
    c.t = 0.6                                  # expired, expire() not asked yet
    assert g.admit(oc(K.TAKE, 22, 1)).ok
    assert g.expire().lease_id == 11 and g.holder.lease_id == 22


def test_request_ids_replays_and_the_window():
    c = Clock()
    g = LeaseGate(0.5, c)
    g.admit(oc(K.TAKE, 11, 100))
    assert g.admit(oc(K.STAND, 11, 200)).ok
    v = g.admit(oc(K.STAND, 11, 200))
    assert not v.ok and "already used" in v.reason                 # a replay
    assert g.admit(oc(K.HEARTBEAT, 11, 300)).ok
    assert g.admit(oc(K.WALK, 11, 250)).ok     # resent after a loss, inside the window
    assert g.admit(oc(K.HEARTBEAT, 11, 300 + ID_WINDOW + 1)).ok
    v = g.admit(oc(K.STOP, 11, 260))
    assert not v.ok and "older than the lease's window" in v.reason


# ------------------------------------------------------------------ the process
def test_a_second_publisher_without_the_lease_cannot_stand_walk_or_clear():
    r = Proc()
    r.to_stand()
    r.ticks(5)
    n = len(r.robot.modes)
    r.raw("walk", 99, 5, steps=4)            # another lease
    r.raw("walk", 0, 6, steps=4)             # no lease
    r.raw("take", 99, 7)                     # cannot take it from alice
    r.ticks(50)
    assert r.state is State.STAND and r.p.ctrl.walking is False
    for rid, lease in ((5, 99), (6, 0), (7, 99)):
        a = r.ack_of(rid, lease)
        assert not a.accepted and "alice" in a.reason
    # e-stop: anyone; then the attacker cannot clear it, the holder can
    r.raw("estop", 99, 8)
    r.ticks(1)
    assert r.state is State.ESTOP and r.robot.estops == 1
    r.ticks(1)
    assert not r.robot.powered()
    r.raw("clear", 99, 9)
    r.ticks(20)
    assert r.state is State.ESTOP and r.robot.clears == 0
    assert not any(m == int(JointMode.IMPEDANCE) for m in r.robot.modes[n + 51:])
    r.raw("clear", 11, 10)
    r.ticks(1)
    assert r.state is State.INIT and r.robot.clears == 1


def test_losing_the_heartbeat_while_walking_stops_and_stands():
    r = Proc()
    r.to_stand()
    r.raw("walk", 11, 3, steps=0)             # until stop
    for k in range(100):                      # heartbeats at 10 Hz: walking on
        if k % 5 == 0:
            r.raw("heartbeat", 11, 100 + k)
        r.ticks(10)
    assert r.state is State.WALK
    r.ticks(260)                              # 0.52 s without a heartbeat
    assert r.state in (State.STOPPING, State.STAND)
    st = r.p.status()                         # what the operators see
    assert "WALK -> STOPPING: operator lease lost" in st.last_transition or \
        "STOPPING -> STAND" in st.last_transition
    r.ticks(50)
    assert r.state is State.STAND and r.robot.powered()
    why = [t.reason for t in r.p.sm.transitions if t.dst is State.STOPPING]
    assert why and "operator lease lost: no heartbeat from alice (lease 11)" in why[0]
    assert r.p.status().lease_id == 0


def test_lease_loss_with_the_damping_option_faults_at_once():
    r = Proc(on_lease_loss="damping")
    r.to_stand()
    r.raw("walk", 11, 3, steps=0)
    r.ticks(10)
    assert r.state is State.WALK
    r.ticks(255)
    assert r.state is State.FAULT and not r.robot.powered()
    assert "operator lease lost" in r.p.sm.fault_reason


def test_a_lease_that_did_not_command_the_walk_does_not_stop_it():
    """A walk of the controller's --script (a file on this machine) goes on when an
    operator takes the lease and lets it go: only the walk of a lost lease stops."""
    with Proc() as r:
        r.to_stand()
        r.raw("release", 11, 3)
        r.ticks(2)
        r.p.handle_command(OperatorCommand(K.WALK, steps=0), source="script")
        r.ticks(5)
        r.raw("take", 33, 1, operator_name="bob")
        r.ticks(2)
        r.raw("release", 33, 2, operator_name="bob")
        r.ticks(300)                       # and nobody heartbeats either
        assert r.state is State.WALK
        assert any("released by bob" in e and "no change" in e for e in r.p.lease_events)
