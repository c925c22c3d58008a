"""``RobotBus``: the controller's single-threaded, per-tick view of all CAN buses.

Per tick (no Notifier threads, no blocking reads)::

    sync()            send SYNC (rolling counter) on every bus
    write(cmd)        mode requests when needed + one impedance command per motor
    drain()           recv(0) on every bus until every expected frame of this tick
                      is in, or the receive deadline passes (bounded per bus)
    -> SensorData     last good values; ``fresh`` False if any device is stale

``tick(cmd, t)`` does exactly that (SYNC, commands, drain). ``read(t)`` (SYNC +
drain) and ``write(cmd)`` are the same steps split, for a loop that sends the
commands of tick k at the end of tick k, before SYNC k+1 (one period less of
latency; DESIGN.md's order).

Ignored and counted: the bus's own frames seen back (udp_multicast echoes all
frames; every command id has bit 10 clear; on udp_multicast a socket filter drops
them in the kernel already, ``drivers.echo_filter``), feedback with an old counter (late or
delayed frames: ``stale_frames``), a second frame of one part in a tick
(``duplicate_frames``), malformed frames (``decode_errors``). Error frames are
decoded and surfaced per bus. Freshness, age and missed ticks are per device;
latched driver faults come from the feedback status bits and the status frames.
What the transport drops (not a CAN frame, ``drivers.frame``) and extended ids
are counted per bus and reason (``BusStats.rejected``); nothing received raises.

Bus conflict (a second sender on a device's feedback ids): a device answers each
SYNC once, with that SYNC's counter, so two *different* frames of one part with one
counter can only come from two senders -- a duplicate in the tick with other bytes,
or a frame whose counter is the one accepted in the last ticks (it came after the
drain had what it needed) with other bytes. Frame loss, delay and silence never make
such a pair (a delayed frame is the only copy of its counter), so the first pair
latches ``conflict_latched`` on the device, naming the id and the bus
(``conflict_reason``); ``clear_faults`` clears it once the device's ids have been
quiet for ``CONFLICT_QUIET_TICKS``. An identical copy is only a duplicate.

Mode handshake: a mode request is re-sent every ``mode_retry_ticks`` while the driver
reports another mode. ``mode_mismatch`` names the drivers that disagree with the
request beyond that: a driver that confirmed the requested mode and then reports
another without a latched fault (a MOTOR_MODE from someone else, a restarted driver),
or one that has not taken the request after ``2 * mode_retry_ticks`` (the request and
one retry each had a full retry period, so one lost frame is not enough).

With ``[protocol] layout = "grouped"`` (CAN FD) ``write`` sends one BOARD_CMD per motor
board and the drain expects the grouped feedback frames, each slot dispatched to its
device's bookkeeping (``drivers.grouped_layout``); the per_joint layout is unchanged.

Per tick the fixed frames (SYNC per bus, each motor's command) go through senders
bound once (``FrameIO.sender``), the commands are encoded from plain floats
(``ndarray.tolist()``: a numpy scalar is slow to access and makes the codec's
range checks slow), feedback frames are decoded to plain tuples, and the tick's
freshness summary (``max_age_ticks``, ``all_fresh_now``) is kept when the drain closes
the tick, so the per-tick safety queries need not walk every device.
"""
from __future__ import annotations

import select
import time
from typing import Callable

import can
import numpy as np

from robot.types import N_JOINTS, ImuData, JointCommands, SensorData, Wrench

from . import codec
from . import protocol as p
from .bus_config import BusConfig
from .bus_io import BusIo
from .devices import CONFLICT_AGE, NEVER_TICK, Device, FtSensor, Imu, MotorDriver, make_device
from .factory import close_buses, open_buses
from .frame import F_ERROR, F_EXTENDED, R_EXTENDED
from .grouped_layout import board_commands, on_group_frame
from .health import BusHealth, bus_health, conflict_reason, mode_mismatch


