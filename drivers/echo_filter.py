"""The udp_multicast echo filter: a classic-BPF socket filter over python-can's datagrams.

udp_multicast delivers every frame to every member of the group, the sender
included, so each side would read back all it sent (the host its SYNC and commands,
the fake robot its feedback). The filter (``SO_ATTACH_FILTER``) drops, in the
kernel, the frames of the socket's own direction -- standard, non-error frames with
an id in the command range (host) or the feedback range (device,
``protocol.FEEDBACK_BIT``) -- as SocketCAN does with ``receive_own_messages`` off and
an id filter.

It reads python-can's msgpack layout of a frame (``can.interfaces.udp_multicast.utils
.pack_message``: a map of 11 whose first key is ``timestamp`` with a float64, then
``arbitration_id``, ``is_extended_id``, ``is_remote_frame``, ``is_error_frame``, ...):
the offsets below are derived from that layout, and
``tests/test_drivers_wire_format.py`` checks them against the installed python-can.
Any datagram without exactly that layout is passed up, and the callers' own id
checks stay, so a changed layout only costs the saving, never a frame.
"""
from __future__ import annotations

import socket

# classic BPF instruction classes and fields (linux/filter.h, linux/bpf_common.h)
BPF_LD, BPF_LDX, BPF_JMP, BPF_RET = 0x00, 0x01, 0x05, 0x06
BPF_W, BPF_B = 0x00, 0x10
BPF_IMM, BPF_ABS, BPF_IND = 0x00, 0x20, 0x40
BPF_JEQ, BPF_JGE = 0x10, 0x30
BPF_K = 0x00
LD_B_ABS = BPF_LD | BPF_B | BPF_ABS       # A = packet[k]
LD_W_ABS = BPF_LD | BPF_W | BPF_ABS       # A = packet[k:k+4], big-endian
LD_B_IND = BPF_LD | BPF_B | BPF_IND       # A = packet[X + k]
LDX_IMM = BPF_LDX | BPF_IMM               # X = k
JEQ_K = BPF_JMP | BPF_JEQ | BPF_K
JGE_K = BPF_JMP | BPF_JGE | BPF_K
RET_K = BPF_RET | BPF_K
ACCEPT, DROP = 0xFFFFFFFF, 0              # RET_K values: keep the whole datagram / none

UDP_HEADER = 8          # socket filters on UDP see the UDP header before the payload

# msgpack type bytes of python-can's frame map (msgpack spec)
MP_MAP_11 = 0x8B        # fixmap of the 11 fields
MP_FLOAT64 = 0xCB       # the timestamp (a Python float)
MP_UINT8 = 0xCC         # an id 0x80..0xFF (below 0x80: a positive fixint, the byte itself)
MP_UINT16 = 0xCD        # an id 0x100..0xFFFF
MP_FALSE, MP_TRUE = 0xC2, 0xC3
POSITIVE_FIXINT_END = 0x80


def _key(name: str) -> bytes:
    """msgpack encoding of a short map key (fixstr: 0xa0 | length, then the bytes)."""
    return bytes([0xA0 | len(name)]) + name.encode()


# payload offsets in python-can's layout, with a 1-byte (fixint) id
OFF_TIMESTAMP_KEY = 1                                               # after the map byte
OFF_TIMESTAMP_TYPE = OFF_TIMESTAMP_KEY + len(_key("timestamp"))     # 11: MP_FLOAT64
OFF_ID_KEY = OFF_TIMESTAMP_TYPE + 9                                 # 20: float64 = 1 + 8
OFF_ID_TYPE = OFF_ID_KEY + len(_key("arbitration_id"))              # 35
OFF_EXT_BOOL = OFF_ID_TYPE + 1 + len(_key("is_extended_id"))        # 51; +1 / +2 for
#                                                                     0xcc / 0xcd ids
OFF_ERR_BOOL = (OFF_EXT_BOOL + 1 + len(_key("is_remote_frame")) + 1
                + len(_key("is_error_frame")))                      # 84
