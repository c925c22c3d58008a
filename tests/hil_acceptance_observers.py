"""What the HIL acceptance scenario (``tests/hil_acceptance_scenario.py``) observes: a
passive listener on every CAN bus (a third member of each multicast group that sends
nothing) and the operator's link over LCM (every controller status, the latest
telemetry, commands with a bounded ack wait). Every wait is for an event, bounded;
a wait that runs out raises :class:`PhaseError`."""
from __future__ import annotations

import select
import socket
import threading
import time
from typing import Any, Callable


class PhaseError(RuntimeError):
    """A step of a scenario phase that did not happen within its bound."""


# ====================================================================== CAN listener
class CanSniffer:
    """Passive listener on udp_multicast CAN buses: joins each bus's group and port
    (python-can's own socket set-up: SO_REUSEPORT, hop limit 0) and records every
    datagram with its arrival time, while ``recording``. Sends nothing. On SocketCAN
    buses (vcan) a raw CAN socket per bus, each frame kept as the udp_multicast datagram
    of the same frame (``tests.can_transport``), so the decoding is the same."""

    def __init__(self, buses):
        from tests import can_transport
        from tests.netns_can_tap import listen_on_buses
        self.names = [b.name for b in buses]
        self._as_datagram = None
        if buses and all(b.interface == "socketcan" for b in buses):
            self._g, self._socks = [], [can_transport.raw_can_socket(b.channel) for b in buses]
            self._as_datagram = can_transport.can_frame_to_datagram
        else:
            self._g, self._socks = listen_on_buses(buses)
        self._index = {s.fileno(): i for i, s in enumerate(self._socks)}
        self.frames: list[tuple[int, int, bytes]] = []   # (bus index, monotonic ns, datagram)
        self.counts = [0] * len(self._socks)             # datagrams per bus (always)
        self.recording = False
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        socks = self._socks
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            got = False
            for s in ready:
                i = self._index[s.fileno()]
                while True:
                    try:
                        data = s.recv(4096, socket.MSG_DONTWAIT)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        return
                    if self._as_datagram is not None:
                        data = self._as_datagram(data)
                    got = True
                    self.counts[i] += 1
                    if self.recording:
                        self.frames.append((i, time.monotonic_ns(), data))
            if got:
                with self._cond:
                    self._cond.notify_all()

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        with self._cond:
            while not pred():
                rem = end - time.monotonic()
                if rem <= 0:
                    raise PhaseError(f"CAN listener: no {what} within {timeout_s:g} s "
                                     f"(datagrams per bus {self.counts})")
                self._cond.wait(min(rem, 0.1))

    def wait_more(self, n: int, timeout_s: float, what: str) -> None:
        """Until every bus has carried ``n`` more datagrams than now."""
        base = list(self.counts)
        self.wait(lambda: all(c - b >= n for c, b in zip(self.counts, base)), timeout_s, what)

    def start(self) -> None:
        self.frames = []
        self.recording = True

    def stop(self) -> list[tuple[int, int, bytes]]:
        self.recording = False
        out, self.frames = self.frames, []
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for g in self._g:
            try:
                g.shutdown()
            except Exception:  # noqa: BLE001
                pass
        if self._as_datagram is not None:
            for s in self._socks:
                s.close()


def decode_frames(names: list[str], raw: list[tuple[int, int, bytes]]) -> list[dict]:
    """Datagrams -> protocol frames: {bus, t_ns, kind, node, ...fields}."""
    from can.interfaces.udp_multicast.utils import unpack_message

    from drivers import codec
    out = []
    for i, t_ns, data in raw:
        try:
            msg = unpack_message(data)
            d = codec.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                             msg.is_remote_frame)
        except Exception:  # noqa: BLE001 - not a protocol frame: keep it visible
            out.append({"bus": names[i], "t_ns": t_ns, "kind": "undecodable", "node": -1})
            continue
        f = {"bus": names[i], "t_ns": t_ns, "kind": d.kind, "node": d.node}
        f.update({k: (round(v, 6) if isinstance(v, float) else v)
                  for k, v in d.value._asdict().items()})
        out.append(f)
    return out