POLL_SAFETY_DEADLINE_S = 10.0
# A latched bus conflict clears on clear_faults only after this many ticks without a
# conflicting frame (an impostor that pauses less than that is still there).
CONFLICT_QUIET_TICKS = 50
_CONFLICT_AGE = CONFLICT_AGE
_MODE_MASK = int(p.FbStatus.MODE_MASK)      # plain ints: IntFlag operations are slow
_SYNC_COUNTER_MASK = p.field(p.SYNC, "counter").raw_max         # 8-bit SYNC counter
_CMD_COUNTER_MASK = p.field(p.MOTOR_CMD, "counter").raw_max     # MOTOR_CMD: mod 16
# every feedback part (MOTOR_FB, FT_*, IMU_*) carries its counter in the last byte
_COUNTER_BYTE = p.field(p.MOTOR_FB, "counter").start // 8
_MAX_CONFLICT_KEYS = 64     # (id, counter) pairs remembered on the conflict path


def _floats(a) -> list:
    """A command array as a list of Python numbers (``tolist``; a list stays a list)."""
    return a.tolist() if isinstance(a, np.ndarray) else list(a)


class RobotBus:
    """All buses of a ``BusConfig``; see the module docstring for the tick.

    ``buses``: already-open python-can buses by name (default: opened from ``cfg``
    and closed by ``close()``). ``poll``: for in-process tests only, a callable that
    runs the device side (the emulator) while the drain waits; it returns False when
    the device side is idle, so the drain ends without waiting for the deadline (which
    then only bounds a wedged device side: ``POLL_SAFETY_DEADLINE_S``).
    """

    def __init__(self, cfg: BusConfig, buses: dict[str, can.BusABC] | None = None,
                 poll: Callable[[], bool] | None = None,
                 clock: Callable[[], float] = time.perf_counter):
        self.cfg = cfg
        self._owns = buses is None
        self._raw = open_buses(cfg) if buses is None else buses
        self._poll = poll
        self._clock = clock
        self.devices: list[Device] = []
        self._io: list[BusIo] = []
        for spec in cfg.buses:
            devs = [make_device(d) for d in spec.devices]
            self.devices += devs
            self._io.append(BusIo(spec, self._raw[spec.name], devs, cfg.protocol.grouped))
        self.motors: list[MotorDriver | None] = [None] * N_JOINTS
        self._motor_io: list[tuple[MotorDriver, BusIo]] = []
        for io in self._io:
            for d in io.devices:
                if isinstance(d, MotorDriver):
                    self.motors[d.index] = d
                    self._motor_io.append((d, io))
        # per motor: (driver, bus, joint index, bound command sender)
        # (grouped layout: no per-motor sender; one BOARD_CMD per board of the slots'
        # payloads, by index into _cmd_tx)
        grouped = cfg.protocol.grouped
        self._cmd_tx = [(m, io, m.index,
                         None if grouped else io.fio.sender(m.cmd_id, p.MOTOR_CMD.dlc))
                        for m, io in self._motor_io]
        self._board_tx = []     # (bus, slot indices, bound BOARD_CMD sender)
        for arb, idx in board_commands([m for m, _ in self._motor_io]) if grouped else ():
            io = self._motor_io[idx[0]][1]          # a board's motors share its bus
            self._board_tx.append((io, idx, io.fio.sender(arb, p.BOARD_CMD.dlc)))
        self._all_motors = all(m is not None for m in self.motors)
        self.ft: dict[str, tuple[FtSensor, BusIo]] = {
            d.side: (d, io) for io in self._io for d in io.devices if isinstance(d, FtSensor)}
        self.imu: Imu | None = next((d for d in self.devices if isinstance(d, Imu)), None)
        self._filenos = [io.fileno for io in self._io]
        self._can_select = all(f is not None for f in self._filenos)
        self._poller = None
        self._io_by_fd: dict[int, BusIo] = {}
        if self._can_select and poll is None:
            self._poller = select.poll()
            for io in self._io:
                self._poller.register(io.fileno, select.POLLIN)
                self._io_by_fd[io.fileno] = io
        # In-process (``poll``) the device side says when it is idle, which ends the
        # drain; a wall-clock deadline there would make lock-step runs depend on the
        # machine's load (a stall mid-drain = frames left for the next tick). It stays
        # only as a bound against a wedged device side.
        self._deadline_s = (cfg.host.rx_deadline_ms * 1e-3 if poll is None
                            else POLL_SAFETY_DEADLINE_S)
        self._spin_s = cfg.host.rx_spin_ms * 1e-3 if poll is None else 0.0
        self._tx_timeout = cfg.host.tx_timeout_ms * 1e-3
        self._max_frames = cfg.host.max_frames_per_tick
        self.tick_count = 0
        self.counter = 0
        self._pending = 0
        self._cmd_counter = 0
        self.max_age_ticks = 0          # of the devices, when the last tick closed
        self.all_fresh_now = False      # every device fresh in the last tick
        self.conflicts_latched = 0      # devices with a latched bus conflict

    # ------------------------------------------------------------ the tick
    def tick(self, cmd: JointCommands, t: float) -> SensorData:
        """SYNC, then ``cmd``, then drain this tick's feedback -> SensorData."""
        self.sync()
        self.write(cmd)
        self.drain()
        return self.sensors(t)

    def read(self, t: float) -> SensorData:
        """SYNC, then drain this tick's feedback (commands are sent by ``write``)."""
        self.sync()
        self.drain()
        return self.sensors(t)

    def sync(self) -> None:
        """Start a tick: new counter, SYNC on every bus."""
        self.tick_count += 1
        self.counter = self.tick_count & _SYNC_COUNTER_MASK
        self._cmd_counter = self.counter & _CMD_COUNTER_MASK
        payload = codec.encode_sync(self.counter)
        t = self._tx_timeout
        for io in self._io:
            try:
                io.send_sync(payload, t)
            except can.CanError as exc:
                io.send_failed(exc)
        self._pending = 0
        for io in self._io:
            io.missing = io.expected
            io.frames_this_tick = 0
            self._pending += io.expected

    def write(self, cmd: JointCommands) -> None:
        """Mode requests (on change, retried while the driver disagrees) and one
        impedance command per motor, carrying the SYNC counter mod 16. All payloads
        are encoded before anything is sent, so a NaN raises ``ValueError`` (naming
        the joint and field) without a half-sent tick."""
        mode, q, qd, kp, kd, tau = (_floats(cmd.mode), _floats(cmd.q_des), _floats(cmd.qd_des),
                                    _floats(cmd.kp), _floats(cmd.kd), _floats(cmd.tau_ff))
        c = self._cmd_counter
        payloads = [m.command(q[i], qd[i], kp[i], kd[i], tau[i], c)
                    for m, _, i, _ in self._cmd_tx]
        retry = self.cfg.host.mode_retry_ticks
        t = self._tx_timeout
        tick = self.tick_count
        for (m, io, i, send), payload in zip(self._cmd_tx, payloads):
            want = int(mode[i])
            if want != m.requested_mode:
                self.send_frame(io, m.mode_id, m.mode_request(want, self.counter))
                m.requested_mode = want
                m.mode_sent_tick = m.mode_request_tick = tick
                m.mode_confirmed = False
            elif m.fb_status & _MODE_MASK != want:
                if tick - m.mode_sent_tick >= retry:
                    self.send_frame(io, m.mode_id, m.mode_request(want, self.counter))
                    m.mode_sent_tick = tick
            elif not m.mode_confirmed and m.age_ticks == 0 and m.ever_fresh:
                m.mode_confirmed = True      # this tick's feedback shows the request
            if send is None:
                continue                     # grouped layout: the board frames below
            try:
                send(payload, t)
            except can.CanError as exc:
                io.send_failed(exc)
        for io, idx, send in self._board_tx:
            try:
                send(b"".join([payloads[k] for k in idx]), t)
            except can.CanError as exc:
                io.send_failed(exc)

    def drain(self) -> None:
        """Receive until every expected frame of this tick is in or the deadline
        passes; then close the tick's freshness bookkeeping.

        While nothing is waiting: for the first ``host.rx_spin_ms`` the sockets are
        polled again at once (busy-poll: a dedicated CPU, no wake-up latency and no
        cold caches after it), after that ``select`` blocks until a frame or the
        deadline."""
        start = self._clock()
        deadline = start + self._deadline_s
        spin_end = start + self._spin_s
        ios = self._io
        if self._poller is not None:
            self._drain_ready(deadline, spin_end)
            ios = ()                      # done
        while self._pending > 0 and ios:
            got = False
            for io in ios:
                if io.frames_this_tick >= self._max_frames:
                    continue
                fr = io.recv()
                if fr is None:
                    continue
                got = True
                io.frames_this_tick += 1
                if io.frames_this_tick == self._max_frames:
                    io.overflow_ticks += 1
                self._handle(io, fr)
            if got:
                if self._clock() >= deadline:
                    break
                continue
            if self._poll is not None:
                if not self._poll():
                    break
                continue
            now = self._clock()
            remaining = deadline - now
            if remaining <= 0:
                break
            if now < spin_end:
                continue
            if self._can_select:
                select.select(self._filenos, [], [], remaining)
            else:
                time.sleep(0)   # virtual bus: no fd to wait on; yield the GIL
        for io in self._io:
            if io.missing > 0:
                io.incomplete_ticks += 1
        oldest = 0
        for d in self.devices:
            age = d.end_tick()
            if age > oldest:
                oldest = age
        self.max_age_ticks = oldest
        self.all_fresh_now = oldest == 0

    def _drain_ready(self, deadline: float, spin_end: float) -> None:
        """``drain`` on sockets: one ``poll`` says which buses have frames (one
        syscall per pass instead of a failing ``recv`` per empty bus), one frame per
        ready bus per pass."""
        ready_now = self._poller.poll
        by_fd = self._io_by_fd
        clock = self._clock
        max_frames = self._max_frames
        while self._pending > 0:
            ready = ready_now(0)
            if ready:
                for fd, _ in ready:
                    io = by_fd[fd]
                    if io.frames_this_tick >= max_frames:
                        continue
                    fr = io.recv()
                    if fr is None:
                        continue
                    io.frames_this_tick += 1
                    if io.frames_this_tick == max_frames:
                        io.overflow_ticks += 1
                    self._handle(io, fr)
                if clock() >= deadline:
                    break
                continue
            now = clock()
            remaining = deadline - now
            if remaining <= 0:
                break
            if now < spin_end:
                continue
            select.select(self._filenos, [], [], remaining)

    def _handle(self, io: BusIo, fr: tuple[int, bytes, int]) -> None:
        """One received frame (checked by the transport: ``drivers.frame``). Every
        frame lands in exactly one counter; nothing raises."""
        arb, data, flags = fr
        if flags & F_ERROR:
            io.on_error_frame(arb, data)
            return
        if flags & F_EXTENDED:
            io.rejected[R_EXTENDED] = io.rejected.get(R_EXTENDED, 0) + 1
            return
        if not arb & p.FEEDBACK_BIT:
            io.echoes += 1          # own SYNC / command seen back, or another host's
            return
        entry = io.parts.get(arb)
        if entry is None:
            g = io.groups.get(arb)
            if g is not None:
                on_group_frame(self, io, g, data)
                return
            m = io.status_ids.get(arb)
            if m is None:
                io.unknown += 1
                return
            try:
                m.on_status(codec.decode_motor_status(data), self.tick_count)
            except codec.FrameError:
                m.decode_errors += 1
            return
        dev, part = entry
        try:
            value = part.decode(data)
        except codec.FrameError:
            dev.decode_errors += 1
            return
        if value[-1] != self.counter:
            dev.stale_frames += 1
            prev = io.accepted.get(arb)      # same counter as the part's accepted frame?
            if (prev is not None and prev[_COUNTER_BYTE] == data[_COUNTER_BYTE] and prev != data
                    and dev.age_ticks < _CONFLICT_AGE):
                self._conflict(io, dev, arb, prev, data)
            return
        if dev.rx_mask & part.bit:
            dev.duplicate_frames += 1
            prev = io.accepted[arb]
            if prev != data:
                self._conflict(io, dev, arb, prev, data)
            return
        dev.rx_mask |= part.bit
        io.accepted[arb] = data
        dev.on_part(part, value)
        io.missing -= 1
        self._pending -= 1

    def _conflict(self, io: BusIo, dev: Device, arb: int, prev: bytes, data: bytes) -> None:
        """Two different frames of one part with one counter: a second sender."""
        dev.conflicts += 1
        dev.conflict_tick = self.tick_count
        dev.conflict_id = arb
        key = (arb, data[_COUNTER_BYTE])
        seen = io.versions.get(key)
        if seen is None:
            if len(io.versions) >= _MAX_CONFLICT_KEYS:   # the conflict path only: keep it small
                io.versions.clear()
            seen = io.versions[key] = {prev}
        seen.add(data)
        if len(seen) > dev.conflict_senders:
            dev.conflict_senders = len(seen)
        if not dev.conflict_latched:
            dev.conflict_latched = True
            self.conflicts_latched += 1

    # ------------------------------------------------------------- outputs
    def sensors(self, t: float) -> SensorData:
        """SensorData from the latest values (held when a device is stale)."""
        if self._all_motors:
            ms = self.motors
            q = np.array([m.q for m in ms])
            qd = np.array([m.qd for m in ms])
            tau = np.array([m.tau for m in ms])
        else:
            q = np.zeros(N_JOINTS)
            qd = np.zeros(N_JOINTS)
            tau = np.zeros(N_JOINTS)
            for m in self.motors:
                if m is not None:
                    q[m.index], qd[m.index], tau[m.index] = m.q, m.qd, m.tau
        ft = self.ft
        left = ft["left"][0].wrench() if "left" in ft else Wrench.zero()
        right = ft["right"][0].wrench() if "right" in ft else Wrench.zero()
        imu = self.imu.data() if self.imu is not None else ImuData(
            np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
        return SensorData(t, q, qd, tau, left, right, imu, self.max_age_ticks == 0)

    def health(self) -> BusHealth:
        """A snapshot of every bus's, device's and motor's counters (``drivers.health``)."""
        return bus_health(self.tick_count, self.counter, self.devices, self.motors,
                          tuple(io.stats() for io in self._io))

    # ------------------------------------------------------- one-shot frames
    def send_frame(self, io: BusIo, arbitration_id: int, payload: bytes) -> None:
        self._send(io, arbitration_id, payload)

    def clear_faults(self, joints: tuple[str, ...] | None = None) -> None:
        """Send CLEAR_FAULT to ``joints`` (default: all motors) and clear the latched
        bus conflicts of those devices (default: every device) whose ids have been
        quiet for ``CONFLICT_QUIET_TICKS`` (a conflict still going on stays latched)."""
        for m, io in self._motor_io:
            if joints is None or m.joint in joints:
                self.send_frame(io, m.clear_id, m.clear_fault_request(self.counter))
                m.mode_sent_tick = NEVER_TICK   # re-request the wanted mode next write
                m.mode_request_tick = self.tick_count   # ... and give it its time again
                m.mode_confirmed = False        # the driver comes back in DAMPING
        if self.conflicts_latched:
            for d in self.devices:
                if d.conflict_latched and (joints is None or d.label in joints) and \
                        self.tick_count - d.conflict_tick >= CONFLICT_QUIET_TICKS:
                    d.conflict_latched = False
                    self.conflicts_latched -= 1

    # ---------------------------------------------------- conflicts, modes
    def frames_malformed(self) -> int:
        """Frames / datagrams dropped at the transport boundary, all buses."""
        return sum(io.fio.malformed for io in self._io)

    def conflict_reason(self) -> str | None:
        """``bus conflict: <device> id 0x<id> on bus <bus> (<n> senders)`` for every
        device with a latched conflict, or None."""
        return conflict_reason(self.devices) if self.conflicts_latched else None

    def mode_mismatch(self) -> list[tuple[str, str]]:
        """(joint, why) of the drivers whose reported mode disagrees with the request
        beyond the retry (module docstring; ``drivers.health.mode_mismatch``)."""
        return mode_mismatch(self.motors, self.tick_count, self.cfg.host.mode_retry_ticks)

    def request_mode(self, joint: str, mode: int) -> None:
        """One MOTOR_MODE request (a ``JointMode`` value) to ``joint``'s driver alone, with
        this SYNC's counter (a maintenance tool's; ``write`` requests every motor's mode)."""
        m, io = next((m, io) for m, io in self._motor_io if m.joint == joint)
        self.send_frame(io, m.mode_id, m.mode_request(mode, self.counter))

    def tare(self, sides: tuple[str, ...] | None = None) -> None:
        """Tare the F/T sensors (default both)."""
        for side, (ft, io) in self.ft.items():
            if sides is None or side in sides:
                self.send_frame(io, ft.tare_id, ft.tare_request(self.counter))

    def estop(self) -> None:
        """E-stop broadcast on every bus (drivers latch ESTOP and damp)."""
        for io in self._io:
            self.send_frame(io, p.ESTOP_ID, codec.encode_estop(self.counter))

    def _send(self, io: BusIo, arbitration_id: int, payload: bytes) -> None:
        try:
            io.send(arbitration_id, payload, timeout=self._tx_timeout)
        except can.CanError as exc:
            io.send_failed(exc)

    # ------------------------------------------------------------ lifetime
    def close(self) -> None:
        for io in self._io:
            io.fio.close()
        if self._owns:
            close_buses(self._raw)

    def __enter__(self) -> "RobotBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

