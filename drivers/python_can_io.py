"""``PythonCanIO``: the ``FrameIO`` (``drivers.frame_io``) over python-can's own bus calls.

For every interface but udp_multicast (``socketcan`` on the robot, ``virtual`` in the
tests): python-can's ``send`` / ``recv(0)``, one reused ``can.Message`` per
(id, length) for sending (python-can copies or serialises it before ``send``
returns). Every received message passes ``frame.checked_message`` (the transport
boundary); a failing python-can ``recv`` is counted (``R_RECV``) and reads as
"nothing waiting".
"""
from __future__ import annotations

from typing import Callable

import can

from .frame import MAX_SKIP, R_RECV, Frame, checked_message, count


class PythonCanIO:
    """Frame I/O through python-can's own ``send`` / ``recv(0)`` (any interface)."""

    kind = "python-can"
    kernel_filter = False           # no echo filter: the callers' id checks do it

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

    def sender(self, arb: int, dlc: int) -> Callable[[bytes, float], None]:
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
        """The next well-formed frame waiting, or None (``drivers.frame``)."""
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
        count(self.rejected, reason)

    def close(self) -> None:
        """Nothing of its own to release: the bus is its opener's (``factory``)."""
