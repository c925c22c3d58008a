"""The one CAN codec: used by the host drivers *and* by the fake robot.

Precompiled ``struct.Struct`` packing (byte-aligned frames) and 64-bit integer bit
fields (the 12/10/14-bit frames), no cantools on the hot path. The tests prove every
encoder/decoder here equal to ``drivers/hubo.dbc`` through cantools.

Hot paths: every encoder checks all its values against their ranges in one
comparison chain first (``lo <= v <= hi`` is False for NaN) and packs them inline;
only a value out of range or not finite takes the per-field ``_fixed`` path, which
saturates or raises naming the field, so the bytes are the same either way. The
device -> host frames have plain-tuple decoders (``unpack_*``, ``UNPACKERS``) for the
host's per-frame receive path, in the field order of the NamedTuple decoders
(``decode_*``, which are built from them), a counter last. Written by hand rather
than through cantools: cantools' ``Message.encode`` / ``decode`` (signal dicts,
per-signal scaling and checks) for every frame of a tick would not fit the tick's
budget (``bench/bench_can.py``, docs/RESULTS.md); the tests prove these equal to the DBC.

Rules:
- physical values are saturated at the field's range limits (``protocol.FieldSpec``
  ``minimum``/``maximum``) and rounded half-to-even exactly like cantools;
- NaN / inf raise ``ValueError`` naming the frame and field;
- counters are rolling: they are masked to their width, never rejected;
- other integer fields (mode, status bits, keys) must be in range (``ValueError``);
- decoders reject a wrong data length, and ``decode()`` also a wrong or unknown
  id, extended ids and remote frames, with ``FrameError`` (a ``ValueError``).
"""
from __future__ import annotations

import struct
from math import isfinite
from typing import Callable, NamedTuple

from . import protocol as p


class FrameError(ValueError):
    """A malformed frame: wrong id, length, flags or key."""


# ------------------------------------------------------------ decoded types
class Sync(NamedTuple):
    counter: int


class Keyed(NamedTuple):
    """E-stop, clear-fault and tare: a key byte and a counter."""
    key: int
    counter: int


class MotorMode(NamedTuple):
    mode: int
    counter: int


class MotorCmd(NamedTuple):
    position: float
    velocity: float
    kp: float
    kd: float
    torque_ff: float
    counter: int


class MotorFb(NamedTuple):
    position: float
    velocity: float
    torque: float
    status: int
    counter: int


class MotorStatus(NamedTuple):
    state: int
    fault: int
    temperature: float
    bus_voltage: float
    flags: int
    counter: int


class Vec3(NamedTuple):
    """F/T force, F/T torque, gyro and accel frames."""
    x: float
    y: float
    z: float
    saturation: int
    counter: int


class Quat(NamedTuple):
    w: float
    x: float
    y: float
    z: float
    counter: int


class Decoded(NamedTuple):
    kind: str
    node: int
    value: NamedTuple


# ------------------------------------------------------------------ helpers
_U8 = struct.Struct("<B")
_U8U8 = struct.Struct("<BB")
_U64 = struct.Struct("<Q")
_VEC3 = struct.Struct("<hhhBB")
_STATUS = struct.Struct("<BBhHB")
_U64_PACK, _U64_UNPACK = _U64.pack, _U64.unpack
_VEC3_PACK, _VEC3_UNPACK = _VEC3.pack, _VEC3.unpack


def _fixed(frame: str, name: str, v: float, k: float, vmin: float, vmax: float) -> int:
    """Physical -> raw: reject non-finite, saturate, round half-to-even."""
    v = float(v)
    if not isfinite(v):
        raise ValueError(f"{frame}.{name} is not finite: {v!r}")
    if v > vmax:
        v = vmax
    elif v < vmin:
        v = vmin
    return round(v * k)


def _uint(frame: str, name: str, v: int, bits: int) -> int:
    iv = int(v)
    if iv != v or not 0 <= iv < (1 << bits):
        raise ValueError(f"{frame}.{name} = {v!r} out of range 0..{(1 << bits) - 1}")
    return iv


def _check_len(frame: str, data: bytes, dlc: int) -> None:
    if len(data) != dlc:
        raise FrameError(f"{frame}: expected dlc {dlc}, got {len(data)}")


def _limits(spec: p.FrameSpec, name: str) -> tuple[float, float, float]:
    f = p.field(spec, name)
    return 1.0 / f.scale, f.minimum, f.maximum


