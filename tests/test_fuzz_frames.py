"""Fuzzing the receive paths (hypothesis, derandomized): random and mutated frames
into the host's (``RobotBus._handle`` behind the transport check), the udp_multicast
transport's (``UdpMulticastIO.recv``, fed through a datagram socket pair: the real
``recv`` and msgpack path, no network) and the devices' (``CanEmulator.poll`` ->
``_on_frame``, lock-step, the fake plant behind it).

Each hypothesis example is a batch: a seed and a mix drawn by hypothesis, frames
built from it by a seeded generator (valid protocol frames with random values and
counters -- the current ones, old ones, random ones -- then mutated: bit flips,
truncation, extension, other ids, other flags; error frames, extended ids, CAN FD
lengths; plain random bytes), plus a few frames drawn by hypothesis itself.

Properties: nothing raises; every frame lands in exactly one counter (a reason for a
drop, or taken); the transport returns only frames python-can's own checks accept,
byte for byte what python-can decodes; the fake robot hands the plant only commands
within the codec's limits (finite, mode OFF / DAMPING / IMPEDANCE) and steps at most
once per SYNC it was sent. The frame counts are printed and asserted (>= 100,000 in
total over the three tests).
"""
from __future__ import annotations

import math
import random
import socket
import uuid

import can
import msgpack
import numpy as np
from can.interfaces.udp_multicast.utils import pack_message, unpack_message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import codec
from drivers import frame
from drivers import protocol as p
from drivers.factory import close_buses, open_buses
from drivers.robot_bus import RobotBus
from drivers.udp_multicast_io import MAX_DATAGRAM, UdpMulticastIO
from robot.types import JointMode
from sim_target.can_emulator import CanEmulator, EmulatorConfig
from tests.test_can_fakeplant import FakePlant
from tests.test_can_robot_bus import base_config

COUNTS: dict[str, int] = {}
MINIMUM = {"host": 40_000, "udp": 40_000, "device": 40_000}     # >= 100,000 in total
BATCH = 400
FUZZ = settings(max_examples=100, derandomize=True, deadline=None, database=None,
                suppress_health_check=list(HealthCheck))

FB_FRAMES = [f for f in p.FRAMES if f.sender == "device"]
CMD_FRAMES = [f for f in p.FRAMES if f.sender == "host"]
NODES = sorted({*p.MOTOR_NODES.values(), *p.FT_NODES.values(), *p.IMU_NODES.values()})
WEIRD = [-1, 1 << 64, (1 << 64) - 1, 1 << 29, 0x800, 1.5, float("nan"), "s", b"xx", None, [],
         {}, True, False, bytes(300), bytes(9), bytes(65), "data"]


def _count(name: str, n: int) -> None:
    COUNTS[name] = COUNTS.get(name, 0) + n


def _report(name: str) -> None:
    total = sum(COUNTS.values())
    from tests.conftest import record_figure
    record_figure(f"fuzz {name}: {COUNTS[name]} frames (all fuzz tests so far: {total})")
    assert COUNTS[name] >= MINIMUM[name], COUNTS


def random_payload(r: random.Random, spec: p.FrameSpec, counter: int) -> bytes:
    """A frame of ``spec`` with random raw field values and ``counter``."""
    raw = 0
    for f in spec.fields:
        v = counter if f.name == "counter" else r.getrandbits(f.length)
        raw |= (v & ((1 << f.length) - 1)) << f.start
    return raw.to_bytes(8, "little")[:spec.dlc]


