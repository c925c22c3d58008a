"""``drivers.frame_io``: the hot-path frame I/O sends exactly python-can's bytes.

A cross-process-free round trip inside a private network namespace shows both
directions (our send -> python-can's recv, python-can's send -> our recv) and a
foreign datagram counted, not raised; the echo filter drops exactly the own
direction. (The datagram layout against python-can's ``pack_message``:
``tests/test_drivers_wire_format.py``.)"""
from __future__ import annotations

import json
import random
import sys
import textwrap

import can
import pytest

from drivers import codec
from drivers import protocol as p
from drivers.errors import make_error_frame
from drivers.frame import F_ERROR, F_EXTENDED, F_FD, message_frame
from drivers.python_can_io import PythonCanIO
from tests.test_can_netns import ROOT, _netns_available, _run_in_netns


def test_python_can_io_on_virtual_bus_round_trip():
    ch = f"fio-{random.randrange(1 << 30)}"
    a = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    b = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    try:
        fa, fb = PythonCanIO(a), PythonCanIO(b)
        assert fb.recv() is None
        fa.send(p.SYNC_ID, codec.encode_sync(7))
        fa.send(p.SYNC_ID, codec.encode_sync(8))      # the reused message is not aliased
        assert fb.recv() == (p.SYNC_ID, b"\x07", 0)
        assert fb.recv() == (p.SYNC_ID, b"\x08", 0)
        arb, data = make_error_frame("bus_off")
        fa.send(arb, data, error=True)
        got = fb.recv()
        assert got[0] == arb and got[1] == data and got[2] & F_ERROR
        assert message_frame(can.Message(arbitration_id=5, is_extended_id=True,
                                         data=b"\x01", is_fd=True))[2] == F_EXTENDED | F_FD
    finally:
        a.shutdown()
        b.shutdown()


ROUND_TRIP = textwrap.dedent(r'''
    import json, socket, time
    import can
    from drivers.bus_config import load_bus_config
    from drivers.factory import open_buses, close_buses
    from drivers.frame_io import frame_io
    from drivers.frame import F_ERROR
    from drivers.errors import make_error_frame
    cfg = load_bus_config(sys_argv_buses).with_ports(47100)
    spec = cfg.buses[0]
    a, b = open_buses(cfg), open_buses(cfg)
    fa = frame_io(a[spec.name], spec.interface, spec.channel, spec.port, spec.fd)
    fb = frame_io(b[spec.name], spec.interface, spec.channel, spec.port, spec.fd)
    out = {"kind": type(fa).__name__}
    def wait(fn):
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            r = fn()
            if r is not None:
                return r
            time.sleep(0.001)
    fa.send(0x401, bytes(range(8)))
    m = wait(lambda: b[spec.name].recv(0))          # python-can's own receive
    out["pc_recv"] = [m.arbitration_id, list(m.data), m.is_extended_id, m.is_error_frame]
    own = wait(fa.recv)                               # udp echoes a bus's own frames
    out["own_echo"] = [own[0], list(own[1]), own[2]]
    b[spec.name].send(can.Message(arbitration_id=0x012, is_extended_id=False, data=b"\x05\x06"))
    r = wait(fa.recv)
    out["fio_recv"] = [r[0], list(r[1]), r[2]]
    wait(fb.recv)
    arb, data = make_error_frame("error_passive")
    fa.send(arb, data, error=True)
    r = wait(fb.recv)
    out["error"] = [r[0], list(r[1]), bool(r[2] & F_ERROR)]
    wait(fa.recv)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    s.sendto(b"not msgpack \xc1", (spec.channel, spec.port))
    fa.send(0x402, b"\x01")
    r = wait(fb.recv)
    out["after_garbage"] = [r[0], list(r[1])]
    out["malformed"] = fb.malformed
    fa.close(); fb.close()
    close_buses(a); close_buses(b)
    print(json.dumps(out))
''')