# Field constants (k = 1/scale, min, max), from the protocol description.
_POS_K, POS_MIN, POS_MAX = _limits(p.MOTOR_CMD, "position")
_CVEL_K, CMD_VEL_MIN, CMD_VEL_MAX = _limits(p.MOTOR_CMD, "velocity")
_KP_K, KP_MIN, KP_MAX = _limits(p.MOTOR_CMD, "kp")
_KD_K, KD_MIN, KD_MAX = _limits(p.MOTOR_CMD, "kd")
_TFF_K, TFF_MIN, TFF_MAX = _limits(p.MOTOR_CMD, "torque_ff")
_FVEL_K, FB_VEL_MIN, FB_VEL_MAX = _limits(p.MOTOR_FB, "velocity")
_FTAU_K, FB_TAU_MIN, FB_TAU_MAX = _limits(p.MOTOR_FB, "torque")
_TEMP_K, TEMP_MIN, TEMP_MAX = _limits(p.MOTOR_STATUS, "temperature")
_VBUS_K, VBUS_MIN, VBUS_MAX = _limits(p.MOTOR_STATUS, "bus_voltage")
_QUAT_K, QUAT_MIN, QUAT_MAX = _limits(p.IMU_QUAT, "w")

# Vec3 frames: kind -> (k, min, max)
VEC3_LIMITS: dict[str, tuple[float, float, float]] = {
    "ft_force": _limits(p.FT_FORCE, "fx"),
    "ft_torque": _limits(p.FT_TORQUE, "tx"),
    "imu_gyro": _limits(p.IMU_GYRO, "gx"),
    "imu_accel": _limits(p.IMU_ACCEL, "ax"),
}
_VEC3_NAMES = {"ft_force": ("fx", "fy", "fz"), "ft_torque": ("tx", "ty", "tz"),
               "imu_gyro": ("gx", "gy", "gz"), "imu_accel": ("ax", "ay", "az")}


def _sext(raw: int, bits: int) -> int:
    sign = 1 << (bits - 1)
    return raw - ((raw & sign) << 1)


# ------------------------------------------------------------ NMT frames
def encode_sync(counter: int) -> bytes:
    return _U8.pack(int(counter) & 0xFF)


def decode_sync(data: bytes) -> Sync:
    _check_len("sync", data, 1)
    return Sync(data[0])


def _encode_keyed(frame: str, key: int, counter: int) -> bytes:
    return _U8U8.pack(_uint(frame, "key", key, 8), int(counter) & 0xFF)


def _decode_keyed(frame: str, data: bytes, expected_key: int | None) -> Keyed:
    _check_len(frame, data, 2)
    key, counter = _U8U8.unpack(data)
    if expected_key is not None and key != expected_key:
        raise FrameError(f"{frame}: bad key 0x{key:02X}, expected 0x{expected_key:02X}")
    return Keyed(key, counter)


def encode_estop(counter: int, key: int = p.ESTOP_KEY) -> bytes:
    return _encode_keyed("estop", key, counter)


def decode_estop(data: bytes, check_key: bool = True) -> Keyed:
    return _decode_keyed("estop", data, p.ESTOP_KEY if check_key else None)


def encode_clear_fault(counter: int, key: int = p.CLEAR_FAULT_KEY) -> bytes:
    return _encode_keyed("clear_fault", key, counter)


def decode_clear_fault(data: bytes, check_key: bool = True) -> Keyed:
    return _decode_keyed("clear_fault", data, p.CLEAR_FAULT_KEY if check_key else None)


def encode_ft_tare(counter: int, key: int = p.TARE_KEY) -> bytes:
    return _encode_keyed("ft_tare", key, counter)


def decode_ft_tare(data: bytes, check_key: bool = True) -> Keyed:
    return _decode_keyed("ft_tare", data, p.TARE_KEY if check_key else None)


# ------------------------------------------------------------ motor frames
def encode_motor_mode(mode: int, counter: int) -> bytes:
    return _U8U8.pack(_uint("motor_mode", "mode", mode, 8), int(counter) & 0xFF)


def decode_motor_mode(data: bytes) -> MotorMode:
    _check_len("motor_mode", data, 2)
    return MotorMode(*_U8U8.unpack(data))


