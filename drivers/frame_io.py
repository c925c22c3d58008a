"""Per-bus frame I/O for the hot paths (``RobotBus``'s tick, the fake robot's replies).

A frame on the hot path is a plain tuple ``(arbitration_id, data, flags)`` (``data``
bytes, ``flags`` the ``F_*`` bits below) instead of a ``can.Message``: the drain loop
and the emulator only need those three things, and a tuple costs nothing to build.

``frame_io(bus, spec)`` picks the implementation for an open python-can bus:

- ``UdpMulticastIO`` for ``udp_multicast`` (this machine, CI): the socket python-can
  opened and configured (group membership, hop limit 0, ``SO_REUSEPORT``) is used
  directly. *Send*: the datagram is python-can's own msgpack encoding of the frame
  (``can.interfaces.udp_multicast.utils.pack_message``), built once per (id, length,
  flags) as a template with the data bytes spliced in, so the bytes on the wire are
  byte-for-byte python-can's (checked when the template is built, and by the tests);
  one ``sendto`` per frame. *Receive*: one non-blocking ``recv`` and
  ``msgpack.unpackb``, no ``select`` per frame, no ancillary timestamp, no
  ``can.Message`` construction / validation / software filters / logging call
  (python-can's ``recv(0)`` costs ~6 us per frame here, this ~1.7 us; ``send`` ~4.4 us
  against ~1.8 us). A datagram that does not unpack to a CAN frame is counted in
  ``malformed`` and skipped (python-can would raise from ``recv``).
- ``PythonCanIO`` for everything else (``socketcan`` on the robot, ``virtual`` in the
  tests): python-can's ``send`` / ``recv(0)``, one reused ``can.Message`` per
  (id, length) for sending (python-can copies or serialises it before ``send``
  returns).

Both raise ``can.CanError`` from ``send`` (counted by the callers) and return
``None`` from ``recv`` when nothing is waiting.
"""
from __future__ import annotations

import os
import socket
from typing import Any

import can

F_ERROR = 1       # error frame
F_EXTENDED = 2    # 29-bit id
F_REMOTE = 4      # remote frame
F_FD = 8          # CAN FD frame

Frame = tuple[int, bytes, int]
_DONTWAIT = socket.MSG_DONTWAIT


def _flags(error: bool, extended: bool, remote: bool, fd: bool) -> int:
    return (F_ERROR if error else 0) | (F_EXTENDED if extended else 0) | \
        (F_REMOTE if remote else 0) | (F_FD if fd else 0)


def message_frame(msg: can.Message) -> Frame:
    """A received ``can.Message`` as a hot-path frame tuple."""
    return (msg.arbitration_id, bytes(msg.data),
            _flags(msg.is_error_frame, msg.is_extended_id, msg.is_remote_frame, msg.is_fd))


class PythonCanIO:
    """Frame I/O through python-can's own ``send`` / ``recv(0)`` (any interface)."""

    kind = "python-can"

    def __init__(self, bus: can.BusABC, fd: bool = False):
        self.bus = bus
        self.fd = fd
        self.malformed = 0
        self._msgs: dict[tuple[int, int, bool], can.Message] = {}
        try:
            f = bus.fileno()
            self.fileno: int | None = f if isinstance(f, int) and f >= 0 else None
        except (NotImplementedError, AttributeError, OSError, ValueError):
            self.fileno = None

    def send(self, arb: int, data: bytes, error: bool = False, timeout: float = 0.0) -> None:
        key = (arb, len(data), error)
        msg = self._msgs.get(key)
        if msg is None:
            fd = self.fd and not error
            msg = self._msgs[key] = can.Message(
                arbitration_id=arb, is_extended_id=False, data=bytearray(len(data)),
                is_error_frame=error, is_fd=fd, bitrate_switch=fd)
        msg.data[:] = data
        self.bus.send(msg, timeout=timeout)

    def recv(self) -> Frame | None:
        msg = self.bus.recv(0)
        if msg is None:
            return None
        return message_frame(msg)

    def close(self) -> None:
        pass


class _Template:
    __slots__ = ("head", "tail")

    def __init__(self, head: bytes, tail: bytes):
        self.head = head
        self.tail = tail


