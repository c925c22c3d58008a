"""Typed snapshots of bus and device health (``RobotBus.health()``), and the reports
built from the devices' counters (``bus_health``, ``conflict_reason``, ``mode_mismatch``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

from robot.types import JointMode

from . import protocol as p
from .devices import Device, MotorDriver
from .errors import BusState
from .protocol import Fault

_MODE_NAMES = {int(m): m.name for m in JointMode}
_MAX_MODE = max(JointMode)
_MODE_MASK = int(p.FbStatus.MODE_MASK)      # plain ints: IntFlag operations are slow
_FB_FAULT = int(p.FbStatus.FAULT)


@dataclass(frozen=True)
class DeviceHealth:
    label: str              # joint name, ft_left, ft_right, imu
    kind: str               # motor | ft | imu
    bus: str
    node: int
    fresh: bool             # a complete sample arrived in the last tick
    age_ticks: int          # ticks since the last complete sample (0 = fresh)
    missed_ticks: int       # ticks that ended without a complete sample
    stale_frames: int       # frames with an old counter, ignored
    duplicate_frames: int   # repeated frames of one tick, ignored
    decode_errors: int      # malformed frames (wrong dlc / key), ignored
    saturated: bool = False  # sensor reports an axis at its range limit (F/T, IMU)
    conflicts: int = 0       # frames of a second sender on the device's feedback ids
    conflict_latched: bool = False  # BUS_CONFLICT latched by the host (until clear_faults)


@dataclass(frozen=True)
class MotorHealth:
    joint: str
    mode: JointMode              # as reported in the last feedback frame
    requested_mode: JointMode | None
    latched: bool                # a fault is latched (needs clear_faults())
    timeout: bool                # ... and it is the command watchdog
    fault: Fault                 # fault code from the last status frame
    temperature_c: float
    bus_voltage_v: float
    status_frames: int
    status_missed: int           # gaps in the status counter
    status_age_ticks: int        # ticks since the last status frame (-1 = never)


@dataclass(frozen=True)
class BusStats:
    name: str
    state: BusState              # from the last error frame (ACTIVE if none)
    error_frames: int
    warning_frames: int
    passive_frames: int
    bus_off_frames: int
    last_error: str | None       # description of the last error frame
    echoes_ignored: int          # own frames seen back (udp_multicast), dropped by id
    unknown_frames: int          # feedback ids not configured on this bus
    send_errors: int
    last_send_error: str | None
    incomplete_ticks: int        # ticks that ended with frames missing on this bus
    overflow_ticks: int          # ticks that hit max_frames_per_tick
    kernel_filter: bool = False  # own frames dropped by a socket filter in the kernel
    #                              (udp_multicast): they never reach echoes_ignored
    malformed: int = 0           # frames / datagrams dropped at the transport boundary
    rejected: dict[str, int] = field(default_factory=dict)  # ... and the protocol's
    #                              own drops (extended ids), by reason (drivers.frame R_*)


@dataclass(frozen=True)
class BusHealth:
    tick: int
    counter: int                 # SYNC counter of the last tick
    all_fresh: bool
    buses: tuple[BusStats, ...]
    devices: tuple[DeviceHealth, ...]
    motors: tuple[MotorHealth, ...]

    def device(self, label: str) -> DeviceHealth:
        for d in self.devices:
            if d.label == label:
                return d
        raise KeyError(label)

    def motor(self, joint: str) -> MotorHealth:
        for m in self.motors:
            if m.joint == joint:
                return m
        raise KeyError(joint)

    def bus(self, name: str) -> BusStats:
        for b in self.buses:
            if b.name == name:
                return b
        raise KeyError(name)

    @property
    def latched_faults(self) -> dict[str, Fault]:
        """Joints with a latched fault -> code (TIMEOUT if only the bit is known)."""
        out = {}
        for m in self.motors:
            if m.latched:
                out[m.joint] = m.fault if m.fault != Fault.NONE else (
                    Fault.TIMEOUT if m.timeout else Fault.DRIVER_FAULT)
        return out

    @property
    def error_frames(self) -> int:
        return sum(b.error_frames for b in self.buses)

    @property
    def conflicts(self) -> dict[str, int]:
        """Device label -> frames of a second sender seen on its feedback ids."""
        return {d.label: d.conflicts for d in self.devices}

    @property
    def malformed(self) -> int:
        return sum(b.malformed for b in self.buses)


def bus_health(tick: int, counter: int, devices: Sequence[Device],
               motors: Sequence[MotorDriver | None], buses: tuple[BusStats, ...]) -> BusHealth:
    """The ``BusHealth`` of ``RobotBus`` at ``tick`` from its devices' counters."""
    devs = tuple(DeviceHealth(d.label, d.kind, d.spec.bus, d.node, d.age_ticks == 0
                              and d.ever_fresh, d.age_ticks, d.missed_ticks,
                              d.stale_frames, d.duplicate_frames, d.decode_errors,
                              d.saturated, d.conflicts, d.conflict_latched)
                 for d in devices)
    mots = tuple(MotorHealth(
        m.joint, JointMode(m.reported_mode) if m.reported_mode <= _MAX_MODE else JointMode.OFF,
        None if m.requested_mode is None else JointMode(m.requested_mode), m.latched,
        bool(m.fb_status & p.FbStatus.TIMEOUT), m.fault, m.temperature, m.bus_voltage,
        m.status_frames, m.status_missed,
        -1 if m.status_tick < 0 else tick - m.status_tick)
        for m in motors if m is not None)
    return BusHealth(tick, counter, all(d.fresh for d in devs), buses, devs, mots)


def conflict_reason(devices: Sequence[Device]) -> str:
    """``bus conflict: <device> id 0x<id> on bus <bus> (<n> senders)`` for every
    device with a latched conflict."""
    parts = [f"{d.label} id 0x{d.conflict_id:03X} on bus {d.spec.bus} "
             f"({d.conflict_senders} senders)" for d in devices if d.conflict_latched]
    return "bus conflict: " + ", ".join(parts)


def mode_mismatch(motors: Sequence[MotorDriver | None], tick: int,
                  retry_ticks: int) -> list[tuple[str, str]]:
    """(joint, why) of the drivers whose reported mode disagrees with the request
    beyond the retry: one that confirmed the requested mode and reports another, or
    has not taken it after ``2 * retry_ticks``. Fresh drivers without a latched fault
    only: a stale one is reported as stale, a latched one by its fault."""
    out: list[tuple[str, str]] = []
    limit = 2 * retry_ticks
    for m in motors:
        if m is None or m.requested_mode is None:
            continue
        st = m.fb_status
        if st & _MODE_MASK == m.requested_mode or m.age_ticks != 0 or st & _FB_FAULT:
            continue
        have = _MODE_NAMES.get(st & _MODE_MASK, str(st & _MODE_MASK))
        want = _MODE_NAMES.get(m.requested_mode, str(m.requested_mode))
        if m.mode_confirmed:
            out.append((m.joint, f"reports {have} after confirming {want} "
                                 f"(changed without a request)"))
        elif tick - m.mode_request_tick > limit:
            out.append((m.joint, f"reports {have}, requested {want} "
                                 f"{tick - m.mode_request_tick} ticks ago "
                                 f"(not taken after {limit} ticks of retries)"))
    return out
