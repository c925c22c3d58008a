"""TelemetryPublisher / CommandReceiver / CommandClient on memq:// (in-process)."""
from __future__ import annotations

import threading

import lcm
import numpy as np
import pytest

from robot.types import Telemetry
from lcmtypes.command_channel import CommandClient, CommandReceiver, MessageCollector
from hil.lcm_bridge import TelemetryPublisher
from lcmtypes import channels, codec
from lcmtypes.hubo_lcm import operator_command_t
from lcmtypes.messages import (CommandAck, ControllerStatus, GroundTruth, LoopTiming,
                               OperatorCommand, OperatorCommandKind as K, PushParams,
                               SimCommand, SimCommandKind as SK)

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def lc():
    return lcm.LCM("memq://")


# ---------------------------------------------------------------- publisher
def test_publisher_decimates_and_numbers_messages(lc):
    col = MessageCollector(lc, channels.TELEMETRY)
    with TelemetryPublisher(lc, decimation=5) as pub:
        for i in range(23):
            pub.submit(Telemetry(t=i * 0.002), timing=LoopTiming(1.0, 200.0 + i, 0))
        assert pub.flush(5.0)
    assert col.wait_for(5, 5.0)
    assert [s.tick for s in col.messages] == [0, 5, 10, 15, 20]
    assert [s.seq for s in col.messages] == [0, 1, 2, 3, 4]
    assert [s.timing.compute_us for s in col.messages] == [200, 205, 210, 215, 220]
    np.testing.assert_allclose([s.telemetry.t for s in col.messages], [0, .01, .02, .03, .04])
    assert pub.stats.submitted == 23 and pub.stats.published == 5 and pub.stats.dropped == 0


def test_decimation_from_rates():
    assert TelemetryPublisher.decimation_for(500, 100) == 5
    assert TelemetryPublisher.decimation_for(500, 1000) == 1
    with pytest.raises(ValueError):
        TelemetryPublisher(lcm.LCM("memq://"), decimation=0, autostart=False)


def test_full_queue_drops_and_counts_without_blocking(lc):
    pub = TelemetryPublisher(lc, queue_size=3, autostart=False)   # worker not yet running
    results = [pub.submit(Telemetry(t=float(i))) for i in range(10)]
    assert results == [True] * 3 + [False] * 7
    assert pub.stats.dropped == 7 and pub.queue_depth == 3
    col = MessageCollector(lc, channels.TELEMETRY)
    pub.start()
    assert pub.flush(5.0)
    pub.close()
    assert col.wait_for(3, 5.0)
    assert [s.telemetry.t for s in col.messages] == [0.0, 1.0, 2.0]


def test_submit_snapshots_arrays_the_core_may_reuse(lc):
    col = MessageCollector(lc, channels.TELEMETRY)
    pub = TelemetryPublisher(lc, autostart=False)
    tel = Telemetry(t=1.0)
    tel.cp[:] = [0.1, 0.2]
    pub.submit(tel)
    tel.cp[:] = [9.0, 9.0]          # the core overwrites its buffer next tick
    pub.start()
    pub.close()
    assert col.wait_for(1, 5.0)
    np.testing.assert_array_equal(col.messages[0].telemetry.cp, [0.1, 0.2])


def test_status_and_other_messages_are_not_decimated(lc):
    st_col = MessageCollector(lc, channels.STATUS)
    gt_col = MessageCollector(lc, channels.GROUND_TRUTH)
    with TelemetryPublisher(lc, decimation=100) as pub:
        pub.submit_status(ControllerStatus(state="stand"))
        pub.submit_status(ControllerStatus(state="walk"))
        pub.submit_message(channels.GROUND_TRUTH, GroundTruth(sim_time=1.0, fallen=True))
        assert pub.flush(5.0)
    assert st_col.wait_for(2, 5.0) and gt_col.wait_for(1, 5.0)
    assert [s.state for s in st_col.messages] == ["stand", "walk"]
    assert gt_col.messages[0].fallen is True