def encode_motor_cmd(position: float, velocity: float, kp: float, kd: float,
                     torque_ff: float, counter: int) -> bytes:
    if (POS_MIN <= position <= POS_MAX and CMD_VEL_MIN <= velocity <= CMD_VEL_MAX
            and KP_MIN <= kp <= KP_MAX and KD_MIN <= kd <= KD_MAX
            and TFF_MIN <= torque_ff <= TFF_MAX):            # in range (and not NaN)
        rp = round(position * _POS_K)
        rv = round(velocity * _CVEL_K)
        rkp = round(kp * _KP_K)
        rkd = round(kd * _KD_K)
        rt = round(torque_ff * _TFF_K)
    else:
        f = "motor_cmd"
        rp = _fixed(f, "position", position, _POS_K, POS_MIN, POS_MAX)
        rv = _fixed(f, "velocity", velocity, _CVEL_K, CMD_VEL_MIN, CMD_VEL_MAX)
        rkp = _fixed(f, "kp", kp, _KP_K, KP_MIN, KP_MAX)
        rkd = _fixed(f, "kd", kd, _KD_K, KD_MIN, KD_MAX)
        rt = _fixed(f, "torque_ff", torque_ff, _TFF_K, TFF_MIN, TFF_MAX)
    return _U64_PACK((rp & 0xFFFF) | ((rv & 0xFFF) << 16) | (rkp << 28) | (rkd << 39)
                     | ((rt & 0xFFF) << 48) | ((int(counter) & 0xF) << 60))


def decode_motor_cmd(data: bytes) -> MotorCmd:
    _check_len("motor_cmd", data, 8)
    (raw,) = _U64.unpack(data)
    return MotorCmd(_sext(raw & 0xFFFF, 16) / _POS_K,
                    _sext((raw >> 16) & 0xFFF, 12) / _CVEL_K,
                    ((raw >> 28) & 0x7FF) / _KP_K,
                    ((raw >> 39) & 0x1FF) / _KD_K,
                    _sext((raw >> 48) & 0xFFF, 12) / _TFF_K,
                    raw >> 60)


def encode_motor_fb(position: float, velocity: float, torque: float, status: int,
                    counter: int) -> bytes:
    if (POS_MIN <= position <= POS_MAX and FB_VEL_MIN <= velocity <= FB_VEL_MAX
            and FB_TAU_MIN <= torque <= FB_TAU_MAX and status.__class__ is int
            and 0 <= status <= 0xFF):
        return _VEC3_PACK(round(position * _POS_K), round(velocity * _FVEL_K),
                          round(torque * _FTAU_K), status, int(counter) & 0xFF)
    f = "motor_fb"
    return _VEC3_PACK(_fixed(f, "position", position, _POS_K, POS_MIN, POS_MAX),
                      _fixed(f, "velocity", velocity, _FVEL_K, FB_VEL_MIN, FB_VEL_MAX),
                      _fixed(f, "torque", torque, _FTAU_K, FB_TAU_MIN, FB_TAU_MAX),
                      _uint(f, "status", status, 8), int(counter) & 0xFF)


def unpack_motor_fb(data: bytes) -> tuple[float, float, float, int, int]:
    """(position, velocity, torque, status, counter): ``decode_motor_fb`` as a plain tuple."""
    if len(data) != 8:
        raise FrameError(f"motor_fb: expected dlc 8, got {len(data)}")
    rp, rv, rt, status, counter = _VEC3_UNPACK(data)
    return rp / _POS_K, rv / _FVEL_K, rt / _FTAU_K, status, counter


def decode_motor_fb(data: bytes) -> MotorFb:
    return MotorFb._make(unpack_motor_fb(data))


def encode_motor_status(state: int, fault: int, temperature: float, bus_voltage: float,
                        flags: int, counter: int) -> bytes:
    f = "motor_status"
    return _STATUS.pack(_uint(f, "state", state, 4) | (_uint(f, "flags", flags, 4) << 4),
                        _uint(f, "fault", fault, 8),
                        _fixed(f, "temperature", temperature, _TEMP_K, TEMP_MIN, TEMP_MAX),
                        _fixed(f, "bus_voltage", bus_voltage, _VBUS_K, VBUS_MIN, VBUS_MAX),
                        int(counter) & 0xFF)


def unpack_motor_status(data: bytes) -> tuple[int, int, float, float, int, int]:
    """(state, fault, temperature, bus_voltage, flags, counter) as a plain tuple."""
    _check_len("motor_status", data, 7)
    sf, fault, rt, rv, counter = _STATUS.unpack(data)
    return sf & 0xF, fault, rt / _TEMP_K, rv / _VBUS_K, sf >> 4, counter


def decode_motor_status(data: bytes) -> MotorStatus:
    return MotorStatus._make(unpack_motor_status(data))


