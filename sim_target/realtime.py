"""The fake robot in real time: free-running physics paced by the wall clock, devices
that sample and reply on their bus's SYNC, commands that take effect on receipt.

The loop keeps physics out of the way of the SYNC it expects (one period after the
last), has the reply sampled and encoded just before it (``_prepare``: the same bytes
as sampling at the SYNC), busy-polls the buses around it, reads the buses round robin,
runs without automatic GC, and records the stretches in which its thread was not run
(``stats.stalls``).

``RealtimeLoop`` is the part of ``CanEmulator`` (``sim_target.can_emulator``) that does
this.
"""
from __future__ import annotations

import time
from typing import Callable

from .devices import COUNTER_MASK
from .plant import aged

STALL_US = 300.0     # a stretch of work whose wall time exceeds its CPU time by more: a stall
STALL_SPANS = 2000   # stall spans kept in the statistics (benchmarks line them up)
MAX_LAG_S = 0.02     # physics this far (or CATCH_UP_STEPS steps) behind the wall clock:
CATCH_UP_STEPS = 10  # the process was not run, the lag is not simulated
GC_SLACK_PERIODS = 0.5   # a GC pass only with this much of a period left before the SYNC
NS_PER_US = 1000


class RealtimeLoop:
    """The real-time clock (a part of ``CanEmulator``)."""

    def _flush_commit(self) -> None:
        """Real time: put the sample of a prepared reply into the histories."""
        if self._uncommitted is not None:
            sample, self._uncommitted = self._uncommitted, None
            self.adapter.commit(sample)


    # ------------------------------------------------- real time: prepared reply
    def _prepare(self, counter: int) -> None:
        """Real time, just before the SYNC with ``counter`` is due: take the sample
        and encode every bus's feedback now (the plant does not move until that SYNC
        is answered, see ``run_realtime``), so the reply is only the sends. Anything
        that could change a frame's values before the SYNC (a physics step, a tare)
        throws it away and the SYNC samples as usual; a command, mode request, clear
        or e-stop in between only changes a driver's status bits, which are checked
        at the SYNC (that driver's frame re-encoded if they differ). Not with fault
        injection or a tare pending (those keep the plain path)."""
        if self._has_faults or self.cfg.faults.saturate or any(
                ft.tare_pending for ft in self.fts.values()):
            self._prep_refused = counter
            return
        self._flush_commit()
        sample = self.adapter.measure(self.stats.steps + 1)
        view = self.adapter.pending_view(sample)
        lat = self.cfg.latency.motor_ticks
        frames = {}
        for side in self.sides:
            fr = [(arb, data) for _, arb, data in
                  self._device_frames(side, counter, view, status=False)]
            checks = []
            for i, m in enumerate(side.motors):     # the motor frames come first
                q, qd, tau = aged(m.history, lat, view)
                checks.append((i, m, q, qd, tau, m.fb_status(tau)))
            frames[id(side)] = (fr, checks)
        self._prepared = (counter, sample, frames)

    def _invalidate(self) -> None:
        self._prepared = None
        self._reply_frames = None


    def run_realtime(self, should_stop: Callable[[], bool], duration_s: float = 0.0) -> None:
        """Free-running physics paced by the wall clock; devices sample on SYNC and
        commands take effect on receipt.

        The host sends SYNC at a fixed rate, so the next one is expected one control
        period after the last: a physics step due within
        ``sync_guard_us`` before that waits until the SYNC is answered (or
        ``sync_hold_us`` after the expected time, if it does not come), so a SYNC never
        waits for a step in progress; from ``sync_spin_us`` before it the loop polls
        the sockets instead of sleeping in ``select`` (a wake-up from ``select`` is
        late). The deferred step runs right after the reply and the
        plant's time catches up with the wall clock (``target``), so physics keeps
        the wall-clock pace: a step is at most ``sync_guard_us + sync_hold_us`` late,
        never lost. One step per pass of the loop, so after a stall the catch-up is
        interleaved with the SYNCs instead of a burst that makes the next ones wait;
        a stall of more than ``MAX_LAG_S`` (the process did not run) is not simulated
        (``stats.physics_skipped_s``): the world stood still with the process."""
        import gc
        gc_every = self.cfg.gc_every_s
        if gc_every > 0:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            self._run_realtime(should_stop, duration_s, gc_every)
        finally:
            if gc_every > 0:
                gc.enable()
                gc.unfreeze()

    def _run_realtime(self, should_stop: Callable[[], bool], duration_s: float,
                      gc_every: float) -> None:
        import gc
        dt = self.cfg.physics_dt_s
        period = self.cfg.period_s
        guard = self.cfg.sync_guard_us * 1e-6
        hold = self.cfg.sync_hold_us * 1e-6
        spin = self.cfg.sync_spin_us * 1e-6
        wall = self._wall
        t0 = wall()
        sim0 = self.plant.time
        next_t = t0
        next_gc = t0 + gc_every
        max_lag = max(MAX_LAG_S, CATCH_UP_STEPS * dt)
        mono, cpu = time.monotonic_ns, time.thread_time_ns
        import resource
        rusage, RUSAGE_THREAD = resource.getrusage, resource.RUSAGE_THREAD
        nivcsw = [rusage(RUSAGE_THREAD).ru_nivcsw]
        seg = [mono(), cpu()]
        stall_ns = int(STALL_US * NS_PER_US)
        stats = self.stats

        def wait(timeout: float) -> None:
            """``_wait``, and the stretch since the last one checked for a stall: this
            thread (SCHED_FIFO on its own CPU, not blocking in between) not run."""
            w, c = mono(), cpu()
            gap = (w - seg[0]) - (c - seg[1])
            if gap > stall_ns:
                stats.stalls += 1
                stats.stall_ms += gap * 1e-6
                n = rusage(RUSAGE_THREAD).ru_nivcsw
                if n != nivcsw[0]:           # preempted by the guest kernel itself
                    stats.stalls_preempted_in_guest += 1
                nivcsw[0] = n
                if len(stats.stall_spans) < STALL_SPANS:
                    stats.stall_spans.append((seg[0], w, round(gap * 1e-3)))
            self._wait(timeout)
            seg[0], seg[1] = mono(), cpu()

        while not should_stop():
            now = wall()
            if duration_s and now - t0 >= duration_s:
                return
            self.poll()
            self._flush_commit()             # the replies are out: histories now
            now = wall()
            expect = None if self._sync_wall is None else self._sync_wall + period
            soon = expect is not None and expect - guard <= now <= expect + hold
            if soon:
                self._prepare_if_needed()
            if now >= next_t:
                if soon:
                    if spin <= 0.0:          # the SYNC first; the step right after it
                        wait(expect + hold - now)
                    continue
                self._invalidate()           # the plant moves: a prepared sample is old
                self.plant.set_commands(self.adapter.commands(now))
                target = sim0 + (now - t0)
                lag = target - self.plant.time
                if lag > max_lag:            # this process did not run (a stall of the
                    sim0 -= lag - dt         # machine): the world stood still with it
                    target -= lag - dt
                    self.stats.physics_skipped_s += lag - dt
                if self.plant.time + 0.5 * dt <= target:
                    self.plant.advance(dt)   # one step per pass: a SYNC waits for one
                    #                          step at most, even while catching up
                if self.plant.time + 0.5 * dt <= target:
                    next_t = now             # still behind: again after the next poll
                else:
                    next_t += dt
                    if next_t < now - CATCH_UP_STEPS * dt:   # resynchronise, don't spiral
                        next_t = now + dt
                if expect is not None and next_t >= expect - guard:
                    self._prepare_if_needed()    # the last step before the SYNC
                continue
            if expect is not None and spin > 0.0 and expect - spin <= now <= expect + hold:
                continue                     # spin: the SYNC is due any moment
            if gc_every > 0 and now >= next_gc and (
                    expect is None or expect - guard - now > GC_SLACK_PERIODS * period):
                gc.collect(0)                # young objects only (short), in the slack
                self.stats.gc_runs += 1
                next_gc = now + gc_every
                continue
            wake = next_t
            if expect is not None and spin > 0.0 and now < expect - spin:
                wake = min(wake, expect - spin)
            wait(wake - wall())

    def _prepare_if_needed(self) -> None:
        c = ((self._pending_counter or 0) + 1) & COUNTER_MASK
        if (self._prepared is None or self._prepared[0] != c) and self._prep_refused != c:
            self._prepare(c)

