"""Host-side device classes: what the controller knows about each device on a bus.

Each device owns its arbitration ids, builds its command payloads with the codec,
and folds decoded feedback into its latest values and freshness bookkeeping. Bus
I/O is ``RobotBus``'s job; these classes never touch python-can.

Feedback of one SYNC may come in several frames ("parts": F/T force + torque, IMU
quaternion + gyro + accel); a device is *fresh* in a tick when every part with that
tick's counter arrived.

Per-frame work is kept small (the host receives ~19 frames per tick): a part's
``decode`` is the codec's plain-tuple unpacker (``codec.UNPACKERS``: the fields in
the NamedTuple decoders' order, the counter last), ``on_part`` stores plain floats
and tuples, and the numpy arrays of ``SensorData`` are built once per tick when the
sample is read (``wrench()``, ``data()``). Status bits are tested against plain
``int`` masks (``IntFlag`` operations are slow: an enum object per operation).
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from robot.types import JOINT_NAMES, ImuData, JointMode, Wrench

from . import codec
from . import protocol as p
from .bus_config import DeviceSpec

_MODE_MASK = int(p.FbStatus.MODE_MASK)
NEVER_TICK = -(1 << 30)       # a tick long before the first: "never sent"
# A frame is compared with the one accepted for its part only while that is recent
# (the 8-bit counter repeats every 256 ticks).
CONFLICT_AGE = 128
_FB_FAULT = int(p.FbStatus.FAULT)
_FAULT_LATCHED = int(p.StatusFlags.FAULT_LATCHED)


class Part(NamedTuple):
    """One per-SYNC feedback frame of a device; ``decode`` returns a plain tuple
    whose last item is the frame's counter (``codec.UNPACKERS``)."""
    arbitration_id: int
    decode: Callable[[bytes], tuple]
    bit: int


class Device:
    """Common freshness bookkeeping (mutable, updated by RobotBus every tick)."""

    kind = ""

    def __init__(self, spec: DeviceSpec, parts: tuple[tuple[int, Callable], ...]):
        self.spec = spec
        self.label = spec.label
        self.node = spec.node
        self.parts = tuple(Part(p.frame_id(func, spec.node), dec, 1 << i)
                           for i, (func, dec) in enumerate(parts))
        self.full_mask = (1 << len(self.parts)) - 1
        self.rx_mask = 0
        self.ever_fresh = False
        self.age_ticks = 0          # ticks since the last complete sample (0 = this tick)
        self.missed_ticks = 0       # ticks that ended without a complete sample
        self.stale_frames = 0       # frames with an old counter (late / delayed)
        self.duplicate_frames = 0   # second frame of the same part in one tick
        self.decode_errors = 0
        # a second sender on this device's feedback ids (RobotBus: two different frames
        # of one part with one counter); latched until clear_faults on a quiet bus
        self.conflicts = 0          # conflicting frames seen
        self.conflict_latched = False
        self.conflict_tick = -1     # RobotBus tick of the last conflicting frame
        self.conflict_id = 0        # arbitration id of the last conflicting frame
        self.conflict_senders = 0   # most different frames seen with one counter

    @property
    def fresh(self) -> bool:
        return self.rx_mask == self.full_mask

    @property
    def saturated(self) -> bool:
        return False

    def end_tick(self) -> int:
        """Close the tick's bookkeeping; returns ``age_ticks``."""
        self.rx_mask, mask = 0, self.rx_mask
        if mask == self.full_mask:
            self.age_ticks = 0
            self.ever_fresh = True
            return 0
        self.missed_ticks += 1
        self.age_ticks += 1
        return self.age_ticks

    def on_part(self, part: Part, value: tuple) -> None:  # pragma: no cover
        raise NotImplementedError


