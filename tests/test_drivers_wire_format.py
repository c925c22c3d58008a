"""The udp_multicast fast paths against the installed python-can's wire format.

``drivers.udp_multicast_io`` sends template datagrams built from python-can's
``pack_message`` and reads datagrams in python-can's msgpack map; ``drivers.echo_filter``
is a BPF program that reads fixed offsets of that map. Both rest on a private layout
of python-can (pinned in pyproject.toml to the minor they were tested against). If
the layout changes, the code degrades without an error (python-can's own send, every
echo passed up, frames dropped as "not a frame"), so these tests fail loudly instead,
naming python-can's version and what changed.
"""
from __future__ import annotations

import random
import socket
import tomllib

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from drivers import echo_filter as ef
from drivers import protocol as p
from drivers.errors import ERROR_KINDS, make_error_frame
from drivers.frame import F_ERROR, F_FD
from drivers.udp_multicast_io import (FRAME_KEYS, TESTED_PYTHON_CAN, UdpMulticastIO,
                                      datagram_template)
from tests.test_can_netns import ROOT

PC = f"python-can {can.__version__} (msgpack {msgpack.version})"
TESTED = ".".join(map(str, TESTED_PYTHON_CAN))
REVERIFY = (f"the udp_multicast fast paths were verified against python-can {TESTED}.x: "
            "re-verify drivers/udp_multicast_io.py (datagram_template, FRAME_KEYS) and "
            "drivers/echo_filter.py (the OFF_* offsets) against the new "
            "can/interfaces/udp_multicast/utils.py pack_message, then update "
            "TESTED_PYTHON_CAN and the python-can pin in pyproject.toml")


def protocol_frames() -> list[tuple[int, int, bool]]:
    """(id, dlc, error) of every frame kind on the wire (``drivers.protocol``'s tables)."""
    out = {(p.SYNC_ID, p.SYNC.dlc, False), (p.ESTOP_ID, p.ESTOP.dlc, False)}
    for frames, nodes in ((p.MOTOR_FRAMES, p.MOTOR_NODES), (p.FT_FRAMES, p.FT_NODES),
                          (p.IMU_FRAMES, p.IMU_NODES)):
        for spec in frames:
            out |= {(p.frame_id(spec.func, node), spec.dlc, False) for node in nodes.values()}
    for kind in ERROR_KINDS:
        arb, data = make_error_frame(kind)
        out.add((arb, len(data), True))
    return sorted(out)


def packed(arb: int, data: bytes, error: bool = False, fd: bool = False,
           extended: bool = False) -> bytes:
    return pack_message(can.Message(arbitration_id=arb, is_extended_id=extended, data=data,
                                    is_error_frame=error, is_fd=fd, bitrate_switch=fd))


# ------------------------------------------------------------------ version
def test_installed_python_can_is_the_tested_minor():
    installed = tuple(int(x) for x in can.__version__.split(".")[:2])
    assert installed == TESTED_PYTHON_CAN, f"{PC} installed; {REVERIFY}"


def test_pyproject_pins_python_can_to_the_tested_minor():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = [d for d in deps if d.replace("_", "-").lower().startswith("python-can")]
    major, minor = TESTED_PYTHON_CAN
    want = f">={major}.{minor},<{major}.{minor + 1}"
    assert len(pins) == 1 and pins[0].endswith(want), \
        f"pyproject.toml pins {pins}, the fast paths are tested against {want}"


# ------------------------------------------------------------ the frame map
def test_python_cans_frame_map_has_the_keys_the_receive_path_accepts():
    d = msgpack.unpackb(packed(0x401, bytes(8)), raw=False)
    assert set(d) == FRAME_KEYS, (
        f"{PC}: pack_message's keys changed by {sorted(set(d) ^ FRAME_KEYS)}: "
        "UdpMulticastIO would drop every frame as not_a_frame; " + REVERIFY)
    first = list(d)[:5]
    assert first == ["timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                     "is_error_frame"], (
        f"{PC}: pack_message's key order is {list(d)}: the echo filter reads the first "
        "five keys at fixed offsets and would pass every echo up; " + REVERIFY)


@pytest.mark.parametrize("fd", [False, True])
def test_templates_are_python_cans_bytes_for_every_protocol_frame(fd):
    rng = random.Random(7)
    frames = protocol_frames()
    assert len(frames) > 60
    for arb, dlc, error in frames:
        if fd and error:
            continue
        t = datagram_template(arb, dlc, error, fd)
        assert t is not None, (
            f"{PC}: no datagram template for id 0x{arb:03X} dlc {dlc} error={error} "
            f"fd={fd}: the data bytes are no longer one run after 'data' in pack_message's "
            "output, so UdpMulticastIO falls back to python-can's send; " + REVERIFY)
        for _ in range(5):
            data = bytes(rng.randrange(256) for _ in range(dlc))
            ref = packed(arb, data, error, fd)
            assert t.head + data + t.tail == ref, (
                f"{PC}: template of id 0x{arb:03X} dlc {dlc} differs from pack_message: "
                f"{(t.head + data + t.tail).hex()} != {ref.hex()}; " + REVERIFY)
    t = datagram_template(0x401, 64, False, True)      # a CAN FD frame beyond 8 bytes
    data = bytes(range(64))
    assert t is not None and t.head + data + t.tail == packed(0x401, data, fd=True), PC


