"""Operator and simulator commands over LCM, both ends.

* :class:`CommandReceiver` drains commands with ``lc.handle_timeout(0)`` in a
  loop (one call dispatches at most one message), bounded by ``max_per_poll`` so
  a flood cannot stall a tick. Each command is validated (:mod:`lcmtypes.codec`);
  a refused one is acked with the reason (field, value, limit) and not returned.
  Commands are never silently merged: a repeat of the same (lease, request id,
  content) -- a console resending after a lost ack -- is re-acked with the first
  answer and not returned twice; the same (lease, request id) with other content
  is refused with the reason; an ESTOP is returned whatever its id (and whatever
  its authentication). With an HMAC key, every other command must carry the right
  tag (:mod:`lcmtypes.auth`), else it is refused and counted. Who may command at
  all is the controller's lease (``hil.operator_lease``).
* :class:`CommandClient` (console / test side) sends a command and waits,
  bounded, for its ack; :class:`MessageCollector` gathers decoded messages of a
  channel.

The LCM object used by ``CommandReceiver`` must be handled by one thread only
(the control thread). The controller and the fake robot use the receiver; the
console, ``hil cmd`` and the tests the client.
"""
from __future__ import annotations

import dataclasses
import itertools
import threading
import time
from collections import OrderedDict
from typing import Any, Callable

import lcm

from lcmtypes import auth, channels, codec
from lcmtypes.hubo_lcm import command_ack_t, operator_command_t, sim_command_t
from lcmtypes.messages import (LIMITS, CommandAck, CommandError, CommandLimits, OperatorCommand,
                               OperatorCommandKind, SimCommand)

__all__ = ["CommandReceiver", "ReceiverStats", "CommandClient", "MessageCollector", "make_lcm",
           "default_operator_name"]


def make_lcm(url: str | None = None) -> lcm.LCM:
    """An LCM instance on ``url`` (default: :func:`lcmtypes.channels.resolve_url`)."""
    return lcm.LCM(channels.resolve_url(url))


@dataclasses.dataclass
class ReceiverStats:
    received: int = 0        # messages dispatched on the command channel
    accepted: int = 0        # valid commands returned by poll()
    refused: int = 0         # invalid commands, acked with the reason
    duplicates: int = 0      # identical repeats (lease, request_id, content), re-acked
    reused_ids: int = 0      # same (lease, request_id), other content: refused
    auth_failures: int = 0   # missing / wrong HMAC tag: refused
    decode_errors: int = 0   # not a decodable command (cannot be acked)
    last_refusal: str = ""


