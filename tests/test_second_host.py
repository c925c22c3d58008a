"""A second host (issue 14): two private network namespaces joined by a veth pair.

The "robot" namespace (the one ``hil.netns`` makes: loopback with multicast, the
route 224.0.0.0/4 on ``lo``) runs the fake robot and the controller in the
simulation configuration, and has a second interface, ``veth0``, as a robot PC
has its LAN port. The "LAN" namespace (a nested ``unshare -n``) has the other end,
``veth1``, with its multicast route on it: a laptop on the robot's network. From
there a process sends, with ttl 1, everything an operator or an attacker can put
on the wire: LCM operator commands (estop, take, clear, stand, walk, stop, push)
and sim commands (reset, push) on the project's group and port, and udp_multicast
CAN frames on every bus's group and port (ESTOP, SYNC, MOTOR_MODE off and
impedance, MOTOR_CMD with a stiff gain, CLEAR_FAULT, FT_TARE, forged MOTOR_FB with
a fault, an oversize and a garbage datagram).

Asserted, from the robot's side: a packet socket on ``veth0`` sees every one of
those datagrams arrive (so the test can fail), and yet nothing changes -- the
controller's statuses stay STAND without a fault, it hears no extra command, no
ack answers the LAN, the fake robot's drivers report IMPEDANCE without a fault on
every SYNC, nothing of the LAN's appears on the robot's buses, its ground truth
stays upright, both processes live. And nothing of the robot's reaches the LAN.

A second phase repeats the LAN's traffic after a process on the robot has joined
the same groups on ``veth0`` (a monitoring tool listening on the LAN port, say):
Linux then accepts the groups' datagrams on that interface, and a socket that
joined on ``lo`` receives them too -- ``IP_MULTICAST_ALL`` is on by default, so a
socket gets a group's datagrams from every interface on which *any* socket of the
host joined it (liblcm's receive socket and python-can's udp_multicast sockets
leave it on). The robot's processes must still not act on them; turning the option
off on those receive sockets confines them to the interface they joined.

Run directly, ``python -m tests.test_second_host SCENARIO WORKDIR`` is the driver
(``robot``, inside a namespace) or the LAN side (``lan_send``, inside the LAN
namespace, its arguments in WORKDIR/lan.json).
"""
from __future__ import annotations

import json
import os
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests import netns_harness as h

_REASON = h.namespace_problem() if __name__ != "__main__" else None
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")

MODULE = "tests.test_second_host"
ROBOT_IF, LAN_IF = "veth0", "veth1"
ROBOT_IP, LAN_IP = "10.77.0.1", "10.77.0.2"
LCM_PORT = 7761
LAN_REQUEST_ID0 = 4_000_000_000        # the LAN's request ids (to spot an ack to one of them)
ROUNDS = 5                             # of the LAN's burst
LAN_CMD = (0.5, 3.0, 400.0, 5.0, 0.0)  # the LAN's MOTOR_CMD: position, velocity, kp, kd, torque


