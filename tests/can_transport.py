"""The CAN transport of the cross-process HIL tests: ``udp_multicast`` (CAN-over-UDP
multicast on the namespace's loopback, config/buses.toml) everywhere, and SocketCAN
``vcan0..5`` (config/buses_vcan.toml) where the kernel offers the vcan module.

- :data:`UDP_MULTICAST`, :data:`VCAN`: a :class:`CanTransport` each: its bus config,
  the controller's process config on it, the commands creating its interfaces inside
  the private network namespace (none for udp_multicast; for vcan exactly what
  ``deploy/can-up.sh --vcan`` / ``hil buses --vcan`` print, so no frame leaves the
  namespace), how a scenario's fake robot is pointed at it.
- :func:`vcan_problem`: None where a vcan link can be made in a private namespace,
  else the reason, naming the missing kernel module (the probe is a parameter, for
  the tests of this logic).
- ``can_transport``: the parametrised fixture (``udp_multicast``, ``vcan``), module
  scope so a module-scoped scenario can depend on it; ``vcan`` skips, with the reason,
  where the kernel has no vcan (costing one probe per session).
- :class:`SocketcanTap`: :class:`tests.netns_can_tap.CanTap` on raw CAN sockets, for the
  scenarios that record every bus (and send SYNCs of their own) over vcan.

Inside the namespace a scenario driver finds its transport in ``$HIL_CAN_TRANSPORT``
(:func:`current`), set by :meth:`CanTransport.wrap`.
"""
from __future__ import annotations

import functools
import os
import shlex
import socket
import struct
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest

from tests.netns_can_tap import CanTap

CONFIG = Path(__file__).resolve().parents[1] / "config"
ENV = "HIL_CAN_TRANSPORT"
PROBE_LINK = "vcan0"


@dataclass(frozen=True)
class CanTransport:
    """One CAN transport of the HIL tests."""

    name: str                  # "udp_multicast" | "vcan"
    buses: Path                # the bus config of the fake robot and the controller
    process_config: Path       # the controller's process config (its `buses` is the above)

    def setup_commands(self) -> list[str]:
        """Shell commands run inside the fresh namespace before any process starts."""
        if self.name != "vcan":
            return []
        from drivers.bus_config import load_bus_config
        from hil.buses_cli import vcan_layout_commands
        return vcan_layout_commands(load_bus_config(self.buses))

    def wrap(self, argv: list[str]) -> list[str]:
        """``argv`` preceded by this transport's set-up, ``$HIL_CAN_TRANSPORT`` set (run
        inside ``hil.netns.wrap``). udp_multicast: ``argv`` unchanged."""
        if self.name == UDP_MULTICAST.name:
            return list(argv)
        # set -e: a failed command ends the run (the lines hold `A || B`, not to be chained)
        script = "; ".join(["set -e", *self.setup_commands(),
                            f"export {ENV}={shlex.quote(self.name)}", 'exec "$0" "$@"'])
        return ["sh", "-c", script, *argv]

    def sim_config(self, sim: dict) -> dict:
        """A fake robot's config dict (``hil.hil_run_config.sim_config``) on this transport."""
        return {**sim, "buses": str(self.buses)}

    def tap(self, buses):
        """A recorder of every bus (``CanTap``'s interface) for this transport."""
        if self.name == UDP_MULTICAST.name:
            return CanTap(buses)
        return SocketcanTap(buses)


UDP_MULTICAST = CanTransport("udp_multicast", CONFIG / "buses.toml",
                             CONFIG / "controller_process.toml")
VCAN = CanTransport("vcan", CONFIG / "buses_vcan.toml", CONFIG / "controller_process_vcan.toml")
TRANSPORTS = {t.name: t for t in (UDP_MULTICAST, VCAN)}


def current() -> CanTransport:
    """The transport of this scenario driver (``$HIL_CAN_TRANSPORT``; default udp_multicast)."""
    name = os.environ.get(ENV, UDP_MULTICAST.name)
    if name not in TRANSPORTS:
        raise ValueError(f"${ENV} = {name!r}: one of {', '.join(TRANSPORTS)}")
    return TRANSPORTS[name]


# ====================================================================== detection
Probe = Callable[[list[str]], "tuple[int, str]"]


def _run_probe(argv: list[str]) -> tuple[int, str]:
    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=20,
                           stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as e:
        return 1, str(e)
    return r.returncode, (r.stderr or r.stdout or "").strip()


def vcan_problem(probe: Probe = _run_probe, module_dir: Path = Path("/sys/module/vcan"),
                 namespace_reason: Callable[[], str | None] | None = None) -> str | None:
    """None if a vcan link can be created inside a private network namespace here, else
    why not ("kernel module vcan not available: ..." when the kernel refuses the link
    type). ``probe(argv) -> (exit status, message)`` runs the attempt."""
    if namespace_reason is None:
        from hil import netns
        namespace_reason = netns.unavailable_reason
    why = namespace_reason()
    if why is not None:
        return f"private network namespace: {why}"
    from hil import netns
    cmd = f"ip link add dev {PROBE_LINK} type vcan"
    rc, msg = probe([*netns.unshare_args(), "sh", "-c", cmd])
    if rc == 0:
        return None
    loaded = module_dir.is_dir()
    last = msg.splitlines()[-1] if msg else f"exit status {rc}"
    if not loaded:
        return (f"kernel module vcan not available: `{cmd}` in a private network namespace: "
                f"{last} ({module_dir} absent; load it with `sudo modprobe vcan`, package "
                "linux-modules-extra-$(uname -r) on Ubuntu)")
    return f"vcan loaded but `{cmd}` in a private network namespace failed: {last}"


