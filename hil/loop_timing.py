"""The loop's timing statistics: per-tick busy time, compute time and lateness in
1-us histograms (p50 / p99 / max since start, published in the status), overruns,
skipped periods, and the counters that attribute an overrun to the machine not
running the loop thread (``LoopTimer``).

Lateness is the wake-up after the absolute deadline (real time only), busy time the
wake-up .. end of the tick's work, compute time the control core and the output
checks (only when the core runs). An overrun is a tick that ends after the next
deadline (real time only; whole missed periods are skipped, counted).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from lcmtypes.messages import LoopStats

__all__ = ["Histogram", "LoopTimer", "LATE_WAKEUP_US", "DESCHEDULED_US", "OVERRUN_TIMES",
           "LATE_WAKEUP_NS", "DESCHEDULED_NS", "OVERRUN_NOT_RUN", "OVERRUN_FOLLOW_ON"]


class Histogram:
    """Durations in microseconds: 1-us bins up to ``fine_us``, 100-us bins up to
    ``max_us`` (above: the last bin; the maximum is kept exactly). O(1) per sample:
    ``add`` appends the sample's bin to a list (a numpy element update costs more
    than the rest of ``add``), counted into ``h`` in one ``bincount`` when it is read
    or the list is ``PENDING`` long; percentiles on demand from one cumulative sum."""

    COARSE_US = 100
    PENDING = 1024

    def __init__(self, fine_us: int = 5000, max_us: int = 100_000):
        self.fine = fine_us
        self.nbins = fine_us + (max_us - fine_us) // self.COARSE_US + 1
        self._h = np.zeros(self.nbins, dtype=np.int64)
        self._pending: list[int] = []
        self.n = 0
        self.max = 0.0
        self.total = 0.0

    @property
    def h(self) -> np.ndarray:
        """Samples per bin."""
        if self._pending:
            self._flush()
        return self._h

    def _flush(self) -> None:
        self._h += np.bincount(self._pending, minlength=self.nbins)
        self._pending = []

    def _bin(self, us: float) -> int:
        if us < self.fine:
            return int(us) if us > 0 else 0
        i = self.fine + int((us - self.fine) // self.COARSE_US)
        return i if i < self.nbins else self.nbins - 1

    def _value(self, i: int) -> float:
        return float(i if i < self.fine else self.fine + (i - self.fine) * self.COARSE_US)

    def add(self, us: float) -> None:
        if us < self.fine:                     # _bin, inlined
            i = int(us) if us > 0 else 0
        else:
            i = self.fine + int((us - self.fine) // self.COARSE_US)
            if i >= self.nbins:
                i = self.nbins - 1
        p = self._pending
        p.append(i)
        if len(p) >= self.PENDING:
            self._flush()
        self.n += 1
        self.total += us
        if us > self.max:
            self.max = us

    def percentiles(self, qs: Sequence[float]) -> list[float]:
        """Lower bin edges of the q-th percentiles (capped at the exact maximum)."""
        if self.n == 0:
            return [0.0 for _ in qs]
        c = np.cumsum(self.h)
        out = []
        for q in qs:
            i = int(np.searchsorted(c, max(1, math.ceil(q / 100.0 * self.n))))
            out.append(min(self._value(i), self.max))
        return out

    def percentile(self, q: float) -> float:
        return self.percentiles((q,))[0]

    def summary(self) -> dict:
        p50, p99 = self.percentiles((50, 99))
        return {"p50": p50, "p99": p99, "max": round(self.max, 1),
                "mean": round(self.total / self.n, 1) if self.n else 0.0}


LATE_WAKEUP_US = 500.0   # a wake-up this late: the CPU was not given to the loop in time
DESCHEDULED_US = 300.0   # a tick whose wall time exceeds its thread's CPU time by more: the
#                          thread was not run in between (it does not block in real time)
OVERRUN_TIMES = 1000     # wake-up times of the first overruns, in the summary (benchmarks
#                          line them up with the machine's steal time)
LATE_WAKEUP_NS = int(LATE_WAKEUP_US * 1000)
DESCHEDULED_NS = int(DESCHEDULED_US * 1000)
OVERRUN_NOT_RUN = 1      # overrun_at flag: the thread was not run (late wake-up or descheduled)
OVERRUN_FOLLOW_ON = 2    # overrun_at flag: started at once, the tick before ended after this
#                          one's deadline (a follow-on of that overrun)


class LoopTimer:
    """Per-tick statistics. ``late_wakeups`` / ``overruns_after_late_wakeup`` and
    ``descheduled`` / ``overruns_while_descheduled`` only attribute: an overrun of a
    tick that started more than ``LATE_WAKEUP_US`` late after a real sleep, or whose
    thread got more than ``DESCHEDULED_US`` less CPU time than wall time (the loop
    thread does not block in real time: it busy-polls the drain and takes the GIL
    back within the switch interval), was caused by the machine not running a
    SCHED_FIFO thread on its own CPU -- on a VM, the host -- and is still an
    overrun."""

    def __init__(self):
        self.busy = Histogram()        # wake-up .. end of the tick's work
        self.compute = Histogram()     # control core + safety (only when it runs)
        self.lateness = Histogram()    # wake-up after the absolute deadline (real time)
        self.overruns = 0
        self.skipped = 0               # whole periods skipped after an overrun
        self.late_wakeups = 0          # slept, and woke more than LATE_WAKEUP_US after the deadline
        self.late_overruns = 0         # overruns of those ticks (counted in overruns too)
        self.descheduled = 0           # ticks whose thread was not run for > DESCHEDULED_US
        self.descheduled_overruns = 0  # overruns of those ticks (counted in overruns too)
        self.not_run_overruns = 0      # overruns of ticks late or descheduled (either, once)
        self.preempted = 0             # ticks in which the guest kernel preempted the thread
        #                                (involuntary switches: RT throttling, a higher
        #                                priority); a host stall does not show here
        self.overrun_at: list[tuple[int, int]] = []   # first OVERRUN_TIMES: (CLOCK_MONOTONIC
        #   ns of the wake-up, OVERRUN_NOT_RUN | OVERRUN_FOLLOW_ON flags)
        self.gc_runs = 0
        self.ticks = 0
        self.worst: list[tuple[float, int]] = []   # (busy us, tick) of the slowest ticks

    def note(self, busy_us: float, tick: int) -> None:
        """Keep the 5 slowest ticks (cheap: only when a tick beats the fifth)."""
        w = self.worst
        if len(w) < 5 or busy_us > w[-1][0]:
            w.append((round(busy_us, 1), tick))
            w.sort(reverse=True)
            del w[5:]

    def add_tick(self, busy_us: float, late_us: float, tick: int) -> None:
        """One timed tick: its busy time and lateness (0 in lock-step)."""
        self.busy.add(busy_us)
        self.note(busy_us, tick)
        self.lateness.add(late_us)
        self.ticks += 1

    def attribute(self, wake_ns: int, late_ns: int, slept: bool, off_cpu_ns: int,
                  overrun: bool) -> None:
        """Real time: count a late wake-up after a real sleep, a tick whose thread was
        not run, and (``overrun``) the overrun with its attribution."""
        late_start = slept and late_ns > LATE_WAKEUP_NS
        if late_start:
            self.late_wakeups += 1
        descheduled = off_cpu_ns > DESCHEDULED_NS
        if descheduled:
            self.descheduled += 1
        if not overrun:
            return
        self.overruns += 1
        if len(self.overrun_at) < OVERRUN_TIMES:
            self.overrun_at.append((wake_ns, (OVERRUN_NOT_RUN if late_start or descheduled else 0)
                                    | (OVERRUN_FOLLOW_ON if not slept else 0)))
        if late_start:
            self.late_overruns += 1
        if descheduled:
            self.descheduled_overruns += 1
        if late_start or descheduled:
            self.not_run_overruns += 1

    def loop_stats(self) -> LoopStats:
        b, lt = self.busy, self.lateness
        b50, b99 = b.percentiles((50, 99))
        return LoopStats(self.ticks, b50, b99, b.max, lt.percentile(99), lt.max, self.overruns)

    def summary(self) -> dict:
        return {"ticks": self.ticks, "busy_us": self.busy.summary(),
                "compute_us": self.compute.summary(), "lateness_us": self.lateness.summary(),
                "overruns": self.overruns,
                "overrun_pct": round(100.0 * self.overruns / self.ticks, 4) if self.ticks else 0.0,
                "late_wakeups": self.late_wakeups, "late_wakeup_us": LATE_WAKEUP_US,
                "overruns_after_late_wakeup": self.late_overruns,
                "descheduled_ticks": self.descheduled, "descheduled_us": DESCHEDULED_US,
                "overruns_while_descheduled": self.descheduled_overruns,
                "overruns_thread_not_run": self.not_run_overruns,
                "ticks_preempted_in_guest": self.preempted,
                "overrun_at_ns": self.overrun_at,
                "skipped_periods": self.skipped, "gc_runs": self.gc_runs,
                "slowest_ticks": [{"tick": k, "busy_us": b} for b, k in self.worst]}
