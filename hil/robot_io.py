"""The controller process's view of the robot: one small interface over ``drivers/``.

``RobotIO`` is what the loop needs per tick (read, write, e-stop, clear, and cheap
freshness / fault queries for the safety checks); ``CanRobotIO`` implements it over
``drivers.robot_bus.RobotBus`` (real SocketCAN buses, ``udp_multicast`` to the fake
robot, or python-can ``virtual`` in tests). Tests wrap it to inject faults (NaN
samples, out-of-range joints) without touching the drivers.

Bus conflicts (a second sender on a device's ids) and modes a driver did not take
or left without a request are queries too (``conflict_reason``, ``mode_mismatch``;
``conflicts`` and ``frames_malformed`` for the status).

Per-tick queries read the device objects' attributes directly (no allocation of
the ``BusHealth`` snapshot, which is built only once a second for the status), and
take the common answers from the summary the bus keeps when a tick closes
(``RobotBus.max_age_ticks``, ``all_fresh_now``, ``conflicts_latched``) or from one
pass over the motors that can only confirm them (``latched``: no fault bit and every
driver heard from; ``mode_mismatch``: every driver reports its request); anything
else asks the exact query, so the answers are the same.
"""
from __future__ import annotations

from typing import Protocol, Sequence

from drivers import protocol as p
from drivers.robot_bus import RobotBus
from robot.types import JointCommands, JointMode, SensorData
from lcmtypes.messages import DeviceHealth as StatusDevice

_FB_FAULT = int(p.FbStatus.FAULT)          # plain ints: IntFlag operations are slow
_MODE_MASK = int(p.FbStatus.MODE_MASK)


class RobotIO(Protocol):
    def read(self, t: float) -> SensorData: ...

    def write(self, cmd: JointCommands) -> None: ...

    def estop(self) -> None: ...

    def clear_faults(self, joints: Sequence[str] | None = None) -> None: ...

    def all_fresh(self) -> bool: ...

    def missing(self) -> tuple[str, ...]: ...

    def stale(self, max_age_ticks: int) -> list[tuple[str, int]]: ...

    def latched(self, fresh_only: bool = False) -> dict[str, str]: ...

    def conflict_reason(self) -> str | None: ...

    def mode_mismatch(self) -> list[tuple[str, str]]: ...

    def all_damping(self) -> bool: ...

    def status_devices(self) -> list[StatusDevice]: ...

    def close(self) -> None: ...


class CanRobotIO:
    """``RobotIO`` over a ``RobotBus``: ``read`` = SYNC + drain (DESIGN tick steps
    1-3), ``write`` = the commands of this tick, sent before the next SYNC (step 7)."""

    def __init__(self, bus: RobotBus):
        self.bus = bus
        self.devices = list(bus.devices)
        self.motors = [m for m in bus.motors if m is not None]
        self.health_every = 10          # status calls between BusHealth snapshots (1 Hz)
        self._status_calls = 0
        self._errs: dict[str, int] | None = None

    # ---------------------------------------------------------------- tick
    def read(self, t: float) -> SensorData:
        return self.bus.read(t)

    def write(self, cmd: JointCommands) -> None:
        self.bus.write(cmd)

    def estop(self) -> None:
        self.bus.estop()

    def clear_faults(self, joints: Sequence[str] | None = None) -> None:
        self.bus.clear_faults(None if joints is None else tuple(joints))

    # ---------------------------------------------------------------- queries
    def all_fresh(self) -> bool:
        if self.bus.all_fresh_now:      # the drain's summary of the last tick
            return True
        for d in self.devices:
            if d.age_ticks != 0 or not d.ever_fresh:
                return False
        return True

    def missing(self) -> tuple[str, ...]:
        return tuple(d.label for d in self.devices if d.age_ticks != 0 or not d.ever_fresh)

    def stale(self, max_age_ticks: int) -> list[tuple[str, int]]:
        """Devices without a complete sample for more than ``max_age_ticks`` ticks."""
        if self.bus.max_age_ticks <= max_age_ticks:   # the drain's summary: none
            return []
        out = []
        for d in self.devices:
            if d.age_ticks > max_age_ticks:
                out.append((d.label, d.age_ticks))
        return out

    def latched(self, fresh_only: bool = False) -> dict[str, str]:
        """Joints with a latched driver fault -> fault name (TIMEOUT = watchdog), and
        devices with a bus conflict latched by the host -> ``BUS_CONFLICT``.
        ``fresh_only``: only drivers whose feedback of this tick arrived (the fault bit
        of a stale driver is old news, e.g. just after a CLEAR_FAULT)."""
        if not self.bus.conflicts_latched:
            for m in self.motors:        # the common answer: MotorDriver.latched, inlined
                if m.fb_status & _FB_FAULT or not m.ever_fresh:
                    break
            else:
                return {}
        return self.latched_scan(fresh_only)

    def latched_scan(self, fresh_only: bool = False) -> dict[str, str]:
        """``latched`` by a scan of every device (what it falls back to)."""
        out: dict[str, str] = {}
        if self.bus.conflicts_latched:
            for d in self.devices:
                if d.conflict_latched:
                    out[d.label] = p.Fault.BUS_CONFLICT.name
        for m in self.motors:
            if fresh_only and m.age_ticks != 0:
                continue
            if m.latched:
                if m.fb_status & p.FbStatus.TIMEOUT:
                    out[m.joint] = "TIMEOUT"
                elif m.fault != p.Fault.NONE:
                    out[m.joint] = m.fault.name
                else:
                    out[m.joint] = "DRIVER_FAULT"
        return out

    def conflict_reason(self) -> str | None:
        """``bus conflict: <device> id 0x<id> on bus <bus> (<n> senders)`` while the host
        has a bus conflict latched (``RobotBus`` docstring), else None."""
        return self.bus.conflict_reason()

    def conflicts(self) -> dict[str, int]:
        """Device label -> frames of a second sender seen on its feedback ids."""
        return {d.label: d.conflicts for d in self.devices}

    def frames_malformed(self) -> int:
        """Frames / datagrams dropped at the transport boundary, all buses."""
        return self.bus.frames_malformed()

    def mode_mismatch(self) -> list[tuple[str, str]]:
        """(joint, why) of drivers whose mode disagrees with the request beyond the
        retry (an impostor's MOTOR_MODE, a restarted driver; ``RobotBus.mode_mismatch``)."""
        for m in self.motors:            # the common answer: each reports its request
            want = m.requested_mode
            if want is not None and m.fb_status & _MODE_MASK != want:
                return self.bus.mode_mismatch()
        return []

    def all_damping(self) -> bool:
        return all(m.ever_fresh and m.reported_mode == JointMode.DAMPING for m in self.motors)

    def status_devices(self) -> list[StatusDevice]:
        """Per device: age, missed samples, error frames of its bus. Ages and misses
        from the device objects (cheap, every status); error frames from the
        ``BusHealth`` snapshot (it allocates per device: too slow for every status),
        refreshed every ``health_every`` calls."""
        self._status_calls += 1
        if self._errs is None or self._status_calls % self.health_every == 0:
            h = self.bus.health()
            self._errs = {b.name: b.error_frames for b in h.buses}
        errs = self._errs
        return [StatusDevice(d.label, d.age_ticks, d.missed_ticks, errs.get(d.spec.bus, 0),
                             d.conflicts) for d in self.devices]

    def health(self):
        return self.bus.health()

    def close(self) -> None:
        self.bus.close()
