"""Shared machinery of the cross-process fault tests (``tests/test_faults_netns.py``,
``tests/test_second_host.py``): the fake robot (``hil sim``) and the controller
(``hil controller``) as separate processes inside a private network namespace, an
operator on LCM, and a tap on every CAN bus.

Two halves:

- pytest side: :func:`run_driver` runs ``python -m MODULE SCENARIO WORKDIR`` inside
  a fresh namespace (``hil.netns.wrap``: its own ports, nothing leaves the machine)
  and returns the JSON object of its last stdout line; :func:`phase` fails the test
  with the scenario's error and the processes' last lines when a phase is missing.
- driver side (inside the namespace): :class:`Rig` starts, signals and restarts the
  processes; :class:`Operator` is what an operator sees on LCM (every status, the
  fake robot's ground truth, every ack) and :func:`command` sends the operator's
  commands; :class:`CanTap` records every datagram on every bus and can send SYNCs
  of its own. The emulated drivers answer only on SYNC, so once the
  controller is gone, a SYNC from the tap is the only way to hear what state the
  fake robot's drivers are in; in lock-step each such SYNC is also one control
  period of the fake robot's clock (its watchdog counts those periods).

The outcome of a test is read from the fake robot -- its ground truth on LCM, its
drivers' own feedback frames on the wire, its stdout -- not from the controller's
belief. Every wait is for a condition and bounded; every child process is killed
with its process group when a scenario ends, however it ends.
"""
from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
PERIOD_S = 0.002                  # 500 Hz: loop.rate_hz of config/controller_process.toml
DAMPING, IMPEDANCE = 1, 2         # JointMode on the wire (low two bits of MOTOR_FB status)
FB_FAULT, FB_TIMEOUT = 0x04, 0x08  # drivers.protocol.FbStatus
SIM_FIFO = 70                     # real time: the fake robot's SCHED_FIFO priority (hil run's)


class HarnessError(RuntimeError):
    """A scenario step that did not happen (within its bound)."""


# ====================================================================== pytest side
def namespace_problem() -> str | None:
    """None if a private network namespace can be made here, else why not."""
    from hil import netns
    return netns.unavailable_reason()


def run_driver(module: str, scenario: str, work: Path, timeout_s: float) -> dict:
    """Run ``python -m module scenario work`` in a fresh private namespace; its
    last stdout line (JSON) as a dict. Killed with its process group on timeout."""
    import pytest

    from hil import netns
    work.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", module, scenario, str(work)]
    proc = subprocess.Popen(netns.wrap(argv), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{module} {scenario} did not finish within {timeout_s:g} s\n"
                    f"{out[-3000:]}\n{err[-3000:]}")
    lines = out.strip().splitlines()
    try:
        res = json.loads(lines[-1])
    except (IndexError, ValueError):
        pytest.fail(f"{module} {scenario}: rc={proc.returncode}, no JSON result\n"
                    f"{out[-3000:]}\n{err[-3000:]}")
    (work / "result.json").write_text(json.dumps(res, indent=1, default=str))
    return res


def phase(res: dict, name: str) -> Any:
    """The scenario's record of phase ``name``; fails the test if it never got there."""
    import pytest
    if name not in res:
        pytest.fail(f"the scenario did not reach {name!r}: {res.get('error')}\n"
                    + "\n".join(f"{k}: {v}" for k, v in res.get("tails", {}).items()))
    return res[name]


def driver_main(scenarios: dict[str, Callable[[Path, dict], None]], argv: list[str]) -> int:
    """Entry of a driver module: run one scenario, print what it recorded as JSON
    (also what it recorded before an error, and the error)."""
    if len(argv) != 2 or argv[0] not in scenarios:
        print(f"usage: python -m MODULE {{{','.join(scenarios)}}} WORKDIR", file=sys.stderr)
        return 2
    from hil import netns
    res: dict[str, Any] = {"scenario": argv[0]}
    t0 = time.monotonic()
    try:
        if not netns.inside():
            raise HarnessError("a driver runs inside hil.netns (HIL_NETNS=1)")
        scenarios[argv[0]](Path(argv[1]), res)
        res["ok"] = True
    except Exception as e:  # noqa: BLE001 - reported to the test, with what was seen
        res["error"] = f"{type(e).__name__}: {e}"
        res["traceback"] = traceback.format_exc()[-3000:]
    res["wall_s"] = round(time.monotonic() - t0, 2)
    print(json.dumps(res, separators=(",", ":"), default=str), flush=True)
    return 0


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
        f.update(d.value._asdict())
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
        return self.wait(answered, start, timeout_s, f"answer of every driver to SYNC {counter}")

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