def _template(arb: int, dlc: int, error: bool, fd: bool) -> _Template | None:
    """python-can's encoding of a frame split around its data bytes; None if the
    encoding does not have that shape (then the caller uses python-can's send)."""
    from can.interfaces.udp_multicast.utils import pack_message

    def packed(fill: int) -> bytes:
        return pack_message(can.Message(arbitration_id=arb, is_extended_id=False,
                                        data=bytes([fill]) * dlc, is_error_frame=error,
                                        is_fd=fd, bitrate_switch=fd))

    a, b = packed(0x00), packed(0xA5)
    marker = b"\xa4data\xc4" + bytes([dlc])
    i = a.find(marker)
    if i < 0 or len(a) != len(b):
        return None
    i += len(marker)
    t = _Template(a[:i], a[i + dlc:])
    if t.head + bytes([0xA5]) * dlc + t.tail != b:
        return None
    return t


class UdpMulticastIO:
    """Frame I/O on the socket of a python-can ``udp_multicast`` bus (see the module
    docstring); byte-identical datagrams, cheaper per frame."""

    kind = "udp_multicast"

    def __init__(self, bus: can.BusABC, group: str, port: int, fd: bool = False):
        import msgpack
        self.bus = bus
        self.fd = fd
        self.malformed = 0
        fileno = bus.fileno()
        if not isinstance(fileno, int) or fileno < 0:
            raise ValueError("udp_multicast bus without a socket")
        family = socket.AF_INET6 if ":" in group else socket.AF_INET
        # our own handle on python-can's socket (dup: closing it leaves python-can's)
        # (every call non-blocking by its flags: the blocking mode of the shared file
        # description is python-can's business)
        self._sock = socket.socket(family, socket.SOCK_DGRAM, fileno=os.dup(fileno))
        self.fileno = self._sock.fileno()
        self._dest: Any = (group, port)
        self._unpack = msgpack.unpackb
        self._templates: dict[tuple[int, int, bool], _Template | None] = {}
        self._sendto = self._sock.sendto
        self._recv = self._sock.recv

    def send(self, arb: int, data: bytes, error: bool = False, timeout: float = 0.0) -> None:
        key = (arb, len(data), error)
        t = self._templates.get(key, False)
        if t is False:
            t = self._templates[key] = _template(arb, len(data), error, self.fd and not error)
        if t is None:               # unusual shape: python-can's own send
            fd = self.fd and not error
            self.bus.send(can.Message(arbitration_id=arb, is_extended_id=False, data=data,
                                      is_error_frame=error, is_fd=fd, bitrate_switch=fd),
                          timeout=timeout)
            return
        datagram = t.head + data + t.tail
        try:
            n = self._sendto(datagram, _DONTWAIT, self._dest)
        except BlockingIOError:
            raise can.CanTimeoutError("udp_multicast: socket buffer full") from None
        except OSError as e:
            raise can.CanOperationError(f"udp_multicast: send failed: {e}") from e
        if n < len(datagram):
            raise can.CanOperationError("udp_multicast: short send")

    def recv(self) -> Frame | None:
        while True:
            try:
                raw = self._recv(4096, _DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return None
            try:
                d = self._unpack(raw, raw=False)
                data = d["data"]
                if not isinstance(data, bytes):
                    data = bytes(data)
                return (int(d["arbitration_id"]), data,
                        _flags(d.get("is_error_frame", False), d.get("is_extended_id", True),
                               d.get("is_remote_frame", False), d.get("is_fd", False)))
            except Exception:  # noqa: BLE001 - a foreign datagram on our port: skip it
                self.malformed += 1

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


def frame_io(bus: can.BusABC, interface: str, channel: str = "", port: int | None = None,
             fd: bool = False) -> PythonCanIO | UdpMulticastIO:
    """The frame I/O for ``bus`` (opened by ``drivers.factory`` from a ``BusSpec``)."""
    if interface == "udp_multicast" and port is not None:
        try:
            from can.interfaces.udp_multicast import UdpMulticastBus
        except ImportError:  # pragma: no cover - python-can without udp_multicast
            UdpMulticastBus = None
        if UdpMulticastBus is not None and isinstance(bus, UdpMulticastBus):
            return UdpMulticastIO(bus, channel, port, fd)
    return PythonCanIO(bus, fd)
