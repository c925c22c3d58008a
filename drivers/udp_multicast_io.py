"""``UdpMulticastIO``: the ``FrameIO`` (``drivers.frame_io``) on a python-can
``udp_multicast`` bus's own socket (this machine, CI).

The socket python-can opened and configured (group membership, hop limit 0,
``SO_REUSEPORT``) is used directly, for less work per frame than python-can's
``send`` / ``recv(0)`` (no ``select`` per frame, no ancillary timestamp, no
``can.Message`` construction / validation / software filters / logging call):

- *Send*: the datagram is python-can's own msgpack encoding of the frame
  (``can.interfaces.udp_multicast.utils.pack_message``), built once per (id, length,
  flags) as a template with the data bytes spliced in (``datagram_template``), so the
  bytes on the wire are byte-for-byte python-can's (checked when the template is
  built, and by the tests); one ``sendto`` per frame.
- *Receive*: one non-blocking ``recv``; a datagram equal in every byte but its data
  to a learned template is a valid frame by construction (only checked frames are
  learned), anything else is ``msgpack.unpackb``-ed and checked at the transport
  boundary (``drivers.frame``). A datagram that does not unpack to a CAN frame is
  counted in ``malformed`` and skipped (python-can would raise from ``recv``).
- *Echo filter* (``drop_own``): ``drivers.echo_filter``, in the kernel.

Both fast paths rest on python-can's private datagram layout, so python-can is
pinned to the minor version they are tested against (``TESTED_PYTHON_CAN``;
``tests/test_drivers_wire_format.py`` fails loudly when the layout changes).
"""
from __future__ import annotations

import os
import socket
from typing import Any, Callable

import can

from .echo_filter import attach_echo_filter
from .frame import (F_ERROR, F_EXTENDED, F_FD, F_REMOTE, MAX_SKIP, R_DLC, R_NOT_A_FRAME,
                    R_NOT_MSGPACK, R_RECV, R_TIMESTAMP, R_TYPE, Frame, check_frame, count)

TESTED_PYTHON_CAN = (4, 6)       # the (major, minor) the layout checks ran against
_DONTWAIT = socket.MSG_DONTWAIT
MAX_DATAGRAM = 4096      # recv buffer: far above python-can's encoding of a 64-byte FD frame
MAX_FD_DLC = 64
MAX_LEARNED = 256        # (id, length, flags) kinds whose datagrams are learned as templates
_INF = float("inf")
# the keys of python-can's frame map (udp_multicast pack_message): nothing else
FRAME_KEYS = frozenset(("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                        "is_error_frame", "channel", "dlc", "data", "is_fd", "bitrate_switch",
                        "error_state_indicator"))
# msgpack of the "data" key and a bin8 header: the data bytes follow the length byte
DATA_MARKER = b"\xa4data\xc4"
_FILL_A, _FILL_B = 0x00, 0xA5    # two data fillings: the bytes that differ are the data


class Template:
    """python-can's datagram of one (id, length, flags), split around its data bytes."""

    __slots__ = ("head", "tail")

    def __init__(self, head: bytes, tail: bytes):
        self.head = head
        self.tail = tail


def datagram_template(arb: int, dlc: int, error: bool, fd: bool) -> Template | None:
    """python-can's encoding of a frame split around its data bytes; None if the
    encoding does not have that shape (then the caller uses python-can's send) or the
    frame is not one python-can could encode (the caller's send then raises)."""
    from can.interfaces.udp_multicast.utils import pack_message
    if not 0 <= dlc <= MAX_FD_DLC:
        return None

    def packed(fill: int) -> bytes:
        return pack_message(can.Message(arbitration_id=arb, is_extended_id=False,
                                        data=bytes([fill]) * dlc, is_error_frame=error,
                                        is_fd=fd, bitrate_switch=fd))

    a, b = packed(_FILL_A), packed(_FILL_B)
    marker = DATA_MARKER + bytes([dlc])
    i = a.find(marker)
    if i < 0 or len(a) != len(b):
        return None
    i += len(marker)
    t = Template(a[:i], a[i + dlc:])
    if t.head + bytes([_FILL_B]) * dlc + t.tail != b:
        return None
    return t


