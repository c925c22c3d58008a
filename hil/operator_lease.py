"""Who may command the robot: one operator at a time, through a lease.

Pure logic over an injected clock (the controller process passes
``time.monotonic``; the tests a fake one). The rules (DESIGN §1, safety model):

- **Anyone may e-stop, always**: an ESTOP is admitted whatever its lease, request id
  or sender.
- An operator *takes* the lease with a ``lease_id`` it chose (a random 63-bit
  number, so a restarted console never collides with its previous self). It is
  granted when nobody holds a live lease, or renewed when the operator already holds
  it. While another live lease exists, a take is refused, naming the holder.
- Every other command (stand, walk, stop, clear, push, heartbeat, release) needs the
  live lease: a command of another lease, of an expired one or of none is refused
  with the reason.
- The holder renews the lease with any admitted command; a heartbeat does only
  that. Without one for ``timeout_s`` the lease expires (``expire``): the caller
  stops a walking robot (the dead-man).
- Request ids increase within a lease (the console takes them from its microsecond
  clock, so ids of a restarted console still increase). Anti-replay as in IPsec's
  sliding window: an id admitted before is refused, and so is an id more than
  ``ID_WINDOW`` below the highest admitted one (an old command replayed); inside the
  window an unseen id is admitted, so a command resent after its first copy was
  lost is not mistaken for a replay because heartbeats went on meanwhile. (An
  identical *retry* of a command that did arrive, same lease, id and content, is
  answered with its first ack before it gets here: ``lcmtypes.command_channel.CommandReceiver``.)
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from lcmtypes.messages import OperatorCommand, OperatorCommandKind as K


@dataclass
class Lease:
    lease_id: int
    operator: str
    taken_at: float          # clock time of the take
    last_beat: float         # clock time of the last admitted command of the holder
    top_request_id: int      # highest admitted request id
    floor_request_id: int = -(1 << 63)   # ids at or below were admitted and forgotten
    seen: deque = field(default_factory=deque)      # admitted ids in the window, oldest first
    seen_set: set = field(default_factory=set)


ID_WINDOW = 10_000_000       # request ids: 10 s of the console's microsecond clock
SEEN_MAX = 4096              # admitted ids remembered per lease (heartbeats at 10 Hz: 100 in 10 s)


@dataclass(frozen=True)
class Admission:
    ok: bool
    reason: str = ""


class LeaseGate:
    """Admits or refuses operator commands by the lease rules (module docstring)."""

    def __init__(self, timeout_s: float, clock: Callable[[], float]):
        if not timeout_s > 0:
            raise ValueError(f"lease timeout must be > 0 s, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self.holder: Lease | None = None
        self.refused = 0
        self._lost: Lease | None = None   # expired, replaced by a take before expire() saw it

    # ------------------------------------------------------------ queries
    def live(self, now: float | None = None) -> Lease | None:
        h = self.holder
        if h is None:
            return None
        now = self._clock() if now is None else now
        return h if now - h.last_beat <= self.timeout_s else None

    def age_s(self, now: float | None = None) -> float:
        """Time since the holder's last heartbeat (0 without a holder)."""
        if self.holder is None:
            return 0.0
        return (self._clock() if now is None else now) - self.holder.last_beat

    # ------------------------------------------------------------ commands
    def admit(self, cmd: OperatorCommand) -> Admission:
        k = cmd.command
        if k is K.ESTOP:
            return Admission(True)
        now = self._clock()
        live = self.live(now)
        if k is K.TAKE:
            if cmd.lease_id == 0:
                return self._refuse("take refused: lease_id 0 (the operator chooses a "
                                    "random non-zero lease id)")
            if live is not None and live.lease_id != cmd.lease_id:
                return self._refuse(f"take refused: the lease is held by "
                                    f"{live.operator or 'an operator'} (lease {live.lease_id}, "
                                    f"last heartbeat {now - live.last_beat:.2f} s ago)")
            if live is not None:          # the holder again: a renewal
                why = self._check_id(live, cmd)
                if why:
                    return self._refuse(why)
                live.last_beat = now
                return Admission(True, "lease renewed")
            if self.holder is not None and self._lost is None:
                self._lost = self.holder      # its loss is still reported by expire()
            self.holder = Lease(cmd.lease_id, cmd.operator, now, now, cmd.request_id)
            self._remember(self.holder, cmd.request_id)
            return Admission(True, f"lease {cmd.lease_id} taken")
        if live is None or live.lease_id != cmd.lease_id:
            return self._refuse(self._not_holder(k.value, cmd, live, now))
        why = self._check_id(live, cmd)
        if why:
            return self._refuse(why)
        live.last_beat = now
        if k is K.RELEASE:
            self.holder = None
            return Admission(True, f"lease {cmd.lease_id} released")
        return Admission(True)

    def expire(self) -> Lease | None:
        """The lease, once, when it has just expired (no heartbeat for ``timeout_s``)."""
        if self._lost is not None:
            lost, self._lost = self._lost, None
            return lost
        h = self.holder
        if h is not None and self._clock() - h.last_beat > self.timeout_s:
            self.holder = None
            return h
        return None

    # ------------------------------------------------------------ helpers
    def _refuse(self, reason: str) -> Admission:
        self.refused += 1
        return Admission(False, reason)

    def _check_id(self, lease: Lease, cmd: OperatorCommand) -> str:
        rid = cmd.request_id
        what = cmd.command.value
        if rid in lease.seen_set:
            return (f"{what} refused: request_id {rid} was already used in lease "
                    f"{lease.lease_id}: a replayed command")
        if rid <= lease.floor_request_id or rid < lease.top_request_id - ID_WINDOW:
            return (f"{what} refused: request_id {rid} is older than the lease's window "
                    f"(highest {lease.top_request_id}, window {ID_WINDOW}): a replayed command")
        self._remember(lease, rid)
        return ""

    @staticmethod
    def _remember(lease: Lease, rid: int) -> None:
        lease.seen.append(rid)
        lease.seen_set.add(rid)
        if rid > lease.top_request_id:
            lease.top_request_id = rid
        while len(lease.seen) > SEEN_MAX or (
                lease.seen and lease.seen[0] < lease.top_request_id - ID_WINDOW):
            old = lease.seen.popleft()
            lease.seen_set.discard(old)
            lease.floor_request_id = max(lease.floor_request_id, old)

    def _not_holder(self, what: str, cmd: OperatorCommand, live: Lease | None,
                    now: float) -> str:
        if live is None:
            if self.holder is not None and self.holder.lease_id == cmd.lease_id:
                return (f"{what} refused: lease {cmd.lease_id} expired (no heartbeat for "
                        f"{now - self.holder.last_beat:.2f} s, limit {self.timeout_s:g} s); "
                        "take it again")
            return (f"{what} refused: no operator holds the lease; take it first "
                    "(hil cmd take, or hil console)")
        if cmd.lease_id == 0:
            return (f"{what} refused: no lease given; the lease is held by "
                    f"{live.operator or 'an operator'} (lease {live.lease_id})")
        return (f"{what} refused: lease {cmd.lease_id} does not hold control; "
                f"{live.operator or 'an operator'} does (lease {live.lease_id})")
