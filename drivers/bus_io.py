"""``BusIo``: one bus of ``RobotBus`` -- its frame I/O, its devices' id table, its
error-frame state and counters (``BusStats``).

The hot-path frame I/O (``drivers.frame_io``: python-can's socket directly on
udp_multicast, python-can's ``send`` / ``recv(0)`` otherwise) is bound once: ``send``,
``recv`` and the SYNC ``send_sync`` are the I/O's own callables.
"""
from __future__ import annotations

import can

from . import protocol as p
from .bus_config import BusSpec
from .devices import Device, MotorDriver, Part
from .errors import BusState, CtrlStatus, ErrClass, decode_error_frame
from .frame_io import frame_io
from .grouped_layout import Group, feedback_groups
from .health import BusStats


class BusIo:
    """One bus: its python-can handle, its devices' id table and its counters."""

    def __init__(self, spec: BusSpec, bus: can.BusABC, devices: list[Device],
                 grouped: bool = False):
        self.name = spec.name
        self.bus = bus
        self.fd = spec.fd
        # hot-path frame I/O: python-can's socket directly on udp_multicast (same
        # bytes on the wire), python-can's send / recv(0) otherwise
        self.rejected: dict[str, int] = {}    # transport + protocol drops by reason
        self.fio = frame_io(bus, spec.interface, spec.channel, spec.port, spec.fd,
                            drop_own="host", rejected=self.rejected)
        self.send = self.fio.send
        self.recv = self.fio.recv
        self.send_sync = self.fio.sender(p.SYNC_ID, p.SYNC.dlc)
        self.devices = devices
        # per_joint: one frame per device part; grouped: one frame per Group
        # (``drivers.grouped_layout``), each slot a device part
        self.parts: dict[int, tuple[Device, Part]] = {} if grouped else {
            part.arbitration_id: (d, part) for d in devices for part in d.parts}
        self.groups: dict[int, Group] = feedback_groups(devices) if grouped else {}
        self.status_ids: dict[int, MotorDriver] = {
            d.status_id: d for d in devices if isinstance(d, MotorDriver)}
        self.expected = len(self.groups) if grouped else sum(len(d.parts) for d in devices)
        self.accepted: dict[int, bytes] = {}   # part id -> data of the last accepted frame
        self.versions: dict[tuple[int, int], set[bytes]] = {}  # conflict path only
        self.missing = 0
        self.frames_this_tick = 0
        self.fileno: int | None = self.fio.fileno
        self.state = BusState.ACTIVE
        self.error_frames = self.warning_frames = self.passive_frames = 0
        self.bus_off_frames = 0
        self.last_error: str | None = None
        self.echoes = self.unknown = self.send_errors = 0
        self.last_send_error: str | None = None
        self.incomplete_ticks = self.overflow_ticks = 0

    def send_failed(self, exc: Exception) -> None:
        """Count a frame the bus refused to send (the tick goes on; health reports it)."""
        self.send_errors += 1
        self.last_send_error = str(exc)

    def on_error_frame(self, arbitration_id: int, data: bytes) -> None:
        info = decode_error_frame(arbitration_id, data)
        self.error_frames += 1
        self.last_error = info.describe()
        if info.state == BusState.BUS_OFF:
            self.bus_off_frames += 1
        elif info.state == BusState.PASSIVE:
            self.passive_frames += 1
        elif info.state == BusState.WARNING:
            self.warning_frames += 1
        if ErrClass.RESTARTED in info.classes or CtrlStatus.ACTIVE in info.ctrl:
            self.state = BusState.ACTIVE
        elif info.state > BusState.ACTIVE:
            self.state = info.state

    def stats(self) -> BusStats:
        return BusStats(self.name, self.state, self.error_frames, self.warning_frames,
                        self.passive_frames, self.bus_off_frames, self.last_error,
                        self.echoes, self.unknown, self.send_errors,
                        self.last_send_error, self.incomplete_ticks, self.overflow_ticks,
                        self.fio.kernel_filter, self.fio.malformed, dict(self.rejected))