# ====================================================================== operator
class Operator:
    """What an operator sees over LCM: every controller status and every ground
    truth of the fake robot (kept, in order), every ack on the command channel
    (anyone's), the latest telemetry; commands with a bounded ack wait."""

    def __init__(self, url: str):
        import lcm

        from lcmtypes.command_channel import CommandClient, MessageCollector
        from lcmtypes import channels
        self.lc = lcm.LCM(url)
        self._status = MessageCollector(self.lc, channels.STATUS)
        self._truth = MessageCollector(self.lc, channels.GROUND_TRUTH)
        self._tel = MessageCollector(self.lc, channels.TELEMETRY, maxlen=8)
        self._acks = MessageCollector(self.lc, channels.OPERATOR_ACK)
        self.client = CommandClient(self.lc)
        self.sim_client = CommandClient(self.lc, kind="sim")
        self.statuses: list = []
        self.truths: list = []
        self.acks: list = []
        self.sent = 0                       # operator commands sent (each once acked)
        self.holding = False                # holds the operator lease (heartbeat running)

    def _collect(self) -> None:
        for col, sink in ((self._status, self.statuses), (self._truth, self.truths),
                          (self._acks, self.acks)):
            if col.messages:
                sink += col.messages
                col.messages.clear()

    def pump(self, ms: int = 50) -> None:
        self.lc.handle_timeout(max(0, ms))
        for _ in range(2000):
            if self.lc.handle_timeout(0) <= 0:
                break
        self._collect()

    @property
    def last(self):
        self._collect()
        return self.statuses[-1] if self.statuses else None

    @property
    def steps(self) -> int:
        tel = self._tel.messages
        return tel[-1].telemetry.steps_completed if tel else 0

    def wait(self, pred: Callable[[Any], bool], timeout_s: float, what: str):
        """The first status from now on for which ``pred`` holds."""
        return self._wait(self.statuses, pred, timeout_s, what, "status")

    def wait_truth(self, pred: Callable[[Any], bool], timeout_s: float, what: str):
        """The first ground truth of the fake robot from now on for which ``pred`` holds."""
        return self._wait(self.truths, pred, timeout_s, what, "ground truth")

    def _wait(self, sink: list, pred, timeout_s: float, what: str, kind: str):
        self._collect()
        seen = len(sink)
        end = time.monotonic() + timeout_s
        while True:
            self._collect()
            for m in sink[seen:]:
                if pred(m):
                    return m
            seen = len(sink)
            rem = end - time.monotonic()
            if rem <= 0:
                last = sink[-1] if sink else None
                raise HarnessError(f"no {kind} with {what} within {timeout_s:g} s (last: "
                                   f"{describe(last)})")
            self.pump(int(min(rem, 0.1) * 1000) + 1)

    def wait_state(self, state: str, timeout_s: float = 20.0):
        return self.wait(lambda s: s.state == state, timeout_s, f"state {state}")

    def statuses_for(self, ticks: int, timeout_s: float = 30.0) -> list:
        """Every status from now until one ``ticks`` controller ticks later."""
        self._collect()
        n0 = len(self.statuses)
        first = self.wait(lambda s: True, timeout_s, "any status")
        self.wait(lambda s: s.tick >= first.tick + ticks, timeout_s, f"{ticks} more ticks")
        return self.statuses[n0:]

    def sim_reset(self):
        from lcmtypes.messages import SimCommand, SimCommandKind
        ack = self.sim_client.send(SimCommand(SimCommandKind.RESET), timeout_s=2.0, retries=2)
        self._collect()
        return ack

    def close(self) -> None:
        if self.holding:
            self.client.stop_heartbeat()
        for c in (self.client, self.sim_client, self._status, self._truth, self._tel,
                  self._acks):
            c.close()


def command(op: Operator, kind: str, *, must: bool = True, **kw):
    """Send an operator command that needs control of the robot (stand, walk, stop,
    clear, push) and return its ack (``must``: a refusal raises, with the reason).

    The one place that knows how an operator gets control: with the operator lease
    (a client with ``take``) the lease is taken first and kept alive by a heartbeat
    thread; a command refused because the lease lapsed (the controller was stopped,
    say) takes it again and is sent once more, as an operator at the console would."""
    from lcmtypes.messages import OperatorCommand, OperatorCommandKind
    client = op.client
    leased = hasattr(client, "take")
    if leased and not op.holding:
        _take(op)

    def send():
        a = client.send(OperatorCommand(OperatorCommandKind(kind), **kw), timeout_s=2.0,
                        retries=2)
        op.sent += 1
        return a
    ack = send()
    if leased and not ack.accepted and "lease" in ack.reason:
        _take(op)
        ack = send()
    op.pump(0)
    if must and not ack.accepted:
        raise HarnessError(f"{kind} refused: {ack.reason}")
    return ack


def _take(op: Operator) -> None:
    a = op.client.take(timeout_s=2.0, retries=2)
    op.sent += 1
    if not a.accepted:
        raise HarnessError(f"operator lease refused: {a.reason}")
    if not op.holding:
        op.client.start_heartbeat(0.1)
        op.holding = True