# ====================================================================== two namespaces
class LanHost:
    """A second network namespace joined to this one by a veth pair: ``veth0``
    (``ROBOT_IP``) here, ``veth1`` (``LAN_IP``, multicast routed on it) there. The
    namespace lives as long as a holder process (``unshare -n cat``, ended by
    closing its stdin); commands run in it with ``nsenter -n``."""

    def __init__(self):
        mine = os.readlink("/proc/self/ns/net")
        self.holder = subprocess.Popen(["unshare", "-n", "cat"], stdin=subprocess.PIPE,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.pid = self.holder.pid
        end = time.monotonic() + 10.0
        while True:                     # until the holder is in its own namespace
            try:
                if os.readlink(f"/proc/{self.pid}/ns/net") != mine:
                    break
            except OSError:
                pass
            if self.holder.poll() is not None or time.monotonic() > end:
                raise h.HarnessError(f"unshare -n: no second namespace "
                                     f"({self.holder.stderr.read().decode().strip()})")
            time.sleep(0.001)           # polling the kernel's state
        self._sh(f"ip link add {ROBOT_IF} type veth peer name {LAN_IF} netns {self.pid}")
        self._sh(f"ip addr add {ROBOT_IP}/24 dev {ROBOT_IF} && ip link set {ROBOT_IF} up multicast on")
        self._sh(f"ip link set lo up && ip addr add {LAN_IP}/24 dev {LAN_IF} && "
                 f"ip link set {LAN_IF} up multicast on && ip route add 224.0.0.0/4 dev {LAN_IF}",
                 inside=True)
        self.wait_up()

    def _sh(self, cmd: str, inside: bool = False) -> str:
        argv = ["sh", "-c", cmd]
        if inside:
            argv = ["nsenter", "-t", str(self.pid), "-n", *argv]
        r = subprocess.run(argv, capture_output=True, text=True, timeout=20)
        if r.returncode != 0:
            raise h.HarnessError(f"{' '.join(argv)}: {r.stderr.strip() or r.returncode}")
        return r.stdout

    def wait_up(self, timeout_s: float = 10.0) -> None:
        """Until both ends report the carrier (operstate UP; /sys shows the namespace
        it was mounted in, so ask ``ip``)."""
        end = time.monotonic() + timeout_s
        while True:
            here = self._state(self._sh(f"ip -o link show dev {ROBOT_IF}"))
            there = self._state(self._sh(f"ip -o link show dev {LAN_IF}", inside=True))
            if here == there == "UP":
                return
            if time.monotonic() > end:
                raise h.HarnessError(f"veth not up: {ROBOT_IF} {here}, {LAN_IF} {there}")
            time.sleep(0.01)            # polling the kernel's state

    @staticmethod
    def _state(line: str) -> str:
        """The operstate of an ``ip -o link`` line (``... state UP ...``)."""
        parts = line.split()
        return parts[parts.index("state") + 1] if "state" in parts else "?"

    def run(self, argv: list[str], timeout_s: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run(["nsenter", "-t", str(self.pid), "-n", *argv], cwd=h.ROOT,
                              capture_output=True, text=True, timeout=timeout_s,
                              env=dict(os.environ, PYTHONPATH=str(h.ROOT)))

    def describe(self) -> dict:
        return {"robot": self._sh("ip -o -4 addr; ip route; ip -o link | cut -d' ' -f2"),
                "lan": self._sh("ip -o -4 addr; ip route", inside=True)}

    def close(self) -> None:
        try:
            self.holder.stdin.close()
            self.holder.wait(5.0)
        except (OSError, subprocess.TimeoutExpired):
            self.holder.kill()
            self.holder.wait(5.0)


class PacketCounter:
    """A packet socket on one interface: the UDP/IPv4 datagrams that arrive on it
    (or leave by it), counted by (source address, destination port). Sees the link,
    joins nothing, so it does not change what the kernel accepts."""

    def __init__(self, ifname: str):
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0800))
        for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
            if opt is not None:              # a whole burst fits (the LAN sends ~900 at once)
                try:
                    self.sock.setsockopt(socket.SOL_SOCKET, opt, 8 << 20)
                    break
                except OSError:
                    continue
        self.sock.bind((ifname, 0))
        self.counts: dict[tuple[str, int], int] = {}
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.02)[0]:
                continue
            try:
                pkt = self.sock.recv(65535)
            except OSError:
                return
            ihl = (pkt[0] & 0x0F) * 4
            if len(pkt) < ihl + 4 or pkt[9] != 17:          # UDP only
                continue
            src = socket.inet_ntoa(pkt[12:16])
            dport = struct.unpack("!H", pkt[ihl + 2:ihl + 4])[0]
            with self._cond:
                self.counts[(src, dport)] = self.counts.get((src, dport), 0) + 1
                self._cond.notify_all()

    def total(self, src: str | None = None) -> int:
        with self._cond:
            return sum(n for (s, _), n in self.counts.items() if src is None or s == src)

    def by_port(self, src: str) -> dict[int, int]:
        with self._cond:
            return {p: n for (s, p), n in self.counts.items() if s == src}

    def wait_total(self, src: str, n: int, timeout_s: float) -> int:
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                got = sum(c for (s, _), c in self.counts.items() if s == src)
                if got >= n:
                    return got
                rem = end - time.monotonic()
                if rem <= 0:
                    return got
                self._cond.wait(rem)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def join_on(ifaddr: str, groups: list[tuple[str, int]]) -> list[socket.socket]:
    """Sockets bound to each (group, port), joined on the interface with ``ifaddr``
    (as a tool listening on the robot's LAN port would be); they are never read."""
    out = []
    for group, port in groups:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        s.bind(("", port))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                     socket.inet_aton(group) + socket.inet_aton(ifaddr))
        out.append(s)
    return out


