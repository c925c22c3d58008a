"""The transport boundary: malformed frames and datagrams on every bus, into both the
host (``RobotBus``) and the fake robot (``CanEmulator``), while they run lock-step.

- ``virtual`` (python-can, in-process, ``PythonCanIO``): an attacker bus on every
  channel sends, before every tick, frames python-can would never build (300 data
  bytes, ids beyond 11/29 bits, wrong types, remote + FD, ...), objects that are not
  frames at all, and well-formed frames the protocol does not use or cannot decode
  (extended ids, CAN FD lengths, short payloads on protocol ids, error frames of
  every kind with odd payloads, status frames with unknown codes).
- ``udp_multicast`` (real ``UdpMulticastIO`` sockets, in a private network
  namespace: a script run by ``tests.test_can_netns._run_in_netns``): a raw UDP socket
  sends, before every tick, datagrams of every shape (the reproduced 300-byte data
  field, empty, oversize, not msgpack, msgpack of the wrong types, huge and negative
  ids, bad dlc, FD lengths, extended ids, error frames) to every bus's group.

Asserted: nothing raises on either side, every dropped frame is counted on its bus
with its reason (host ``BusStats.rejected``, fake robot ``EmulatorStats.rejected``),
and the ticks go on with the right values (feedback fresh and equal to the plant's
truth; every driver in IMPEDANCE without a fault).
"""
from __future__ import annotations

import json
import sys
import textwrap
from collections import Counter
from types import SimpleNamespace

import can
import numpy as np
import pytest

from drivers import codec
from drivers import frame
from drivers import protocol as p
from drivers.errors import ERROR_KINDS, make_error_frame
from drivers.python_can_io import PythonCanIO
from robot.types import JointMode
from tests.test_can_netns import ROOT, _netns_available, _run_in_netns
from tests.test_can_robot_bus import DT, impedance, rig, run

TICKS = 30
KNEE_FB = p.frame_id(p.Func.MOTOR_FB, p.MOTOR_NODES["l_knee"])          # 0x404
KNEE_STATUS = p.frame_id(p.Func.MOTOR_STATUS, p.MOTOR_NODES["l_knee"])  # 0x484
KNEE_CMD = p.frame_id(p.Func.MOTOR_CMD, p.MOTOR_NODES["l_knee"])        # 0x084


def odd(**kw) -> SimpleNamespace:
    """Anything with a frame's attributes (a virtual bus carries any object; a
    ``can.Message`` would be normalised by its deepcopy): a valid classical frame of
    id 0x404 unless ``kw`` says otherwise."""
    f = dict(timestamp=0.0, channel=None, is_rx=True, arbitration_id=KNEE_FB,
             is_extended_id=False, is_remote_frame=False, is_error_frame=False, is_fd=False,
             bitrate_switch=False, error_state_indicator=False, data=bytearray(8), dlc=8)
    f.update(kw)
    return SimpleNamespace(**f)


# (name, object, reason the transport drops it)
MALFORMED = [
    ("data 300 bytes", odd(data=bytearray(300)), frame.R_LENGTH),
    ("classical 9 bytes", odd(data=bytearray(9)), frame.R_LENGTH),
    ("FD 9 bytes", odd(is_fd=True, data=bytearray(9)), frame.R_LENGTH),
    ("FD 65 bytes", odd(is_fd=True, data=bytearray(65)), frame.R_LENGTH),
    ("error frame 12 bytes", odd(is_error_frame=True, data=bytearray(12)), frame.R_LENGTH),
    ("id 0x800 standard", odd(arbitration_id=0x800), frame.R_ID),
    ("id 2**29 extended", odd(arbitration_id=1 << 29, is_extended_id=True), frame.R_ID),
    ("id -1", odd(arbitration_id=-1), frame.R_ID),
    ("id 2**64", odd(arbitration_id=1 << 64, is_extended_id=True), frame.R_ID),
    ("id float", odd(arbitration_id=1028.0), frame.R_TYPE),
    ("id bool", odd(arbitration_id=True), frame.R_TYPE),
    ("id None", odd(arbitration_id=None), frame.R_TYPE),
    ("data str", odd(data="abcdefgh"), frame.R_TYPE),
    ("data list", odd(data=[1] * 8), frame.R_TYPE),
    ("data None", odd(data=None), frame.R_TYPE),
    ("flag str", odd(is_extended_id="no"), frame.R_TYPE),
    ("flag int", odd(is_fd=1), frame.R_TYPE),
    ("remote with data", odd(is_remote_frame=True, data=bytearray(1)), frame.R_FLAGS),
    ("remote FD", odd(is_remote_frame=True, is_fd=True, data=bytearray()), frame.R_FLAGS),
    ("remote error", odd(is_remote_frame=True, is_error_frame=True, data=bytearray()),
     frame.R_FLAGS),
    ("error FD", odd(is_error_frame=True, is_fd=True), frame.R_FLAGS),
    ("bit-rate switch, classical", odd(bitrate_switch=True), frame.R_FLAGS),
    ("error state, classical", odd(error_state_indicator=True), frame.R_FLAGS),
    ("remote frame", odd(is_remote_frame=True, data=bytearray()), frame.R_REMOTE),
    ("not a frame", SimpleNamespace(timestamp=0.0, channel=None, is_rx=True),
     frame.R_NOT_A_FRAME),
]