def _run_script_in_netns(tmp_path, name: str, body: str) -> dict:
    """Run `body` (which reads the bus config from `sys_argv_buses`) in a private
    network namespace; its last stdout line is a JSON result."""
    reason = _netns_available()
    if reason:
        pytest.skip(reason)
    script = tmp_path / name
    script.write_text(f"sys_argv_buses = {str(ROOT / 'config' / 'buses.toml')!r}\n" + body)
    r = _run_in_netns([sys.executable, str(script)], timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_udp_multicast_io_round_trip_in_private_netns(tmp_path):
    res = _run_script_in_netns(tmp_path, "rt.py", ROUND_TRIP)
    assert res["kind"] == "UdpMulticastIO"
    assert res["pc_recv"] == [0x401, list(range(8)), False, False]
    assert res["own_echo"] == [0x401, list(range(8)), 0]
    assert res["fio_recv"] == [0x012, [5, 6], 0]
    arb, data = make_error_frame("error_passive")
    assert res["error"] == [arb, list(data), True]
    assert res["after_garbage"] == [0x402, [1]] and res["malformed"] == 1


def test_echo_filter_program_shape():
    from drivers.echo_filter import DROP, echo_filter_program
    for role in ("host", "device"):
        prog = echo_filter_program(role)
        assert len(prog) < 64 and prog[-1] == (0x06, 0, 0, 0xFFFFFFFF)
        assert sum(1 for ins in prog if ins == (0x06, 0, 0, DROP)) == 1
        for i, (code, jt, jf, _) in enumerate(prog):     # every jump lands inside
            if code & 0x07 == 0x05:
                assert i + 1 + max(jt, jf) < len(prog)
    with pytest.raises(ValueError, match="host"):
        echo_filter_program("both")


FILTER = textwrap.dedent(r'''
    import json, time
    import can
    from drivers.bus_config import load_bus_config
    from drivers.factory import open_buses, close_buses
    from drivers.frame_io import frame_io
    from drivers.errors import make_error_frame
    cfg = load_bus_config(sys_argv_buses).with_ports(47200)
    spec = cfg.buses[0]
    hb, db = open_buses(cfg), open_buses(cfg)
    host = frame_io(hb[spec.name], spec.interface, spec.channel, spec.port, drop_own="host")
    dev = frame_io(db[spec.name], spec.interface, spec.channel, spec.port, drop_own="device")
    def collect(fio):
        out, end = [], time.monotonic() + 0.3
        while time.monotonic() < end:
            r = fio.recv()
            if r is None:
                time.sleep(0.001)
            else:
                out.append([r[0], list(r[1]), r[2]])
        return out
    # every id encoding python-can uses: fixint (< 0x80), 0xcc (< 0x100), 0xcd
    host_ids = [0x000, 0x001, 0x07F, 0x080, 0x0FF, 0x100, 0x212, 0x3FF]
    dev_ids = [0x400, 0x401, 0x4FF, 0x512, 0x7FF]
    for arb in host_ids:
        host.send(arb, bytes([arb & 0xFF]))
    for arb in dev_ids:
        dev.send(arb, bytes([arb & 0xFF]))
    err_arb, err_data = make_error_frame("bus_off")
    dev.send(err_arb, err_data, error=True)           # error frames reach the host
    # a foreign extended-id frame in the command range is not ours: passed up
    db[spec.name].send(can.Message(arbitration_id=0x005, is_extended_id=True, data=b"\x01"))
    print(json.dumps({"kernel": [host.kernel_filter, dev.kernel_filter],
                      "host_got": collect(host), "dev_got": collect(dev)}))
    host.close(); dev.close(); close_buses(hb); close_buses(db)
''')


def test_echo_filter_drops_only_the_own_direction_in_private_netns(tmp_path):
    res = _run_script_in_netns(tmp_path, "flt.py", FILTER)
    assert res["kernel"] == [True, True]
    host_ids = [0x000, 0x001, 0x07F, 0x080, 0x0FF, 0x100, 0x212, 0x3FF]
    dev_ids = [0x400, 0x401, 0x4FF, 0x512, 0x7FF]
    err_arb, err_data = make_error_frame("bus_off")
    got_h = [(a, d, f) for a, d, f in res["host_got"]]
    got_d = [(a, d, f) for a, d, f in res["dev_got"]]
    # the host hears the devices' feedback, the error frame and the foreign frame only
    assert [a for a, _, f in got_h if not f] == dev_ids
    assert (err_arb, list(err_data), F_ERROR) in got_h
    assert (0x005, [1], F_EXTENDED) in got_h
    assert len(got_h) == len(dev_ids) + 2
    # the devices hear the host's frames, the foreign frame and (error frames pass
    # every filter) their own error frame, not their own feedback
    assert [a for a, _, f in got_d if not f] == host_ids
    assert (0x005, [1], F_EXTENDED) in got_d and (err_arb, list(err_data), F_ERROR) in got_d
    assert len(got_d) == len(host_ids) + 2


def test_python_can_io_sender_sends_the_frame_of_its_id_and_checks_the_length():
    ch = f"fio-{random.randrange(1 << 30)}"
    a = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    b = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    try:
        fa, fb = PythonCanIO(a), PythonCanIO(b)
        cmd_id = p.frame_id(p.Func.MOTOR_CMD, 4)
        send = fa.sender(cmd_id, 8)
        one = codec.encode_motor_cmd(0.5, -1.0, 300.0, 4.0, 12.0, 3)
        two = codec.encode_motor_cmd(-0.5, 1.0, 60.0, 2.0, -1.0, 4)
        send(one)
        send(two, 0.0)                      # the bound message is not aliased
        assert fb.recv() == (cmd_id, one, 0)
        assert fb.recv() == (cmd_id, two, 0)
        with pytest.raises(ValueError, match="7 data bytes, sender for 8"):
            send(one[:7])
        assert fb.recv() is None
    finally:
        a.shutdown()
        b.shutdown()


SENDER = textwrap.dedent(r'''
    import json, socket, struct, time
    import can
    from can.interfaces.udp_multicast.utils import pack_message
    from drivers import codec
    from drivers import protocol as p
    from drivers.bus_config import load_bus_config
    from drivers.factory import open_buses, close_buses
    from drivers.frame_io import frame_io
    cfg = load_bus_config(sys_argv_buses).with_ports(47300)
    spec = cfg.buses[0]
    a = open_buses(cfg)
    fa = frame_io(a[spec.name], spec.interface, spec.channel, spec.port, spec.fd)
    cap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)      # a raw member of the group
    cap.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    cap.bind(("", spec.port))
    cap.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                   struct.pack("4sl", socket.inet_aton(spec.channel), socket.INADDR_ANY))
    cap.settimeout(2.0)
    out = {"kind": type(fa).__name__, "same": [], "bad_len": ""}
    frames = [(p.SYNC_ID, codec.encode_sync(9)),
              (p.frame_id(p.Func.MOTOR_CMD, 2), codec.encode_motor_cmd(0.1, 0.2, 100.0, 3.0, -4.0, 9)),
              (p.frame_id(p.Func.MOTOR_CMD, 2), codec.encode_motor_cmd(-0.1, 0.0, 0.0, 0.0, 40.0, 10))]
    senders = {}
    for arb, data in frames:
        send = senders.setdefault(arb, fa.sender(arb, len(data)))
        send(data, 0.0)
        via_sender = cap.recv(4096)
        fa.send(arb, data)
        via_send = cap.recv(4096)
        ref = pack_message(can.Message(arbitration_id=arb, is_extended_id=False, data=data))
        out["same"].append([via_sender == ref, via_send == ref])
    try:
        senders[p.SYNC_ID](b"\x01\x02")
    except ValueError as e:
        out["bad_len"] = str(e)
    fa.close(); close_buses(a); cap.close()
    print(json.dumps(out))
''')


def test_udp_multicast_sender_datagrams_are_python_cans_bytes_in_private_netns(tmp_path):
    res = _run_script_in_netns(tmp_path, "snd.py", SENDER)
    assert res["kind"] == "UdpMulticastIO"
    assert res["same"] == [[True, True]] * 3
    assert "2 data bytes, sender for 1" in res["bad_len"]