@pytest.mark.parametrize("fd", [False, True])
def test_python_can_reads_the_fast_paths_datagrams_as_the_same_frames(fd):
    rng = random.Random(11)
    for arb, dlc, error in protocol_frames():
        if fd and error:
            continue
        t = datagram_template(arb, dlc, error, fd)
        data = bytes(rng.randrange(256) for _ in range(dlc))
        m = unpack_message(t.head + data + t.tail, check=True)
        got = (m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id, m.is_error_frame,
               m.is_remote_frame, m.is_fd, m.bitrate_switch)
        assert got == (arb, data, dlc, False, error, False, fd, fd), (
            f"{PC}: unpack_message reads the fast path's datagram of id 0x{arb:03X} as "
            f"{got}; " + REVERIFY)


class _SocketBus:
    """What ``UdpMulticastIO`` needs of a python-can bus: its socket's fd."""

    def __init__(self, sock: socket.socket):
        self.sock = sock

    def fileno(self) -> int:
        return self.sock.fileno()


def test_receive_path_learns_python_cans_datagrams():
    """The second datagram of a kind is taken by its bytes (the learned template),
    not by unpacking: if python-can's bytes stopped matching the templates, every
    frame would take the slow path."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    io = UdpMulticastIO(_SocketBus(b), "239.0.0.1", 9, loopback_only=False)
    try:
        for arb, dlc, error in protocol_frames():
            for fill in (0x11, 0x22):
                a.send(packed(arb, bytes([fill]) * dlc, error))
                fr = io.recv()
                assert fr == (arb, bytes([fill]) * dlc, F_ERROR if error else 0), (PC, fr)
        a.send(packed(0x401, bytes(12), fd=True))
        assert io.recv() == (0x401, bytes(12), F_FD)
        unpacked = []
        io._unpack = lambda data, **kw: unpacked.append(data) or {}
        for arb, dlc, error in protocol_frames():
            a.send(packed(arb, bytes([0x33]) * dlc, error))
            assert io.recv() == (arb, bytes([0x33]) * dlc, F_ERROR if error else 0), PC
        assert unpacked == [], (
            f"{PC}: {len(unpacked)} of python-can's datagrams missed the learned "
            "templates (the receive fast path); " + REVERIFY)
        assert io.malformed == 0
    finally:
        io.close()
        a.close()
        b.close()


# --------------------------------------------------------------- echo filter
def run_bpf(prog: ef.Program, pkt: bytes) -> int:
    """A classic-BPF interpreter for the instructions the echo filter uses (a load
    beyond the packet returns 0, as in the kernel)."""
    a = x = pc = 0
    while True:
        code, jt, jf, k = prog[pc]
        pc += 1
        if code == ef.LD_B_ABS or code == ef.LD_B_IND:
            i = k + (x if code == ef.LD_B_IND else 0)
            if i >= len(pkt):
                return 0
            a = pkt[i]
        elif code == ef.LD_W_ABS:
            if k + 4 > len(pkt):
                return 0
            a = int.from_bytes(pkt[k:k + 4], "big")
        elif code == ef.LDX_IMM:
            x = k
        elif code == ef.JEQ_K:
            pc += jt if a == k else jf
        elif code == ef.JGE_K:
            pc += jt if a >= k else jf
        elif code == ef.RET_K:
            return k
        else:
            raise AssertionError(f"opcode 0x{code:02X} not emulated")


def test_echo_filter_offsets_are_python_cans_layout():
    for arb, extra in ((0x01, 0), (0x80, 1), (0x401, 2)):
        for error in (False, True):
            raw = packed(arb, bytes(8), error)
            bool_ext = raw[ef.OFF_EXT_BOOL + extra]
            bool_err = raw[ef.OFF_ERR_BOOL + extra]
            got = (raw[0], raw[ef.OFF_TIMESTAMP_KEY:ef.OFF_TIMESTAMP_KEY + 4],
                   raw[ef.OFF_TIMESTAMP_TYPE], raw[ef.OFF_ID_KEY:ef.OFF_ID_KEY + 4],
                   bool_ext, bool_err)
            want = (ef.MP_MAP_11, ef.TIMESTAMP_WORD.to_bytes(4, "big"), ef.MP_FLOAT64,
                    ef.ID_WORD.to_bytes(4, "big"), ef.MP_FALSE,
                    ef.MP_TRUE if error else ef.MP_FALSE)
            assert got == want, (
                f"{PC}: the echo filter's offsets do not read pack_message's layout for "
                f"id 0x{arb:03X} error={error} ({raw.hex()}); " + REVERIFY)


@pytest.mark.parametrize("role", ["host", "device"])
def test_echo_filter_drops_exactly_the_own_direction_of_python_cans_datagrams(role):
    prog = ef.echo_filter_program(role)
    udp = bytes(ef.UDP_HEADER)
    ids = [0x000, 0x001, 0x07F, 0x080, 0x0FF, 0x100, 0x212, 0x3FF, 0x400, 0x401, 0x4FF,
           0x512, 0x7FF]
    wrong = []
    for arb in ids:
        for error in (False, True):
            for extended in (False, True):
                for fd in (False, True):
                    if error and fd:
                        continue
                    raw = packed(arb, bytes(8 if not fd else 12), error, fd, extended)
                    own = bool(arb & p.FEEDBACK_BIT) == (role == "device")
                    want = ef.DROP if own and not error and not extended else ef.ACCEPT
                    if run_bpf(prog, udp + raw) != want:
                        wrong.append((hex(arb), error, extended, fd))
    assert not wrong, (
        f"{PC}: the {role} echo filter decides these (id, error, extended, fd) wrongly on "
        f"python-can's datagrams: {wrong}; " + REVERIFY)
    # anything not in the layout is passed up
    assert run_bpf(prog, udp + b"not msgpack") == ef.ACCEPT
    assert run_bpf(prog, udp + msgpack.packb({"arbitration_id": 1})) == ef.ACCEPT