class CommandReceiver:
    """Drains operator (``kind="operator"``) or simulator (``kind="sim"``) commands.

    ``auto_ack=True`` acks every valid command as accepted when it is received;
    with ``auto_ack=False`` the caller decides and calls :meth:`ack` (refusals of
    invalid commands are always sent by the receiver).
    """

    def __init__(self, lc: lcm.LCM, *, kind: str = "operator", channel: str | None = None,
                 ack_channel: str | None = None, limits: CommandLimits = LIMITS,
                 auto_ack: bool = True, max_per_poll: int = 64, remember: int = 64,
                 hmac_key: bytes | None = None, estop_only: bool = False):
        if kind == "operator":
            self._lcm_type, self._from = operator_command_t, codec.operator_command_from_lcm
            channel = channel or channels.OPERATOR_COMMAND
            ack_channel = ack_channel or channels.OPERATOR_ACK
        elif kind == "sim":
            self._lcm_type, self._from = sim_command_t, codec.sim_command_from_lcm
            channel = channel or channels.SIM_COMMAND
            ack_channel = ack_channel or channels.SIM_ACK
        else:
            raise ValueError(f"kind must be 'operator' or 'sim', got {kind!r}")
        if max_per_poll < 1:
            raise ValueError("max_per_poll must be >= 1")
        if hmac_key is not None and kind != "operator":
            raise ValueError("HMAC authentication is for operator commands")
        self._lc = lc
        self.kind = kind
        self.channel, self.ack_channel = channel, ack_channel
        self.limits = limits
        self.auto_ack = auto_ack
        self.max_per_poll = int(max_per_poll)
        self._remember = int(remember)
        self._key = hmac_key
        self.estop_only = estop_only     # the e-stop channel: anything else is refused
        # (lease_id, request_id) -> (content fingerprint, first answer or None = pending)
        self._answers: OrderedDict[tuple[int, int], tuple[bytes, CommandAck | None]] = OrderedDict()
        self._inbox: list = []
        self._ack_seq = itertools.count()
        self.stats = ReceiverStats()
        self._sub = lc.subscribe(channel, self._on_message)

    def close(self) -> None:
        if self._sub is not None:
            self._lc.unsubscribe(self._sub)
            self._sub = None

    def poll(self) -> list:
        """Dispatch pending messages (``handle_timeout(0)`` until none is left or
        ``max_per_poll`` were handled); return the valid commands, oldest first."""
        for _ in range(self.max_per_poll):
            if self._lc.handle_timeout(0) <= 0:
                break
        out, self._inbox = self._inbox, []
        return out

    def ack(self, cmd_or_id, accepted: bool, reason: str = "", lease_id: int | None = None) -> CommandAck:
        """Answer a command (or a request id, with ``lease_id``); remembered as the
        first answer of its (lease, request id)."""
        if isinstance(cmd_or_id, int):
            rid, lease = cmd_or_id, int(lease_id or 0)
        else:
            rid, lease = cmd_or_id.request_id, int(getattr(cmd_or_id, "lease_id", 0))
        a = CommandAck(int(rid), bool(accepted), str(reason), lease)
        key = (lease, int(rid))
        prev = self._answers.get(key)
        if prev is not None and prev[1] is None:
            self._answers[key] = (prev[0], a)
        self._publish_ack(a)
        return a

    def _publish_ack(self, a: CommandAck) -> None:
        self._lc.publish(self.ack_channel, codec.ack_to_lcm(a, seq=next(self._ack_seq)).encode())

    def _remember_answer(self, key: tuple[int, int], content: bytes,
                         a: CommandAck | None) -> None:
        if key[1] == 0:          # request id 0 = "no id": never deduplicated
            return
        self._answers[key] = (content, a)
        while len(self._answers) > self._remember:
            self._answers.popitem(last=False)

    @staticmethod
    def _content(m) -> bytes:
        """What identifies a command beyond its sender's clock and counter: the
        encoding with utime, seq and the tag zeroed."""
        utime, seq = m.utime, m.seq
        m.utime = m.seq = 0
        try:
            return auth.untagged(m) if hasattr(m, "auth_len") else m.encode()
        finally:
            m.utime, m.seq = utime, seq

    def _refuse(self, rid: int, lease: int, why: str) -> None:
        self.stats.refused += 1
        self.stats.last_refusal = why
        self._publish_ack(CommandAck(int(rid), False, why, lease))

    def _on_message(self, channel: str, data: bytes) -> None:
        self.stats.received += 1
        try:
            m = self._lcm_type.decode(data)
        except Exception:  # noqa: BLE001 - anything on the channel: count, never raise
            self.stats.decode_errors += 1
            return
        try:
            self._on_decoded(m)
        except Exception as e:  # noqa: BLE001 - a bug here must not stop the tick
            self.stats.decode_errors += 1
            self.stats.last_refusal = f"internal error on a command: {type(e).__name__}: {e}"

    def _on_decoded(self, m) -> None:
        rid = int(m.request_id)
        lease = int(getattr(m, "lease_id", 0))
        estop = self.kind == "operator" and str(m.command).strip().lower() == "estop"
        if estop:
            # anyone may e-stop, always: whatever its id, lease or tag
            cmd = OperatorCommand(OperatorCommandKind.ESTOP, rid, lease_id=max(0, lease))
            self.stats.accepted += 1
            self._inbox.append(cmd)
            if self.auto_ack:
                self.ack(cmd, True)
            return
        if self.estop_only:
            self._refuse(rid, lease, f"{m.command!s:.16} refused: only estop on {self.channel}")
            return
        if self._key is not None:
            why = auth.verify(m, self._key)
            if why is not None:
                self.stats.auth_failures += 1
                self._refuse(rid, lease, f"{m.command!s:.16} refused: {why}")
                return
        key = (lease, rid)
        content = self._content(m)
        prev = self._answers.get(key)
        if rid != 0 and prev is not None:
            if prev[0] == content:
                self.stats.duplicates += 1
                if prev[1] is not None:      # re-send the first answer; None = still pending
                    self._publish_ack(prev[1])
                return
            self.stats.reused_ids += 1
            self._refuse(rid, lease, f"{m.command!s:.16} refused: request_id {rid} was already "
                                     "used for a different command (ids must not be reused)")
            return
        try:
            cmd = self._from(m, self.limits)
        except CommandError as e:
            self._remember_answer(key, content, CommandAck(rid, False, str(e), lease))
            self._refuse(rid, lease, str(e))
            return
        self.stats.accepted += 1
        self._remember_answer(key, content, None)
        self._inbox.append(cmd)
        if self.auto_ack:
            self.ack(cmd, True)