def describe(m) -> Any:
    """A compact dict of a status or ground truth (for results and messages)."""
    if m is None:
        return None
    if hasattr(m, "fault_reason"):
        return {"state": m.state, "fault_reason": m.fault_reason, "t": round(m.t, 4),
                "tick": m.tick,
                "max_age_ticks": max((d.age_ticks for d in m.devices), default=0)}
    if hasattr(m, "sim_time"):
        return {"sim_time": round(m.sim_time, 4), "com_z": round(float(m.com[2]), 4),
                "fallen": bool(m.fallen)}
    return str(m)


def ack_dict(a) -> dict:
    return {"accepted": a.accepted, "reason": a.reason, "request_id": a.request_id}


# ====================================================================== processes
class Rig:
    """The fake robot and the controller of one scenario (same LCM URL, the
    simulation's bus configuration), started, signalled, killed and restarted.

    ``clock``: lockstep or realtime, for both. The fake robot runs the MuJoCo robot
    with its LCM bridge (ground truth, sim commands) on the gantry until the motors
    are enabled, as ``hil run`` does. Real time: with ``rt`` as ``hil run`` sets it
    up (the controller's own real-time set-up; the fake robot on CPU 0 with
    SCHED_FIFO), else ``--no-rt`` and no placement. On this shared two-core machine,
    without ``rt`` the fake robot missed enough SYNCs that the controller faulted on
    stale devices before any fault was injected."""

    def __init__(self, work: Path, *, clock: str = "lockstep", lcm_port: int = 7667,
                 idle_timeout_s: float = 60.0, res: dict | None = None, rt: bool = False):
        from drivers.bus_config import load_bus_config
        import tomli_w

        from hil.hil_run_children import child_env
        from hil.hil_run_config import sim_config
        from lcmtypes import channels
        self.work = work
        work.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        self.rt = rt
        self.url = channels.udpm_url(lcm_port)
        self.env = child_env(self.url)
        self.bus_cfg = load_bus_config(CONFIG / "buses.toml")
        self.sim_path = work / "sim.toml"
        self.sim_path.write_text(tomli_w.dumps(sim_config(self.url, clock, idle_timeout_s)))
        self.res = res if res is not None else {}
        self.sims: list = []            # every fake robot started (restarts append)
        self.ctl = None
        self.children: list = []

    @property
    def sim(self):
        return self.sims[-1] if self.sims else None

    def _spawn(self, name: str, argv: list[str]):
        from hil.hil_run_children import spawn
        sim_rt = self.rt and name.startswith("sim")     # as hil run places the fake robot
        c = spawn(name, argv, self.env, False, cpu=0 if sim_rt else None,
                   fifo=SIM_FIFO if sim_rt else 0)
        self.res.setdefault("sched", {})[name] = c.notes
        self.children.append(c)
        return c

    def start_sim(self, timeout_s: float = 60.0):
        c = self._spawn(f"sim{len(self.sims) + 1}",
                        [sys.executable, "-m", "sim_target.hil_sim", "--config", str(self.sim_path)])
        self.sims.append(c)
        c.wait_line("hil sim: ready", timeout_s)
        return c

    def start_controller(self, extra: tuple[str, ...] = (), timeout_s: float = 60.0):
        argv = [sys.executable, "-m", "hil.controller_process", "--config",
                str(CONFIG / "controller_process.toml"), "--clock", self.clock, "--lcm-url", self.url]
        if self.clock == "realtime" and not self.rt:
            argv.append("--no-rt")
        self.ctl = self._spawn("controller", argv + list(extra))
        self.ctl.wait_line("hil controller: ready", timeout_s)
        return self.ctl

    @staticmethod
    def signal(child, sig: int) -> None:
        """``sig`` to that child process (only it: SIGSTOP/SIGCONT, SIGKILL)."""
        os.kill(child.proc.pid, sig)

    @staticmethod
    def reap(child, timeout_s: float = 10.0) -> int:
        return child.proc.wait(timeout_s)

    def stop(self, child, timeout_s: float = 15.0) -> tuple[int | None, dict | None]:
        """SIGTERM (SIGKILL after ``timeout_s``); exit status and last JSON line."""
        rc = child.stop(signal.SIGTERM, timeout_s)
        return rc, child.last_json()

    def tails(self) -> dict[str, str]:
        return {c.name: c.tail(12) for c in self.children}

    def close(self) -> None:
        for c in self.children:
            if c.proc.poll() is None:
                try:
                    os.kill(c.proc.pid, signal.SIGCONT)   # a stopped child dies on SIGKILL
                except ProcessLookupError:                # too, but may hold its group
                    pass
                c.kill()
            try:
                (self.work / f"{c.name}.out").write_text("\n".join(c.lines + ["--- stderr"] + c.err)
                                                         + "\n")
            except OSError:
                pass
        self.res["tails"] = self.tails()


def ticks_of(period_s: float, seconds: float) -> int:
    return math.ceil(seconds / period_s - 1e-9)
