"""LCM side of the controller process: telemetry out, operator commands in.

Tick order (DESIGN §1, step 8)::

    publisher.submit(telemetry, sensors, timing)   # O(µs): decimate, snapshot, enqueue
    for cmd in receiver.poll():                    # handle_timeout(0) until empty
        ...                                        # state machine acts on typed commands

* :class:`TelemetryPublisher` keeps encoding and ``lc.publish`` off the control
  path: ``submit`` only counts, decimates, copies the arrays and does a
  ``put_nowait``; a background thread encodes and publishes. A full queue drops
  the sample (counted in ``dropped``), it never blocks the loop.
* :class:`CommandReceiver` drains commands with ``lc.handle_timeout(0)`` in a
  loop (one call dispatches at most one message), bounded by ``max_per_poll`` so
  a flood cannot stall a tick. Each command is validated (:mod:`lcmtypes.codec`);
  a refused one is acked with the reason (field, value, limit) and not returned.
  A repeated ``request_id`` (a console resending after a lost ack) is re-acked
  with the first answer and not returned twice.
* :class:`CommandClient` (console / test side) sends a command and waits,
  bounded, for its ack; :class:`MessageCollector` gathers decoded messages of a
  channel.

The LCM object used by ``CommandReceiver`` must be handled by one thread only
(the control thread). The publisher may share it (``lc.publish`` is thread-safe
in liblcm), or own one made from a URL.
"""
from __future__ import annotations

import copy
import dataclasses
import itertools
import queue
import threading
import time
from collections import OrderedDict
from typing import Any, Callable

import lcm
import numpy as np

from hil.control.types import SensorData, Telemetry
from lcmtypes import channels, codec
from lcmtypes.hubo_lcm import command_ack_t, operator_command_t, sim_command_t
from lcmtypes.messages import (LIMITS, CommandAck, CommandError, CommandLimits, LoopTiming,
                               OperatorCommand, SimCommand)

__all__ = ["TelemetryPublisher", "PublisherStats", "CommandReceiver", "ReceiverStats",
           "CommandClient", "MessageCollector", "make_lcm"]


def make_lcm(url: str | None = None) -> lcm.LCM:
    """An LCM instance on ``url`` (default: :func:`lcmtypes.channels.resolve_url`)."""
    return lcm.LCM(channels.resolve_url(url))


def _snapshot_telemetry(tel: Telemetry) -> Telemetry:
    """Shallow copy with private copies of the arrays (the core may reuse buffers)."""
    d = getattr(tel, "__dict__", None)
    if d is None:  # a slotted subclass: slower generic path
        snap = copy.copy(tel)
        for f in dataclasses.fields(snap):
            v = getattr(snap, f.name)
            if isinstance(v, np.ndarray):
                setattr(snap, f.name, v.copy())
        return snap
    d = d.copy()
    for k, v in d.items():
        if type(v) is np.ndarray:
            d[k] = v.copy()
    snap = object.__new__(type(tel))
    snap.__dict__.update(d)
    return snap


@dataclasses.dataclass
class PublisherStats:
    submitted: int = 0     # telemetry ticks offered (before decimation)
    enqueued: int = 0      # items put in the queue
    dropped: int = 0       # items refused because the queue was full
    published: int = 0     # items encoded and published
    errors: int = 0        # items that failed to encode/publish
    last_error: str = ""