def msg(arb: int, data: bytes, **kw) -> can.Message:
    return can.Message(arbitration_id=arb, is_extended_id=kw.pop("is_extended_id", False),
                       data=data, **kw)


# well-formed CAN the protocol does not use or cannot decode: past the transport
WELL_FORMED = [
    msg(0x1234567, bytes(8), is_extended_id=True),                    # extended id
    msg(KNEE_FB, bytes(12), is_fd=True),                              # FD length, fb id
    msg(KNEE_FB, bytes(2)),                                           # short feedback
    msg(p.SYNC_ID, b""),                                              # SYNC without counter
    msg(KNEE_CMD, bytes(3)),                                          # short command
    msg(p.ESTOP_ID, bytes(2)),                                        # e-stop, bad key
    msg(p.frame_id(p.Func.CLEAR_FAULT, 4), bytes(2)),                 # clear, bad key
    msg(0x7FF, bytes(8)),                                             # reserved feedback id
    msg(KNEE_STATUS, codec.encode_motor_status(15, 200, 20.0, 48.0, 15, 0)),  # unknown codes
    msg(0x3FF, bytes(range(8)), is_error_frame=True),                 # every error class
    msg(0x1FFFFFFF, b"", is_error_frame=True, is_extended_id=True),   # odd error id
    *[msg(a, d, is_error_frame=True) for a, d in map(make_error_frame, ERROR_KINDS)],
]


def test_malformed_frames_on_every_virtual_bus_are_counted_and_change_nothing():
    with rig() as (host, emu, plant):
        cmd = impedance()
        run(host, cmd, 20)
        attackers = [can.Bus(interface="virtual", channel=b.channel, ignore_config=True)
                     for b in host.cfg.buses]
        fresh = 0
        try:
            for k in range(TICKS):
                for atk in attackers:
                    for _, obj, _ in MALFORMED:
                        atk.send(obj)
                    for m in WELL_FORMED:
                        atk.send(m)
                s = host.tick(cmd, host.tick_count * DT)
                fresh += s.fresh
                truth = plant.sensors(plant.time)
                assert np.all(np.abs(s.q - truth.q) <= 2.0 ** -13)
        finally:
            for atk in attackers:
                atk.shutdown()
        assert fresh == TICKS
        expected = Counter()
        for _, _, reason in MALFORMED:
            expected[reason] += TICKS
        h = host.health()
        for b in h.buses:
            transport = {r: n for r, n in b.rejected.items() if r != frame.R_EXTENDED}
            assert transport == dict(expected), b.name
            assert b.rejected[frame.R_EXTENDED] == TICKS      # the protocol's own drop
            assert b.malformed == sum(expected.values())
            assert b.error_frames == TICKS * (2 + len(ERROR_KINDS))
            dev = {r: n for r, n in emu.stats.rejected[b.name].items() if r != frame.R_EXTENDED}
            assert dev == dict(expected), b.name
            assert emu.stats.rejected[b.name][frame.R_EXTENDED] == TICKS
        assert emu.stats.error_frames_in == len(h.buses) * TICKS * (2 + len(ERROR_KINDS))
        # the short / bad-key frames on protocol ids: decode errors, on both sides
        assert h.device("l_knee").decode_errors == 2 * TICKS          # FD 12 + short fb
        # SYNC and e-stop on every bus; the knee's command and clear on its bus, ids of
        # no device elsewhere
        n = len(h.buses)
        assert emu.stats.malformed == TICKS * (2 * n + 2)
        assert emu.stats.unknown_ids == TICKS * 2 * (n - 1)
        # nothing moved: every driver in IMPEDANCE, no fault, no conflict, no e-stop
        assert all(m.mode == JointMode.IMPEDANCE and m.fault == p.Fault.NONE
                   for m in emu.motors.values())
        assert not h.latched_faults and all(d.conflicts == 0 for d in h.devices)
        assert emu.stats.bus_conflicts == 0 and emu.stats.syncs_ignored == 0
        print(f"\nboundary (virtual): {len(MALFORMED)} malformed + {len(WELL_FORMED)} odd "
              f"frames x {len(h.buses)} buses x {TICKS} ticks; host rejected per bus "
              f"{dict(h.buses[0].rejected)}; fake robot {emu.stats.rejected[h.buses[0].name]}")


