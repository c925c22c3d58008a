"""Operator commands in the controller process (DESIGN §1, step 8): the lease first
(``hil.operator_lease``), then the state machine, then the answer.

Anyone may e-stop; stand, walk, stop, clear and push only from the operator holding
the lease, which its heartbeats keep alive. When it expires (or is released) while
the robot walks a walk commanded under it, the robot stops and stands
(``operator.on_lease_loss = "stop"``) or goes to FAULT ("damping"); the transition's
reason says so. Commands of the ``--script`` (a file on this machine) bypass the
lease, and a walk of the script is not the operator's to stop.
"""
from __future__ import annotations

from typing import Callable

from hil.operator_lease import LeaseGate
from hil.sim_push import PushForwarder
from hil.state_machine import Decision, StateMachine
from lcmtypes.messages import LEASE_COMMANDS, OperatorCommand, OperatorCommandKind

__all__ = ["OperatorCommands", "MAX_LEASE_EVENTS", "HEARTBEAT_REFUSAL_LOG_EVERY"]

MAX_LEASE_EVENTS = 64              # lease events kept for the summary
HEARTBEAT_REFUSAL_LOG_EVERY = 50   # refused heartbeats (10 Hz each) logged once per this many


class OperatorCommands:
    """Gate and dispatch operator commands; ack those that came over LCM.

    ``receiver``: the ``CommandReceiver`` whose ``ack`` answers both the command and
    the e-stop channel; ``robot``: the ``RobotIO`` (e-stop frame, clear faults);
    ``log`` prints a line, ``where()`` is its ``[tick N t=T]`` prefix."""

    def __init__(self, sm: StateMachine, robot, lease: LeaseGate, receiver,
                 pushes: PushForwarder, on_lease_loss: str, log: Callable[[str], None],
                 where: Callable[[], str]):
        self.sm, self.robot, self.lease, self.receiver, self.pushes = sm, robot, lease, receiver, pushes
        self.on_lease_loss = on_lease_loss
        self._log, self._where = log, where
        self.lease_events: list[str] = []
        self.walk_lease = 0              # the lease the current walk was commanded under
        self.refused = 0
        self.handled = 0

    def expire_lease(self) -> None:
        """The dead-man, once per tick: a lease without a heartbeat for the timeout."""
        lost = self.lease.expire()
        if lost is not None:
            self.lease_lost(lost.lease_id,
                            f"operator lease lost: no heartbeat from "
                            f"{lost.operator or 'the operator'} (lease {lost.lease_id}) for "
                            f"{self.lease.timeout_s:g} s")

    def lease_lost(self, lease_id: int, why: str) -> None:
        """A walk commanded under the lost lease stops (or FAULTs)."""
        action = self.on_lease_loss
        mine = lease_id != 0 and lease_id == self.walk_lease
        changed = self.sm.lease_lost(why, action) if mine else False
        what = ("stopping" if action == "stop" else "FAULT") if changed else \
            f"no change ({self.sm.state.value})"
        msg = f"{self._where()} {why}: {what}"
        if len(self.lease_events) < MAX_LEASE_EVENTS:
            self.lease_events.append(msg)
        self._log(f"hil controller: {msg}")

    def _gate(self, oc: OperatorCommand, source: str) -> Decision | None:
        """The lease's verdict on an LCM command: a refusal (acked here), the answer
        to take / release / heartbeat, or None to go on to the state machine."""
        v = self.lease.admit(oc)
        k = oc.command
        who = oc.operator or '?'
        if not v.ok:
            self.refused += 1
            if k is not OperatorCommandKind.HEARTBEAT or \
                    self.lease.refused % HEARTBEAT_REFUSAL_LOG_EVERY == 1:
                self._log(f"hil controller: {self._where()} {source} {k.value} from {who}: "
                          f"REFUSED ({v.reason})")
            self.receiver.ack(oc, False, v.reason)
            return Decision(False, v.reason)
        if k not in LEASE_COMMANDS:
            return None
        if k is OperatorCommandKind.TAKE and v.reason.endswith("taken"):
            self._log(f"hil controller: {self._where()} operator {who} took the lease ({oc.lease_id})")
        if k is OperatorCommandKind.RELEASE:
            self._log(f"hil controller: {self._where()} operator {who} released the lease")
            self.lease_lost(oc.lease_id, f"operator lease released by {oc.operator or 'the operator'}")
        if k is not OperatorCommandKind.HEARTBEAT:   # heartbeats: answered only if refused
            self.receiver.ack(oc, True, v.reason)
        return Decision(True, v.reason)

    def handle(self, oc: OperatorCommand, source: str = "lcm") -> Decision:
        """One command from ``source`` ("lcm": gated and acked; "script": neither)."""
        if source == "lcm":
            gated = self._gate(oc, source)
            if gated is not None:
                return gated
        d = self.sm.command(oc)
        self.handled += 1
        if d.accepted and oc.command is OperatorCommandKind.WALK:
            self.walk_lease = oc.lease_id if source == "lcm" else 0
        if d.estop_frame:
            self.robot.estop()
        if d.clear_faults:
            self.robot.clear_faults()
        what = _describe(oc)
        if d.forward_push and d.accepted:
            rid = self.pushes.forward(oc, source)
            self._log(f"hil controller: {self._where()} {source} {what}: "
                      f"forwarded to the simulator (sim request {rid})")
            return d
        self._log(f"hil controller: {self._where()} {source} {what}: "
                  + ("accepted" if d.accepted else "REFUSED") + (f" ({d.reason})" if d.reason else ""))
        if source == "lcm":
            self.receiver.ack(oc, d.accepted, d.reason)   # (one ack channel for both receivers)
            if not d.accepted:
                self.refused += 1
        return d


def _describe(oc: OperatorCommand) -> str:
    what = oc.command.value
    if oc.command is OperatorCommandKind.WALK:
        what += f" steps={oc.steps} step_length={oc.step_length:g}"
    elif oc.push is not None:
        what += f" {oc.push.impulse_ns:g} Ns {oc.push.direction} {oc.push.duration_s:g} s"
    return what
