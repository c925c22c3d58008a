"""CAN error frames, in the Linux SocketCAN layout (``linux/can/error.h``).

SocketCAN reports bus problems as error frames whose id holds the error class and
whose 8 data bytes hold the details; ``bus.state`` is useless there (always ACTIVE),
so the drivers decode these frames and surface them in ``BusHealth``. The emulator
builds the same frames (``make_error_frame``) so the decoding path is tested on
``virtual`` and ``udp_multicast`` too.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass


class ErrClass(enum.IntFlag):
    """Error class bits (the error frame's id)."""

    TX_TIMEOUT = 0x001
    LOSTARB = 0x002
    CRTL = 0x004        # controller problem: details in data[1]
    PROT = 0x008        # protocol violation: data[2], data[3]
    TRX = 0x010
    ACK = 0x020         # no ACK on transmission
    BUSOFF = 0x040
    BUSERROR = 0x080
    RESTARTED = 0x100   # controller restarted after bus-off
    CNT = 0x200         # error counters in data[6], data[7]


class CtrlStatus(enum.IntFlag):
    """data[1] of a CRTL error frame."""

    RX_OVERFLOW = 0x01
    TX_OVERFLOW = 0x02
    RX_WARNING = 0x04
    TX_WARNING = 0x08
    RX_PASSIVE = 0x10
    TX_PASSIVE = 0x20
    ACTIVE = 0x40


class BusState(enum.IntEnum):
    """Worst controller state seen in an error frame (ordered by severity)."""

    ACTIVE = 0
    WARNING = 1
    PASSIVE = 2
    BUS_OFF = 3


@dataclass(frozen=True)
class ErrorFrameInfo:
    """One decoded error frame."""

    classes: ErrClass
    ctrl: CtrlStatus
    state: BusState
    tx_errors: int
    rx_errors: int

    def describe(self) -> str:
        names = [c.name for c in ErrClass if c in self.classes]
        ctrl = [c.name for c in CtrlStatus if c in self.ctrl]
        return (f"{'|'.join(names) or 'NONE'} ctrl={'|'.join(ctrl) or '-'} "
                f"state={self.state.name} tec={self.tx_errors} rec={self.rx_errors}")


def decode_error_frame(arbitration_id: int, data: bytes) -> ErrorFrameInfo:
    """Decode a SocketCAN error frame (short payloads are zero-padded)."""
    d = bytes(data).ljust(8, b"\0")
    classes = ErrClass(arbitration_id & 0x3FF)
    ctrl = CtrlStatus(d[1] & 0x7F) if ErrClass.CRTL in classes else CtrlStatus(0)
    if ErrClass.BUSOFF in classes:
        state = BusState.BUS_OFF
    elif ctrl & (CtrlStatus.RX_PASSIVE | CtrlStatus.TX_PASSIVE):
        state = BusState.PASSIVE
    elif ctrl & (CtrlStatus.RX_WARNING | CtrlStatus.TX_WARNING):
        state = BusState.WARNING
    else:
        state = BusState.ACTIVE
    return ErrorFrameInfo(classes, ctrl, state, d[6], d[7])


# kind name (config / fault injection) -> (id, data)
_KINDS: dict[str, tuple[int, bytes]] = {
    "warning": (ErrClass.CRTL | ErrClass.CNT,
                bytes([0, CtrlStatus.TX_WARNING | CtrlStatus.RX_WARNING, 0, 0, 0, 0, 96, 96])),
    "error_passive": (ErrClass.CRTL | ErrClass.CNT,
                      bytes([0, CtrlStatus.TX_PASSIVE | CtrlStatus.RX_PASSIVE, 0, 0, 0, 0,
                             128, 128])),
    "bus_off": (ErrClass.BUSOFF, bytes(8)),
    "restarted": (ErrClass.RESTARTED, bytes(8)),
    "no_ack": (ErrClass.ACK, bytes(8)),
    "protocol": (ErrClass.PROT | ErrClass.BUSERROR, bytes(8)),
    "rx_overflow": (ErrClass.CRTL, bytes([0, CtrlStatus.RX_OVERFLOW, 0, 0, 0, 0, 0, 0])),
}
ERROR_KINDS = tuple(_KINDS)


def make_error_frame(kind: str) -> tuple[int, bytes]:
    """(id, data) of a SocketCAN-style error frame of ``kind`` (one of ERROR_KINDS)."""
    try:
        arb, data = _KINDS[kind]
    except KeyError:
        raise ValueError(f"error frame kind {kind!r} not one of {', '.join(ERROR_KINDS)}") \
            from None
    return int(arb), data
