"""The bus side of the fake robot: frames in (checked, decoded, queued for the devices
until their SYNC), replies out (each device's feedback encoded with the same codec as
the host drivers, through the fault injection).

Bus I/O goes through ``drivers.frame_io`` (python-can's bytes on udp_multicast, the
devices' own feedback echoes dropped by a socket filter in the kernel). The receive
path never raises: the transport checks every frame (drops counted per bus and reason
in ``stats.rejected``), the decoders' ``FrameError`` is counted (``malformed``), and the
frames waiting for the next lock-step SYNC are bounded (``MAX_INBOX``; an e-stop always
gets in).

``BusIO`` is the part of ``CanEmulator`` (``sim_target.can_emulator``) that does this;
the SYNC handling it calls is ``sim_target.sync.SyncFollower``.
"""
from __future__ import annotations

import select
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import can

from drivers import codec
from drivers import grouped_codec as gc
from drivers import protocol as p
from drivers.frame import F_ERROR, F_EXTENDED, R_EXTENDED, Frame

from .devices import DECODE, SYNC_CONFLICT_EVENTS, EmulatedBoard, EmulatedFt, EmulatedMotor
from .plant import aged

MAX_INBOX = 256            # lock-step: frames kept per bus until its next SYNC (the host
#                            sends a command, a mode request and a clear per motor at most)
SEND_TIMEOUT_S = 0.01      # a reply frame the bus cannot take this quickly is a send error
IDLE_SLEEP_S = 2e-4        # a wait without sockets to select on (python-can virtual buses)


@dataclass
class BusSide:
    """One bus as the fake robot's devices on it see it: their frames waiting for the
    next SYNC, the SYNC sequence they follow, the reply being held."""

    name: str
    bus: can.BusABC
    fd: bool
    motors: list[EmulatedMotor]
    fts: list[EmulatedFt]
    has_imu: bool
    cmd_ids: dict[int, tuple[str, Any]] = field(default_factory=dict)
    inbox: list[tuple[str, Any]] = field(default_factory=list)
    inbox_estop: bool = False        # an e-stop is in the inbox (one is enough)
    sync_count: int = 0              # SYNCs taken on this bus (its SYNC periods)
    last_sync: int | None = None     # counter of the last SYNC taken
    evidence: int = 0                # SYNCs of another sequence since the last one taken
    interleaved: deque = field(default_factory=lambda: deque(maxlen=SYNC_CONFLICT_EVENTS))
    cand: int | None = None          # the last SYNC not taken (a new sequence?) ...
    cand_run: int = 0                # ... how many consecutive counters end with it ...
    cand_mark: int = 0               # ... and the inbox frames received before it
    rejected: dict = field(default_factory=dict)   # reason -> frames dropped
    outbox: list[tuple[int, bytes]] = field(default_factory=list)  # lockstep late reply
    outbox_counter: int | None = None
    held: Frame | None = None        # lockstep: next SYNC, waiting for the pending step
    fio: Any = None                  # drivers.frame_io: the hot-path frame I/O of ``bus``
    boards: list[EmulatedBoard] = field(default_factory=list)   # grouped layout only