def test_python_can_io_survives_a_failing_bus_and_a_flood():
    """``recv`` never raises: a bus whose recv raises reads as empty (counted); a
    flood of garbage returns None after ``MAX_SKIP`` drops (the caller polls again)."""
    class Broken:
        def fileno(self):
            return -1

        def recv(self, timeout):
            raise can.CanOperationError("bus down")

    io = PythonCanIO(Broken())
    assert io.recv() is None and io.rejected == {frame.R_RECV: 1}
    ch = "boundary-flood"
    a = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    b = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    try:
        for _ in range(frame.MAX_SKIP + 3):
            a.send(odd(data=bytearray(300)))
        a.send(msg(p.SYNC_ID, b"\x07"))
        io = PythonCanIO(b)
        assert io.recv() is None                      # MAX_SKIP dropped, then a pause
        assert io.recv() == (p.SYNC_ID, b"\x07", 0)
        assert io.rejected == {frame.R_LENGTH: frame.MAX_SKIP + 3}
    finally:
        a.shutdown()
        b.shutdown()


# ============================================================ udp_multicast
UDP_SCRIPT = textwrap.dedent(r'''
    import json, socket, sys, traceback
    import msgpack
    import numpy as np
    import can
    from can.interfaces.udp_multicast.utils import pack_message
    from drivers import codec
    from drivers import protocol as p
    from drivers.bus_config import load_bus_config
    from drivers.errors import ERROR_KINDS, make_error_frame
    from drivers.factory import open_buses, close_buses
    from drivers.robot_bus import RobotBus
    from robot.types import JointCommands, JointMode
    from sim_target.can_emulator import CanEmulator, EmulatorConfig
    from tests.test_can_fakeplant import FakePlant

    ticks = int(sys.argv[2])
    cfg = load_bus_config(sys.argv[1]).with_ports(47300)
    def pc(arb, data, **kw):            # python-can's own encoding (check=False)
        return pack_message(can.Message(arbitration_id=arb, data=data, check=False,
                                        is_extended_id=kw.pop("ext", False), **kw))
    pk = lambda o: msgpack.packb(o, use_bin_type=True)
    F = {"arbitration_id": 0x404, "is_extended_id": False, "data": bytes(8)}
    both = [                           # (datagram, reason): reach both sides
        (b"\x00garbage", "not_msgpack"), (b"\xff" * 40, "not_msgpack"),
        (bytes(5000), "not_msgpack"), (b"\x8b" + bytes(5000), "not_msgpack"),
        (pk([1, 2, 3]), "not_a_frame"), (pk(5), "not_a_frame"), (pk({"data": b""}), "not_a_frame"),
        (pk({"arbitration_id": "x", "data": b"\0"}), "type"),
        (pk({**F, "data": "text"}), "type"), (pk({**F, "is_extended_id": "yes"}), "type"),
        (pk({**F, "arbitration_id": 1.5}), "type"),
        (pk({"arbitration_id": 2 ** 40, "data": b""}), "id_range"),
        (pk({"arbitration_id": -3, "data": b""}), "id_range"),
        (pk({**F, "arbitration_id": 0x900}), "id_range"),
        (pk({**F, "dlc": 3}), "dlc"), (pk({**F, "dlc": "8"}), "type"),
        (pk({**F, "data": bytes(9), "dlc": 9, "is_fd": True}), "length"),
        (pk({**F, "data": bytes(65), "dlc": 65, "is_fd": True}), "length"),
        (pk({**F, "data": bytes(300), "dlc": 300}), "length"),
        (pk({**F, "is_remote_frame": True}), "flags"),
        (pk({**F, "bitrate_switch": True}), "flags"),
        (pk({**F, "data": b"", "dlc": 0, "is_remote_frame": True}), "remote"),
        (pc(0x3FF, bytes(300), is_error_frame=True), "length"),
    ]
    host_only = [(pc(0x404, bytes(300)), "length")]          # feedback id: not to devices
    dev_only = [(pc(p.SYNC_ID, bytes(300)), "length")]       # command id: not to the host
    odd = [pc(0x1234567, bytes(8), ext=True),                # extended id: protocol drop
           pc(0x3FF, bytes(range(8)), is_error_frame=True),
           pc(0x1FFFFFFF, b"", is_error_frame=True, ext=True),
           pc(0x404, bytes(2)), pc(0x404, bytes(12), is_fd=True, bitrate_switch=True),
           pc(0x484, codec.encode_motor_status(15, 200, 20.0, 48.0, 15, 0)),
           pc(p.SYNC_ID, b""), pc(p.ESTOP_ID, bytes(2)),
           *[pc(a, d, is_error_frame=True) for a, d in map(make_error_frame, ERROR_KINDS)]]
    out = {}
    emu_buses = open_buses(cfg)
    plant = FakePlant()
    emu = CanEmulator(plant, cfg, EmulatorConfig(), buses=emu_buses)
    host = RobotBus(cfg, poll=emu.poll)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    try:
        cmd = JointCommands.safe()
        cmd.mode[:] = JointMode.IMPEDANCE
        cmd.q_des[:] = 0.2
        cmd.kp[:] = 100.0
        cmd.kd[:] = 8.0
        for k in range(20):
            host.tick(cmd, k * 0.002)
        fresh, q_err = 0, 0.0
        for k in range(ticks):
            for b in cfg.buses:
                for d, _ in both + host_only + dev_only:
                    tx.sendto(d, (b.channel, b.port))
                for d in odd:
                    tx.sendto(d, (b.channel, b.port))
            s = host.tick(cmd, (20 + k) * 0.002)
            if s.fresh:
                fresh += 1
                q_err = max(q_err, float(np.max(np.abs(s.q - plant.q))))
        h = host.health()
        out = {"fresh": fresh, "q_err": q_err,
               "host": {b.name: b.rejected for b in h.buses},
               "host_malformed": {b.name: b.malformed for b in h.buses},
               "host_errors": {b.name: b.error_frames for b in h.buses},
               "kernel_filter": all(b.kernel_filter for b in h.buses),
               "emu": emu.stats.rejected, "emu_errors": emu.stats.error_frames_in,
               "emu_malformed": emu.stats.malformed,
               "knee_decode_errors": h.device("l_knee").decode_errors,
               "modes": [int(m.mode) for m in emu.motors.values()],
               "faults": [int(m.fault) for m in emu.motors.values()],
               "latched": {j: int(f) for j, f in h.latched_faults.items()},
               "conflicts": sum(d.conflicts for d in h.devices) + emu.stats.bus_conflicts,
               "syncs_ignored": emu.stats.syncs_ignored,
               "expect_both": {r: 0 for _, r in both}, "n_odd": len(odd),
               "n_error_kinds": len(ERROR_KINDS)}
        for _, r in both:
            out["expect_both"][r] += ticks
    except Exception:
        out = {"error": traceback.format_exc()}
    finally:
        host.close()
        emu.close()
        close_buses(emu_buses)
    print(json.dumps(out))
''')