def test_a_bad_sample_is_counted_and_publishing_goes_on(lc):
    col = MessageCollector(lc, channels.TELEMETRY)
    bad = Telemetry()
    bad.zmp = np.zeros(5)
    with TelemetryPublisher(lc) as pub:
        pub.submit(bad)
        pub.submit(Telemetry(t=2.0))
        assert pub.flush(5.0)
    assert col.wait_for(1, 5.0)
    assert pub.stats.errors == 1 and "zmp: expected 2 values" in pub.stats.last_error
    assert col.messages[0].telemetry.t == 2.0


def test_close_stops_the_thread(lc):
    pub = TelemetryPublisher(lc)
    names = {t.name for t in threading.enumerate()}
    assert "telemetry-publisher" in names
    pub.close()
    assert pub._thread is None
    pub.close()  # idempotent


# ---------------------------------------------------------------- receiver
def _send(lc, cmd: OperatorCommand, channel=channels.OPERATOR_COMMAND):
    lc.publish(channel, codec.encode(cmd))


def test_poll_drains_every_pending_command_in_one_tick(lc):
    rx = CommandReceiver(lc)
    acks = MessageCollector(lc, channels.OPERATOR_ACK)
    for i in range(10):
        _send(lc, OperatorCommand(K.WALK, request_id=100 + i, steps=i, step_length=0.1))
    got = rx.poll()                          # handle_timeout(0) dispatches one at a time
    assert [c.request_id for c in got] == list(range(100, 110))
    assert [c.steps for c in got] == list(range(10))
    assert rx.poll() == []
    acks.drain()
    assert [a.request_id for a in acks.messages] == list(range(100, 110))
    assert all(a.accepted for a in acks.messages)


def test_poll_is_bounded_per_tick(lc):
    rx = CommandReceiver(lc, max_per_poll=4)
    for i in range(10):
        _send(lc, OperatorCommand(K.STAND, request_id=i + 1))
    sizes = [len(rx.poll()) for _ in range(4)]
    assert sizes == [4, 4, 2, 0]


def test_invalid_command_is_refused_with_the_reason(lc):
    rx = CommandReceiver(lc)
    acks = MessageCollector(lc, channels.OPERATOR_ACK)
    m = operator_command_t()
    m.request_id, m.command, m.step_length = 55, "walk", 0.5
    lc.publish(channels.OPERATOR_COMMAND, m.encode())
    m2 = operator_command_t()
    m2.request_id, m2.command = 56, "moonwalk"
    lc.publish(channels.OPERATOR_COMMAND, m2.encode())
    assert rx.poll() == []
    acks.drain()
    a, b = acks.messages
    assert a == CommandAck(55, False, "step_length=0.5: must be in [-0.35, 0.35] m")
    assert b.request_id == 56 and not b.accepted and b.reason.startswith("command='moonwalk'")
    assert rx.stats.refused == 2 and rx.stats.accepted == 0


def test_garbage_on_the_command_channel_is_counted(lc):
    rx = CommandReceiver(lc)
    lc.publish(channels.OPERATOR_COMMAND, b"not an lcm message")
    assert rx.poll() == [] and rx.stats.decode_errors == 1


def test_a_resent_request_is_acked_again_but_returned_once(lc):
    rx = CommandReceiver(lc)
    acks = MessageCollector(lc, channels.OPERATOR_ACK)
    cmd = OperatorCommand(K.STAND, request_id=7, lease_id=5)
    _send(lc, cmd)
    _send(lc, cmd)
    assert [c.command for c in rx.poll()] == [K.STAND]
    acks.drain()
    assert [(a.request_id, a.accepted) for a in acks.messages] == [(7, True), (7, True)]
    assert rx.stats.duplicates == 1


