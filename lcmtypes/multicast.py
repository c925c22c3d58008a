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
"""
from __future__ import annotations

import os
import socket

IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)      # linux/in.h
IPV6_MULTICAST_ALL = getattr(socket, "IPV6_MULTICAST_ALL", 29)  # linux/in6.h


def confine_process_sockets() -> int:
    """Set IP_MULTICAST_ALL (IPv6: IPV6_MULTICAST_ALL) to 0 on every UDP socket of
    this process; returns how many sockets were set. Sockets that refuse the option
    (another kernel) are left as they are."""
    n = 0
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
                n += 1
            elif s.family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL, 0)
                n += 1
        except OSError:
            pass
        finally:
            s.close()            # the duplicate only; the option is on the shared socket
    return n
