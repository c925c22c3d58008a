"""Pushes forwarded to the fake robot: an accepted operator push becomes a
``sim_command_t`` (published from the loop thread, so in lock-step it precedes the
next SYNC on the wire); the operator's push is acked when the simulator acks, or
refused after ``lcm.sim_ack_timeout_s``."""
from __future__ import annotations

import time
from typing import Callable

from lcmtypes import channels, codec
from lcmtypes.hubo_lcm import command_ack_t
from lcmtypes.messages import OperatorCommand, SimCommand, SimCommandKind

__all__ = ["PushForwarder", "SIM_ID_MASK"]

# simulator request ids start from this run's microsecond clock (distinct from the ids
# of an earlier run on the same simulator), kept well inside the int64 of the LCM type
SIM_ID_MASK = 0x3FFFFFFFFFFF


class PushForwarder:
    """Forward pushes to the simulator and relay its answer to the operator.

    ``ack(request_id, accepted, reason)`` answers the operator (the command receiver's
    ack); ``log`` prints a line, ``where()`` is its ``[tick N t=T]`` prefix."""

    def __init__(self, lc, timeout_s: float, ack: Callable[[int, bool, str], object],
                 log: Callable[[str], None], where: Callable[[], str]):
        self.lc = lc
        self.timeout_s = timeout_s
        self._ack, self._log, self._where = ack, log, where
        self._seq = 0
        self._ids = (time.time_ns() // 1000) & SIM_ID_MASK
        self.pending: dict[int, tuple[int, float, str]] = {}   # sim id -> (operator id, deadline, source)
        self._sub = lc.subscribe(channels.SIM_ACK, self._on_ack)

    def forward(self, oc: OperatorCommand, source: str) -> int:
        """Publish ``oc``'s push to the simulator; returns the simulator request id."""
        self._ids += 1
        rid = self._ids
        sc = SimCommand(SimCommandKind.PUSH, rid, oc.push)
        self._seq += 1
        self.lc.publish(channels.SIM_COMMAND, codec.sim_command_to_lcm(sc, seq=self._seq).encode())
        self.pending[rid] = (oc.request_id, time.monotonic() + self.timeout_s, source)
        return rid

    def _on_ack(self, channel: str, data: bytes) -> None:
        try:
            a = codec.ack_from_lcm(command_ack_t.decode(data))
        except Exception:  # noqa: BLE001 - anything on the channel: ignored
            return
        p = self.pending.pop(a.request_id, None)
        if p is None:
            return
        op_rid, _, source = p
        why = a.reason or "applied by the simulator"
        self._log(f"hil controller: {self._where()} push: simulator "
                  + ("accepted" if a.accepted else "REFUSED") + f" ({why})")
        if source == "lcm":
            self._ack(op_rid, a.accepted, why)

    def expire(self) -> None:
        """Refuse the pushes the simulator has not answered in time."""
        now = time.monotonic()
        for rid, (op_rid, deadline, source) in list(self.pending.items()):
            if now > deadline:
                del self.pending[rid]
                why = (f"push refused: no simulator answered on {channels.SIM_ACK} within "
                       f"{self.timeout_s:g} s")
                self._log(f"hil controller: {why}")
                if source == "lcm":
                    self._ack(op_rid, False, why)

    def close(self) -> None:
        if self._sub is not None:
            self.lc.unsubscribe(self._sub)
            self._sub = None