def mutate(r: random.Random, arb: int, data: bytes, flags: int) -> tuple[int, bytes, int]:
    k = r.random()
    if k < 0.15 and data:                               # flip one bit
        i = r.randrange(len(data) * 8)
        b = bytearray(data)
        b[i // 8] ^= 1 << (i % 8)
        data = bytes(b)
    elif k < 0.25:                                      # truncate / extend
        data = data[:r.randrange(len(data) + 1)] if r.random() < 0.5 else \
            data + bytes(r.getrandbits(8) for _ in range(r.randrange(1, 60)))
    elif k < 0.35:                                      # another id nearby or anywhere
        arb = arb ^ (1 << r.randrange(11)) if r.random() < 0.5 else r.randrange(-5, 1 << 30)
    elif k < 0.45:                                      # other flags
        flags = r.randrange(16)
    return arb, data, flags


def candidate(r: random.Random, counter: int, feedback: bool) -> tuple[int, bytes, int]:
    """(id, data, F_* flags) of one fuzz frame, before the transport check."""
    k = r.random()
    if k < 0.55:
        spec = r.choice(FB_FRAMES if feedback else CMD_FRAMES)
        node = r.choice(NODES) if r.random() < 0.9 else r.randrange(128)
        arb = (p.SYNC_ID if spec.kind == "sync" else p.ESTOP_ID if spec.kind == "estop"
               else p.frame_id(spec.func, node))
        c = r.choice((counter, counter, counter - 1, counter + 1, r.randrange(256))) & 0xFF
        data = random_payload(r, spec, c if spec.kind != "motor_cmd" else c & 0xF)
        if spec.kind in ("estop", "clear_fault", "ft_tare") and r.random() < 0.7:
            key = {"estop": p.ESTOP_KEY, "clear_fault": p.CLEAR_FAULT_KEY,
                   "ft_tare": p.TARE_KEY}[spec.kind]
            data = bytes([key]) + data[1:]
        fr = (arb, data, 0)
    elif k < 0.7:
        fr = (r.randrange(0x800), bytes(r.getrandbits(8) for _ in range(r.randrange(9))), 0)
    elif k < 0.8:
        fr = (r.randrange(1 << 29), bytes(r.getrandbits(8) for _ in range(r.randrange(9))),
              frame.F_ERROR)
    elif k < 0.87:
        fr = (r.randrange(1 << 29), bytes(r.getrandbits(8) for _ in range(r.randrange(9))),
              frame.F_EXTENDED)
    else:
        n = r.choice(sorted(frame.FD_LENGTHS) + [9, 13, 63, 65])
        fr = (r.randrange(0x800), bytes(n), frame.F_FD)
    if r.random() < 0.5:
        fr = mutate(r, *fr)
    return fr


def transport_checked(arb, data, flags) -> tuple | str:
    return frame.check_frame(arb, data, bool(flags & frame.F_EXTENDED),
                             bool(flags & frame.F_REMOTE), bool(flags & frame.F_ERROR),
                             bool(flags & frame.F_FD))


raw_frames = st.lists(st.tuples(st.integers(-3, (1 << 30)), st.binary(max_size=70),
                                st.integers(0, 15)), max_size=20)


# ===================================================================== host
def test_fuzz_host_receive_path():
    cfg = base_config().as_virtual(f"fz-{uuid.uuid4().hex}")
    host = RobotBus(cfg, poll=lambda: False)
    owner = {arb: io for io in host._io for arb in (*io.parts, *io.status_ids)}
    taken = [0]
    for d in host.devices:
        def counting(part, value, _on=d.on_part):
            taken[0] += 1
            _on(part, value)
        d.on_part = counting

    def landed() -> int:
        """Every frame handed to ``_handle`` lands in exactly one of these."""
        n = taken[0]
        for io in host._io:
            n += io.error_frames + io.echoes + io.unknown + io.rejected.get(frame.R_EXTENDED, 0)
        for d in host.devices:
            n += d.stale_frames + d.duplicate_frames + d.decode_errors
            if hasattr(d, "status_frames"):
                n += d.status_frames + d.status_duplicates
        return n

    @FUZZ
    @given(seed=st.integers(0, 1 << 32), extra=raw_frames)
    def batch(seed, extra):
        r = random.Random(seed)
        before, handled, rejected = landed(), 0, 0
        n = BATCH + len(extra)
        for k in range(n):
            if k % 25 == 0:
                host.drain()                   # close the tick (nothing on the buses)
                host.sync()
            fr = candidate(r, host.counter, feedback=True) if k < BATCH else extra[k - BATCH]
            io = owner.get(fr[0]) if r.random() < 0.8 else None   # mostly its own bus
            io = io or host._io[r.randrange(len(host._io))]
            checked = transport_checked(*fr)
            if checked.__class__ is str:
                rejected += 1
                continue
            host._handle(io, checked)
            handled += 1
        host.drain()
        assert landed() - before == handled
        s = host.sensors(0.0)
        assert all(np.isfinite(a).all() for a in (s.q, s.qd, s.tau, s.ft_left.force,
                                                  s.ft_right.torque, s.imu.gyro, s.imu.accel))
        assert math.isclose(float(np.linalg.norm(s.imu.quat_wxyz)), 1.0, rel_tol=1e-9)
        host.health()                          # the snapshot builds from any state
        _count("host", n)

    try:
        batch()
        # the batches reached every branch: taken, stale, duplicate, conflicting
        assert taken[0] > 500 and all(
            sum(getattr(d, a) for d in host.devices) > 0
            for a in ("stale_frames", "duplicate_frames", "decode_errors", "conflicts"))
        print(f"\nfuzz host: {taken[0]} parts taken; conflicts {host.health().conflicts}")
    finally:
        host.close()
    _report("host")


# ====================================================================== udp
class _SocketBus:
    """What ``UdpMulticastIO`` needs of a python-can bus: its socket's fd."""

    def __init__(self, sock: socket.socket):
        self.sock = sock

    def fileno(self) -> int:
        return self.sock.fileno()


def datagram(r: random.Random, learned: list[bytes]) -> bytes:
    k = r.random()
    if k < 0.1:
        return bytes(r.getrandbits(8) for _ in range(r.randrange(0, 300)))
    if k < 0.25 and learned:                            # a known template, other data
        d = bytearray(r.choice(learned))
        i = d.find(b"\xa4data\xc4")
        if i >= 0:
            n = d[i + 6]
            for j in range(n):
                d[i + 7 + j] = r.getrandbits(8)
        return bytes(d)
    fd = r.random() < 0.2
    n = r.choice(sorted(frame.FD_LENGTHS)) if fd else r.randrange(9)
    m = can.Message(arbitration_id=r.randrange(0x800) if r.random() < 0.9 else
                    r.randrange(1 << 29), is_extended_id=r.random() < 0.1,
                    data=bytes(r.getrandbits(8) for _ in range(n)), is_fd=fd,
                    bitrate_switch=fd and r.random() < 0.5, is_error_frame=not fd and
                    r.random() < 0.1, check=False)
    raw = pack_message(m)
    if k < 0.45:
        if r.random() < 0.3:
            learned.append(raw)
        return raw
    if k < 0.75:                                        # a field replaced
        d = msgpack.unpackb(raw, raw=False)
        d[r.choice(list(d) + ["extra"])] = r.choice(WEIRD + [r.randrange(-9, 1 << 33)])
        if r.random() < 0.2:
            del d[r.choice(list(d))]
        try:
            return msgpack.packb(d, use_bin_type=True)
        except (TypeError, ValueError, OverflowError):
            return raw
    b = bytearray(raw)                                  # bytes flipped / cut / added
    for _ in range(r.randrange(1, 4)):
        b[r.randrange(len(b))] = r.getrandbits(8)
    if r.random() < 0.3:
        b = b[:r.randrange(len(b))]
    if r.random() < 0.2:
        b += bytes(r.randrange(1, 5000))
    return bytes(b)


def _python_can_view(raw: bytes) -> tuple | None:
    """python-can's own decoding of ``raw`` with its checks on, as a frame tuple."""
    try:
        m = unpack_message(raw, check=True)
    except Exception:  # noqa: BLE001 - python-can refuses it
        return None
    return (m.arbitration_id, bytes(m.data),
            frame.frame_flags(m.is_error_frame, m.is_extended_id, m.is_remote_frame, m.is_fd))


def test_fuzz_udp_transport():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    b.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    # (a socket pair has no interface: the filter that keeps only what came in on lo
    # would drop every datagram in the kernel)
    io = UdpMulticastIO(_SocketBus(b), "239.0.0.1", 9, loopback_only=False)
    learned: list[bytes] = []
    stats = {"fed": 0, "frames": 0}

    @FUZZ
    @given(seed=st.integers(0, 1 << 32), extra=st.lists(st.binary(max_size=600), max_size=10))
    def batch(seed, extra):
        r = random.Random(seed)
        grams = [datagram(r, learned) for _ in range(BATCH)] + extra
        for g in grams:
            before = io.malformed
            a.send(g)
            fr = io.recv()
            assert io.recv() is None
            if fr is None:
                assert io.malformed == before + 1       # dropped: counted with a reason
                continue
            stats["frames"] += 1
            assert io.malformed == before
            assert transport_checked(*fr) == fr         # well-formed by the same rules
            assert fr[1].__class__ is bytes and len(fr[1]) <= 64
            pc = _python_can_view(g) if len(g) < MAX_DATAGRAM else None
            assert pc == fr, (g, fr, pc)                 # python-can reads the same frame
        stats["fed"] += len(grams)
        _count("udp", len(grams))

    try:
        batch()
    finally:
        io.close()
        a.close()
        b.close()
    assert sum(io.rejected.values()) == io.malformed == stats["fed"] - stats["frames"]
    assert set(io.rejected) <= set(frame.REASONS)
    print(f"\nfuzz udp: {stats['frames']} frames taken, dropped by reason {io.rejected}")
    _report("udp")


# =================================================================== device
def test_fuzz_device_receive_path():
    cfg = base_config().as_virtual(f"fz-{uuid.uuid4().hex}")
    buses = open_buses(cfg)
    plant = FakePlant()
    # a wall clock moved by the test: a gather timeout only between batches
    clock = [0.0]
    emu = CanEmulator(plant, cfg, EmulatorConfig(), buses=buses, wall_clock=lambda: clock[0])
    queues = {sd.name: [] for sd in emu.sides}
    for sd in emu.sides:
        q = queues[sd.name]
        sd.fio.recv = lambda q=q: q.pop(0) if q else None
    lim = [(codec.POS_MIN, codec.POS_MAX), (codec.CMD_VEL_MIN, codec.CMD_VEL_MAX),
           (codec.KP_MIN, codec.KP_MAX), (codec.KD_MIN, codec.KD_MAX),
           (codec.TFF_MIN, codec.TFF_MAX)]
    fed = {"sync": 0, "frames": 0, "checked": 0}
    seen = [0]

    def landed() -> int:
        s = emu.stats
        return (s.frames_in + s.error_frames_in + s.feedback_ignored
                + sum(v.get(frame.R_EXTENDED, 0) for v in s.rejected.values())
                + sum(sd.held is not None for sd in emu.sides))

    @FUZZ
    @given(seed=st.integers(0, 1 << 32), extra=raw_frames)
    def batch(seed, extra):
        r = random.Random(seed)
        before = landed()
        left_before = sum(len(q) for q in queues.values())
        nxt = ((emu._stepped if emu._stepped is not None else 0) + 1) & 0xFF
        n, handled = 0, 0
        for k in range(BATCH // 10):
            # a host's tick: SYNC on every bus (mostly the next counter; sometimes lost
            # on a bus, repeated, ahead, random), then frames of every kind anywhere
            c = r.choice((nxt,) * 12 + (nxt + 1, nxt + 3, nxt - 1, r.randrange(256))) & 0xFF
            for sd in emu.sides:
                if r.random() < 0.95:
                    queues[sd.name].append((p.SYNC_ID, bytes([c]), 0))
                    fed["sync"] += 1
                    handled += 1
                    n += 1
            nxt = c + 1
            if r.random() < 0.5:                        # a driver enabled as the host does
                m = r.choice(list(emu.motors.values()))
                sd = next(x for x in emu.sides if m in x.motors)
                node = m.spec.node
                for func, data in ((p.Func.CLEAR_FAULT, codec.encode_clear_fault(c)),
                                   (p.Func.MOTOR_MODE, codec.encode_motor_mode(2, c)),
                                   (p.Func.MOTOR_CMD, random_payload(r, p.MOTOR_CMD, c & 0xF))):
                    queues[sd.name].append((p.frame_id(func, node), data, 0))
                    handled += 1
                    n += 1
            for _ in range(10 - len(emu.sides) // 2):
                fr = candidate(r, c, feedback=False)
                n += 1
                checked = transport_checked(*fr)
                if checked.__class__ is str:
                    continue
                fed["sync"] += checked[0] == p.SYNC_ID and not checked[2] & (
                    frame.F_ERROR | frame.F_EXTENDED)
                queues[emu.sides[r.randrange(len(emu.sides))].name].append(checked)
                handled += 1
            while emu.poll():
                pass
        for fr in extra:
            n += 1
            checked = transport_checked(*fr)
            if checked.__class__ is not str:
                fed["sync"] += checked[0] == p.SYNC_ID and not checked[2] & (
                    frame.F_ERROR | frame.F_EXTENDED)
                queues[emu.sides[0].name].append(checked)
                handled += 1
        clock[0] += 1.0                                 # a gather timeout may step now
        while emu.poll():
            pass
        left = sum(len(q) for q in queues.values())
        assert landed() - before == handled - (left - left_before)
        # the plant got only commands within the codec's limits
        for cmd in plant.commands[seen[0]:]:
            assert set(np.unique(cmd.mode)) <= {int(m) for m in JointMode}
            for arr, (lo, hi) in zip((cmd.q_des, cmd.qd_des, cmd.kp, cmd.kd, cmd.tau_ff), lim):
                assert np.isfinite(arr).all() and (arr >= lo).all() and (arr <= hi).all()
            fed["checked"] += 1
        seen[0] = len(plant.commands)
        assert emu.stats.steps <= fed["sync"]
        fed["frames"] += n
        _count("device", n)

    try:
        batch()
    finally:
        emu.close()
        close_buses(buses)
    assert fed["checked"] == emu.stats.steps > 1000 and emu.stats.commands_accepted > 500
    print(f"\nfuzz device: {fed['frames']} frames, {emu.stats.steps} steps from "
          f"{fed['sync']} SYNCs, {emu.stats.commands_accepted} commands taken, "
          f"{emu.stats.bus_conflicts} BUS_CONFLICT latches, {emu.stats.malformed} malformed")
    _report("device")