def _send_error(e: OSError) -> can.CanError:
    if isinstance(e, BlockingIOError):
        return can.CanTimeoutError("udp_multicast: socket buffer full")
    return can.CanOperationError(f"udp_multicast: send failed: {e}")


class UdpMulticastIO:
    """Frame I/O on the socket of a python-can ``udp_multicast`` bus (see the module
    docstring); byte-identical datagrams, cheaper per frame."""

    kind = "udp_multicast"

    def __init__(self, bus: can.BusABC, group: str, port: int, fd: bool = False,
                 drop_own: str | None = None, rejected: dict[str, int] | None = None,
                 loopback_only: bool = True):
        import msgpack
        self.bus = bus
        self.fd = fd
        self.malformed = 0
        self.rejected: dict[str, int] = {} if rejected is None else rejected
        self.kernel_filter = False
        fileno = bus.fileno()
        if not isinstance(fileno, int) or fileno < 0:
            raise ValueError("udp_multicast bus without a socket")
        family = socket.AF_INET6 if ":" in group else socket.AF_INET
        # our own handle on python-can's socket (dup: closing it leaves python-can's)
        # (every call non-blocking by its flags: the blocking mode of the shared file
        # description is python-can's business)
        self._sock = socket.socket(family, socket.SOCK_DGRAM, fileno=os.dup(fileno))
        self.fileno: int | None = self._sock.fileno()
        from robot.multicast import IP_MULTICAST_ALL, IPV6_MULTICAST_ALL
        try:                        # only the memberships this socket made (lo)
            if family == socket.AF_INET:
                self._sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            else:
                self._sock.setsockopt(socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL, 0)
        except OSError:
            pass
        self.loopback_only = False  # the socket filter keeps only what came in on lo
        try:
            attach_echo_filter(self._sock, drop_own, loopback_only)
            self.kernel_filter = drop_own is not None
            self.loopback_only = loopback_only
        except OSError:
            pass                    # no socket filters here: the callers' id checks do it
        self._dest: Any = (group, port)
        self._unpack = msgpack.unpackb
        self._templates: dict[tuple[int, int, bool], Template | None] = {}
        self._heads: list[tuple[int, dict[bytes, tuple]]] = []   # by head length
        self._known: set[tuple] = set()
        self._sendto = self._sock.sendto
        self._recv = self._sock.recv

    def send(self, arb: int, data: bytes, error: bool = False, timeout: float = 0.0) -> None:
        key = (arb, len(data), error)
        t = self._templates.get(key, False)
        if t is False:
            t = self._templates[key] = datagram_template(arb, len(data), error,
                                                         self.fd and not error)
        if t is None:               # unusual shape: python-can's own send
            fd = self.fd and not error
            self.bus.send(can.Message(arbitration_id=arb, is_extended_id=False, data=data,
                                      is_error_frame=error, is_fd=fd, bitrate_switch=fd),
                          timeout=timeout)
            return
        datagram = t.head + data + t.tail
        try:
            n = self._sendto(datagram, _DONTWAIT, self._dest)
        except OSError as e:
            raise _send_error(e) from (None if isinstance(e, BlockingIOError) else e)
        if n < len(datagram):
            raise can.CanOperationError("udp_multicast: short send")

    def sender(self, arb: int, dlc: int) -> Callable[[bytes, float], None]:
        """``send`` for frames of ``arb`` with ``dlc`` data bytes (no error frames):
        the template looked up once; the same datagram as ``send``."""
        t = datagram_template(arb, dlc, False, self.fd)
        if t is None:               # unusual shape: the generic path
            def send_generic(data: bytes, timeout: float = 0.0) -> None:
                self.send(arb, data, False, timeout)
            return send_generic
        head, tail, sendto, dest = t.head, t.tail, self._sendto, self._dest
        size = len(head) + dlc + len(tail)

        def send_data(data: bytes, timeout: float = 0.0) -> None:
            if len(data) != dlc:
                raise ValueError(f"id 0x{arb:03X}: {len(data)} data bytes, sender for {dlc}")
            try:
                n = sendto(head + data + tail, _DONTWAIT, dest)
            except OSError as e:
                raise _send_error(e) from (None if isinstance(e, BlockingIOError) else e)
            if n < size:
                raise can.CanOperationError("udp_multicast: short send")
        return send_data

    def recv(self) -> Frame | None:
        """The next well-formed frame waiting, or None (``drivers.frame``)."""
        skipped = 0
        while True:
            try:
                raw = self._recv(MAX_DATAGRAM, _DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                self._reject(R_RECV)
                return None
            # fast path: a datagram seen before in every byte but its data (the head
            # and tail python-can's pack_message gives that id, length and flags):
            # valid by construction (only checked frames are learned)
            for n, heads in self._heads:
                e = heads.get(raw[:n])
                if e is not None:
                    arb, dlc, flags, tail = e
                    if raw[n + dlc:] == tail:
                        return (arb, raw[n:n + dlc], flags)
            fr = self._parse(raw)
            if fr.__class__ is tuple:
                self._learn(raw, fr)
                return fr
            self._reject(fr)
            skipped += 1
            if skipped >= MAX_SKIP:
                return None

    def _parse(self, raw: bytes) -> Frame | str:
        """A datagram's frame (checked), or the reason it is dropped."""
        if len(raw) >= MAX_DATAGRAM:
            return R_NOT_MSGPACK              # truncated by recv: not python-can's
        try:
            d = self._unpack(raw, raw=False)
        except Exception:  # noqa: BLE001 - anything msgpack refuses: a foreign datagram
            return R_NOT_MSGPACK
        if (d.__class__ is not dict or "arbitration_id" not in d or "data" not in d
                or not d.keys() <= FRAME_KEYS):
            return R_NOT_A_FRAME
        get = d.get
        ts = get("timestamp", 0.0)             # unused, but python-can's: a time >= 0
        if ts.__class__ is not float and ts.__class__ is not int or not 0 <= ts < _INF:
            return R_TIMESTAMP
        data = get("data")
        dlc = get("dlc", None)
        remote = get("is_remote_frame", False)
        if dlc is not None:
            if dlc.__class__ is not int:
                return R_TYPE
            if remote is False and data.__class__ is bytes and dlc != len(data):
                return R_DLC
        # python-can's Message defaults: is_extended_id True, the others False
        return check_frame(get("arbitration_id"), data, get("is_extended_id", True), remote,
                           get("is_error_frame", False), get("is_fd", False),
                           get("bitrate_switch", False), get("error_state_indicator", False))

    def _reject(self, reason: str) -> None:
        self.malformed += 1
        count(self.rejected, reason)

    def _learn(self, raw: bytes, fr: Frame) -> None:
        """Remember ``raw``'s head and tail if it is exactly python-can's encoding of
        ``fr`` (standard id, timestamp 0.0: what the drivers and the fake robot send),
        so the next such datagram is recognised by its bytes."""
        arb, data, flags = fr
        if flags & (F_EXTENDED | F_REMOTE) or len(self._known) >= MAX_LEARNED:
            return
        error = bool(flags & F_ERROR)
        key = (arb, len(data), error, bool(flags & F_FD))
        if key in self._known:
            return
        self._known.add(key)
        t = datagram_template(arb, len(data), error, bool(flags & F_FD))
        if t is None or t.head + data + t.tail != raw:
            return
        n = len(t.head)
        for m, heads in self._heads:
            if m == n:
                heads[t.head] = (arb, len(data), flags, t.tail)
                return
        self._heads.append((n, {t.head: (arb, len(data), flags, t.tail)}))

    def close(self) -> None:
        """Close this handle on the socket (python-can's own stays, for its shutdown)."""
        try:
            self._sock.close()
        except OSError:
            pass
