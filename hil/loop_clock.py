"""The loop's two clocks: what starts the next tick (DESIGN §1, step 9).

* lock-step (``run_lockstep``): no sleep, the next tick starts as soon as this one is
  done (the fake robot steps its physics on each SYNC);
* real time (``run_realtime``): sleep to the absolute deadline (``deadline +=
  period``, ``clock_nanosleep(TIMER_ABSTIME)``, ``AbsoluteSleeper``); controller time
  is the deadline's, so whole periods lost to an overrun are skipped (counted) and
  advance it too.

Both feed ``hil.loop_timing.LoopTimer`` and leave out the one tick the loop marks
``untimed`` (the INIT tick that warms the control core up); the real-time clock is
re-anchored after it. With the garbage collector frozen (``frozen_gc``) a
generation-0 collection runs every ``realtime.gc_every_ticks`` ticks, in real time
only when the tick has ``realtime.gc_slack_us`` of slack left.
"""
from __future__ import annotations

import ctypes
import errno
import gc
import resource
import time
from contextlib import contextmanager
from typing import Iterator, Protocol

from hil.loop_timing import LoopTimer
from hil.process_config import RealtimeSpec
from hil.realtime import libc
from lcmtypes.messages import LoopTiming

__all__ = ["AbsoluteSleeper", "Ticked", "frozen_gc", "run_lockstep", "run_realtime",
           "TIMER_ABSTIME"]

TIMER_ABSTIME = 1          # <time.h> flag of clock_nanosleep (not in the stdlib)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class AbsoluteSleeper:
    """Sleep until an absolute CLOCK_MONOTONIC time (``time.monotonic_ns`` base):
    ``clock_nanosleep(TIMER_ABSTIME)`` via ctypes (GIL released), ``time.sleep`` if
    that is unavailable; optional busy-wait for the last ``spin_us``."""

    def __init__(self, spin_us: float = 0.0):
        self.spin_ns = int(spin_us * 1000)
        self._ts = _Timespec()
        try:
            self._fn = libc().clock_nanosleep
            self._fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                                 ctypes.c_void_p]
            self._fn.restype = ctypes.c_int
        except (AttributeError, OSError):
            self._fn = None

    def sleep_until(self, deadline_ns: int) -> None:
        target = deadline_ns - self.spin_ns
        if self._fn is not None:
            ts = self._ts
            ts.tv_sec, ts.tv_nsec = divmod(target, 1_000_000_000)
            # clock_nanosleep returns the error number (it does not set errno)
            while self._fn(time.CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == errno.EINTR:
                if time.monotonic_ns() >= target:
                    break
        else:
            rem = (target - time.monotonic_ns()) / 1e9
            if rem > 0:
                time.sleep(rem)
        if self.spin_ns:
            while time.monotonic_ns() < deadline_ns:
                pass


class Ticked(Protocol):
    """What a clock drives (``hil.controller_loop.ControllerProcess``)."""

    tick_index: int            # set by the real-time clock before each tick
    untimed: bool              # this tick is left out of the statistics (reset by the clock)
    last_timing: LoopTiming    # the last timed tick's, for the telemetry

    def tick(self) -> bool: ...


@contextmanager
def frozen_gc(enabled: bool) -> Iterator[None]:
    """``gc.freeze()`` + ``gc.disable()`` for the loop (start-up objects never scanned
    again; collections only where the clock allows them), undone on the way out."""
    if not enabled:
        yield
        return
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def run_lockstep(loop: Ticked, timer: LoopTimer, max_ticks: int, gc_every: int) -> None:
    """Tick back to back until ``loop.tick()`` is False (or ``max_ticks`` timed ticks);
    ``gc_every`` > 0: a generation-0 collection every that many ticks."""
    clock = time.perf_counter_ns
    last = clock()
    running = True
    while running:
        running = loop.tick()
        now = clock()
        if loop.untimed:
            loop.untimed = False
            last = now
            continue
        busy_us = (now - last) * 1e-3
        timer.add_tick(busy_us, 0.0, loop.tick_index - 1)
        loop.last_timing = LoopTiming(0.0, busy_us, 0)
        if gc_every and timer.ticks % gc_every == 0:
            gc.collect(0)
            timer.gc_runs += 1
            now = clock()
        last = now
        if max_ticks and timer.ticks >= max_ticks:
            break


def run_realtime(loop: Ticked, timer: LoopTimer, rate_hz: float, rt: RealtimeSpec,
                 max_ticks: int, gc_on: bool) -> None:
    """Tick at absolute deadlines of period ``1 / rate_hz`` until ``loop.tick()`` is
    False (or ``max_ticks`` timed ticks); the statistics of ``hil.loop_timing``."""
    sleeper = AbsoluteSleeper(rt.spin_us)
    period = int(round(1e9 / rate_hz))
    gc_slack = int(rt.gc_slack_us * 1000)
    every = rt.gc_every_ticks
    now_ns = time.monotonic_ns
    cpu_ns = time.thread_time_ns
    rusage, RUSAGE_THREAD = resource.getrusage, resource.RUSAGE_THREAD
    last_nivcsw = rusage(RUSAGE_THREAD).ru_nivcsw
    t0 = now_ns() + period
    deadline = t0
    running = True
    since_gc = 0
    while running:
        slept = deadline > now_ns()       # (else the last tick ended after this deadline)
        sleeper.sleep_until(deadline)
        wake = now_ns()
        cpu0 = cpu_ns()
        late = wake - deadline
        loop.tick_index = (deadline - t0) // period
        running = loop.tick()
        end = now_ns()
        busy = end - wake
        off_cpu = busy - (cpu_ns() - cpu0)
        nivcsw = rusage(RUSAGE_THREAD).ru_nivcsw
        if nivcsw != last_nivcsw:          # involuntary context switches in this tick
            timer.preempted += 1
            last_nivcsw = nivcsw
        deadline += period
        if loop.untimed:                   # the warm-up tick: re-anchor
            loop.untimed = False
            deadline += max(0, (end - deadline) // period + 1) * period
            continue
        timer.add_tick(busy * 1e-3, late * 1e-3, loop.tick_index - 1)
        timer.attribute(wake, late, slept, off_cpu, overrun=end > deadline)
        if end > deadline + period:        # whole periods lost: skip them
            n = (end - deadline) // period
            deadline += n * period
            timer.skipped += n
        loop.last_timing = LoopTiming(late * 1e-3, busy * 1e-3, timer.overruns)
        since_gc += 1
        if gc_on and since_gc >= every and deadline - now_ns() > gc_slack:
            gc.collect(0)
            timer.gc_runs += 1
            since_gc = 0
        if max_ticks and timer.ticks >= max_ticks:
            break
