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
  *Echo filter* (``drop_own``): udp_multicast delivers every frame to every member of
  the group, the sender included, so each side would read back all it sent (18
  frames per tick on the host, 19 on the fake robot). A classic-BPF socket filter
  (``SO_ATTACH_FILTER``) drops, in the kernel, the frames of the socket's own
  direction -- standard, non-error frames with an id in the command range (host) or
  the feedback range (device, ``protocol.FEEDBACK_BIT``) -- as SocketCAN does with
  ``receive_own_messages`` off and an id filter. It reads python-can's msgpack layout
  (map of 11, ``timestamp`` float, ``arbitration_id``, ...); any datagram that does
  not have exactly that layout is passed up, and the callers' own id checks stay,
  so a changed layout only costs the saving, never a frame.
- ``PythonCanIO`` for everything else (``socketcan`` on the robot, ``virtual`` in the
  tests): python-can's ``send`` / ``recv(0)``, one reused ``can.Message`` per
  (id, length) for sending (python-can copies or serialises it before ``send``
  returns).

*Transport boundary*: everything either implementation returns from ``recv`` is a
well-formed CAN frame -- an ``int`` id within 11 bits (29 with the extended flag;
an error frame's class bits likewise, as python-can checks them), ``bytes`` data of at
most 8 bytes (classical) or one of the CAN FD lengths, consistent flags (no remote
error or remote FD frame, bit-rate switch / error state only on FD, no data in a
remote frame) -- so no code after it needs a ``try``. Anything else is dropped and
counted per reason in ``rejected`` (a dict the caller may pass in and share with its
own protocol-level counts; ``malformed`` is the total), as are remote frames, which
the protocol does not use. ``UdpMulticastIO`` checks a datagram only on the slow
path: one that matches a learned template (built from a frame that passed the
checks) is a valid frame by construction, so the common case costs nothing more.
``recv`` never raises: a failing python-can ``recv`` is counted (``recv_error``) and
reads as "nothing waiting"; so is a run of ``MAX_SKIP`` rejected frames in one call,
which bounds the time a flood of garbage can hold one call.

Both raise ``can.CanError`` from ``send`` (counted by the callers) and return
``None`` from ``recv`` when nothing is waiting. ``sender(arb, dlc)`` gives a
``send(data, timeout)`` for one id and length, bound once (the per-tick frames of a
fixed id: SYNC, each motor's command), so the per-frame work is the send itself.
"""
from __future__ import annotations

import os
import socket
from typing import Any, Callable

import can

F_ERROR = 1       # error frame
F_EXTENDED = 2    # 29-bit id
F_REMOTE = 4      # remote frame
F_FD = 8          # CAN FD frame

Frame = tuple[int, bytes, int]
_DONTWAIT = socket.MSG_DONTWAIT

# ------------------------------------------------------- transport boundary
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
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
MAX_STD_ID = 0x7FF
MAX_EXT_ID = 0x1FFFFFFF
MAX_DATAGRAM = 4096      # recv buffer: far above python-can's encoding of a 64-byte FD frame
_INF = float("inf")
MAX_SKIP = 64            # rejected frames skipped in one recv call before it returns None
# the keys of python-can's frame map (udp_multicast pack_message): nothing else
_FRAME_KEYS = frozenset(("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                         "is_error_frame", "channel", "dlc", "data", "is_fd", "bitrate_switch",
                         "error_state_indicator"))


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
        if n > 8:
            return R_LENGTH
        return (arb, data, F_ERROR | (F_EXTENDED if extended else 0))
    if remote:
        return R_FLAGS if fd or n else R_REMOTE
    if fd:
        if n not in FD_LENGTHS:
            return R_LENGTH
    elif n > 8:
        return R_LENGTH
    return (arb, data, (F_EXTENDED if extended else 0) | (F_FD if fd else 0))


def _count(rejected: dict[str, int], reason: str) -> None:
    rejected[reason] = rejected.get(reason, 0) + 1


# ------------------------------------------------------------- echo filter
_BPF_LD_B_ABS, _BPF_LD_W_ABS, _BPF_LD_B_IND = 0x30, 0x20, 0x50
_BPF_LDX_IMM, _BPF_JEQ, _BPF_JGE, _BPF_RET = 0x01, 0x15, 0x35, 0x06
_SO_ATTACH_FILTER = 26
_UDP = 8                      # socket filters on UDP see the UDP header first
# payload offsets of python-can's msgpack encoding of a frame (pack_message)
_ID_TYPE = 35                 # after 0x8b, "timestamp" + float64, "arbitration_id"
_EXT_BOOL = 51                # with a 1-byte id; +1 for 0xcc, +2 for 0xcd ids
_ERR_BOOL = 84
ACCEPT, DROP = 0xFFFFFFFF, 0


def echo_filter_program(drop_own: str, feedback_bit: int = 0x400) -> list[tuple[int, int, int, int]]:
    """Classic BPF (code, jt, jf, k) that drops the standard, non-error frames of the
    socket's own direction: ``"host"`` drops ids without ``feedback_bit`` (the host's
    SYNC / commands seen back), ``"device"`` drops ids with it (the devices'
    feedback seen back). Everything else, and any datagram not in python-can's
    layout, is accepted."""
    if drop_own not in ("host", "device"):
        raise ValueError(f"drop_own must be 'host' or 'device', got {drop_own!r}")
    hi = feedback_bit >> 8            # the id's high byte in a 0xcd (uint16) encoding
    if feedback_bit & 0xFF or not 1 <= hi <= 0x7F:
        raise ValueError("feedback_bit must be a bit of the id's high byte")
    prog: list[tuple[int, int, int, int]] = []
    labels: dict[str, int] = {}
    fix: list[tuple[int, str, str]] = []      # (index, jt label, jf label)

    def op(code: int, k: int, jt: str = "", jf: str = "") -> None:
        if jt or jf:
            fix.append((len(prog), jt, jf))
        prog.append((code, 0, 0, k))

    def label(name: str) -> None:
        labels[name] = len(prog)

    # python-can's layout: 0x8b, 0xa9 "tim...", 0xcb float64, 0xae "arb..."
    op(_BPF_LD_B_ABS, _UDP + 0)
    op(_BPF_JEQ, 0x8B, "", "accept")
    op(_BPF_LD_W_ABS, _UDP + 1)
    op(_BPF_JEQ, 0xA974696D, "", "accept")
    op(_BPF_LD_B_ABS, _UDP + 11)
    op(_BPF_JEQ, 0xCB, "", "accept")
    op(_BPF_LD_W_ABS, _UDP + 20)
    op(_BPF_JEQ, 0xAE617262, "", "accept")
    op(_BPF_LD_B_ABS, _UDP + _ID_TYPE)
    if drop_own == "host":           # ids below feedback_bit: fixint, 0xcc, 0xcd < hi
        op(_BPF_JGE, 0x80, "", "x0")
        op(_BPF_JEQ, 0xCC, "x1", "")
        op(_BPF_JEQ, 0xCD, "", "accept")
        op(_BPF_LD_B_ABS, _UDP + _ID_TYPE + 1)
        op(_BPF_JGE, hi, "accept", "x2")
    else:                            # ids with feedback_bit: 0xcd, high byte hi..0x7f
        op(_BPF_JEQ, 0xCD, "", "accept")
        op(_BPF_LD_B_ABS, _UDP + _ID_TYPE + 1)
        op(_BPF_JGE, hi, "", "accept")
        op(_BPF_JGE, 0x08, "accept", "x2")   # >= 0x800: not an 11-bit id
    for n in (0, 1, 2):
        label(f"x{n}")
        op(_BPF_LDX_IMM, n)
        op(_BPF_JEQ, 0, "check", "check") if n < 2 else None
    label("check")
    op(_BPF_LD_B_IND, _UDP + _EXT_BOOL)
    op(_BPF_JEQ, 0xC2, "", "accept")          # is_extended_id: False
    op(_BPF_LD_B_IND, _UDP + _ERR_BOOL)
    op(_BPF_JEQ, 0xC2, "", "accept")          # is_error_frame: False
    op(_BPF_RET, DROP)
    label("accept")
    op(_BPF_RET, ACCEPT)
    for i, jt, jf in fix:
        code, _, _, k = prog[i]
        t = labels[jt] - i - 1 if jt else 0
        f = labels[jf] - i - 1 if jf else 0
        prog[i] = (code, t, f, k)
    return prog


def loopback_prefix(prog: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """``prog`` run only on datagrams received on ``lo``; the rest dropped. The buses
    are confined to the host (hop limit 0), and a LAN datagram for a bus's group can
    reach a socket joined on ``lo`` (``robot.multicast``: IP_MULTICAST_ALL and
    SO_REUSEPORT groups), so the socket filter checks the receiving interface first
    (the jumps of ``prog`` are relative: they stay valid behind the prefix)."""
    from robot.multicast import loopback_filter
    ld_ifindex, (jeq, _, _, lo), _, drop = loopback_filter()
    return [ld_ifindex, (jeq, 0, len(prog), lo), *prog, drop]


def attach_echo_filter(sock: socket.socket, drop_own: str | None,
                       loopback_only: bool = True) -> None:
    """Attach ``echo_filter_program(drop_own)`` (None: accept everything), behind
    ``loopback_prefix`` when ``loopback_only``, to ``sock`` (the kernel copies it)."""
    import ctypes
    import struct
    prog = echo_filter_program(drop_own) if drop_own is not None else [(_BPF_RET, 0, 0, ACCEPT)]
    if loopback_only:
        prog = loopback_prefix(prog)
    buf = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *ins) for ins in prog))
    fprog = struct.pack("HP", len(prog), ctypes.addressof(buf))
    sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)


def _flags(error: bool, extended: bool, remote: bool, fd: bool) -> int:
    return (F_ERROR if error else 0) | (F_EXTENDED if extended else 0) | \
        (F_REMOTE if remote else 0) | (F_FD if fd else 0)


def message_frame(msg: can.Message) -> Frame:
    """A received ``can.Message`` as a hot-path frame tuple (unchecked: tools, tests)."""
    return (msg.arbitration_id, bytes(msg.data),
            _flags(msg.is_error_frame, msg.is_extended_id, msg.is_remote_frame, msg.is_fd))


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
            and data.__class__ is bytearray and len(data) <= 8):
        return (arb, bytes(data), 0)
    return check_frame(arb, data, ext, rtr, err, fd, brs, esi)


class PythonCanIO:
    """Frame I/O through python-can's own ``send`` / ``recv(0)`` (any interface)."""

    kind = "python-can"
    kernel_filter = False

    def __init__(self, bus: can.BusABC, fd: bool = False,
                 rejected: dict[str, int] | None = None):
        self.bus = bus
        self.fd = fd
        self.malformed = 0
        self.rejected: dict[str, int] = {} if rejected is None else rejected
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

    def sender(self, arb: int, dlc: int) -> "Callable[[bytes, float], None]":
        """``send`` for frames of ``arb`` with ``dlc`` data bytes (no error frames)."""
        fd = self.fd
        msg = can.Message(arbitration_id=arb, is_extended_id=False, data=bytearray(dlc),
                          is_fd=fd, bitrate_switch=fd)
        send, buf = self.bus.send, msg.data

        def send_data(data: bytes, timeout: float = 0.0) -> None:
            if len(data) != dlc:
                raise ValueError(f"id 0x{arb:03X}: {len(data)} data bytes, sender for {dlc}")
            buf[:] = data
            send(msg, timeout=timeout)
        return send_data

    def recv(self) -> Frame | None:
        """The next well-formed frame waiting, or None (module docstring)."""
        skipped = 0
        while True:
            try:
                msg = self.bus.recv(0)
            except Exception:  # noqa: BLE001 - a failing bus reads as "nothing waiting"
                self._reject(R_RECV)
                return None
            if msg is None:
                return None
            fr = checked_message(msg)
            if fr.__class__ is tuple:
                return fr
            self._reject(fr)
            skipped += 1
            if skipped >= MAX_SKIP:
                return None

    def _reject(self, reason: str) -> None:
        self.malformed += 1
        _count(self.rejected, reason)

    def close(self) -> None:
        pass


class _Template:
    __slots__ = ("head", "tail")

    def __init__(self, head: bytes, tail: bytes):
        self.head = head
        self.tail = tail


def _template(arb: int, dlc: int, error: bool, fd: bool) -> _Template | None:
    """python-can's encoding of a frame split around its data bytes; None if the
    encoding does not have that shape (then the caller uses python-can's send) or the
    frame is not one python-can could encode (the caller's send then raises)."""
    from can.interfaces.udp_multicast.utils import pack_message
    if not 0 <= dlc <= 64:
        return None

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
        self.fileno = self._sock.fileno()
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
        self._templates: dict[tuple[int, int, bool], _Template | None] = {}
        self._heads: list[tuple[int, dict[bytes, tuple]]] = []   # by head length
        self._known: set[tuple] = set()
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

    def sender(self, arb: int, dlc: int) -> Callable[[bytes, float], None]:
        """``send`` for frames of ``arb`` with ``dlc`` data bytes (no error frames):
        the template looked up once; the same datagram as ``send``."""
        t = _template(arb, dlc, False, self.fd)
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
            except BlockingIOError:
                raise can.CanTimeoutError("udp_multicast: socket buffer full") from None
            except OSError as e:
                raise can.CanOperationError(f"udp_multicast: send failed: {e}") from e
            if n < size:
                raise can.CanOperationError("udp_multicast: short send")
        return send_data

    def recv(self) -> Frame | None:
        """The next well-formed frame waiting, or None (module docstring)."""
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
                or not d.keys() <= _FRAME_KEYS):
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
        _count(self.rejected, reason)

    def _learn(self, raw: bytes, fr: Frame) -> None:
        """Remember ``raw``'s head and tail if it is exactly python-can's encoding of
        ``fr`` (standard id, timestamp 0.0: what the drivers and the fake robot send),
        so the next such datagram is recognised by its bytes."""
        arb, data, flags = fr
        if flags & (F_EXTENDED | F_REMOTE) or len(self._known) >= 256:
            return
        error = bool(flags & F_ERROR)
        key = (arb, len(data), error, bool(flags & F_FD))
        if key in self._known:
            return
        self._known.add(key)
        t = _template(arb, len(data), error, bool(flags & F_FD))
        if t is None or t.head + data + t.tail != raw:
            return
        n = len(t.head)
        for m, heads in self._heads:
            if m == n:
                heads[t.head] = (arb, len(data), flags, t.tail)
                return
        self._heads.append((n, {t.head: (arb, len(data), flags, t.tail)}))

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


def frame_io(bus: can.BusABC, interface: str, channel: str = "", port: int | None = None,
             fd: bool = False, drop_own: str | None = None,
             rejected: dict[str, int] | None = None) -> PythonCanIO | UdpMulticastIO:
    """The frame I/O for ``bus`` (opened by ``drivers.factory`` from a ``BusSpec``);
    ``drop_own`` ("host" / "device"): the udp_multicast echo filter; ``rejected``: the
    dict the dropped frames are counted in, by reason (module docstring)."""
    if interface == "udp_multicast" and port is not None:
        try:
            from can.interfaces.udp_multicast import UdpMulticastBus
        except ImportError:  # pragma: no cover - python-can without udp_multicast
            UdpMulticastBus = None
        if UdpMulticastBus is not None and isinstance(bus, UdpMulticastBus):
            return UdpMulticastIO(bus, channel, port, fd, drop_own, rejected)
    return PythonCanIO(bus, fd, rejected)