def test_malformed_datagrams_on_every_udp_bus_are_counted_and_change_nothing(tmp_path):
    reason = _netns_available()
    if reason:
        pytest.skip(reason)
    script = tmp_path / "boundary.py"
    script.write_text(UDP_SCRIPT)
    r = _run_in_netns([sys.executable, str(script), str(ROOT / "config" / "buses.toml"),
                       str(TICKS)], timeout=60)
    assert r.returncode == 0, f"rc={r.returncode}\n{r.stdout}\n{r.stderr}"
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert "error" not in res, res.get("error")
    # loopback multicast may lose or delay a frame: most ticks fresh, all values right
    assert res["fresh"] >= TICKS - 2 and res["q_err"] <= 2.0 ** -13, res
    assert res["kernel_filter"]
    expect = res["expect_both"]
    n_err = TICKS * (2 + res["n_error_kinds"])
    for bus, got in res["host"].items():
        want = dict(expect)
        want["length"] += TICKS                     # + the 300-byte MOTOR_FB
        want["extended_id"] = TICKS
        assert got == want, bus
        assert res["host_malformed"][bus] == sum(want.values()) - TICKS   # not extended
        assert res["host_errors"][bus] == n_err
    for bus, got in res["emu"].items():
        want = dict(expect)
        want["length"] += TICKS                     # + the 300-byte SYNC
        want["extended_id"] = TICKS
        assert got == want, bus
    assert res["emu_errors"] == 6 * n_err
    assert res["knee_decode_errors"] == 2 * TICKS
    assert res["emu_malformed"] >= 2 * 6 * TICKS    # SYNC without counter, bad e-stop key
    assert res["modes"] == [int(JointMode.IMPEDANCE)] * 12 and res["faults"] == [0] * 12
    assert res["latched"] == {} and res["conflicts"] == 0 and res["syncs_ignored"] == 0
    print(f"\nboundary (udp_multicast): host rejected per bus {res['host']['leg_l_lower']}; "
          f"fake robot {res['emu']['leg_l_lower']}")
