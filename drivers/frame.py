"""A hot-path CAN frame, and the transport boundary every received frame passes.

A frame on the hot path is a plain tuple ``(arbitration_id, data, flags)`` (``data``
bytes, ``flags`` the ``F_*`` bits below) instead of a ``can.Message``: the drain loop
and the emulator only need those three things, and a tuple costs nothing to build.

*Transport boundary*: everything a ``FrameIO`` (``drivers.frame_io``) returns from
``recv`` is a well-formed CAN frame -- an ``int`` id within 11 bits (29 with the
extended flag; an error frame's class bits likewise, as python-can checks them),
``bytes`` data of at most 8 bytes (classical) or one of the CAN FD lengths, consistent
flags (no remote error or remote FD frame, bit-rate switch / error state only on FD,
no data in a remote frame) -- so no code after it needs a ``try``. Anything else is
dropped and counted per reason (``R_*``) in ``rejected`` (a dict the caller may pass
in and share with its own protocol-level counts; ``malformed`` is the total), as are
remote frames, which the protocol does not use. A run of ``MAX_SKIP`` rejected frames
in one ``recv`` call ends it (it returns None), which bounds the time a flood of
garbage can hold one call.
"""
from __future__ import annotations

from typing import Any

F_ERROR = 1       # error frame
F_EXTENDED = 2    # 29-bit id
F_REMOTE = 4      # remote frame
F_FD = 8          # CAN FD frame

Frame = tuple[int, bytes, int]

# reasons a received frame / datagram is dropped (keys of ``rejected``)
R_NOT_MSGPACK = "not_msgpack"   # udp: the datagram does not unpack (or is oversize)
R_NOT_A_FRAME = "not_a_frame"   # udp: not python-can's frame map (arbitration_id, data, ...)
R_TYPE = "type"                 # a field of the wrong type (id not int, data not bytes, ...)
R_ID = "id_range"               # id beyond 11 bits (29 extended), or negative
R_LENGTH = "length"             # data longer than 8 bytes classical, not a CAN FD length
R_DLC = "dlc"                   # udp: dlc field differs from the data length
R_FLAGS = "flags"               # inconsistent flags (see the module docstring)
R_REMOTE = "remote"             # a remote frame: valid CAN, not in the protocol
R_TIMESTAMP = "timestamp"       # udp: a timestamp that is not a number >= 0 (python-can's rule)
R_RECV = "recv_error"           # python-can's recv raised
# protocol-level reasons the callers count in the same dict
R_EXTENDED = "extended_id"      # a 29-bit id: valid CAN, not in the protocol
REASONS = (R_NOT_MSGPACK, R_NOT_A_FRAME, R_TYPE, R_ID, R_LENGTH, R_DLC, R_FLAGS, R_REMOTE,
           R_TIMESTAMP, R_RECV)

CLASSICAL_MAX_DLC = 8           # data bytes of a classical CAN frame (and an error frame)
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
MAX_STD_ID = 0x7FF              # 11-bit identifier
MAX_EXT_ID = 0x1FFFFFFF         # 29-bit identifier
MAX_SKIP = 64                   # rejected frames skipped in one recv call before it returns None


def check_frame(arb: Any, data: Any, extended: Any = False, remote: Any = False,
                error: Any = False, fd: Any = False, brs: Any = False,
                esi: Any = False) -> Frame | str:
    """The frame tuple of a received frame's fields, or the reason (``R_*``) it is not
    a well-formed CAN frame the protocol could carry (module docstring)."""
    if arb.__class__ is not int:
        return R_TYPE
    if data.__class__ is bytearray:
        data = bytes(data)
    elif data.__class__ is not bytes:
        return R_TYPE
    for f in (extended, remote, error, fd, brs, esi):
        if f is not True and f is not False:
            return R_TYPE
    n = len(data)
    if not 0 <= arb <= (MAX_EXT_ID if extended else MAX_STD_ID):
        return R_ID                 # (an error frame's class bits too, as python-can)
    if (brs or esi) and not fd:
        return R_FLAGS
    if error:
        if remote or fd:
            return R_FLAGS
        if n > CLASSICAL_MAX_DLC:
            return R_LENGTH
        return (arb, data, F_ERROR | (F_EXTENDED if extended else 0))
    if remote:
        return R_FLAGS if fd or n else R_REMOTE
    if fd:
        if n not in FD_LENGTHS:
            return R_LENGTH
    elif n > CLASSICAL_MAX_DLC:
        return R_LENGTH
    return (arb, data, (F_EXTENDED if extended else 0) | (F_FD if fd else 0))


def count(rejected: dict[str, int], reason: str) -> None:
    """One more frame dropped for ``reason`` in ``rejected``."""
    rejected[reason] = rejected.get(reason, 0) + 1


def frame_flags(error: bool, extended: bool, remote: bool, fd: bool) -> int:
    """The ``F_*`` bits of a frame's flags."""
    return (F_ERROR if error else 0) | (F_EXTENDED if extended else 0) | \
        (F_REMOTE if remote else 0) | (F_FD if fd else 0)


def message_frame(msg: Any) -> Frame:
    """A received ``can.Message`` as a hot-path frame tuple (unchecked: tools, tests)."""
    return (msg.arbitration_id, bytes(msg.data),
            frame_flags(msg.is_error_frame, msg.is_extended_id, msg.is_remote_frame,
                        msg.is_fd))


def checked_message(msg: Any) -> Frame | str:
    """``check_frame`` of a received ``can.Message`` (or of anything a virtual bus
    delivers: an object without the attributes is ``R_NOT_A_FRAME``)."""
    try:
        arb, data = msg.arbitration_id, msg.data
        ext, rtr, err, fd = msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd
        brs, esi = msg.bitrate_switch, msg.error_state_indicator
    except AttributeError:
        return R_NOT_A_FRAME
    # the common case first: a classical standard data frame, as python-can builds it
    if (ext is False and rtr is False and err is False and fd is False and brs is False
            and esi is False and arb.__class__ is int and 0 <= arb <= MAX_STD_ID
            and data.__class__ is bytearray and len(data) <= CLASSICAL_MAX_DLC):
        return (arb, bytes(data), 0)
    return check_frame(arb, data, ext, rtr, err, fd, brs, esi)