class BusIO:
    """Receiving and replying on every bus (a part of ``CanEmulator``)."""

    # ------------------------------------------------------------ receive
    def poll(self) -> bool:
        """Handle every frame waiting on every bus (non-blocking). Returns True if
        anything was received or sent (used as ``RobotBus(poll=...)`` in tests).

        Lock-step: a bus that brings the next SYNC while the pending step still waits
        for other buses is not read further until that step is done (its SYNC is held),
        so a backlog (a stalled emulator, the host gone on after its deadline) is worked
        off one step per SYNC, with every frame in its own period.

        Real time: one frame per bus per pass (round robin), so the SYNCs of all
        buses are answered before the echoes of the first replies are read (each bus
        hears its own frames back on udp_multicast)."""
        if not self._lockstep:
            return self._poll_round_robin()
        did = False
        progress = True
        while progress:
            progress = False
            for side in self.sides:
                if side.held is not None:
                    if self._ahead(side, side.held):
                        continue
                    msg, side.held = side.held, None
                    progress = True
                    self._on_frame(side, msg)
                recv = side.fio.recv
                while side.held is None:
                    msg = recv()
                    if msg is None:
                        break
                    progress = True
                    self._on_frame(side, msg)
            if not progress and any(sd.held is not None for sd in self.sides):
                stepped = self._stepped      # a step made every bus wait ahead: go on
                self._maybe_step()
                progress = self._stepped != stepped
            if self._lockstep and self._pending_counter is not None:
                waited = self._wall() - self._pending_since
                if waited * 1e3 >= self.cfg.sync_gather_ms:
                    self.stats.gather_timeouts += 1
                    self._step()
                    progress = True
            did = did or progress
        return did

    def _poll_round_robin(self) -> bool:
        if self._poller is not None:      # one poll syscall says which buses have frames
            did = False
            ready_now = self._poller.poll
            by_fd = self._side_by_fd
            while True:
                got = False
                for fd, _ in ready_now(0):
                    side = by_fd[fd]
                    msg = side.fio.recv()
                    if msg is not None:
                        got = True
                        self._on_frame(side, msg)
                if not got:                   # (also an error condition on a socket)
                    return did
                did = True
        did = False
        progress = True
        sides = self.sides
        while progress:
            progress = False
            for side in sides:
                msg = side.fio.recv()
                if msg is not None:
                    progress = True
                    self._on_frame(side, msg)
            did = did or progress
        return did


    def _on_frame(self, side: BusSide, msg: Frame) -> None:
        """One received frame (checked by the transport). Every frame lands in one
        counter; nothing raises."""
        arb, data, flags = msg
        if flags & F_ERROR:
            self.stats.error_frames_in += 1
            return
        if flags & F_EXTENDED:
            side.rejected[R_EXTENDED] = side.rejected.get(R_EXTENDED, 0) + 1
            return
        if arb & p.FEEDBACK_BIT:
            self.stats.feedback_ignored += 1  # own feedback echo / other devices
            return
        if self._ahead(side, msg):
            side.held = msg               # read on once the steps before it are done
            self._maybe_step()
            return
        self.stats.frames_in += 1
        if arb == p.SYNC_ID:
            if len(data) != p.SYNC.dlc:
                self.stats.malformed += 1
                return
            self._on_sync(side, data[0])
            return
        if arb == p.ESTOP_ID:
            try:
                codec.decode_estop(data)
            except codec.FrameError:
                self.stats.malformed += 1
                return
            if not side.inbox_estop:      # never dropped; a second one adds nothing
                side.inbox.append(("estop", None))
                side.inbox_estop = True
        else:
            entry = side.cmd_ids.get(arb)
            if entry is None:
                self.stats.unknown_ids += 1   # a device not emulated on this bus
                return
            kind, dev = entry
            try:
                value = DECODE[kind](data)
            except codec.FrameError:
                self.stats.malformed += 1
                return
            if len(side.inbox) >= MAX_INBOX:
                self.stats.inbox_overflows += 1
                return
            side.inbox.append((kind, (dev, value)))
        if not self._lockstep:
            self._apply_inbox(side, self._wall())

    def _apply_inbox(self, side: BusSide, now: float) -> None:
        """The frames received since the bus's last SYNC taken, judged against it."""
        period, sync = side.sync_count, side.last_sync
        for kind, payload in side.inbox:
            if kind == "estop":
                for m in side.motors:       # each driver hears the e-stop on its own bus
                    m.on_estop(period)
                continue
            dev, value = payload
            if kind == "cmd" or kind == "board":
                dev.on_cmd(value, now, period, sync)
            elif kind == "mode":
                dev.on_mode(value.mode, now, value.counter, period, sync)
            elif kind == "clear":
                dev.on_clear(now, value.counter, period, sync)
            elif kind == "tare":
                if value.counter != sync:
                    self.stats.events_mismatched += 1
                    continue
                dev.tare_pending = True
                self._invalidate()            # the prepared F/T values are pre-tare
        side.inbox.clear()
        side.inbox_estop = False


    def _device_frames(self, side: BusSide, counter: int, pending: dict | None = None,
                       status: bool = True) -> list[tuple[str, int, bytes]]:
        if self._grouped:
            return self._grouped_frames(side, counter, pending, status)
        lat = self.cfg.latency
        out: list[tuple[str, int, bytes]] = []
        fid = self._fid
        for m in side.motors:
            q, qd, tau = aged(m.history, lat.motor_ticks, pending)
            node = m.spec.node
            out.append((m.spec.label, fid[p.Func.MOTOR_FB, node],
                        codec.encode_motor_fb(q, qd, tau, m.fb_status(tau), counter)))
        for ft in side.fts:
            v = aged(ft.history, lat.ft_ticks, pending)
            node = ft.spec.node
            fs = codec.saturation_bits("ft_force", *v[:3])
            ts = codec.saturation_bits("ft_torque", *v[3:])
            out.append((ft.spec.label, fid[p.Func.FT_FORCE, node],
                        codec.encode_ft_force(*v[:3], fs, counter)))
            out.append((ft.spec.label, fid[p.Func.FT_TORQUE, node],
                        codec.encode_ft_torque(*v[3:], ts, counter)))
        if side.has_imu and self.imu_spec is not None:
            quat, gyro, accel = aged(self.adapter.imu_history, lat.imu_ticks, pending)
            node = self.imu_spec.node
            out.append(("imu", fid[p.Func.IMU_QUAT, node],
                        codec.encode_imu_quat(*quat, counter)))
            out.append(("imu", fid[p.Func.IMU_GYRO, node],
                        codec.encode_imu_gyro(*gyro, codec.saturation_bits("imu_gyro", *gyro),
                                              counter)))
            out.append(("imu", fid[p.Func.IMU_ACCEL, node],
                        codec.encode_imu_accel(*accel,
                                               codec.saturation_bits("imu_accel", *accel),
                                               counter)))
        if status:
            out += self._status_frames(side)
        return out

    def _grouped_frames(self, side: BusSide, counter: int, pending: dict | None,
                        status: bool) -> list[tuple[Any, int, bytes]]:
        """``_device_frames`` in the grouped layout: one BOARD_FB per board (labelled
        with its motors' labels: a fault on one of them acts on the board's frame),
        one FT_WRENCH per F/T, one IMU_ALL."""
        lat = self.cfg.latency
        out: list[tuple[Any, int, bytes]] = []
        fid = self._fid
        gfb = p.Func.GROUPED_FB
        for b in side.boards:
            slots = []
            for m in b.motors:
                q, qd, tau = aged(m.history, lat.motor_ticks, pending)
                slots.append((q, qd, tau, m.fb_status(tau), counter))
            out.append((tuple(m.spec.label for m in b.motors), fid[gfb, b.node],
                        gc.encode_board_fb(slots)))
        for ft in side.fts:
            v = aged(ft.history, lat.ft_ticks, pending)
            fs = codec.saturation_bits("ft_force", *v[:3])
            ts = codec.saturation_bits("ft_torque", *v[3:])
            out.append((ft.spec.label, fid[gfb, ft.spec.node],
                        gc.encode_ft_wrench((*v[:3], fs, counter), (*v[3:], ts, counter))))
        if side.has_imu and self.imu_spec is not None:
            quat, gyro, accel = aged(self.adapter.imu_history, lat.imu_ticks, pending)
            out.append(("imu", fid[gfb, self.imu_spec.node], gc.encode_imu_all(
                (*quat, counter), (*gyro, codec.saturation_bits("imu_gyro", *gyro), counter),
                (*accel, codec.saturation_bits("imu_accel", *accel), counter))))
        if status:
            out += self._status_frames(side)
        return out

    def _status_frames(self, side: BusSide) -> list[tuple[str, int, bytes]]:
        """Status / heartbeat: staggered low rate, plus on every state change."""
        out = []
        step = self.stats.steps
        for m in side.motors:
            if m.status_due or (step + self._stagger[m.index]) % self.status_every == 0:
                arb, data = m.status_frame()
                out.append((m.spec.label, arb, data))
        return out

    def _reply(self, side: BusSide, counter: int, buffer: bool = False) -> None:
        """Build this bus's frames for ``counter``, apply the fault injection, send
        (or keep them for a SYNC that has not arrived yet on this bus)."""
        if not self._has_faults:          # the common case: every frame, now
            prepared = self._reply_frames
            # (grouped layout: the prepared frames' status checks are per motor frame,
            # so it takes the plain path below, from the same committed sample)
            if (prepared is not None and not buffer and prepared[0] == counter
                    and not self._grouped):
                fr, checks = prepared[1][id(side)]
                for i, m, q, qd, tau, st in checks:
                    now_st = m.fb_status(tau)
                    if now_st != st:      # a command / mode / e-stop since: re-encode
                        fr[i] = (fr[i][0], codec.encode_motor_fb(q, qd, tau, now_st, counter))
                for arb, data in fr:
                    self._send(side, arb, data)
                for _, arb, data in self._status_frames(side):
                    self._send(side, arb, data)
                return
            self._flush_commit()
            if buffer:
                side.outbox = [(arb, data) for _, arb, data in self._device_frames(side, counter)]
            else:
                for _, arb, data in self._device_frames(side, counter):
                    self._send(side, arb, data)
            return
        step = self.stats.steps
        frames = self.injector.filter(side, step, self._device_frames(side, counter))
        if buffer:
            side.outbox = frames
        else:
            for arb, data in frames:
                self._send(side, arb, data)
        self.injector.error_frames(side.name, step,
                                   lambda arb, data: self._send(side, arb, data, error=True))

    def _send_outbox(self, side: BusSide) -> None:
        for arb, data in side.outbox:
            self._send(side, arb, data)
        side.outbox = []

    def _send(self, side: BusSide, arb: int, data: bytes, error: bool = False) -> None:
        try:
            side.fio.send(arb, data, error, SEND_TIMEOUT_S)
        except can.CanError:
            self.stats.send_errors += 1
            return
        if error:
            self.stats.error_frames_sent += 1
        else:
            self.stats.frames_sent += 1

    def _wait(self, timeout: float) -> None:
        filenos = []
        for s in self.sides:
            fd = s.fio.fileno
            if fd is None:
                filenos = []
                break
            filenos.append(fd)
        if filenos:
            select.select(filenos, [], [], max(0.0, timeout))
        elif timeout > 0:
            time.sleep(min(timeout, IDLE_SLEEP_S))

