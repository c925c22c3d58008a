"""The CAN protocol as data: id layout, node map, fault codes, status bits and the
field layout of every frame.

This module is the single description from which ``drivers/dbc.py`` generates the
DBC contract (``drivers/hubo.dbc``). ``drivers/codec.py`` is written by hand with
precompiled ``struct`` formats for speed and is *proven* equal to the DBC by the
tests (through cantools), so a layout change here that the codec does not follow
fails the suite. See ``drivers/PROTOCOL.md`` for the prose version.

Id layout (classical CAN, 11-bit identifiers)::

    id = function_code << 7 | node_id        function_code 0..15, node_id 0..127

- function 0 is network management: ESTOP = 0x000, SYNC = 0x001 (highest priority);
- functions 1..7 (ids 0x080..0x3FF) are host -> device commands;
- functions 8..15 (ids 0x400..0x7FF) are device -> host feedback, so bit 10 alone
  tells a command (or a bus's own echo) from feedback.

The grouped layout (CAN FD, ``[protocol] layout = "grouped"``) adds frames that carry
several of the frames above concatenated, each slot bit for bit its frame's payload:
BOARD_CMD (function 5) to a motor board, and BOARD_FB, FT_WRENCH, IMU_ALL (function
15, told apart by the node: boards 0x40.., F/T 0x20.., IMU 0x30).
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

from robot.types import JOINT_NAMES

NODE_BITS = 7
NODE_MASK = (1 << NODE_BITS) - 1
FEEDBACK_BIT = 0x400  # set in every device -> host frame


class Func(enum.IntEnum):
    """Function codes (upper 4 bits of the 11-bit id)."""

    NMT = 0x0          # ESTOP (node 0) and SYNC (node 1)
    MOTOR_CMD = 0x1
    MOTOR_MODE = 0x2
    CLEAR_FAULT = 0x3
    FT_TARE = 0x4
    MOTOR_FB = 0x8
    MOTOR_STATUS = 0x9
    FT_FORCE = 0xA
    FT_TORQUE = 0xB
    IMU_QUAT = 0xC
    IMU_GYRO = 0xD
    IMU_ACCEL = 0xE
    BOARD_CMD = 0x5    # grouped layout: host -> motor board
    GROUPED_FB = 0xF   # grouped layout: BOARD_FB / FT_WRENCH / IMU_ALL (by node)


ESTOP_ID = 0x000
SYNC_ID = 0x001

# Magic "key" bytes of the one-shot safety commands (a mis-addressed frame with a
# random payload must not e-stop, clear a fault or tare a sensor).
ESTOP_KEY = 0xE5
CLEAR_FAULT_KEY = 0xC1
TARE_KEY = 0x7A


def frame_id(func: int, node: int) -> int:
    """Arbitration id of ``func`` for ``node`` (raises on an out-of-range node)."""
    if not 0 <= node <= NODE_MASK:
        raise ValueError(f"node id {node} out of range 0..{NODE_MASK}")
    return (int(func) << NODE_BITS) | node


def split_id(arbitration_id: int) -> tuple[int, int]:
    """(function code, node id) of an 11-bit arbitration id."""
    return arbitration_id >> NODE_BITS, arbitration_id & NODE_MASK


def is_feedback_id(arbitration_id: int) -> bool:
    return bool(arbitration_id & FEEDBACK_BIT)


# ---------------------------------------------------------------- node map
# Motors: node = index in JOINT_NAMES + 1 (1..12). F/T 0x20/0x21, IMU 0x30.
MOTOR_NODES: dict[str, int] = {name: i + 1 for i, name in enumerate(JOINT_NAMES)}
FT_NODES: dict[str, int] = {"left": 0x20, "right": 0x21}
IMU_NODES: dict[str, int] = {"pelvis": 0x30}


# Motor boards of the grouped layout: one board drives the 3 motors of a leg segment,
# in this slot order. Board nodes are a free range of the node map.
BOARD_SLOTS: dict[str, tuple[str, ...]] = {
    f"{s}_{seg}": tuple(f"{s}_{j}" for j in joints) for s in ("l", "r")
    for seg, joints in (("hip", ("hip_yaw", "hip_roll", "hip_pitch")),
                        ("shank", ("knee", "ankle_pitch", "ankle_roll")))}
BOARD_NODES: dict[str, int] = {name: 0x40 + i for i, name in enumerate(BOARD_SLOTS)}
BOARD_OF_JOINT: dict[str, str] = {j: b for b, js in BOARD_SLOTS.items() for j in js}


class Fault(enum.IntEnum):
    """Numbered driver fault codes (status frame ``fault`` field)."""

    NONE = 0
    TIMEOUT = 1           # command watchdog: no valid command for watchdog_ms
    ESTOP = 2             # e-stop frame received
    OVER_TEMPERATURE = 3
    OVER_CURRENT = 4
    UNDER_VOLTAGE = 5
    OVER_VOLTAGE = 6
    ENCODER = 7
    POSITION_LIMIT = 8
    DRIVER_FAULT = 9      # any other internal fault
    BUS_CONFLICT = 10     # two senders on the driver's ids (interleaved counter sequences)


class FbStatus(enum.IntFlag):
    """Bits of the motor feedback ``status`` byte (bits 0-1 hold the mode)."""

    MODE_MASK = 0x03
    FAULT = 0x04          # a fault is latched (fault code in the status frame)
    TIMEOUT = 0x08        # the latched fault is the command watchdog
    TORQUE_LIMITED = 0x10
    CMD_STALE = 0x20      # the last command frame had a repeated counter


class StatusFlags(enum.IntFlag):
    """Bits of the motor status frame ``flags`` byte."""

    FAULT_LATCHED = 0x01
    OVER_TEMP_WARN = 0x02
    UNDER_VOLTAGE_WARN = 0x04


# ------------------------------------------------------------- frame layout
@dataclass(frozen=True)
class FieldSpec:
    """One signal: little-endian (Intel) bit field ``start .. start+length-1``.

    Physical value = raw * scale. Every scale is a power of two, so the codec's
    ``round(value * (1/scale))`` is bit-exact with cantools' ``round(value / scale)``.
    """

    name: str
    start: int
    length: int
    signed: bool = False
    scale: float = 1.0
    unit: str = ""
    comment: str = ""
    choices: tuple[tuple[int, str], ...] = ()

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    @property
    def minimum(self) -> float:
        return self.raw_min * self.scale

    @property
    def maximum(self) -> float:
        return self.raw_max * self.scale


@dataclass(frozen=True)
class FrameSpec:
    kind: str          # codec name, e.g. "motor_cmd"
    func: int
    dlc: int
    fields: tuple[FieldSpec, ...]
    sender: str        # "host" or "device"
    comment: str
    slots: tuple["FrameSpec", ...] = ()   # grouped frame: these payloads concatenated


def grouped(kind: str, func: int, slots: tuple[FrameSpec, ...], sender: str,
            comment: str) -> FrameSpec:
    """A grouped frame: the payloads of ``slots`` concatenated, slot i's fields named
    ``<field>_<i>`` at bit ``64 i + start`` (so each slot is its frame bit for bit)."""
    fields = []
    at = 0
    for i, s in enumerate(slots):
        fields += [FieldSpec(f"{f.name}_{i}", at + f.start, f.length, f.signed, f.scale,
                             f.unit, f.comment, f.choices) for f in s.fields]
        at += 8 * s.dlc
    return FrameSpec(kind, func, at // 8, tuple(fields), sender, comment, slots)


def _counter(start: int, length: int = 8) -> FieldSpec:
    return FieldSpec("counter", start, length, comment="rolling counter")


_MODE_CHOICES = ((0, "OFF"), (1, "DAMPING"), (2, "IMPEDANCE"))
_FAULT_CHOICES = tuple((int(f), f.name) for f in Fault)

SYNC = FrameSpec("sync", Func.NMT, 1, (_counter(0),), "host",
                 "SYNC: devices sample and reply on it; counter = tick number mod 256")
ESTOP = FrameSpec("estop", Func.NMT, 2, (
    FieldSpec("key", 0, 8, comment=f"must be 0x{ESTOP_KEY:02X}"), _counter(8)), "host",
    "Emergency stop: every driver latches fault ESTOP and goes to DAMPING")

MOTOR_CMD = FrameSpec("motor_cmd", Func.MOTOR_CMD, 8, (
    FieldSpec("position", 0, 16, True, 2.0 ** -13, "rad", "desired position"),
    FieldSpec("velocity", 16, 12, True, 2.0 ** -7, "rad/s", "desired velocity"),
    FieldSpec("kp", 28, 11, False, 4.0, "N*m/rad", "stiffness"),
    FieldSpec("kd", 39, 9, False, 2.0 ** -2, "N*m*s/rad", "damping"),
    FieldSpec("torque_ff", 48, 12, True, 2.0 ** -2, "N*m", "feed-forward torque"),
    _counter(60, 4),
), "host", "Impedance command: tau = kp (q_des - q) + kd (qd_des - qd) + tau_ff; "
           "counter = SYNC counter mod 16")
MOTOR_MODE = FrameSpec("motor_mode", Func.MOTOR_MODE, 2, (
    FieldSpec("mode", 0, 8, comment="JointMode", choices=_MODE_CHOICES), _counter(8)),
    "host", "Mode request (refused while a fault is latched, except OFF/DAMPING)")
CLEAR_FAULT = FrameSpec("clear_fault", Func.CLEAR_FAULT, 2, (
    FieldSpec("key", 0, 8, comment=f"must be 0x{CLEAR_FAULT_KEY:02X}"), _counter(8)),
    "host", "Clear the latched fault; the driver comes back in DAMPING")
FT_TARE = FrameSpec("ft_tare", Func.FT_TARE, 2, (
    FieldSpec("key", 0, 8, comment=f"must be 0x{TARE_KEY:02X}"), _counter(8)),
    "host", "Tare: the present reading becomes the zero offset")

MOTOR_FB = FrameSpec("motor_fb", Func.MOTOR_FB, 8, (
    FieldSpec("position", 0, 16, True, 2.0 ** -13, "rad"),
    FieldSpec("velocity", 16, 16, True, 2.0 ** -10, "rad/s"),
    FieldSpec("torque", 32, 16, True, 2.0 ** -6, "N*m", "measured torque"),
    FieldSpec("status", 48, 8, comment="bits 0-1 mode, 2 fault, 3 timeout, "
                                       "4 torque limited, 5 command stale"),
    _counter(56),
), "device", "Motor feedback, sent on every SYNC; counter = that SYNC's counter")
MOTOR_STATUS = FrameSpec("motor_status", Func.MOTOR_STATUS, 7, (
    FieldSpec("state", 0, 4, comment="JointMode", choices=_MODE_CHOICES),
    FieldSpec("flags", 4, 4, comment="bit0 fault latched, bit1 over-temp warning, "
                                     "bit2 under-voltage warning"),
    FieldSpec("fault", 8, 8, comment="Fault code", choices=_FAULT_CHOICES),
    FieldSpec("temperature", 16, 16, True, 2.0 ** -6, "degC"),
    FieldSpec("bus_voltage", 32, 16, False, 2.0 ** -8, "V"),
    _counter(48),
), "device", "Heartbeat at a low rate and on every state change; counter = own sequence. "
             "7 bytes so a tick with a status frame stays within the bus budget")

FT_FORCE = FrameSpec("ft_force", Func.FT_FORCE, 8, (
    FieldSpec("fx", 0, 16, True, 2.0 ** -3, "N"),
    FieldSpec("fy", 16, 16, True, 2.0 ** -3, "N"),
    FieldSpec("fz", 32, 16, True, 2.0 ** -3, "N"),
    FieldSpec("saturation", 48, 8, comment="bit i: axis i at its range limit"),
    _counter(56),
), "device", "F/T force, sampled on SYNC; range +-4096 N, resolution 1/8 N")
FT_TORQUE = FrameSpec("ft_torque", Func.FT_TORQUE, 8, (
    FieldSpec("tx", 0, 16, True, 2.0 ** -7, "N*m"),
    FieldSpec("ty", 16, 16, True, 2.0 ** -7, "N*m"),
    FieldSpec("tz", 32, 16, True, 2.0 ** -7, "N*m"),
    FieldSpec("saturation", 48, 8, comment="bit i: axis i at its range limit"),
    _counter(56),
), "device", "F/T torque, sampled on SYNC; range +-256 N*m, resolution 1/128 N*m")

IMU_QUAT = FrameSpec("imu_quat", Func.IMU_QUAT, 8, (
    FieldSpec("w", 0, 14, True, 2.0 ** -13),
    FieldSpec("x", 14, 14, True, 2.0 ** -13),
    FieldSpec("y", 28, 14, True, 2.0 ** -13),
    FieldSpec("z", 42, 14, True, 2.0 ** -13),
    _counter(56),
), "device", "Orientation quaternion (w, x, y, z), resolution 1/8192; renormalised "
             "by the receiver")
IMU_GYRO = FrameSpec("imu_gyro", Func.IMU_GYRO, 8, (
    FieldSpec("gx", 0, 16, True, 2.0 ** -10, "rad/s"),
    FieldSpec("gy", 16, 16, True, 2.0 ** -10, "rad/s"),
    FieldSpec("gz", 32, 16, True, 2.0 ** -10, "rad/s"),
    FieldSpec("saturation", 48, 8, comment="bit i: axis i at its range limit"),
    _counter(56),
), "device", "Angular rate, range +-32 rad/s")
IMU_ACCEL = FrameSpec("imu_accel", Func.IMU_ACCEL, 8, (
    FieldSpec("ax", 0, 16, True, 2.0 ** -8, "m/s^2"),
    FieldSpec("ay", 16, 16, True, 2.0 ** -8, "m/s^2"),
    FieldSpec("az", 32, 16, True, 2.0 ** -8, "m/s^2"),
    FieldSpec("saturation", 48, 8, comment="bit i: axis i at its range limit"),
    _counter(56),
), "device", "Specific force, range +-128 m/s^2")

FRAMES: tuple[FrameSpec, ...] = (SYNC, ESTOP, MOTOR_CMD, MOTOR_MODE, CLEAR_FAULT, FT_TARE,
                                 MOTOR_FB, MOTOR_STATUS, FT_FORCE, FT_TORQUE,
                                 IMU_QUAT, IMU_GYRO, IMU_ACCEL)
FRAME_BY_KIND: dict[str, FrameSpec] = {f.kind: f for f in FRAMES}

# Grouped layout (CAN FD lengths 24 / 16 / 24 bytes).
BOARD_CMD = grouped("board_cmd", Func.BOARD_CMD, (MOTOR_CMD,) * 3, "host",
                    "Motor board command: the MOTOR_CMD of each of the board's 3 motors, "
                    "in slot order")
BOARD_FB = grouped("board_fb", Func.GROUPED_FB, (MOTOR_FB,) * 3, "device",
                   "Motor board feedback on every SYNC: the MOTOR_FB of each of its 3 "
                   "motors, in slot order")
FT_WRENCH = grouped("ft_wrench", Func.GROUPED_FB, (FT_FORCE, FT_TORQUE), "device",
                    "F/T wrench on every SYNC: FT_FORCE then FT_TORQUE")
IMU_ALL = grouped("imu_all", Func.GROUPED_FB, (IMU_QUAT, IMU_GYRO, IMU_ACCEL), "device",
                  "IMU sample on every SYNC: IMU_QUAT, IMU_GYRO, IMU_ACCEL")
GROUPED_FRAMES: tuple[FrameSpec, ...] = (BOARD_CMD, BOARD_FB, FT_WRENCH, IMU_ALL)
GROUPED_BY_KIND: dict[str, FrameSpec] = {f.kind: f for f in GROUPED_FRAMES}
# function 15 is shared: the node says which grouped feedback frame an id is
GROUPED_FB_NODES: dict[str, tuple[int, ...]] = {
    "board_fb": tuple(BOARD_NODES.values()), "ft_wrench": tuple(FT_NODES.values()),
    "imu_all": tuple(IMU_NODES.values())}

# Which frames each device class uses (per node).
MOTOR_FRAMES = (MOTOR_CMD, MOTOR_MODE, CLEAR_FAULT, MOTOR_FB, MOTOR_STATUS)
FT_FRAMES = (FT_TARE, FT_FORCE, FT_TORQUE)
IMU_FRAMES = (IMU_QUAT, IMU_GYRO, IMU_ACCEL)


def field(frame: FrameSpec, name: str) -> FieldSpec:
    for f in frame.fields:
        if f.name == name:
            return f
    raise KeyError(f"{frame.kind} has no field {name!r}")
