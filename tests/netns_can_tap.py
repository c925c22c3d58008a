"""A tap on every CAN bus of a scenario (part of :mod:`tests.netns_harness`): a third
member of each bus's multicast group that records every datagram and can send SYNCs
of its own. The emulated drivers answer only on SYNC, so once the controller is gone,
a SYNC from the tap is the only way to hear what state the fake robot's drivers are
in; in lock-step each such SYNC is also one control period of the fake robot's clock
(its watchdog counts those periods)."""
from __future__ import annotations

import select
import socket
import threading
import time
from typing import Any, Callable

from tests.netns_processes import HarnessError

RESEND_AFTER_S = 1.0       # probe(): not every driver answered by then: the SYNC is sent once more

DAMPING, IMPEDANCE = 1, 2         # JointMode on the wire (low two bits of MOTOR_FB status)
FB_FAULT, FB_TIMEOUT = 0x04, 0x08  # drivers.protocol.FbStatus


# ====================================================================== CAN tap
def listen_on_buses(buses) -> tuple[list, list[socket.socket]]:
    """A third member of every bus's multicast group (python-can's own socket set-up,
    hop limit 0): the python-can buses (keep them: they own the sockets) and their
    sockets, with deep receive buffers (lock-step runs faster than real time)."""
    from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
    g = [GeneralPurposeUdpMulticastBus(b.channel, b.port, 0) for b in buses]
    socks = [x._socket for x in g]
    for s in socks:
        for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
            if opt is None:
                continue
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, 8 << 20)
                break
            except OSError:
                continue
    return g, socks