class MotorDriver(Device):
    """One joint's motor driver: impedance commands, mode, clear-fault, feedback and
    the low-rate status/heartbeat (with its latched fault)."""

    kind = "motor"

    def __init__(self, spec: DeviceSpec):
        super().__init__(spec, ((p.Func.MOTOR_FB, codec.unpack_motor_fb),))
        self.joint = spec.name
        self.index = JOINT_NAMES.index(spec.name)
        self.cmd_id = p.frame_id(p.Func.MOTOR_CMD, spec.node)
        self.mode_id = p.frame_id(p.Func.MOTOR_MODE, spec.node)
        self.clear_id = p.frame_id(p.Func.CLEAR_FAULT, spec.node)
        self.status_id = p.frame_id(p.Func.MOTOR_STATUS, spec.node)
        self.q = self.qd = self.tau = 0.0
        self.fb_status = 0
        # mode handshake
        self.requested_mode: int | None = None
        self.mode_sent_tick = NEVER_TICK      # last MOTOR_MODE frame (request or retry)
        self.mode_request_tick = NEVER_TICK   # when requested_mode was last set / re-set
        self.mode_confirmed = False           # a fresh feedback frame showed requested_mode
        # status / heartbeat
        self.state = int(JointMode.OFF)
        self.fault = p.Fault.NONE
        self.status_flags = 0
        self.temperature = math.nan
        self.bus_voltage = math.nan
        self.status_counter: int | None = None
        self.status_frames = 0
        self.status_missed = 0
        self.status_duplicates = 0
        self.status_tick = -1

    # --- commands
    def command(self, q: float, qd: float, kp: float, kd: float, tau_ff: float,
                counter: int) -> bytes:
        try:
            return codec.encode_motor_cmd(q, qd, kp, kd, tau_ff, counter)
        except ValueError as exc:
            raise ValueError(f"joint {self.joint}: {exc}") from None

    @staticmethod
    def mode_request(mode: int, counter: int) -> bytes:
        return codec.encode_motor_mode(int(JointMode(mode)), counter)

    @staticmethod
    def clear_fault_request(counter: int) -> bytes:
        return codec.encode_clear_fault(counter)

    # --- feedback
    def on_part(self, part: Part, fb: tuple) -> None:
        """``fb``: (position, velocity, torque, status, counter) of ``codec.unpack_motor_fb``."""
        self.q, self.qd, self.tau, self.fb_status, _ = fb

    def on_status(self, st: codec.MotorStatus, tick: int) -> None:
        if self.status_counter is not None:
            gap = (st.counter - self.status_counter) & 0xFF
            if gap == 0:
                self.status_duplicates += 1
                return
            self.status_missed += gap - 1
        self.status_counter = st.counter
        self.status_frames += 1
        self.status_tick = tick
        self.state = st.state
        try:
            self.fault = p.Fault(st.fault)
        except ValueError:
            self.fault = p.Fault.DRIVER_FAULT
        self.status_flags = st.flags
        self.temperature = st.temperature
        self.bus_voltage = st.bus_voltage

    @property
    def reported_mode(self) -> int:
        """Mode from the last feedback frame (bits 0-1 of status)."""
        return self.fb_status & _MODE_MASK

    @property
    def latched(self) -> bool:
        """A fault is latched (from the feedback bit, else the last status frame)."""
        if self.ever_fresh:
            return bool(self.fb_status & _FB_FAULT)
        return bool(self.status_flags & _FAULT_LATCHED)


class FtSensor(Device):
    """Six-axis force/torque sensor (two frames per SYNC) with tare."""

    kind = "ft"

    def __init__(self, spec: DeviceSpec):
        super().__init__(spec, ((p.Func.FT_FORCE, codec.unpack_ft_force),
                                (p.Func.FT_TORQUE, codec.unpack_ft_torque)))
        self.side = spec.name
        self.tare_id = p.frame_id(p.Func.FT_TARE, spec.node)
        self._force = self._torque = (0.0, 0.0, 0.0)
        self.force_saturation = 0
        self.torque_saturation = 0

    @staticmethod
    def tare_request(counter: int) -> bytes:
        return codec.encode_ft_tare(counter)

    def on_part(self, part: Part, v: tuple) -> None:
        """``v``: (x, y, z, saturation, counter) of the force or the torque frame."""
        if part.bit == 1:
            self._force = v[:3]
            self.force_saturation = v[3]
        else:
            self._torque = v[:3]
            self.torque_saturation = v[3]

    @property
    def force(self) -> np.ndarray:
        return np.array(self._force)

    @property
    def torque(self) -> np.ndarray:
        return np.array(self._torque)

    @property
    def saturated(self) -> bool:
        return bool(self.force_saturation or self.torque_saturation)

    def wrench(self) -> Wrench:
        return Wrench(np.array(self._force), np.array(self._torque))


class Imu(Device):
    """IMU: quaternion (renormalised here), angular rate, specific force."""

    kind = "imu"

    def __init__(self, spec: DeviceSpec):
        super().__init__(spec, ((p.Func.IMU_QUAT, codec.unpack_imu_quat),
                                (p.Func.IMU_GYRO, codec.unpack_imu_gyro),
                                (p.Func.IMU_ACCEL, codec.unpack_imu_accel)))
        self.quat = np.array((1.0, 0.0, 0.0, 0.0))
        self._gyro = self._accel = (0.0, 0.0, 0.0)
        self.saturation = 0

    def on_part(self, part: Part, v: tuple) -> None:
        """``v``: (w, x, y, z, counter) of the quaternion frame, (x, y, z, saturation,
        counter) of the gyro and accel frames."""
        if part.bit == 1:
            q = np.array(v[:4])
            n = float(np.sqrt(q @ q))
            if n > 0.5:          # a garbage/empty quaternion keeps the last good one
                self.quat = q / n
        elif part.bit == 2:
            self._gyro = v[:3]
            self.saturation = (self.saturation & 0xF0) | v[3]
        else:
            self._accel = v[:3]
            self.saturation = (self.saturation & 0x0F) | (v[3] << 4)

    @property
    def gyro(self) -> np.ndarray:
        return np.array(self._gyro)

    @property
    def accel(self) -> np.ndarray:
        return np.array(self._accel)

    @property
    def saturated(self) -> bool:
        return bool(self.saturation)

    def data(self) -> ImuData:
        return ImuData(self.quat.copy(), np.array(self._gyro), np.array(self._accel))


def make_device(spec: DeviceSpec) -> Device:
    cls = {"motor": MotorDriver, "ft": FtSensor, "imu": Imu}[spec.kind]
    return cls(spec)
