"""LCM side of the controller process: telemetry out (commands in are
:mod:`lcmtypes.command_channel`).

Tick order (DESIGN §1, step 8)::

    publisher.submit(telemetry, sensors, timing)   # O(µs): decimate, snapshot, enqueue
    for cmd in receiver.poll():                    # handle_timeout(0) until empty
        ...                                        # state machine acts on typed commands

:class:`TelemetryPublisher` keeps encoding and ``lc.publish`` off the control path:
``submit`` only counts, decimates, copies the arrays and does a ``put_nowait``; a
background thread encodes and publishes. A full queue drops the sample (counted in
``dropped``), it never blocks the loop. The publisher may share the control thread's
LCM object (``lc.publish`` is thread-safe in liblcm), or own one made from a URL.
"""
from __future__ import annotations

import copy
import dataclasses
import queue
import itertools
import threading
import time
from typing import Any

import lcm
import numpy as np

from robot.types import SensorData, Telemetry
from lcmtypes import channels, codec
from lcmtypes.command_channel import make_lcm
from lcmtypes.messages import LoopTiming

__all__ = ["TelemetryPublisher", "PublisherStats"]

IDLE_WAIT_S = 0.05   # the idle worker's wait for an item: how soon it notices close()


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
    def due(self) -> bool:
        """Whether the next ``submit`` is queued (not decimated away): a caller can skip
        building the telemetry of the other ticks and call ``skip`` instead."""
        return self._ticks % self.decimation == 0

    def skip(self) -> None:
        """A tick not offered (``due()`` was False): counted as a decimated ``submit``."""
        self._ticks += 1
        self.stats.submitted += 1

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
                item = self._q.get(timeout=IDLE_WAIT_S)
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