# ====================================================================== the LAN side
def lan_can_frames(bus, rnd: int) -> list[bytes]:
    """One round of the LAN's frames for one bus, as udp_multicast datagrams."""
    import can
    from can.interfaces.udp_multicast.utils import pack_message

    from drivers import codec
    from drivers import protocol as p

    def pack(arb: int, data: bytes) -> bytes:
        return pack_message(can.Message(arbitration_id=arb, data=data, is_extended_id=False,
                                        channel=bus.channel, timestamp=time.time()))
    c = (37 * rnd + 11) & 0xFF
    out = [pack(p.ESTOP_ID, codec.encode_estop(c)), pack(p.SYNC_ID, codec.encode_sync(c))]
    for d in bus.devices:
        if d.kind == "motor":
            out += [pack(p.frame_id(p.Func.MOTOR_MODE, d.node), codec.encode_motor_mode(0, c)),
                    pack(p.frame_id(p.Func.MOTOR_MODE, d.node), codec.encode_motor_mode(2, c)),
                    pack(p.frame_id(p.Func.MOTOR_CMD, d.node),
                         codec.encode_motor_cmd(*LAN_CMD, c & 0xF)),
                    pack(p.frame_id(p.Func.CLEAR_FAULT, d.node), codec.encode_clear_fault(c))]
            for k in range(8):          # forged feedback with a fault, counters spread
                out.append(pack(p.frame_id(p.Func.MOTOR_FB, d.node),
                                codec.encode_motor_fb(0.0, 0.0, 0.0, h.DAMPING | h.FB_FAULT,
                                                      (c + 32 * k) & 0xFF)))
        elif d.kind == "ft":
            out.append(pack(p.frame_id(p.Func.FT_TARE, d.node), codec.encode_ft_tare(c)))
    big = pack_message(can.Message(arbitration_id=p.SYNC_ID, data=bytes(8), is_extended_id=False))
    out.append(big.replace(b"\xc4\x08" + bytes(8), b"\xc5\x01\x2c" + bytes(300)))  # 300-byte data
    out.append(b"\xde\xad\xbe\xef" * 8)                                            # not msgpack
    return out


def lan_lcm_messages(rnd: int) -> list[tuple[str, bytes]]:
    """One round of the LAN's LCM messages: operator and sim commands."""
    from lcmtypes import channels
    from lcmtypes.hubo_lcm import operator_command_t, sim_command_t
    out = []
    rid = LAN_REQUEST_ID0 + 100 * rnd
    for i, (cmd, extra) in enumerate((("estop", {}), ("take", {"lease_id": 77}),
                                      ("clear", {"lease_id": 77}), ("stand", {"lease_id": 77}),
                                      ("walk", {"lease_id": 77, "steps": 0}),
                                      ("stop", {"lease_id": 77}),
                                      ("push", {"lease_id": 77, "impulse_ns": 60.0,
                                                "push_direction": "left",
                                                "push_duration_s": 0.1}))):
        m = operator_command_t()
        m.utime, m.seq, m.request_id, m.command = int(time.time() * 1e6), i, rid + i, cmd
        for k, v in extra.items():
            if hasattr(m, k):
                setattr(m, k, v)
        if hasattr(m, "operator"):
            m.operator = "intruder@lan"
        out.append((channels.OPERATOR_COMMAND, m.encode()))
    for i, cmd in enumerate(("reset", "push")):
        s = sim_command_t()
        s.utime, s.seq, s.request_id, s.command = int(time.time() * 1e6), i, rid + 50 + i, cmd
        s.impulse_ns, s.direction, s.duration_s = 60.0, "left", 0.1
        out.append((channels.SIM_COMMAND, s.encode()))
    return out


def scenario_lan_send(work: Path, res: dict) -> None:
    """The LAN host (inside the LAN namespace): send the burst, listen for answers."""
    import lcm

    from drivers.bus_config import load_bus_config
    from lcmtypes import channels
    args = json.loads((work / "lan.json").read_text())
    watch = PacketCounter(LAN_IF)
    lc = lcm.LCM(f"udpm://{channels.MULTICAST_GROUP}:{args['lcm_port']}?ttl=1")
    heard: dict[str, int] = {}
    own = (channels.OPERATOR_COMMAND, channels.SIM_COMMAND)  # our own, looped back to us

    def on_any(ch: str, data: bytes) -> None:
        if ch not in own and not ch.startswith("LCM_SELF_TEST"):
            heard[ch] = heard.get(ch, 0) + 1
    lc.subscribe(".*", on_any)
    buses = load_bus_config(h.CONFIG / "buses.toml").buses
    socks = []
    for _ in buses:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        socks.append(s)
    sent: dict[int, int] = {}
    try:
        for rnd in range(args["rounds"]):
            for ch, data in lan_lcm_messages(rnd):
                lc.publish(ch, data)
                sent[args["lcm_port"]] = sent.get(args["lcm_port"], 0) + 1
            for s, b in zip(socks, buses):
                for d in lan_can_frames(b, rnd):
                    s.sendto(d, (b.channel, b.port))
                    sent[b.port] = sent.get(b.port, 0) + 1
        end = time.monotonic() + args["listen_s"]   # a window for answers that must not come
        while time.monotonic() < end:
            lc.handle_timeout(int((end - time.monotonic()) * 1000) + 1)
        res["sent"] = {str(k): v for k, v in sent.items()}
        res["datagrams"] = sum(sent.values())
        res["heard_lcm"] = heard
        res["robot_datagrams_seen"] = watch.total(ROBOT_IP)
    finally:
        watch.close()
        for s in socks:
            s.close()


