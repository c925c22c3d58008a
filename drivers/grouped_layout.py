"""The host side of the grouped CAN FD layout (``[protocol] layout = "grouped"``,
``drivers/PROTOCOL.md``): which grouped frames a bus carries and how each slot lands
in its device's existing bookkeeping.

A grouped feedback frame (BOARD_FB, FT_WRENCH, IMU_ALL) is one *part* for the drain
(one expected frame, one accepted counter, one duplicate / conflict check), and each
of its slots is the device part it carries (a motor's MOTOR_FB, an F/T's force or
torque, the IMU's three frames), handed to that device's ``on_part``: freshness,
age and the latched values stay per device, so a missing BOARD_FB makes its three
motors stale. Stale, duplicate and conflicting frames are counted on every device
the frame carries. Commands: one BOARD_CMD per board, slot i = the MOTOR_CMD payload
of the board's motor i (``RobotBus.write``).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

from . import codec
from . import grouped_codec as gc
from . import protocol as p
from .devices import CONFLICT_AGE, Device, FtSensor, Imu, MotorDriver, Part

# every grouped feedback frame carries slot 0's counter in its byte 7, like the
# per-device frames (RobotBus's conflict check reads it there)
_COUNTER_BYTE = p.field(p.MOTOR_FB, "counter").start // 8


class Group(NamedTuple):
    """One grouped feedback frame of a bus: its id, its plain-tuple unpacker (one
    tuple per slot, counter last), the (device, part) of each slot and the distinct
    devices it carries."""
    arbitration_id: int
    decode: Callable[[bytes], tuple]
    slots: tuple[tuple[Device, Part], ...]
    devices: tuple[Device, ...]


def feedback_groups(devices: list[Device]) -> dict[int, Group]:
    """The grouped feedback frames expected on a bus with ``devices``, by id. A board
    is on the bus when its motors are (``bus_config`` keeps a board on one bus)."""
    by_joint = {d.joint: d for d in devices if isinstance(d, MotorDriver)}
    out: dict[int, Group] = {}
    fb = p.Func.GROUPED_FB
    for board, joints in p.BOARD_SLOTS.items():
        motors = [by_joint[j] for j in joints if j in by_joint]
        if not motors:
            continue
        arb = p.frame_id(fb, p.BOARD_NODES[board])
        out[arb] = Group(arb, gc.unpack_board_fb,
                         tuple((m, m.parts[0]) for m in motors), tuple(motors))
    for d in devices:
        if isinstance(d, FtSensor):
            arb = p.frame_id(fb, d.node)
            out[arb] = Group(arb, gc.unpack_ft_wrench, tuple((d, pt) for pt in d.parts),
                             (d,))
        elif isinstance(d, Imu):
            arb = p.frame_id(fb, d.node)
            out[arb] = Group(arb, gc.unpack_imu_all, tuple((d, pt) for pt in d.parts),
                             (d,))
    return out


def board_commands(motor_order: list[MotorDriver]) -> list[tuple[int, list[int]]]:
    """(BOARD_CMD id, indices into ``motor_order`` in slot order) of every board whose
    motors are in ``motor_order``."""
    index = {m.joint: k for k, m in enumerate(motor_order)}
    out = []
    for board, joints in p.BOARD_SLOTS.items():
        idx = [index[j] for j in joints if j in index]
        if idx:
            out.append((p.frame_id(p.Func.BOARD_CMD, p.BOARD_NODES[board]), idx))
    return out


def on_group_frame(rb, io, g: Group, data: bytes) -> None:
    """One received grouped feedback frame on ``io`` of RobotBus ``rb``: the rules of
    ``RobotBus._handle`` for a part, with the frame as the part."""
    try:
        values = g.decode(data)
    except codec.FrameError:
        for d in g.devices:
            d.decode_errors += 1
        return
    counter = values[0][-1]
    for v in values:
        if v[-1] != counter:            # one sample, one SYNC: the slots must agree
            for d in g.devices:
                d.decode_errors += 1
            return
    arb = g.arbitration_id
    first, part = g.slots[0]
    if counter != rb.counter:
        for d in g.devices:
            d.stale_frames += 1
        prev = io.accepted.get(arb)
        if (prev is not None and prev[_COUNTER_BYTE] == data[_COUNTER_BYTE] and prev != data
                and first.age_ticks < CONFLICT_AGE):
            for d in g.devices:
                rb._conflict(io, d, arb, prev, data)
        return
    if first.rx_mask & part.bit:
        for d in g.devices:
            d.duplicate_frames += 1
        prev = io.accepted[arb]
        if prev != data:
            for d in g.devices:
                rb._conflict(io, d, arb, prev, data)
        return
    for (dev, pt), v in zip(g.slots, values):
        dev.rx_mask |= pt.bit
        dev.on_part(pt, v)
    io.accepted[arb] = data
    io.missing -= 1
    rb._pending -= 1
