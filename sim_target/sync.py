"""How the fake robot's devices follow the host's SYNC sequence, and the lock-step
clock built on it (``drivers/PROTOCOL.md``, "Conflicting senders").

Per bus, a SYNC counts only if it continues the sequence the devices follow -- the
next counter, or in lock-step one up to ``FORWARD`` ahead, at which its bus waits
(``_ahead``: lost SYNCs, or a backlog) and counts as ready for the steps before it; a
step needs a bus that took its counter, so SYNCs ahead on one bus step nothing. A
repeat or a counter of another sequence is ignored and counted (``syncs_ignored``). A
new sequence (the host restarted) is taken up once every bus has seen
``RESYNC_SYNCS`` consecutive counters of it. The frames a bus received since its last
SYNC are judged against that SYNC (``BusIO._apply_inbox``); SYNCs of another sequence
interleaved with its own in ``SYNC_CONFLICT_EVENTS`` periods of ``CONFLICT_WINDOW``
latch BUS_CONFLICT on every driver of the bus.

Lock-step: when SYNC k has arrived on *every* bus, the plant advances exactly one
control period, the devices sample and reply on every bus. Frames that arrive on a bus
after its SYNC k take effect at SYNC k+1 (per-bus FIFO makes this exact, so the result
does not depend on how the buses interleave). If a SYNC goes missing on a bus, the
step happens when that bus's next SYNC comes, or after ``sync_gather_ms``.

``SyncFollower`` is the part of ``CanEmulator`` (``sim_target.can_emulator``) that does
this.
"""
from __future__ import annotations

from drivers import protocol as p
from drivers.frame import F_ERROR, Frame

from .bus_io import BusSide
from .devices import CONFLICT_WINDOW, COUNTER_MASK, SYNC_CONFLICT_EVENTS

RESYNC_SYNCS = 2           # consecutive counters of a new sequence on every bus to take it up
FORWARD = 64               # a SYNC this far ahead of the sequence follows lost SYNCs