# the first four bytes of the two keys the program checks, as LD_W_ABS loads them
TIMESTAMP_WORD = int.from_bytes(_key("timestamp")[:4], "big")       # 0xa9 "tim"
ID_WORD = int.from_bytes(_key("arbitration_id")[:4], "big")         # 0xae "arb"
MAX_STD_ID_HIGH_BYTE = 0x07     # an 11-bit id's high byte in a uint16 encoding

Program = list[tuple[int, int, int, int]]


def echo_filter_program(drop_own: str, feedback_bit: int = 0x400) -> Program:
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
    prog: Program = []
    labels: dict[str, int] = {}
    fix: list[tuple[int, str, str]] = []      # (index, jt label, jf label)

    def op(code: int, k: int, jt: str = "", jf: str = "") -> None:
        if jt or jf:
            fix.append((len(prog), jt, jf))
        prog.append((code, 0, 0, k))

    def label(name: str) -> None:
        labels[name] = len(prog)

    u = UDP_HEADER
    # python-can's layout: map of 11, "timestamp" float64, "arbitration_id"
    op(LD_B_ABS, u + 0)
    op(JEQ_K, MP_MAP_11, "", "accept")
    op(LD_W_ABS, u + OFF_TIMESTAMP_KEY)
    op(JEQ_K, TIMESTAMP_WORD, "", "accept")
    op(LD_B_ABS, u + OFF_TIMESTAMP_TYPE)
    op(JEQ_K, MP_FLOAT64, "", "accept")
    op(LD_W_ABS, u + OFF_ID_KEY)
    op(JEQ_K, ID_WORD, "", "accept")
    op(LD_B_ABS, u + OFF_ID_TYPE)
    if drop_own == "host":           # ids below feedback_bit: fixint, 0xcc, 0xcd < hi
        op(JGE_K, POSITIVE_FIXINT_END, "", "x0")
        op(JEQ_K, MP_UINT8, "x1", "")
        op(JEQ_K, MP_UINT16, "", "accept")
        op(LD_B_ABS, u + OFF_ID_TYPE + 1)
        op(JGE_K, hi, "accept", "x2")
    else:                            # ids with feedback_bit: 0xcd, high byte hi..0x7f
        op(JEQ_K, MP_UINT16, "", "accept")
        op(LD_B_ABS, u + OFF_ID_TYPE + 1)
        op(JGE_K, hi, "", "accept")
        op(JGE_K, MAX_STD_ID_HIGH_BYTE + 1, "accept", "x2")   # not an 11-bit id
    for n in (0, 1, 2):              # X = the id's extra bytes beyond the fixint's one
        label(f"x{n}")
        op(LDX_IMM, n)
        op(JEQ_K, 0, "check", "check") if n < 2 else None
    label("check")
    op(LD_B_IND, u + OFF_EXT_BOOL)
    op(JEQ_K, MP_FALSE, "", "accept")          # is_extended_id: False
    op(LD_B_IND, u + OFF_ERR_BOOL)
    op(JEQ_K, MP_FALSE, "", "accept")          # is_error_frame: False
    op(RET_K, DROP)
    label("accept")
    op(RET_K, ACCEPT)
    for i, jt, jf in fix:
        code, _, _, k = prog[i]
        t = labels[jt] - i - 1 if jt else 0
        f = labels[jf] - i - 1 if jf else 0
        prog[i] = (code, t, f, k)
    return prog


def loopback_prefix(prog: Program) -> Program:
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
    ``loopback_prefix`` when ``loopback_only``, to ``sock`` (the kernel copies it);
    ``OSError`` where socket filters are not available."""
    from robot.multicast import attach_filter
    prog = echo_filter_program(drop_own) if drop_own is not None else [(RET_K, 0, 0, ACCEPT)]
    if loopback_only:
        prog = loopback_prefix(prog)
    attach_filter(sock, prog)