# ====================================================================== operator link
class Operator:
    """What an operator sees over LCM: every controller status (kept, in order),
    the latest telemetry; commands sent with a bounded ack wait."""

    def __init__(self, url: str):
        import lcm

        from lcmtypes.command_channel import CommandClient, MessageCollector
        from lcmtypes import channels
        self.lc = lcm.LCM(url)
        self._status = MessageCollector(self.lc, channels.STATUS)
        self._tel = MessageCollector(self.lc, channels.TELEMETRY, maxlen=8)
        self.client = CommandClient(self.lc)
        self.sim_client = CommandClient(self.lc, kind="sim")
        self.sim_acks = MessageCollector(self.lc, channels.SIM_ACK)   # anyone's
        self.statuses: list = []          # every ControllerStatus received, in order
        self.holding = False              # this operator holds the lease

    def _collect(self) -> None:
        if self._status.messages:
            self.statuses += self._status.messages
            self._status.messages.clear()

    def pump(self, ms: int = 50) -> None:
        self.lc.handle_timeout(ms)
        for _ in range(1000):
            if self.lc.handle_timeout(0) <= 0:
                break
        self._collect()

    @property
    def last(self):
        return self.statuses[-1] if self.statuses else None

    @property
    def steps(self) -> int:
        tel = self._tel.messages
        return tel[-1].telemetry.steps_completed if tel else 0

    def wait(self, pred: Callable[[Any], bool], timeout_s: float, what: str):
        """The first status from now on for which ``pred`` holds."""
        end = time.monotonic() + timeout_s
        seen = len(self.statuses)
        while True:
            self._collect()
            for st in self.statuses[seen:]:
                if pred(st):
                    return st
            seen = len(self.statuses)
            rem = end - time.monotonic()
            if rem <= 0:
                last = self.last
                raise PhaseError(f"no status with {what} within {timeout_s:g} s (last: "
                                 f"{last.state if last else None} "
                                 f"{last.fault_reason if last else ''!r})")
            self.pump(int(min(rem, 0.1) * 1000) + 1)

    def wait_sim_ack(self, since: int, timeout_s: float = 10.0):
        """The first simulator ack after the first ``since`` ones."""
        end = time.monotonic() + timeout_s
        while len(self.sim_acks.messages) <= since:
            if time.monotonic() > end:
                raise PhaseError(f"no simulator ack within {timeout_s:g} s")
            self.pump(100)
        return self.sim_acks.messages[since]

    def wait_state(self, state: str, timeout_s: float = 20.0):
        return self.wait(lambda s: s.state == state, timeout_s, f"state {state}")

    def send(self, kind: str, **kw):
        """Send like an operator: the lease is taken (and kept alive by heartbeats)
        before the first command that needs it."""
        from lcmtypes.messages import OperatorCommand, OperatorCommandKind
        if kind != "estop" and not self.holding:
            ack = self.client.take(timeout_s=2.0, retries=2)
            if not ack.accepted:
                raise PhaseError(f"take refused: {ack.reason}")
            self.client.start_heartbeat(0.1)
            self.holding = True
        ack = self.client.send(OperatorCommand(OperatorCommandKind(kind), **kw), timeout_s=2.0,
                               retries=2)
        self._collect()
        return ack

    def release(self) -> None:
        """Give the lease back (the console takes it next)."""
        if self.holding:
            self.holding = False
            ack = self.client.release(timeout_s=2.0, retries=2)
            self.client.lease_id = 0
            if not ack.accepted:
                raise PhaseError(f"release refused: {ack.reason}")

    def sim_reset(self):
        from lcmtypes.messages import SimCommand, SimCommandKind
        ack = self.sim_client.send(SimCommand(SimCommandKind.RESET), timeout_s=2.0, retries=2)
        self._collect()
        return ack

    def close(self) -> None:
        self.client.close()
        self.sim_client.close()
        self.sim_acks.close()
        self._status.close()
        self._tel.close()


def _status_dict(st) -> dict:
    return {"state": st.state, "fault_reason": st.fault_reason, "t": round(st.t, 4),
            "tick": st.tick,
            "devices": [{"name": d.name, "age_ticks": d.age_ticks, "missed": d.missed}
                        for d in st.devices]}


def _ack_dict(a) -> dict:
    return {"accepted": a.accepted, "reason": a.reason, "request_id": a.request_id}
