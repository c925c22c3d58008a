"""``drivers.frame_io.FrameIO``: both implementations satisfy the declared protocol,
and return the same frames (and count the same drops) for the same traffic.

``PythonCanIO`` runs on python-can ``virtual``, ``UdpMulticastIO`` on udp_multicast
inside a private network namespace (as the other udp_multicast tests: nothing
leaves the namespace), both opened from one bus config by ``drivers.factory`` as in
production."""
from __future__ import annotations

import inspect
import random
import socket
import textwrap

import can
import pytest

from drivers.frame_io import FrameIO, frame_io
from drivers.python_can_io import PythonCanIO
from drivers.udp_multicast_io import UdpMulticastIO
from tests.test_can_frame_io import _run_script_in_netns

_MEMBERS = ("send", "sender", "recv", "close")
_ATTRIBUTES = ("kind", "fd", "fileno", "kernel_filter", "malformed", "rejected")


class _SocketBus:
    """What ``UdpMulticastIO`` needs of a python-can bus: its socket's fd."""

    def __init__(self, sock: socket.socket):
        self.sock = sock

    def fileno(self) -> int:
        return self.sock.fileno()


def _check_satisfies(io: object) -> None:
    assert isinstance(io, FrameIO), type(io).__name__
    for name in _ATTRIBUTES:
        assert hasattr(io, name), (type(io).__name__, name)
    for name in _MEMBERS:
        want = list(inspect.signature(getattr(FrameIO, name)).parameters)[1:]
        got = list(inspect.signature(getattr(io, name)).parameters)
        assert got == want, (type(io).__name__, name, got, want)


def test_both_implementations_satisfy_the_frame_io_protocol():
    ch = f"fiop-{random.randrange(1 << 30)}"
    bus = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    udp = UdpMulticastIO(_SocketBus(b), "239.0.0.1", 9, loopback_only=False)
    try:
        pc = frame_io(bus, "virtual", ch)
        assert type(pc) is PythonCanIO
        _check_satisfies(pc)
        _check_satisfies(udp)
        assert pc.kind != udp.kind
        assert not isinstance(object(), FrameIO)
    finally:
        udp.close()
        bus.shutdown()
        a.close()
        b.close()


SAME = textwrap.dedent(r'''
    import dataclasses, json, time
    import can
    from drivers.bus_config import load_bus_config
    from drivers.errors import make_error_frame
    from drivers.factory import close_buses, open_buses
    from drivers.frame_io import FrameIO, frame_io

    MARKER = (0x001, b"\xee")

    def wait(fn):
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            r = fn()
            if r is not None:
                return r
            time.sleep(0.001)

    def traffic(fd):
        """(how, arb, data or message): frames through send, sender and python-can's
        own send of the bus (foreign frames, some the boundary drops)."""
        err_arb, err_data = make_error_frame("bus_off")
        out = [("send", 0x001, b"\x07", False), ("send", 0x085, bytes(range(8)), False),
               ("send", 0x405, bytes(8), False), ("send", 0x485, b"\x01" * 7, False),
               ("send", 0x105, b"\x02\x09", False), ("send", err_arb, err_data, True),
               ("sender", 0x001, b"\x08", False), ("sender", 0x086, bytes(8), False),
               ("sender", 0x086, b"\xff" * 8, False),
               ("foreign", can.Message(arbitration_id=0x12345, is_extended_id=True,
                                       data=b"\x01\x02")),
               ("foreign", can.Message(arbitration_id=0x123, is_extended_id=False,
                                       is_remote_frame=True, dlc=0)),
               ("foreign", can.Message(arbitration_id=0x124, is_extended_id=False,
                                       data=bytes(9), check=False)),
               ("foreign", can.Message(arbitration_id=0x900, is_extended_id=False,
                                       data=b"\x01", check=False))]
        if fd:
            out += [("send", 0x407, bytes(range(12)), False),
                    ("sender", 0x408, bytes(range(64)), False),
                    ("foreign", can.Message(arbitration_id=0x409, is_extended_id=False,
                                            is_fd=True, data=bytes(13), check=False))]
        return out

    def exchange(cfg, fd):
        spec = cfg.buses[0]
        tx, rx = open_buses(cfg), open_buses(cfg)
        ftx = frame_io(tx[spec.name], spec.interface, spec.channel, spec.port, spec.fd)
        frx = frame_io(rx[spec.name], spec.interface, spec.channel, spec.port, spec.fd)
        got = []
        for item in traffic(fd):
            if item[0] == "send":
                ftx.send(item[1], item[2], item[3])
            elif item[0] == "sender":
                ftx.sender(item[1], len(item[2]))(item[2], 0.0)
            else:
                tx[spec.name].send(item[1])
            ftx.send(*MARKER)                       # after every frame: a dropped one
            r = wait(frx.recv)                      # is skipped, not waited for
            got.append(None if r is None else [r[0], list(r[1]), r[2]])
            if r is not None and (r[0], r[1]) != MARKER:
                m = wait(frx.recv)
                got.append(None if m is None else [m[0], list(m[1]), m[2]])
        res = {"kind": frx.kind, "protocol": isinstance(frx, FrameIO), "got": got,
               "malformed": frx.malformed, "rejected": frx.rejected}
        ftx.close(); frx.close(); close_buses(tx); close_buses(rx)
        return res

    out = {}
    base = load_bus_config(sys_argv_buses)
    fd_buses = tuple(dataclasses.replace(b, fd=True, data_bitrate=5_000_000) for b in base.buses)
    for name, cfg, port in (("classical", base, 47400),
                            ("fd", dataclasses.replace(base, buses=fd_buses), 47500)):
        cfg = cfg.with_ports(port)          # (validates the FD variant too)
        out[name] = {"udp": exchange(cfg, name == "fd"),
                     "virtual": exchange(cfg.as_virtual(f"same-{name}"), name == "fd")}
    print(json.dumps(out))
''')


def test_both_implementations_return_the_same_frames_in_private_netns(tmp_path):
    res = _run_script_in_netns(tmp_path, "same.py", SAME)
    for name in ("classical", "fd"):
        udp, virt = res[name]["udp"], res[name]["virtual"]
        assert udp["kind"] == "udp_multicast" and virt["kind"] == "python-can", name
        assert udp["protocol"] and virt["protocol"]
        assert udp["got"] == virt["got"], (name, udp["got"], virt["got"])
        assert (udp["malformed"], udp["rejected"]) == (virt["malformed"], virt["rejected"])
        # the traffic is what it says: frames through, the boundary's drops counted
        assert None not in udp["got"]
        want = {"remote": 1, "length": 1, "id_range": 1}
        if name == "fd":
            want["length"] += 1
        assert udp["rejected"] == want and udp["malformed"] == sum(want.values()), udp
        assert [0x12345, [1, 2], 2] in udp["got"]
    fd_frames = [g for g in res["fd"]["udp"]["got"] if g[0] in (0x407, 0x408)]
    assert fd_frames == [[0x407, list(range(12)), 8], [0x408, list(range(64)), 8]]


@pytest.mark.parametrize("impl", [PythonCanIO, UdpMulticastIO])
def test_frame_io_protocol_is_what_the_implementations_document(impl):
    """The protocol names every public method of both implementations."""
    public = {n for n, v in vars(impl).items() if callable(v) and not n.startswith("_")}
    assert public == set(_MEMBERS), (impl.__name__, public)