# ------------------------------------------------- F/T and IMU vector frames
def _make_vec3(kind: str) -> tuple[Callable[..., bytes], Callable[[bytes], Vec3],
                                   Callable[[bytes], tuple]]:
    k, vmin, vmax = VEC3_LIMITS[kind]
    nx, ny, nz = _VEC3_NAMES[kind]
    pack, unpack = _VEC3.pack, _VEC3.unpack
    make = Vec3._make

    def encode(x: float, y: float, z: float, saturation: int, counter: int) -> bytes:
        if (vmin <= x <= vmax and vmin <= y <= vmax and vmin <= z <= vmax
                and saturation.__class__ is int and 0 <= saturation <= 0xFF):
            return pack(round(x * k), round(y * k), round(z * k), saturation,
                        int(counter) & 0xFF)
        return pack(_fixed(kind, nx, x, k, vmin, vmax), _fixed(kind, ny, y, k, vmin, vmax),
                    _fixed(kind, nz, z, k, vmin, vmax),
                    _uint(kind, "saturation", saturation, 8), int(counter) & 0xFF)

    def unpack_vec3(data: bytes) -> tuple[float, float, float, int, int]:
        if len(data) != 8:
            raise FrameError(f"{kind}: expected dlc 8, got {len(data)}")
        rx, ry, rz, sat, counter = unpack(data)
        return rx / k, ry / k, rz / k, sat, counter

    def decode(data: bytes) -> Vec3:
        return make(unpack_vec3(data))

    encode.__name__, decode.__name__ = f"encode_{kind}", f"decode_{kind}"
    unpack_vec3.__name__ = f"unpack_{kind}"
    encode.__doc__ = f"Encode {kind} ({nx}, {ny}, {nz}) in [{vmin}, {vmax}]."
    unpack_vec3.__doc__ = f"(x, y, z, saturation, counter) of {kind}: decode_{kind} as a plain tuple."
    return encode, decode, unpack_vec3


encode_ft_force, decode_ft_force, unpack_ft_force = _make_vec3("ft_force")
encode_ft_torque, decode_ft_torque, unpack_ft_torque = _make_vec3("ft_torque")
encode_imu_gyro, decode_imu_gyro, unpack_imu_gyro = _make_vec3("imu_gyro")
encode_imu_accel, decode_imu_accel, unpack_imu_accel = _make_vec3("imu_accel")


def saturation_bits(kind: str, x: float, y: float, z: float) -> int:
    """Bit i set when axis i is at or beyond the range of ``kind``'s frame (what a
    sensor reports in its ``saturation`` field)."""
    _, vmin, vmax = VEC3_LIMITS[kind]
    bits = 0
    for i, v in enumerate((x, y, z)):
        if v >= vmax or v <= vmin:
            bits |= 1 << i
    return bits


def encode_imu_quat(w: float, x: float, y: float, z: float, counter: int) -> bytes:
    f, k, lo, hi = "imu_quat", _QUAT_K, QUAT_MIN, QUAT_MAX
    if lo <= w <= hi and lo <= x <= hi and lo <= y <= hi and lo <= z <= hi:
        rw, rx, ry, rz = round(w * k), round(x * k), round(y * k), round(z * k)
    else:
        rw, rx = _fixed(f, "w", w, k, lo, hi), _fixed(f, "x", x, k, lo, hi)
        ry, rz = _fixed(f, "y", y, k, lo, hi), _fixed(f, "z", z, k, lo, hi)
    return _U64_PACK((rw & 0x3FFF) | ((rx & 0x3FFF) << 14) | ((ry & 0x3FFF) << 28)
                     | ((rz & 0x3FFF) << 42) | ((int(counter) & 0xFF) << 56))


def unpack_imu_quat(data: bytes) -> tuple[float, float, float, float, int]:
    """(w, x, y, z, counter): ``decode_imu_quat`` as a plain tuple."""
    if len(data) != 8:
        raise FrameError(f"imu_quat: expected dlc 8, got {len(data)}")
    (raw,) = _U64_UNPACK(data)
    k = _QUAT_K
    w, x, y, z = raw & 0x3FFF, (raw >> 14) & 0x3FFF, (raw >> 28) & 0x3FFF, (raw >> 42) & 0x3FFF
    return ((w - ((w & 0x2000) << 1)) / k, (x - ((x & 0x2000) << 1)) / k,
            (y - ((y & 0x2000) << 1)) / k, (z - ((z & 0x2000) << 1)) / k, raw >> 56)