def test_a_reused_id_with_other_content_is_refused_and_estop_always_passes(lc):
    """A console restarted and reused its ids: STAND then ESTOP with the same id.
    The STAND is taken, the ESTOP is acted on too (never merged into the STAND's
    ack); a WALK reusing the id is refused with the reason."""
    rx = CommandReceiver(lc)
    acks = MessageCollector(lc, channels.OPERATOR_ACK)
    _send(lc, OperatorCommand(K.STAND, request_id=7, lease_id=5))
    _send(lc, OperatorCommand(K.ESTOP, request_id=7, lease_id=5))
    _send(lc, OperatorCommand(K.ESTOP, request_id=7))
    _send(lc, OperatorCommand(K.WALK, request_id=7, lease_id=5, step_length=0.1))
    assert [c.command for c in rx.poll()] == [K.STAND, K.ESTOP, K.ESTOP]
    acks.drain()
    assert [(a.request_id, a.accepted) for a in acks.messages[:3]] == [(7, True)] * 3
    last = acks.messages[3]
    assert not last.accepted and "already used for a different command" in last.reason
    assert rx.stats.reused_ids == 1


def test_the_same_request_id_under_another_lease_is_another_command(lc):
    rx = CommandReceiver(lc)
    _send(lc, OperatorCommand(K.STAND, request_id=7, lease_id=5))
    _send(lc, OperatorCommand(K.STAND, request_id=7, lease_id=6))
    assert [c.lease_id for c in rx.poll()] == [5, 6]


def test_manual_ack_lets_the_state_machine_refuse(lc):
    rx = CommandReceiver(lc, auto_ack=False)
    acks = MessageCollector(lc, channels.OPERATOR_ACK)
    _send(lc, OperatorCommand(K.WALK, request_id=3, step_length=0.1))
    (cmd,) = rx.poll()
    acks.drain()
    assert acks.messages == []               # nothing sent until the caller decides
    rx.ack(cmd, False, "state fault: clear first")
    acks.drain()
    assert acks.messages == [CommandAck(3, False, "state fault: clear first")]
    # the decision is the first answer: a resend of the same command gets it again
    _send(lc, OperatorCommand(K.WALK, request_id=3, step_length=0.1))
    assert rx.poll() == []
    acks.drain()
    assert acks.messages[-1] == CommandAck(3, False, "state fault: clear first")


def test_sim_receiver(lc):
    rx = CommandReceiver(lc, kind="sim")
    lc.publish(channels.SIM_COMMAND, codec.encode(
        SimCommand(SK.PUSH, 9, push=PushParams(30.0, "left", 0.1))))
    (cmd,) = rx.poll()
    assert cmd.command is SK.PUSH and cmd.push.impulse_ns == 30.0
    with pytest.raises(ValueError):
        CommandReceiver(lc, kind="robot")


# ---------------------------------------------------------------- client
def test_client_gets_the_ack_in_one_thread_on_memq(lc):
    rx = CommandReceiver(lc)
    client = CommandClient(lc, first_request_id=1000)
    ack = client.send(OperatorCommand(K.WALK, steps=4, step_length=0.2), timeout_s=2.0)
    assert ack == CommandAck(1000, True, "", 0)
    assert [c.request_id for c in rx.poll()] == [1000]
    # the next request gets the next id
    ack2 = client.send(OperatorCommand(K.PUSH, push=PushParams(30.0, "left", 0.1)))
    assert ack2.accepted and ack2.request_id == 1001


def test_client_times_out_without_a_receiver(lc):
    client = CommandClient(lc)
    with pytest.raises(TimeoutError, match="no ack for stand"):
        client.send(OperatorCommand(K.STAND), timeout_s=0.05, retries=1)


def test_client_sim_commands(lc):
    CommandReceiver(lc, kind="sim")
    ack = CommandClient(lc, kind="sim").send(SimCommand(SK.RESET), timeout_s=2.0)
    assert ack.accepted
