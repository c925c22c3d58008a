"""Keep a process's multicast receive sockets to the interfaces they joined on.

Linux delivers a multicast datagram to every socket bound to its port that joined
the group on *any* interface (``IP_MULTICAST_ALL``, on by default): once some socket
of the host joins the group on the LAN interface, a socket that joined on ``lo``
receives the LAN's datagrams too. So an LCM instance (udpm) or a udp_multicast CAN
bus confined to the loopback would hear a LAN host's commands and frames as soon as
another program on the robot listens on the LAN. ``IP_MULTICAST_ALL = 0`` restricts
each socket to the memberships it made itself.

liblcm creates its receive socket inside the C library (and lazily, on the first
subscription) and python-can inside its bus class, so neither hands the socket out:
``confine_process_sockets`` finds every IPv4/IPv6 UDP socket of this process in
``/proc/self/fd`` and sets the option on each. Call it after the LCM subscriptions
and the buses exist (the controller and the fake robot do, at start-up).

The option alone is not enough: when the sockets bound to a port form an
``SO_REUSEPORT`` group (python-can sets it, so do most multicast tools), the kernel
may hand a LAN datagram to a socket of the group whatever that socket's memberships
(seen here: a different random subset of the ports in every run received the LAN's
datagrams with the option off). ``loopback_only`` therefore also attaches a classic-BPF socket filter
that keeps only datagrams received on ``lo`` (the ancillary load of the receiving
interface's index) to every such socket that has no filter yet; the udp_multicast
buses have a filter of their own (``drivers.echo_filter``), which checks the same.
"""
from __future__ import annotations

import ctypes
import os
import socket
import struct

IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)      # linux/in.h
IPV6_MULTICAST_ALL = getattr(socket, "IPV6_MULTICAST_ALL", 29)  # linux/in6.h


_SO_ATTACH_FILTER = 26          # also SO_GET_FILTER
_SKF_AD_IFINDEX = (-0x1000 + 8) & 0xFFFFFFFF
_LD_W_ABS, _JEQ_K, _RET_K = 0x20, 0x15, 0x06


def loopback_filter(ifindex: int | None = None) -> list[tuple[int, int, int, int]]:
    """Classic BPF (code, jt, jf, k): accept what was received on ``ifindex`` (default
    ``lo``), drop the rest."""
    lo = socket.if_nametoindex("lo") if ifindex is None else ifindex
    return [(_LD_W_ABS, 0, 0, _SKF_AD_IFINDEX), (_JEQ_K, 0, 1, lo),
            (_RET_K, 0, 0, 0xFFFFFFFF), (_RET_K, 0, 0, 0)]


def attach_filter(sock: socket.socket, prog: list[tuple[int, int, int, int]]) -> None:
    buf = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *ins) for ins in prog))
    sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER,
                    struct.pack("HP", len(prog), ctypes.addressof(buf)))


def _has_filter(sock: socket.socket) -> bool:
    """A socket filter is attached (SO_GET_FILTER into a 4-byte buffer: 0 without
    one, EINVAL when the program does not fit)."""
    try:
        return sock.getsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER) != 0
    except OSError:
        return True


def confine_process_sockets(loopback_only: bool = False) -> int:
    """Set IP_MULTICAST_ALL (IPv6: IPV6_MULTICAST_ALL) to 0 on every UDP socket of
    this process and, with ``loopback_only``, attach ``loopback_filter`` to those
    without a filter; returns how many sockets were confined. Sockets that refuse
    an option (another kernel) are left as they are."""
    n = 0
    prog = loopback_filter() if loopback_only else None
    try:
        fds = os.listdir("/proc/self/fd")
    except OSError:
        return 0
    for name in fds:
        try:
            fd = int(name)
            if not os.readlink(f"/proc/self/fd/{fd}").startswith("socket:"):
                continue
            s = socket.socket(fileno=os.dup(fd))
        except (OSError, ValueError):
            continue
        try:
            if s.type != socket.SOCK_DGRAM:
                continue
            if s.family == socket.AF_INET:
                s.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            elif s.family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL, 0)
            else:
                continue
            if prog is not None and not _has_filter(s):
                attach_filter(s, prog)
            n += 1
        except OSError:
            pass
        finally:
            s.close()            # the duplicate only; the option is on the shared socket
    return n