class CanTap:
    """A third member of every bus's multicast group (python-can's own socket set-up,
    hop limit 0): records every datagram with its bus and arrival time, and sends
    frames when asked. Datagrams are kept raw and decoded on demand."""

    def __init__(self, buses):
        self.buses = list(buses)
        self.names = [b.name for b in self.buses]
        self._g, self._socks = listen_on_buses(self.buses)
        from robot.multicast import IP_MULTICAST_ALL, attach_filter, loopback_filter
        for s in self._socks:
            # the robot's buses as its processes hear them: only what is on lo (they
            # confine their sockets the same way), not the LAN's datagrams for the group
            s.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            attach_filter(s, loopback_filter())
        self._index = {s.fileno(): i for i, s in enumerate(self._socks)}
        self.raw: list[tuple[int, int, bytes]] = []     # (bus index, monotonic ns, datagram)
        self._decoded: list[dict] = []
        self._passes = 0
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self.motor_nodes = sorted(d.node for b in self.buses for d in b.devices
                                  if d.kind == "motor")
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select(self._socks, [], [], 0.02)
            got = []
            for s in ready:
                i = self._index[s.fileno()]
                while True:
                    try:
                        data = s.recv(4096, socket.MSG_DONTWAIT)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        return
                    got.append((i, time.monotonic_ns(), data))
            with self._cond:
                self.raw += got
                self._passes += 1
                self._cond.notify_all()

    # ------------------------------------------------------------ reading
    def barrier(self, timeout_s: float = 5.0) -> int:
        """Once every datagram queued on the sockets before this call is recorded:
        the number recorded (two complete read passes started after the call)."""
        end = time.monotonic() + timeout_s
        with self._cond:
            target = self._passes + 2
            while self._passes < target:
                rem = end - time.monotonic()
                if rem <= 0 or not self._thread.is_alive():
                    raise HarnessError("CAN tap: the reader thread is not reading")
                self._cond.wait(rem)
            return len(self.raw)

    def mark(self) -> int:
        """An index into the record: frames from here on are newer than this call."""
        return self.barrier()

    def frames(self, start: int = 0, end: int | None = None) -> list[dict]:
        """Decoded frames ``start .. end`` of the record: {bus, t_ns, kind, node,
        ...fields}; a datagram that is not a protocol frame is kind 'undecodable'."""
        with self._cond:
            n = len(self.raw) if end is None else end
            todo = self.raw[len(self._decoded):n]
        self._decoded += [self._decode(r) for r in todo]
        return self._decoded[start:n]

    def _decode(self, r: tuple[int, int, bytes]) -> dict:
        from can.interfaces.udp_multicast.utils import unpack_message

        from drivers import codec
        i, t_ns, data = r
        try:
            msg = unpack_message(data)
            d = codec.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                             msg.is_remote_frame)
        except Exception:  # noqa: BLE001 - not a protocol frame: keep it visible
            return {"bus": self.names[i], "t_ns": t_ns, "kind": "undecodable", "node": -1}
        f = {"bus": self.names[i], "t_ns": t_ns, "kind": d.kind, "node": d.node}
        if hasattr(d.value, "_asdict"):
            f.update(d.value._asdict())
        else:                          # a grouped frame: one record per slot
            f["slots"] = [v._asdict() for v in d.value]
        return f

    def wait(self, pred: Callable[[list[dict]], Any], start: int, timeout_s: float,
             what: str) -> Any:
        """Until ``pred(frames since start)`` is truthy (returned)."""
        end = time.monotonic() + timeout_s
        while True:
            out = pred(self.frames(start))
            if out:
                return out
            if time.monotonic() > end:
                raise HarnessError(f"CAN tap: no {what} within {timeout_s:g} s")
            with self._cond:
                self._cond.wait(0.05)

    def last_sync_counter(self) -> int:
        """Counter of the last SYNC recorded (after a barrier)."""
        self.barrier()
        for f in reversed(self.frames()):
            if f["kind"] == "sync":
                return f["counter"]
        raise HarnessError("CAN tap: no SYNC recorded yet")

    # ------------------------------------------------------------ sending
    def send(self, bus: int, arb: int, data: bytes) -> None:
        import can
        from can.interfaces.udp_multicast.utils import pack_message
        msg = can.Message(arbitration_id=arb, data=data, is_extended_id=False,
                          channel=self.buses[bus].channel, timestamp=time.time())
        self._g[bus].send(pack_message(msg))

    def probe(self, counter: int, timeout_s: float = 5.0) -> dict[int, int]:
        """SYNC ``counter`` on every bus, as a host would; the MOTOR_FB status byte of
        every motor driver's answer to it, by node. In lock-step this is also one
        control period of the fake robot."""
        from drivers import codec
        from drivers import protocol as p
        start = self.mark()
        data = codec.encode_sync(counter & 0xFF)
        for i in range(len(self.buses)):
            self.send(i, p.SYNC_ID, data)
        want = set(self.motor_nodes)

        def answered(frames: list[dict]) -> dict[int, int] | None:
            got = {f["node"]: f["status"] for f in frames
                   if f["kind"] == "motor_fb" and f["counter"] == counter & 0xFF}
            return got if want <= set(got) else None
        # a datagram lost on the loopback under load (the tap's SYNC on one bus) leaves the
        # lock-step fake robot waiting for that bus: the same SYNC once more completes it (a
        # bus that had it ignores the repeat, sim_target/sync.py), and changes nothing else
        first = min(RESEND_AFTER_S, timeout_s)
        try:
            return self.wait(answered, start, first, f"answer of every driver to SYNC {counter}")
        except HarnessError:
            if timeout_s <= first:
                raise
        for i in range(len(self.buses)):
            self.send(i, p.SYNC_ID, data)
        return self.wait(answered, start, timeout_s - first, f"answer of every driver to SYNC {counter}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for g in self._g:
            try:
                g.shutdown()
            except Exception:  # noqa: BLE001
                pass


def driver_modes(status_by_node: dict[int, int]) -> dict[int, tuple[int, bool, bool]]:
    """MOTOR_FB status bytes -> (mode, fault latched, fault is TIMEOUT) by node."""
    return {n: (s & 0x03, bool(s & FB_FAULT), bool(s & FB_TIMEOUT))
            for n, s in status_by_node.items()}


def motor_feedback(frames: list[dict]) -> list[dict]:
    return [f for f in frames if f["kind"] == "motor_fb"]