class TelemetryPublisher:
    """Queue + background thread publishing telemetry (and other typed messages).

    ``decimation`` n publishes every n-th submitted tick (the first one
    included); :meth:`for_rates` derives it from the control and publish rates.
    """

    def __init__(self, lc: lcm.LCM | None = None, url: str | None = None, *,
                 channel: str = channels.TELEMETRY, decimation: int = 1,
                 queue_size: int = 256, snapshot: bool = True, autostart: bool = True):
        if int(decimation) < 1:
            raise ValueError(f"decimation must be >= 1, got {decimation}")
        if int(queue_size) < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self._lc = lc if lc is not None else make_lcm(url)
        self.channel = channel
        self.decimation = int(decimation)
        self.snapshot = snapshot
        self._q: queue.Queue = queue.Queue(maxsize=int(queue_size))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq: dict[str, itertools.count] = {}
        self._ticks = 0
        self.stats = PublisherStats()
        if autostart:
            self.start()

    @staticmethod
    def decimation_for(control_hz: float, publish_hz: float) -> int:
        if publish_hz <= 0 or control_hz <= 0:
            raise ValueError("rates must be > 0")
        return max(1, int(round(control_hz / publish_hz)))

    @classmethod
    def for_rates(cls, control_hz: float, publish_hz: float, **kw) -> "TelemetryPublisher":
        return cls(decimation=cls.decimation_for(control_hz, publish_hz), **kw)

    # ---------------------------------------------------------- hot path
    def submit(self, tel: Telemetry, sensors: SensorData | None = None,
               timing: LoopTiming | None = None, tick: int | None = None) -> bool:
        """Offer this tick's telemetry; True if it was queued for publication."""
        n = self._ticks
        self._ticks = n + 1
        self.stats.submitted += 1
        if n % self.decimation:
            return False
        if self.snapshot:
            tel = _snapshot_telemetry(tel)
            if sensors is not None:
                sensors = SensorData(sensors.t, np.array(sensors.q, float),
                                     np.array(sensors.qd, float), np.array(sensors.tau, float),
                                     sensors.ft_left, sensors.ft_right, sensors.imu,
                                     sensors.fresh)
            if timing is not None:
                timing = LoopTiming(timing.lateness_us, timing.compute_us, timing.overruns)
        return self._put((self.channel, "tel", tel, sensors, timing, n if tick is None else tick))

    def submit_message(self, channel: str, msg: Any) -> bool:
        """Queue any typed message (ControllerStatus, GroundTruth, ...), not decimated."""
        return self._put((channel, "msg", msg))

    def submit_status(self, status) -> bool:
        return self.submit_message(channels.STATUS, status)

    def _put(self, item) -> bool:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.stats.dropped += 1
            return False
        self.stats.enqueued += 1
        return True

    # ---------------------------------------------------------- worker
    def _next_seq(self, channel: str) -> int:
        c = self._seq.get(channel)
        if c is None:
            c = self._seq[channel] = itertools.count()
        return next(c)

    def _publish_one(self, item) -> None:
        channel, kind = item[0], item[1]
        seq = self._next_seq(channel)
        if kind == "tel":
            _, _, tel, sensors, timing, tick = item
            m = codec.telemetry_to_lcm(tel, sensors, timing, tick=tick, seq=seq)
        else:
            m = codec.to_lcm(item[2], seq=seq)
        self._lc.publish(channel, m.encode())

    def _run(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=0.05)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            try:
                self._publish_one(item)
                self.stats.published += 1
            except Exception as e:  # keep publishing; surface the error in stats
                self.stats.errors += 1
                self.stats.last_error = f"{type(e).__name__}: {e}"
            finally:
                self._q.task_done()

    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="telemetry-publisher",
                                        daemon=True)
        self._thread.start()

    def flush(self, timeout: float = 1.0) -> bool:
        """Wait (bounded) until every queued item is published; False on timeout."""
        if self._thread is None or not self._thread.is_alive():
            return self._q.unfinished_tasks == 0
        end = time.monotonic() + timeout
        with self._q.all_tasks_done:
            while self._q.unfinished_tasks:
                rem = end - time.monotonic()
                if rem <= 0:
                    return False
                self._q.all_tasks_done.wait(rem)
        return True

    def close(self, timeout: float = 1.0) -> None:
        """Publish what is queued (bounded by ``timeout``), then stop the thread."""
        if self._thread is None:
            return
        self.flush(timeout)
        self._stop.set()
        self._thread.join(timeout)
        self._thread = None

    @property
    def queue_depth(self) -> int:
        return self._q.qsize()

    def __enter__(self) -> "TelemetryPublisher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------- commands in