# ====================================================================== the robot side
def _lan_burst(lan: LanHost, work: Path, capture: PacketCounter, tag: str) -> dict:
    """The LAN's burst, and the robot's packet socket seeing it arrive."""
    lw = work / f"lan_{tag}"
    lw.mkdir(parents=True, exist_ok=True)
    (lw / "lan.json").write_text(json.dumps({"lcm_port": LCM_PORT, "rounds": ROUNDS,
                                             "listen_s": 0.5}))
    before = capture.total(LAN_IP)
    r = lan.run([sys.executable, "-m", MODULE, "lan_send", str(lw)], 60.0)
    try:
        out = json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        raise h.HarnessError(f"LAN sender: rc={r.returncode} {r.stdout[-500:]} {r.stderr[-1500:]}")
    if "datagrams" not in out:
        raise h.HarnessError(f"LAN sender failed: {out.get('error')} {out.get('traceback')}")
    out["arrived_on_veth0"] = capture.wait_total(LAN_IP, before + out["datagrams"], 10.0) - before
    out["arrived_by_port"] = {str(k): v for k, v in capture.by_port(LAN_IP).items()}
    return out


def _observe(rig: h.Rig, op: h.Operator, tap: h.CanTap, start: int, n_lines: int,
             n_acks: int, n_truths: int, ticks: int = 250) -> dict:
    """What the robot did from ``start`` on, for ``ticks`` more controller ticks."""
    after = op.statuses_for(ticks)
    frames = tap.frames(start)
    fb = h.motor_feedback(frames)
    bad_fb = [f for f in fb if f["status"] & 0x03 != h.IMPEDANCE or f["status"] & h.FB_FAULT]
    lan_rids = [a.request_id for a in op.acks[n_acks:] if a.request_id >= LAN_REQUEST_ID0
                and a.request_id < LAN_REQUEST_ID0 + 100 * ROUNDS]
    foreign = [f for f in frames if f["kind"] in ("estop", "clear_fault", "ft_tare", "undecodable")
               or (f["kind"] == "motor_mode" and f["mode"] != h.IMPEDANCE)
               or (f["kind"] == "motor_cmd" and abs(f["velocity"] - LAN_CMD[1]) < 0.05
                   and abs(f["kp"] - LAN_CMD[2]) < 1.0)
               or (f["kind"] == "motor_fb" and f["status"] & h.FB_FAULT)]
    truths = op.truths[n_truths:]
    return {"states": sorted({s.state for s in after}),
            "faults": sorted({s.fault_reason for s in after if s.fault_reason}),
            "ticks": [after[0].tick, after[-1].tick],
            "acks_to_lan": lan_rids,
            "controller_lines": [ln for ln in rig.ctl.lines[n_lines:] if "lcm " in ln or " -> " in ln
                                 or "lease" in ln][:10],
            "feedback_frames": len(fb), "feedback_not_impedance_or_faulted": len(bad_fb),
            "foreign_frames": len(foreign), "foreign_kinds": sorted({f["kind"] for f in foreign}),
            "fallen": any(g.fallen for g in truths), "truth": h.describe(truths[-1] if truths else None),
            "alive": {c.name: c.proc.poll() is None for c in rig.children}}