# ---------------------------------------------------------------- console side
def default_operator_name() -> str:
    """``user@host`` of this process (shown in the controller's status as the holder)."""
    import getpass
    import socket
    try:
        user = getpass.getuser()
    except Exception:  # noqa: BLE001 - no user name (container): still an operator
        user = "?"
    return f"{user}@{socket.gethostname()}"[:64]


class CommandClient:
    """Send a command and wait (bounded) for its ack. Resends with the same
    request_id on timeout; the receiver answers a duplicate with the first ack.

    Operator commands carry the client's lease (``take`` chooses a random lease id;
    ``lease_id`` joins one held elsewhere) and, with ``hmac_key``, an HMAC tag.
    ``start_heartbeat`` keeps the lease alive from a thread while the process lives
    (the dead-man: a console that dies stops renewing it). Request ids come from
    the microsecond clock, strictly increasing (``hil.operator_lease``)."""

    def __init__(self, lc: lcm.LCM, *, kind: str = "operator", channel: str | None = None,
                 ack_channel: str | None = None, first_request_id: int | None = None,
                 operator: str | None = None, lease_id: int = 0,
                 hmac_key: bytes | None = None):
        if kind not in ("operator", "sim"):
            raise ValueError(f"kind must be 'operator' or 'sim', got {kind!r}")
        self._lc = lc
        self.kind = kind
        default_ch = (channels.OPERATOR_COMMAND, channels.OPERATOR_ACK) if kind == "operator" \
            else (channels.SIM_COMMAND, channels.SIM_ACK)
        self.channel = channel or default_ch[0]
        self.ack_channel = ack_channel or default_ch[1]
        self._last_id = (int(first_request_id) - 1) if first_request_id is not None else 0
        self._fixed_ids = first_request_id is not None
        self._seq = itertools.count()
        self._lock = threading.Lock()         # ids and publishing (the heartbeat thread)
        self._acks: dict[tuple[int, int], CommandAck] = {}
        self._waiting: set[tuple[int, int]] = set()
        self.operator = operator if operator is not None else default_operator_name()
        self.lease_id = int(lease_id)
        self._key = hmac_key
        self._hb_stop: threading.Event | None = None
        self._hb_thread: threading.Thread | None = None
        self.heartbeats_sent = 0
        self._sub = lc.subscribe(self.ack_channel, self._on_ack)

    def close(self) -> None:
        self.stop_heartbeat()
        if self._sub is not None:
            self._lc.unsubscribe(self._sub)
            self._sub = None

    def next_request_id(self) -> int:
        with self._lock:
            nxt = self._last_id + 1
            if not self._fixed_ids:
                nxt = max(nxt, time.time_ns() // 1000)
            self._last_id = nxt
            return nxt

    def _on_ack(self, channel: str, data: bytes) -> None:
        try:
            a = codec.ack_from_lcm(command_ack_t.decode(data))
        except Exception:  # noqa: BLE001 - garbage on the ack channel
            return
        key = (a.lease_id, a.request_id)
        if key in self._waiting:              # only acks this client waits for
            self._acks.setdefault(key, a)

    def _encode(self, cmd: OperatorCommand | SimCommand) -> bytes:
        if isinstance(cmd, OperatorCommand):
            m = codec.operator_command_to_lcm(cmd, seq=next(self._seq))
            if self._key is not None:
                auth.sign(m, self._key)
            return m.encode()
        return codec.sim_command_to_lcm(cmd, seq=next(self._seq)).encode()

    def _stamp(self, cmd):
        if not cmd.request_id:
            cmd = dataclasses.replace(cmd, request_id=self.next_request_id())
        if isinstance(cmd, OperatorCommand) and not cmd.lease_id \
                and cmd.command is not OperatorCommandKind.ESTOP:
            cmd = dataclasses.replace(cmd, lease_id=self.lease_id)
        if isinstance(cmd, OperatorCommand) and not cmd.operator:
            cmd = dataclasses.replace(cmd, operator=self.operator)
        return cmd

    def send(self, cmd: OperatorCommand | SimCommand, timeout_s: float = 1.0,
             retries: int = 2) -> CommandAck:
        """Publish ``cmd`` (request id, lease and operator filled in if unset) and
        return its ack.

        Raises CommandError before sending if ``cmd`` is invalid, TimeoutError if
        no ack arrives within ``timeout_s`` per attempt."""
        cmd = self._stamp(cmd)
        data = self._encode(cmd)              # validates: CommandError before sending
        estop = isinstance(cmd, OperatorCommand) and cmd.command is OperatorCommandKind.ESTOP
        rid = cmd.request_id
        key = (getattr(cmd, "lease_id", 0), rid)
        self._waiting.add(key)
        try:
            for _attempt in range(retries + 1):
                with self._lock:
                    if estop:                 # the e-stop's own channel first
                        self._lc.publish(channels.ESTOP, data)
                    self._lc.publish(self.channel, data)
                end = time.monotonic() + timeout_s
                while key not in self._acks:
                    rem_ms = int((end - time.monotonic()) * 1000)
                    if rem_ms <= 0:
                        break
                    self._lc.handle_timeout(rem_ms)
                if key in self._acks:
                    return self._acks.pop(key)
        finally:
            self._waiting.discard(key)
            self._acks.pop(key, None)
        raise TimeoutError(f"no ack for {cmd.command.value} (request_id {rid}) on "
                           f"{self.ack_channel} after {retries + 1} x {timeout_s:g} s")

    # ------------------------------------------------------------ the lease
    def take(self, timeout_s: float = 1.0, retries: int = 2) -> CommandAck:
        """Take the operator lease (a new random lease id unless one is set)."""
        import secrets
        if not self.lease_id:
            self.lease_id = secrets.randbits(62) + 1
        return self.send(OperatorCommand(OperatorCommandKind.TAKE, lease_id=self.lease_id),
                         timeout_s, retries)

    def release(self, timeout_s: float = 1.0, retries: int = 1) -> CommandAck:
        self.stop_heartbeat()
        return self.send(OperatorCommand(OperatorCommandKind.RELEASE), timeout_s, retries)

    def heartbeat(self) -> None:
        """Renew the lease (fire and forget: the controller answers only a refusal)."""
        cmd = self._stamp(OperatorCommand(OperatorCommandKind.HEARTBEAT))
        data = self._encode(cmd)
        with self._lock:
            self._lc.publish(self.channel, data)
        self.heartbeats_sent += 1

    def start_heartbeat(self, period_s: float = 0.1) -> None:
        """Heartbeats every ``period_s`` from a daemon thread until ``stop_heartbeat``."""
        if self._hb_thread is not None:
            return
        stop = self._hb_stop = threading.Event()

        def run() -> None:
            while not stop.wait(period_s):
                try:
                    self.heartbeat()
                except Exception:  # noqa: BLE001 - LCM gone: the lease lapses, as it should
                    return
        self._hb_thread = threading.Thread(target=run, name="lease-heartbeat", daemon=True)
        self._hb_thread.start()

    def stop_heartbeat(self) -> None:
        if self._hb_thread is not None:
            self._hb_stop.set()
            self._hb_thread.join(2.0)
            self._hb_thread = None


class MessageCollector:
    """Subscribe to a channel and keep the decoded messages (typed by default,
    raw generated LCM objects with ``raw=True``)."""

    def __init__(self, lc: lcm.LCM, channel: str, *, raw: bool = False,
                 decoder: Callable[[bytes], Any] | None = None, maxlen: int | None = None):
        self._lc = lc
        self.channel = channel
        self._decode = decoder or (codec.decode_lcm if raw else codec.decode)
        self.messages: list = []
        self.errors = 0
        self.maxlen = maxlen
        self._sub = lc.subscribe(channel, self._on)

    def _on(self, channel: str, data: bytes) -> None:
        try:
            self.messages.append(self._decode(data))
        except Exception:
            self.errors += 1
            return
        if self.maxlen is not None and len(self.messages) > self.maxlen:
            del self.messages[0]

    def drain(self, max_messages: int = 10000) -> int:
        """Handle what is pending without blocking; return how many were handled."""
        n = 0
        while n < max_messages and self._lc.handle_timeout(0) > 0:
            n += 1
        return n

    def wait_for(self, n: int, timeout_s: float = 1.0) -> bool:
        """Handle messages until ``n`` are collected or ``timeout_s`` passes."""
        end = time.monotonic() + timeout_s
        while len(self.messages) < n:
            rem_ms = int((end - time.monotonic()) * 1000)
            if rem_ms <= 0:
                return False
            self._lc.handle_timeout(rem_ms)
        return True

    def close(self) -> None:
        if self._sub is not None:
            self._lc.unsubscribe(self._sub)
            self._sub = None