@dataclasses.dataclass
class ReceiverStats:
    received: int = 0        # messages dispatched on the command channel
    accepted: int = 0        # valid commands returned by poll()
    refused: int = 0         # invalid commands, acked with the reason
    duplicates: int = 0      # repeated request_ids, re-acked, not returned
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
                 auto_ack: bool = True, max_per_poll: int = 64, remember: int = 64):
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
        self._lc = lc
        self.kind = kind
        self.channel, self.ack_channel = channel, ack_channel
        self.limits = limits
        self.auto_ack = auto_ack
        self.max_per_poll = int(max_per_poll)
        self._remember = int(remember)
        self._answers: OrderedDict[int, CommandAck | None] = OrderedDict()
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

    def ack(self, cmd_or_id, accepted: bool, reason: str = "") -> CommandAck:
        rid = cmd_or_id if isinstance(cmd_or_id, int) else cmd_or_id.request_id
        a = CommandAck(int(rid), bool(accepted), str(reason))
        if rid in self._answers:
            self._answers[rid] = a
        self._lc.publish(self.ack_channel, codec.ack_to_lcm(a, seq=next(self._ack_seq)).encode())
        return a

    def _remember_answer(self, rid: int, a: CommandAck | None) -> None:
        if rid == 0:          # 0 = "no id": never deduplicated
            return
        self._answers[rid] = a
        while len(self._answers) > self._remember:
            self._answers.popitem(last=False)

    def _on_message(self, channel: str, data: bytes) -> None:
        self.stats.received += 1
        try:
            m = self._lcm_type.decode(data)
        except Exception:
            self.stats.decode_errors += 1
            return
        rid = m.request_id
        if rid != 0 and rid in self._answers:
            self.stats.duplicates += 1
            prev = self._answers[rid]
            if prev is not None:       # re-send the first answer; None = still pending
                self._lc.publish(self.ack_channel,
                                 codec.ack_to_lcm(prev, seq=next(self._ack_seq)).encode())
            return
        try:
            cmd = self._from(m, self.limits)
        except CommandError as e:
            self.stats.refused += 1
            self.stats.last_refusal = str(e)
            self._remember_answer(rid, None)
            self.ack(rid, False, str(e))
            return
        self.stats.accepted += 1
        self._remember_answer(rid, None)
        self._inbox.append(cmd)
        if self.auto_ack:
            self.ack(rid, True)


# ---------------------------------------------------------------- console side
class CommandClient:
    """Send a command and wait (bounded) for its ack. Resends with the same
    request_id on timeout; the receiver answers a duplicate with the first ack."""

    def __init__(self, lc: lcm.LCM, *, kind: str = "operator", channel: str | None = None,
                 ack_channel: str | None = None, first_request_id: int | None = None):
        if kind not in ("operator", "sim"):
            raise ValueError(f"kind must be 'operator' or 'sim', got {kind!r}")
        self._lc = lc
        self.kind = kind
        default_ch = (channels.OPERATOR_COMMAND, channels.OPERATOR_ACK) if kind == "operator" \
            else (channels.SIM_COMMAND, channels.SIM_ACK)
        self.channel = channel or default_ch[0]
        self.ack_channel = ack_channel or default_ch[1]
        start = first_request_id if first_request_id is not None else \
            (time.time_ns() // 1000) & 0x7FFFFFFFFFFF   # distinct across console restarts
        self._ids = itertools.count(max(1, int(start)))
        self._seq = itertools.count()
        self._acks: dict[int, CommandAck] = {}
        self._sub = lc.subscribe(self.ack_channel, self._on_ack)

    def close(self) -> None:
        if self._sub is not None:
            self._lc.unsubscribe(self._sub)
            self._sub = None

    def _on_ack(self, channel: str, data: bytes) -> None:
        try:
            a = codec.ack_from_lcm(command_ack_t.decode(data))
        except Exception:
            return
        self._acks.setdefault(a.request_id, a)

    def send(self, cmd: OperatorCommand | SimCommand, timeout_s: float = 1.0,
             retries: int = 2) -> CommandAck:
        """Publish ``cmd`` (request_id assigned if 0) and return its ack.

        Raises CommandError before sending if ``cmd`` is invalid, TimeoutError if
        no ack arrives within ``timeout_s`` per attempt."""
        if not cmd.request_id:
            cmd = dataclasses.replace(cmd, request_id=next(self._ids))
        to_lcm = codec.operator_command_to_lcm if isinstance(cmd, OperatorCommand) \
            else codec.sim_command_to_lcm
        rid = cmd.request_id
        for _attempt in range(retries + 1):
            self._lc.publish(self.channel, to_lcm(cmd, seq=next(self._seq)).encode())
            end = time.monotonic() + timeout_s
            while rid not in self._acks:
                rem_ms = int((end - time.monotonic()) * 1000)
                if rem_ms <= 0:
                    break
                self._lc.handle_timeout(rem_ms)
            if rid in self._acks:
                return self._acks.pop(rid)
        raise TimeoutError(f"no ack for {cmd.command.value} (request_id {rid}) on "
                           f"{self.ack_channel} after {retries + 1} x {timeout_s:g} s")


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