@functools.lru_cache(maxsize=1)
def _vcan_problem_once() -> str | None:
    return vcan_problem()


def transport_or_skip(name: str, vcan_reason: Callable[[], str | None] = _vcan_problem_once
                      ) -> CanTransport:
    """The transport ``name``; for vcan, skips the test with ``vcan_reason()`` where that
    is not None. udp_multicast never skips here: its tests skip on the namespace as before."""
    if name == VCAN.name:
        why = vcan_reason()
        if why is not None:
            pytest.skip(why)
    return TRANSPORTS[name]


@pytest.fixture(scope="module", params=list(TRANSPORTS))
def can_transport(request) -> CanTransport:
    """The CAN transport of a cross-process HIL test: udp_multicast, and vcan where the
    kernel has it (else skipped with the reason naming the missing module)."""
    return transport_or_skip(request.param)


# ====================================================================== vcan tap
_CAN_FRAME = struct.Struct("=IB3x8s")       # struct can_frame (classical CAN)
_CAN_ERR_MASK = 0x1FFFFFFF                  # every error class (python-can's own choice)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)     # <asm-generic/socket.h>; not in every Python


def tap_socket_options() -> list[tuple[int, int, int]]:
    """``setsockopt`` calls of a tap's raw CAN socket: error frames, and its own sends
    (a udp_multicast group member hears its own datagrams; the tap's SYNCs are recorded
    the same way on vcan). Python's socket module lacks CAN_RAW_ERR_FILTER: python-can's."""
    from can.interfaces.socketcan import constants as c
    return [(c.SOL_CAN_RAW, c.CAN_RAW_ERR_FILTER, _CAN_ERR_MASK),
            (c.SOL_CAN_RAW, c.CAN_RAW_RECV_OWN_MSGS, 1)]


def raw_can_socket(channel: str) -> socket.socket:
    """A raw CAN socket on ``channel`` that receives every frame, error frames and its
    own sends included (like a third member of a udp_multicast group), with a deep
    receive buffer (lock-step runs faster than real time)."""
    from can.interfaces.socketcan import constants as c
    s = socket.socket(c.PF_CAN, socket.SOCK_RAW, c.CAN_RAW)
    for level, opt, value in tap_socket_options():
        s.setsockopt(level, opt, value)
    for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            s.setsockopt(socket.SOL_SOCKET, opt, 8 << 20)
            break
        except OSError:
            continue
    s.bind((channel,))
    return s


def can_frame_to_datagram(frame: bytes) -> bytes:
    """A raw ``struct can_frame`` as the udp_multicast datagram of the same frame, so the
    tap's decoding is the same on both transports."""
    from can.interfaces.socketcan.socketcan import dissect_can_frame
    from can.interfaces.udp_multicast.utils import pack_message
    import can
    can_id, dlc, _flags, data = dissect_can_frame(frame)
    ext = bool(can_id & socket.CAN_EFF_FLAG)
    msg = can.Message(arbitration_id=can_id & (0x1FFFFFFF if ext else 0x7FF), is_extended_id=ext,
                      is_remote_frame=bool(can_id & socket.CAN_RTR_FLAG),
                      is_error_frame=bool(can_id & socket.CAN_ERR_FLAG), dlc=dlc, data=data)
    return pack_message(msg)


def can_frame(arb: int, data: bytes) -> bytes:
    """A classical standard-id ``struct can_frame``."""
    return _CAN_FRAME.pack(arb & 0x7FF, len(data), bytes(data).ljust(8, b"\0"))


class SocketcanTap(CanTap):
    """:class:`tests.netns_can_tap.CanTap` over raw CAN sockets on each bus's channel
    (vcan): the same record, decoding, waits and probes."""

    def __init__(self, buses):      # CanTap's state, with raw CAN sockets for the groups
        self.buses = list(buses)
        self.names = [b.name for b in self.buses]
        self._g = []
        self._socks = [raw_can_socket(b.channel) for b in self.buses]
        self._index = {s.fileno(): i for i, s in enumerate(self._socks)}
        self.raw = []
        self._decoded = []
        self._passes = 0
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self.motor_nodes = sorted(d.node for b in self.buses for d in b.devices
                                  if d.kind == "motor")
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _decode(self, r):
        i, t_ns, frame = r
        return super()._decode((i, t_ns, can_frame_to_datagram(frame)))

    def send(self, bus: int, arb: int, data: bytes) -> None:
        self._socks[bus].send(can_frame(arb, data))

    def close(self) -> None:
        super().close()
        for s in self._socks:
            s.close()
