"""The operator of a scenario on LCM (part of :mod:`tests.netns_harness`): what an
operator sees (every status, the fake robot's ground truth, every ack) and
:func:`command`, the one place that knows how an operator gets control."""
from __future__ import annotations

import time
from typing import Any, Callable

from tests.netns_processes import HarnessError


# ====================================================================== operator
class Operator:
    """What an operator sees over LCM: every controller status and every ground
    truth of the fake robot (kept, in order), every ack on the command channel
    (anyone's), the latest telemetry; commands with a bounded ack wait."""

    def __init__(self, url: str):
        import lcm

        from lcmtypes.command_channel import CommandClient, MessageCollector
        from lcmtypes import channels
        self.lc = lcm.LCM(url)
        self._status = MessageCollector(self.lc, channels.STATUS)
        self._truth = MessageCollector(self.lc, channels.GROUND_TRUTH)
        self._tel = MessageCollector(self.lc, channels.TELEMETRY, maxlen=8)
        self._acks = MessageCollector(self.lc, channels.OPERATOR_ACK)
        self.client = CommandClient(self.lc)
        self.sim_client = CommandClient(self.lc, kind="sim")
        self.statuses: list = []
        self.truths: list = []
        self.acks: list = []
        self.sent = 0                       # operator commands sent (each once acked)
        self.holding = False                # holds the operator lease (heartbeat running)

    def _collect(self) -> None:
        for col, sink in ((self._status, self.statuses), (self._truth, self.truths),
                          (self._acks, self.acks)):
            if col.messages:
                sink += col.messages
                col.messages.clear()

    def pump(self, ms: int = 50) -> None:
        self.lc.handle_timeout(max(0, ms))
        for _ in range(2000):
            if self.lc.handle_timeout(0) <= 0:
                break
        self._collect()

    @property
    def last(self):
        self._collect()
        return self.statuses[-1] if self.statuses else None

    @property
    def steps(self) -> int:
        tel = self._tel.messages
        return tel[-1].telemetry.steps_completed if tel else 0

    def wait(self, pred: Callable[[Any], bool], timeout_s: float, what: str):
        """The first status from now on for which ``pred`` holds."""
        return self._wait(self.statuses, pred, timeout_s, what, "status")

    def wait_truth(self, pred: Callable[[Any], bool], timeout_s: float, what: str):
        """The first ground truth of the fake robot from now on for which ``pred`` holds."""
        return self._wait(self.truths, pred, timeout_s, what, "ground truth")

    def _wait(self, sink: list, pred, timeout_s: float, what: str, kind: str):
        self._collect()
        seen = len(sink)
        end = time.monotonic() + timeout_s
        while True:
            self._collect()
            for m in sink[seen:]:
                if pred(m):
                    return m
            seen = len(sink)
            rem = end - time.monotonic()
            if rem <= 0:
                last = sink[-1] if sink else None
                raise HarnessError(f"no {kind} with {what} within {timeout_s:g} s (last: "
                                   f"{describe(last)})")
            self.pump(int(min(rem, 0.1) * 1000) + 1)

    def wait_state(self, state: str, timeout_s: float = 20.0):
        return self.wait(lambda s: s.state == state, timeout_s, f"state {state}")

    def statuses_for(self, ticks: int, timeout_s: float = 30.0) -> list:
        """Every status from now until one ``ticks`` controller ticks later."""
        self._collect()
        n0 = len(self.statuses)
        first = self.wait(lambda s: True, timeout_s, "any status")
        self.wait(lambda s: s.tick >= first.tick + ticks, timeout_s, f"{ticks} more ticks")
        return self.statuses[n0:]

    def sim_reset(self):
        from lcmtypes.messages import SimCommand, SimCommandKind
        ack = self.sim_client.send(SimCommand(SimCommandKind.RESET), timeout_s=2.0, retries=2)
        self._collect()
        return ack

    def close(self) -> None:
        if self.holding:
            self.client.stop_heartbeat()
        for c in (self.client, self.sim_client, self._status, self._truth, self._tel,
                  self._acks):
            c.close()


def command(op: Operator, kind: str, *, must: bool = True, **kw):
    """Send an operator command that needs control of the robot (stand, walk, stop,
    clear, push) and return its ack (``must``: a refusal raises, with the reason).

    The one place that knows how an operator gets control: with the operator lease
    (a client with ``take``) the lease is taken first and kept alive by a heartbeat
    thread; a command refused because the lease lapsed (the controller was stopped,
    say) takes it again and is sent once more, as an operator at the console would."""
    from lcmtypes.messages import OperatorCommand, OperatorCommandKind
    client = op.client
    leased = hasattr(client, "take")
    if leased and not op.holding:
        _take(op)

    def send():
        a = client.send(OperatorCommand(OperatorCommandKind(kind), **kw), timeout_s=2.0,
                        retries=2)
        op.sent += 1
        return a
    ack = send()
    if leased and not ack.accepted and "lease" in ack.reason:
        _take(op)
        ack = send()
    op.pump(0)
    if must and not ack.accepted:
        raise HarnessError(f"{kind} refused: {ack.reason}")
    return ack


def _take(op: Operator) -> None:
    a = op.client.take(timeout_s=2.0, retries=2)
    op.sent += 1
    if not a.accepted:
        raise HarnessError(f"operator lease refused: {a.reason}")
    if not op.holding:
        op.client.start_heartbeat(0.1)
        op.holding = True


def describe(m) -> Any:
    """A compact dict of a status or ground truth (for results and messages)."""
    if m is None:
        return None
    if hasattr(m, "fault_reason"):
        return {"state": m.state, "fault_reason": m.fault_reason, "t": round(m.t, 4),
                "tick": m.tick,
                "max_age_ticks": max((d.age_ticks for d in m.devices), default=0)}
    if hasattr(m, "sim_time"):
        return {"sim_time": round(m.sim_time, 4), "com_z": round(float(m.com[2]), 4),
                "fallen": bool(m.fallen)}
    return str(m)


def ack_dict(a) -> dict:
    return {"accepted": a.accepted, "reason": a.reason, "request_id": a.request_id}