class SyncFollower:
    """The SYNC sequence on every bus, and the lock-step steps (a part of ``CanEmulator``)."""

    def _ahead(self, side: BusSide, msg: Frame) -> bool:
        """Lock-step: ``msg`` is a SYNC 2..``FORWARD`` counters after the last step:
        its bus lost the SYNCs before it, or its queue ran ahead of the other buses'
        (a backlog after a stall). The bus waits there, unread, until the steps before
        it are done, and counts as ready for them (``_maybe_step``)."""
        if (not self._lockstep or msg[0] != p.SYNC_ID or msg[2] & F_ERROR
                or len(msg[1]) != p.SYNC.dlc):
            return False
        nxt = self._next_sync()
        return nxt is not None and 1 <= (msg[1][0] - nxt) & COUNTER_MASK < FORWARD


    # --------------------------------------------------------------- SYNC
    def _take_sync(self, side: BusSide, counter: int) -> None:
        """``counter`` continues this bus's sequence: the frames since its last SYNC
        take effect (lock-step: stamped with that SYNC's time, one period per SYNC),
        then it is the bus's SYNC. SYNCs of another sequence seen since the last one
        taken make an interleave; ``SYNC_CONFLICT_EVENTS`` of them within
        ``CONFLICT_WINDOW`` periods latch BUS_CONFLICT on the bus's drivers."""
        if self._lockstep:
            self._apply_inbox(side, side.sync_count * self.cfg.period_s)
        if side.evidence:
            side.evidence = 0
            il = side.interleaved
            il.append(side.sync_count)
            if len(il) == SYNC_CONFLICT_EVENTS and side.sync_count - il[0] < CONFLICT_WINDOW:
                il.clear()
                for m in side.motors:
                    m.latch_conflict()
        side.cand, side.cand_run, side.cand_mark = None, 0, 0
        side.sync_count += 1
        side.last_sync = counter

    def _ignore_sync(self, side: BusSide, counter: int) -> bool:
        """A SYNC that does not continue the sequence (a repeat, or a counter that is
        neither next nor a little ahead): counted, evidence of a second sequence.
        Returns True when every bus has now seen ``RESYNC_SYNCS`` consecutive counters
        ending with ``counter``: the devices take up that sequence."""
        self.stats.syncs_ignored += 1
        self.stats.syncs_ignored_by_bus[side.name] += 1
        side.evidence += 1
        if side.cand is not None and counter == (side.cand + 1) & COUNTER_MASK:
            side.cand_run += 1
        else:
            side.cand_run = 1
        side.cand = counter
        side.cand_mark = len(side.inbox)
        return all(sd.cand == counter and sd.cand_run >= RESYNC_SYNCS for sd in self.sides)

    def _resync(self, counter: int) -> None:
        """Take up a new SYNC sequence on every bus (the host restarted, or every bus
        lost SYNCs): not an interleave. Lock-step: the frames that came after the
        taken SYNC stay for the next period; the ones before it belong to no SYNC the
        devices took and are dropped (``frames_unsynced``), except an e-stop."""
        self.stats.resyncs += 1
        for sd in self.sides:
            before, sd.inbox = sd.inbox[:sd.cand_mark], sd.inbox[sd.cand_mark:]
            for kind, _ in before:
                if kind == "estop":
                    for m in sd.motors:
                        m.on_estop(sd.sync_count)
                else:
                    self.stats.frames_unsynced += 1
            sd.inbox_estop = any(kind == "estop" for kind, _ in sd.inbox)
            sd.evidence = 0
            sd.cand, sd.cand_run, sd.cand_mark = None, 0, 0
            sd.sync_count += 1
            sd.last_sync = counter

    def _on_sync(self, side: BusSide, counter: int) -> None:
        if counter == side.last_sync:         # a repeat: another sender, or a copy
            self._ignore_sync(side, counter)  # (a repeat starts no new sequence)
            return
        if not self._lockstep:
            self._on_sync_realtime(side, counter)
            return
        if side.outbox_counter == counter:    # this bus's SYNC came after the step
            self.stats.late_syncs += 1
            self._take_sync(side, counter)
            self._send_outbox(side)
            return
        nxt = self._next_sync()
        if nxt is None or counter == nxt:
            self._take_sync(side, counter)
            if self._pending_counter is None:
                self._pending_counter = counter
                self._pending_since = self._wall()
            self._maybe_step()
            return
        if self._ignore_sync(side, counter):
            self._pending_counter = None
            self._resync(counter)
            self._stepped = (counter - 1) & COUNTER_MASK
            self._pending_counter = counter
            self._maybe_step()

    def _next_sync(self) -> int | None:
        """Lock-step: the counter of the next step (None before the first SYNC)."""
        if self._stepped is None:
            return self._pending_counter
        return (self._stepped + 1) & COUNTER_MASK

    def _maybe_step(self) -> None:
        """Lock-step: step once every bus is ready for the next counter -- it took
        that SYNC, or it waits at a SYNC ahead of it (lost SYNCs) -- and at least one
        took it (so SYNCs ahead on every bus, which a sender on one bus cannot make,
        are the only way to skip counters: then the sequence goes on at the nearest)."""
        nxt = self._next_sync()
        if nxt is None:
            return
        took = False
        for sd in self.sides:
            if sd.last_sync == nxt:
                took = True
            elif sd.held is None or sd.held[1][0] == nxt:
                return           # nothing for it yet, or its SYNC is waiting to be read
        if took:
            if any(sd.last_sync != nxt for sd in self.sides):
                self.stats.gather_timeouts += 1   # a SYNC lost on some bus
            self._pending_counter = nxt
            self._step()
            return
        gaps = [(sd.held[1][0] - nxt) & COUNTER_MASK for sd in self.sides]
        self.stats.resyncs += 1                # every bus lost SYNCs: skip to the nearest
        self._stepped = (nxt + min(gaps) - 1) & COUNTER_MASK
        self._pending_counter = None

    def _on_sync_realtime(self, side: BusSide, counter: int) -> None:
        """Real time: a SYNC that continues its bus's sequence (the next counter, or a
        few ahead after lost ones) samples every device if it is a new counter, and
        the bus replies; anything else is ignored (or, on every bus consecutively, a
        new sequence)."""
        last = side.last_sync
        if last is not None and not 1 <= (counter - last) & COUNTER_MASK <= FORWARD:
            if self._ignore_sync(side, counter):
                self._resync(counter)
                self._take_sample(counter)
                for sd in self.sides:
                    self._reply(sd, counter)
            return
        self._take_sync(side, counter)
        if counter != self._pending_counter:
            self._take_sample(counter)
        self._reply(side, counter)

    def _take_sample(self, counter: int) -> None:
        """Real time: a new SYNC counter: the prepared sample if it is this one's, else
        sample now."""
        self._pending_counter = counter
        self._sync_wall = self._wall()
        self.stats.steps += 1
        pr, self._prepared = self._prepared, None
        self._flush_commit()
        if pr is not None and pr[0] == counter:
            # sampled just before, the plant has not moved since; the histories
            # take the sample once the replies are out (_flush_commit)
            self._uncommitted = pr[1]
            self._reply_frames = (counter, pr[2])
            self.stats.prepared_replies += 1
        else:
            self._reply_frames = None
            self._sample_all()

    # ------------------------------------------------------------ stepping
    def _step(self) -> None:
        """Lock-step: watchdogs, advance one period, sample, reply on every bus."""
        counter = self._pending_counter
        self._pending_counter = None
        self._stepped = counter
        self.stats.steps += 1
        now = self.stats.steps * self.cfg.period_s
        self.plant.set_commands(self.adapter.commands(now))
        self.plant.advance(self.cfg.period_s)
        self._sample_all()
        for side in self.sides:
            side.outbox = []
            side.outbox_counter = counter
            self._reply(side, counter, buffer=side.last_sync != counter)


    def _sample_all(self) -> None:
        """Sample every device from the plant's true state (noise drawn in a fixed
        order every step, whatever is dropped or silenced)."""
        self._flush_commit()
        self.adapter.commit(self.adapter.measure(self.stats.steps))