def decode_imu_quat(data: bytes) -> Quat:
    return Quat._make(unpack_imu_quat(data))


# ----------------------------------------------------------- generic access
ENCODERS: dict[str, Callable[..., bytes]] = {
    "sync": encode_sync, "estop": encode_estop, "motor_cmd": encode_motor_cmd,
    "motor_mode": encode_motor_mode, "clear_fault": encode_clear_fault,
    "ft_tare": encode_ft_tare, "motor_fb": encode_motor_fb,
    "motor_status": encode_motor_status, "ft_force": encode_ft_force,
    "ft_torque": encode_ft_torque, "imu_quat": encode_imu_quat,
    "imu_gyro": encode_imu_gyro, "imu_accel": encode_imu_accel,
}
DECODERS: dict[str, Callable[[bytes], NamedTuple]] = {
    "sync": decode_sync, "estop": decode_estop, "motor_cmd": decode_motor_cmd,
    "motor_mode": decode_motor_mode, "clear_fault": decode_clear_fault,
    "ft_tare": decode_ft_tare, "motor_fb": decode_motor_fb,
    "motor_status": decode_motor_status, "ft_force": decode_ft_force,
    "ft_torque": decode_ft_torque, "imu_quat": decode_imu_quat,
    "imu_gyro": decode_imu_gyro, "imu_accel": decode_imu_accel,
}
# plain-tuple decoders of the device -> host frames (the host's receive path)
UNPACKERS: dict[str, Callable[[bytes], tuple]] = {
    "motor_fb": unpack_motor_fb, "motor_status": unpack_motor_status,
    "ft_force": unpack_ft_force, "ft_torque": unpack_ft_torque, "imu_quat": unpack_imu_quat,
    "imu_gyro": unpack_imu_gyro, "imu_accel": unpack_imu_accel,
}
_KIND_BY_FUNC: dict[int, str] = {int(f.func): f.kind for f in p.FRAMES if f.func != p.Func.NMT}


# grouped layout (CAN FD): its frames' codec is drivers.grouped_codec; their ids here
_GROUPED_KIND_BY_ID: dict[int, str] = {
    p.frame_id(p.Func.BOARD_CMD, n): "board_cmd" for n in p.BOARD_NODES.values()}
_GROUPED_KIND_BY_ID.update({p.frame_id(p.Func.GROUPED_FB, n): k
                            for k, nodes in p.GROUPED_FB_NODES.items() for n in nodes})


def kind_of(arbitration_id: int) -> str:
    """Frame kind of an 11-bit id; ``FrameError`` if the id is not in the protocol."""
    if not 0 <= arbitration_id <= 0x7FF:
        raise FrameError(f"id 0x{arbitration_id:X} is not an 11-bit identifier")
    if arbitration_id == p.SYNC_ID:
        return "sync"
    if arbitration_id == p.ESTOP_ID:
        return "estop"
    func, node = p.split_id(arbitration_id)
    kind = _KIND_BY_FUNC.get(func) or _GROUPED_KIND_BY_ID.get(arbitration_id)
    if kind is None or node == 0:
        raise FrameError(f"id 0x{arbitration_id:03X}: unknown function code {func} "
                         f"or node {node}")
    return kind


def encode(kind: str, node: int, **fields: float) -> tuple[int, bytes]:
    """(arbitration id, payload) of a frame, fields by name (slow path: tools, tests)."""
    spec = p.FRAME_BY_KIND[kind]
    arb = p.SYNC_ID if kind == "sync" else p.ESTOP_ID if kind == "estop" \
        else p.frame_id(spec.func, node)
    return arb, ENCODERS[kind](**fields)


def decode(arbitration_id: int, data: bytes, is_extended_id: bool = False,
           is_remote_frame: bool = False) -> Decoded:
    """Decode any protocol frame; ``FrameError`` on a wrong id, flags or length."""
    if is_extended_id:
        raise FrameError(f"id 0x{arbitration_id:X}: extended ids are not in the protocol")
    if is_remote_frame:
        raise FrameError(f"id 0x{arbitration_id:X}: remote frames are not in the protocol")
    kind = kind_of(arbitration_id)
    dec = DECODERS.get(kind)
    if dec is None:                 # a grouped layout frame (slow path: tools, tests)
        from .grouped_codec import GROUPED_DECODERS
        dec = GROUPED_DECODERS[kind]
    return Decoded(kind, arbitration_id & p.NODE_MASK, dec(bytes(data)))
