"""Per-bus frame I/O for the hot paths (``RobotBus``'s tick, the fake robot's replies).

``FrameIO`` is the declared interface of a bus's frame I/O; two implementations
satisfy it (``tests/test_drivers_frame_io_protocol.py`` checks both, and that they
return the same frames for the same traffic):

- ``UdpMulticastIO`` (``drivers.udp_multicast_io``) for ``udp_multicast`` (this
  machine, CI): python-can's socket used directly, python-can's bytes on the wire,
  the echo filter in the kernel (``drivers.echo_filter``);
- ``PythonCanIO`` (``drivers.python_can_io``) for everything else (``socketcan`` on
  the robot, ``virtual`` in the tests): python-can's own ``send`` / ``recv(0)``.

``frame_io(bus, ...)`` picks the one for an open python-can bus. Frames are plain
tuples and every received one has passed the transport boundary (``drivers.frame``).
"""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import can

from .frame import Frame
from .python_can_io import PythonCanIO
from .udp_multicast_io import UdpMulticastIO

__all__ = ["FrameIO", "frame_io", "PythonCanIO", "UdpMulticastIO", "Frame"]


@runtime_checkable
class FrameIO(Protocol):
    """One bus's frame I/O, in the terms of python-can's ``BusABC`` hooks.

    ``send`` (``BusABC.send``) and ``recv`` (``BusABC.recv(0)``: never blocks) move one
    frame; ``sender`` binds ``send`` once for one id and length (the per-tick frames
    of a fixed id: SYNC, each motor's command), so the per-frame work is the send
    itself; ``close`` (``BusABC.shutdown``) releases what the I/O opened itself, not
    the bus; ``fileno`` (``BusABC.fileno()``, read once) is the descriptor to wait on
    in ``select`` / ``poll``, or None (``virtual``: nothing to wait on).
    """

    kind: str                   # "python-can" | "udp_multicast"
    fd: bool                    # frames sent as CAN FD (bit-rate switch on)
    fileno: int | None
    kernel_filter: bool         # own-direction frames dropped in the kernel (echo filter)
    malformed: int              # received frames dropped at the transport boundary
    rejected: dict[str, int]    # ... by reason (``drivers.frame`` ``R_*``)

    def send(self, arb: int, data: bytes, error: bool = False,
             timeout: float = 0.0) -> None:
        """Send one standard-id frame (an error frame with ``error``); ``can.CanError``
        when the bus refuses it (counted by the callers)."""

    def sender(self, arb: int, dlc: int) -> Callable[[bytes, float], None]:
        """``send(data, timeout)`` for frames of ``arb`` with ``dlc`` data bytes (no
        error frames); ``ValueError`` for data of another length."""

    def recv(self) -> Frame | None:
        """The next well-formed frame waiting, or None; never raises."""

    def close(self) -> None:
        """Release the I/O's own resources (the bus stays open)."""


def frame_io(bus: can.BusABC, interface: str, channel: str = "", port: int | None = None,
             fd: bool = False, drop_own: str | None = None,
             rejected: dict[str, int] | None = None) -> FrameIO:
    """The frame I/O for ``bus`` (opened by ``drivers.factory`` from a ``BusSpec``);
    ``drop_own`` ("host" / "device"): the udp_multicast echo filter; ``rejected``: the
    dict the dropped frames are counted in, by reason (``drivers.frame``)."""
    if interface == "udp_multicast" and port is not None:
        try:
            from can.interfaces.udp_multicast import UdpMulticastBus
        except ImportError:  # pragma: no cover - python-can without udp_multicast
            UdpMulticastBus = None
        if UdpMulticastBus is not None and isinstance(bus, UdpMulticastBus):
            return UdpMulticastIO(bus, channel, port, fd, drop_own, rejected)
    return PythonCanIO(bus, fd, rejected)