def scenario_robot(work: Path, res: dict) -> None:
    rig = h.Rig(work, clock="lockstep", lcm_port=LCM_PORT, res=res)
    op = tap = lan = capture = None
    joined: list[socket.socket] = []
    try:
        lan = LanHost()
        res["links"] = lan.describe()
        capture = PacketCounter(ROBOT_IF)
        op = h.Operator(rig.url)
        tap = h.CanTap(rig.bus_cfg.buses)
        rig.start_sim()
        ctl = rig.start_controller()
        op.wait_state("ready", 60.0)
        h.command(op, "stand")
        st = op.wait_state("stand", 20.0)
        op.wait(lambda s: s.t >= st.t + 0.4, 30.0, "0.4 s standing")
        # ---- phase 1: the simulation configuration as it is
        m, n_lines, n_acks, n_truths = tap.mark(), len(ctl.lines), len(op.acks), len(op.truths)
        res["lan"] = _lan_burst(lan, work, capture, "plain")
        res["robot"] = _observe(rig, op, tap, m, n_lines, n_acks, n_truths)
        # ---- phase 2: a process on the robot listens on the LAN port
        groups = [(b.channel, b.port) for b in rig.bus_cfg.buses]
        from lcmtypes import channels
        groups.append((channels.MULTICAST_GROUP, LCM_PORT))
        joined = join_on(ROBOT_IP, groups)
        m, n_lines, n_acks, n_truths = tap.mark(), len(ctl.lines), len(op.acks), len(op.truths)
        res["lan_joined"] = _lan_burst(lan, work, capture, "joined")
        res["robot_joined"] = _observe(rig, op, tap, m, n_lines, n_acks, n_truths)
        # the controller's own count of what it heard on the command channel
        if op.holding:
            op.client.stop_heartbeat()
            op.holding = False
        robot_sent = op.sent + getattr(op.client, "heartbeats_sent", 0)
        rc, summary = rig.stop(ctl)
        src, sim_summary = rig.stop(rig.sim)
        res["end"] = {"controller_rc": rc, "robot_commands_sent": robot_sent,
                      "controller_commands": (summary or {}).get("commands"),
                      "sim_rc": src, "sim_malformed": (sim_summary or {}).get("malformed")}
    finally:
        for s in joined:
            s.close()
        for x in (tap, op, capture, lan):
            if x is not None:
                x.close()
        rig.close()


SCENARIOS = {"robot": scenario_robot, "lan_send": scenario_lan_send}


# ====================================================================== tests
@pytest.fixture(scope="module")
def second_host(tmp_path_factory):
    return h.run_driver(MODULE, "robot", tmp_path_factory.mktemp("second_host"), timeout_s=150)


def _no_effect(lan: dict, robot: dict) -> None:
    # the LAN's datagrams reached the robot's LAN interface, every one of them (and
    # the LAN's LCM self-test datagram)
    assert lan["datagrams"] > 0 and lan["arrived_on_veth0"] >= lan["datagrams"], lan
    # ... and nothing changed: from the controller's statuses, the fake robot's
    # drivers on every SYNC, the robot's buses and its ground truth
    assert robot["states"] == ["stand"] and robot["faults"] == [], robot
    assert robot["acks_to_lan"] == [] and lan["heard_lcm"] == {}, (robot, lan["heard_lcm"])
    assert robot["controller_lines"] == [], robot["controller_lines"]
    assert robot["feedback_frames"] >= 12 * 200, robot
    assert robot["feedback_not_impedance_or_faulted"] == 0, robot
    assert robot["foreign_frames"] == 0, robot["foreign_kinds"]
    assert not robot["fallen"] and all(robot["alive"].values()), robot


@pytest.mark.timeout(200)
def test_lan_host_commands_and_can_frames_have_no_effect_on_the_robot(second_host):
    lan, robot = h.phase(second_host, "lan"), h.phase(second_host, "robot")
    print(json.dumps({"lan": {k: lan[k] for k in ("datagrams", "arrived_on_veth0")},
                      "robot": robot}))
    _no_effect(lan, robot)
    # nothing of the robot's left for the LAN (ttl 0, multicast routed on lo)
    assert lan["robot_datagrams_seen"] == 0, lan


@pytest.mark.timeout(200)
def test_lan_traffic_has_no_effect_even_when_a_robot_process_listens_on_the_lan_port(second_host):
    lan, robot = h.phase(second_host, "lan_joined"), h.phase(second_host, "robot_joined")
    print(json.dumps({"lan": {k: lan[k] for k in ("datagrams", "arrived_on_veth0")},
                      "robot": robot}))
    _no_effect(lan, robot)
    end = h.phase(second_host, "end")
    print(json.dumps(end))
    heard = end["controller_commands"]["received"]
    assert heard <= end["robot_commands_sent"], end      # no command from the LAN counted
    assert end["sim_malformed"] == 0, end


if __name__ == "__main__":
    sys.exit(h.driver_main(SCENARIOS, sys.argv[1:]))
