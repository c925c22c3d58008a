"""The grouped CAN FD layout's codec (``drivers/PROTOCOL.md``, "Grouped layout"):
BOARD_CMD, BOARD_FB, FT_WRENCH, IMU_ALL.

Each slot of a grouped frame is its per-device frame bit for bit
(``protocol.grouped``), so these are built from ``drivers.codec``'s per-frame fast
paths (payloads joined; decoded by slicing into the per-frame unpackers, BOARD_FB in
one ``struct`` call) and follow its rules (saturation, NaN/inf refused naming the
slot and field, wrong length ``FrameError``); the tests prove them equal to the DBC
through cantools.
"""
from __future__ import annotations

import struct
from typing import Callable

from .codec import (_FTAU_K, _FVEL_K, _POS_K, FrameError, MotorCmd, MotorFb, Quat, Vec3,
                    _check_len, decode_motor_cmd, encode_ft_force, encode_ft_torque,
                    encode_imu_accel, encode_imu_gyro, encode_imu_quat, encode_motor_cmd,
                    encode_motor_fb, unpack_ft_force, unpack_ft_torque, unpack_imu_accel,
                    unpack_imu_gyro, unpack_imu_quat)

def _joined(kind: str, encoders, slots) -> bytes:
    if len(slots) != len(encoders):
        raise ValueError(f"{kind}: {len(slots)} slots, expected {len(encoders)}")
    out = []
    for i, (enc, s) in enumerate(zip(encoders, slots)):
        try:
            out.append(enc(*s))
        except ValueError as exc:
            raise ValueError(f"{kind} slot {i}: {exc}") from None
    return b"".join(out)


_BOARD_FB_UNPACK = struct.Struct("<" + "hhhBB" * 3).unpack   # 3 x MOTOR_FB (_VEC3)


def encode_board_cmd(slots) -> bytes:
    """Three (position, velocity, kp, kd, torque_ff, counter): MOTOR_CMD payloads joined."""
    return _joined("board_cmd", (encode_motor_cmd,) * 3, slots)


def decode_board_cmd(data: bytes) -> tuple[MotorCmd, MotorCmd, MotorCmd]:
    _check_len("board_cmd", data, 24)
    return (decode_motor_cmd(data[:8]), decode_motor_cmd(data[8:16]),
            decode_motor_cmd(data[16:]))


def encode_board_fb(slots) -> bytes:
    """Three (position, velocity, torque, status, counter): MOTOR_FB payloads joined."""
    return _joined("board_fb", (encode_motor_fb,) * 3, slots)


def unpack_board_fb(data: bytes) -> tuple[tuple, tuple, tuple]:
    """The three ``unpack_motor_fb`` tuples of a BOARD_FB."""
    if len(data) != 24:
        raise FrameError(f"board_fb: expected dlc 24, got {len(data)}")
    p0, v0, t0, s0, c0, p1, v1, t1, s1, c1, p2, v2, t2, s2, c2 = _BOARD_FB_UNPACK(data)
    pk, vk, tk = _POS_K, _FVEL_K, _FTAU_K
    return ((p0 / pk, v0 / vk, t0 / tk, s0, c0), (p1 / pk, v1 / vk, t1 / tk, s1, c1),
            (p2 / pk, v2 / vk, t2 / tk, s2, c2))


def decode_board_fb(data: bytes) -> tuple[MotorFb, MotorFb, MotorFb]:
    return tuple(MotorFb._make(t) for t in unpack_board_fb(data))


def encode_ft_wrench(force, torque) -> bytes:
    """(fx, fy, fz, saturation, counter), (tx, ty, tz, saturation, counter) joined."""
    return _joined("ft_wrench", (encode_ft_force, encode_ft_torque), (force, torque))


def unpack_ft_wrench(data: bytes) -> tuple[tuple, tuple]:
    if len(data) != 16:
        raise FrameError(f"ft_wrench: expected dlc 16, got {len(data)}")
    return unpack_ft_force(data[:8]), unpack_ft_torque(data[8:])


def decode_ft_wrench(data: bytes) -> tuple[Vec3, Vec3]:
    return tuple(Vec3._make(t) for t in unpack_ft_wrench(data))


def encode_imu_all(quat, gyro, accel) -> bytes:
    """(w, x, y, z, counter), gyro and accel (x, y, z, saturation, counter) joined."""
    return _joined("imu_all", (encode_imu_quat, encode_imu_gyro, encode_imu_accel),
                   (quat, gyro, accel))


def unpack_imu_all(data: bytes) -> tuple[tuple, tuple, tuple]:
    if len(data) != 24:
        raise FrameError(f"imu_all: expected dlc 24, got {len(data)}")
    return (unpack_imu_quat(data[:8]), unpack_imu_gyro(data[8:16]),
            unpack_imu_accel(data[16:]))


def decode_imu_all(data: bytes) -> tuple[Quat, Vec3, Vec3]:
    q, g, a = unpack_imu_all(data)
    return Quat._make(q), Vec3._make(g), Vec3._make(a)


GROUPED_ENCODERS: dict[str, Callable[..., bytes]] = {
    "board_cmd": encode_board_cmd, "board_fb": encode_board_fb,
    "ft_wrench": encode_ft_wrench, "imu_all": encode_imu_all}
GROUPED_DECODERS: dict[str, Callable[[bytes], tuple]] = {
    "board_cmd": decode_board_cmd, "board_fb": decode_board_fb,
    "ft_wrench": decode_ft_wrench, "imu_all": decode_imu_all}
# per slot plain tuples (counter last in each): the host's receive path
GROUPED_UNPACKERS: dict[str, Callable[[bytes], tuple]] = {
    "board_fb": unpack_board_fb, "ft_wrench": unpack_ft_wrench, "imu_all": unpack_imu_all}
