"""The CAN transports of the cross-process HIL tests (``tests/can_transport.py``): the
vcan configs (config/buses_vcan.toml, sim_can_vcan.toml, controller_process_vcan.toml)
load, validate and differ from the udp_multicast ones only in the transport; the
namespace set-up is exactly what ``deploy/can-up.sh --vcan`` / ``hil buses --vcan``
print; the vcan detection (with a fake probe) and its skip reason; the raw CAN frame
conversion of the vcan tap; ``Rig`` unchanged on udp_multicast."""
from __future__ import annotations

import socket
import struct
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests import can_transport as ct

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"


def _toml(name: str) -> dict:
    with open(CONFIG / name, "rb") as fh:
        return tomllib.load(fh)


# ====================================================================== configs
def test_buses_vcan_is_the_layout_of_buses_toml_on_vcan0_to_5():
    from drivers.bus_config import load_bus_config
    udp, vcan = load_bus_config(CONFIG / "buses.toml"), load_bus_config(CONFIG / "buses_vcan.toml")
    assert [b.channel for b in vcan.buses] == [f"vcan{k}" for k in range(6)]
    assert {b.interface for b in vcan.buses} == {"socketcan"}
    assert all(b.port is None and not b.fd for b in vcan.buses)
    assert [(b.name, b.motors, b.ft, b.imu, b.bitrate) for b in vcan.buses] == \
        [(b.name, b.motors, b.ft, b.imu, b.bitrate) for b in udp.buses]
    # lock-step host timing and the device protocol: buses.toml's, not the robot PC's
    assert vcan.host == udp.host and vcan.protocol == udp.protocol
    raw_udp, raw_vcan = _toml("buses.toml"), _toml("buses_vcan.toml")
    assert raw_vcan["host"] == raw_udp["host"] and raw_vcan["protocol"] == raw_udp["protocol"]


@pytest.mark.parametrize("vcan_file, udp_file", [("sim_can_vcan.toml", "sim_can.toml"),
                                                 ("controller_process_vcan.toml",
                                                  "controller_process.toml")])
def test_vcan_process_configs_differ_from_the_udp_ones_only_in_buses(vcan_file, udp_file):
    vcan, udp = _toml(vcan_file), _toml(udp_file)
    assert vcan.pop("buses") == "buses_vcan.toml" and udp.pop("buses") == "buses.toml"
    assert vcan == udp


def test_vcan_process_configs_load_with_the_vcan_buses():
    from hil.process_config import load_process_config
    from sim_target.sim_config import load_sim_config
    want = [f"vcan{k}" for k in range(6)]
    assert [b.channel for b in load_process_config(CONFIG / "controller_process_vcan.toml")
            .buses.buses] == want
    assert [b.channel for b in load_sim_config(CONFIG / "sim_can_vcan.toml").buses.buses] == want
    assert ct.VCAN.process_config == CONFIG / "controller_process_vcan.toml"
    assert ct.UDP_MULTICAST.process_config == CONFIG / "controller_process.toml"


def test_namespace_setup_is_what_can_up_and_hil_buses_print():
    from hil import buses_cli
    cmds = ct.VCAN.setup_commands()
    assert len(cmds) == 12 and cmds[:2] == [
        "ip link show dev vcan0 >/dev/null 2>&1 || ip link add dev vcan0 type vcan",
        "ip link set dev vcan0 up"]
    buses = subprocess.run([sys.executable, "-m", "hil.buses_cli", "--config",
                            str(CONFIG / "buses_vcan.toml"), "--vcan"], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
    assert buses.returncode == 0, buses.stderr
    assert buses.stdout.splitlines() == cmds
    up = subprocess.run([str(ROOT / "deploy" / "can-up.sh"), "--vcan", "--config",
                         str(CONFIG / "buses_vcan.toml"), "--dry-run"], cwd=ROOT,
                        capture_output=True, text=True, timeout=60)
    assert up.returncode == 0, up.stderr
    assert [ln.removeprefix("+ ") for ln in up.stdout.splitlines()] == cmds
    # a vcanN channel in the config gets the same commands from --ip-commands
    from drivers.bus_config import load_bus_config
    assert buses_cli.ip_commands(load_bus_config(CONFIG / "buses_vcan.toml")) == cmds
    assert ct.UDP_MULTICAST.setup_commands() == []


def test_wrap_runs_the_setup_first_and_marks_the_transport():
    assert ct.UDP_MULTICAST.wrap(["python", "-m", "x"]) == ["python", "-m", "x"]
    w = ct.VCAN.wrap(["python", "-m", "x"])
    assert w[:2] == ["sh", "-c"] and w[3:] == ["python", "-m", "x"]
    steps = w[2].split("; ")
    assert steps[0] == "set -e" and steps[1:13] == ct.VCAN.setup_commands()
    assert steps[13:] == ["export HIL_CAN_TRANSPORT=vcan", 'exec "$0" "$@"']


def test_wrapped_setup_stops_at_the_first_failing_command(tmp_path):
    # the set-up as the namespace runs it, with `ip` failing as it does without vcan
    (tmp_path / "ip").write_text("#!/bin/sh\necho \"Error: Unknown device type.\" >&2\nexit 2\n")
    (tmp_path / "ip").chmod(0o755)
    env = {"PATH": f"{tmp_path}:/usr/bin:/bin"}
    r = subprocess.run(ct.VCAN.wrap(["sh", "-c", "echo started"]), capture_output=True,
                       text=True, timeout=30, env=env)
    assert r.returncode == 2 and "started" not in r.stdout
    assert "Unknown device type" in r.stderr


def test_current_transport_comes_from_the_environment(monkeypatch):
    monkeypatch.delenv(ct.ENV, raising=False)
    assert ct.current() is ct.UDP_MULTICAST
    monkeypatch.setenv(ct.ENV, "vcan")
    assert ct.current() is ct.VCAN
    monkeypatch.setenv(ct.ENV, "can0")
    with pytest.raises(ValueError, match="HIL_CAN_TRANSPORT = 'can0': one of udp_multicast, vcan"):
        ct.current()


# ====================================================================== detection
def _probe(rc: int, msg: str, seen: list):
    def probe(argv):
        seen.append(argv)
        return rc, msg
    return probe


def test_vcan_available_when_the_link_can_be_made(tmp_path):
    seen: list = []
    assert ct.vcan_problem(_probe(0, "", seen), tmp_path, lambda: None) is None
    assert seen and seen[0][0] == "unshare" and seen[0][-1] == "ip link add dev vcan0 type vcan"


def test_missing_vcan_module_is_named_in_the_reason(tmp_path):
    why = ct.vcan_problem(_probe(2, "Error: Unknown device type.", []), tmp_path / "absent",
                          lambda: None)
    assert why.startswith("kernel module vcan not available: "), why
    assert "Unknown device type" in why and "modprobe vcan" in why and "absent" in why


def test_loaded_module_but_refused_link_says_so(tmp_path):
    why = ct.vcan_problem(_probe(2, "RTNETLINK answers: Operation not permitted", []), tmp_path,
                          lambda: None)
    assert why.startswith("vcan loaded but ") and "Operation not permitted" in why


def test_no_namespace_is_the_reason_before_any_probe(tmp_path):
    seen: list = []
    why = ct.vcan_problem(_probe(0, "", seen), tmp_path, lambda: "unshare is not installed")
    assert why == "private network namespace: unshare is not installed" and seen == []


def test_fixture_skips_vcan_with_the_reason_and_never_udp():
    reason = "kernel module vcan not available: test"
    with pytest.raises(pytest.skip.Exception, match="kernel module vcan not available: test"):
        ct.transport_or_skip("vcan", lambda: reason)
    assert ct.transport_or_skip("vcan", lambda: None) is ct.VCAN
    assert ct.transport_or_skip("udp_multicast", lambda: reason) is ct.UDP_MULTICAST


def test_the_real_probe_here(tmp_path):
    """On this machine's kernel: either vcan works in a namespace, or the reason names
    the module (the probe's own message included)."""
    from hil import netns
    if netns.unavailable_reason() is not None:
        pytest.skip("no private network namespace to probe in")
    why = ct.vcan_problem(module_dir=tmp_path / "absent")
    assert why is None or why.startswith("kernel module vcan not available: `ip link add"), why


# ====================================================================== vcan tap frames
def test_raw_can_frames_become_the_same_datagrams_as_on_udp():
    import can
    from can.interfaces.socketcan.socketcan import build_can_frame
    from can.interfaces.udp_multicast.utils import unpack_message

    from drivers import codec
    from drivers import protocol as p
    raw = ct.can_frame(p.SYNC_ID, codec.encode_sync(0x2A))
    msg = unpack_message(ct.can_frame_to_datagram(raw))
    d = codec.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame)
    assert d.kind == "sync" and d.value.counter == 0x2A
    err = build_can_frame(can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8,
                                      data=bytes(8), is_extended_id=False))
    back = unpack_message(ct.can_frame_to_datagram(err))
    assert back.is_error_frame and back.arbitration_id == 0x40 and not back.is_extended_id
    ext = build_can_frame(can.Message(arbitration_id=0x1234567, is_extended_id=True, data=b"\1"))
    back = unpack_message(ct.can_frame_to_datagram(ext))
    assert back.is_extended_id and back.arbitration_id == 0x1234567 and bytes(back.data) == b"\1"
    assert socket.CAN_ERR_FLAG == 0x20000000


def test_tap_socket_options_exist_in_this_python():
    # the vcan tap cannot open a socket here (no AF_CAN): its options must at least exist
    opts = ct.tap_socket_options()
    assert opts == [(101, 2, 0x1FFFFFFF), (101, 4, 1)]     # SOL_CAN_RAW, ERR_FILTER, RECV_OWN_MSGS
    assert ct.SO_RCVBUFFORCE == 33


# ====================================================================== Rig
def test_rig_defaults_to_udp_multicast_unchanged(tmp_path, monkeypatch):
    import tomli_w

    from hil.hil_run_config import sim_config
    from lcmtypes import channels
    from tests.netns_processes import Rig
    monkeypatch.delenv(ct.ENV, raising=False)
    rig = Rig(tmp_path / "udp", lcm_port=7791)
    url = channels.udpm_url(7791)
    assert rig.transport is ct.UDP_MULTICAST and rig.bus_cfg.buses[0].interface == "udp_multicast"
    assert rig.sim_path.read_text() == tomli_w.dumps(sim_config(url, "lockstep", 60.0))
    monkeypatch.setenv(ct.ENV, "vcan")
    rig = Rig(tmp_path / "vcan", lcm_port=7791)
    assert rig.transport is ct.VCAN and rig.bus_cfg.buses[0].channel == "vcan0"
    sim = tomllib.loads(rig.sim_path.read_text())
    assert sim["buses"] == str(CONFIG / "buses_vcan.toml")
    assert Rig(tmp_path / "x", transport="udp_multicast").transport is ct.UDP_MULTICAST


# ====================================================================== vcan tap, sniffer
@pytest.fixture
def fake_can_sockets(monkeypatch):
    """``raw_can_socket`` replaced by one end of a datagram socket pair per channel (no
    AF_CAN here); the other ends, by channel, play the bus."""
    peers: dict[str, socket.socket] = {}
    mine: list[socket.socket] = []

    def fake(channel: str) -> socket.socket:
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        peers[channel] = b
        mine.append(a)
        return a
    monkeypatch.setattr(ct, "raw_can_socket", fake)
    yield peers
    for s in [*peers.values(), *mine]:
        s.close()


def _vcan_buses():
    from drivers.bus_config import load_bus_config
    return load_bus_config(CONFIG / "buses_vcan.toml").buses


def test_socketcan_tap_records_decodes_and_sends_raw_can_frames(fake_can_sockets):
    from drivers import codec
    from drivers import protocol as p
    tap = ct.VCAN.tap(_vcan_buses())
    try:
        assert isinstance(tap, ct.SocketcanTap) and set(fake_can_sockets) == {
            f"vcan{k}" for k in range(6)}
        start = tap.mark()
        fake_can_sockets["vcan4"].send(ct.can_frame(p.SYNC_ID, codec.encode_sync(7)))
        got = tap.wait(lambda fr: [f for f in fr if f["kind"] == "sync"], start, 5.0, "the SYNC")
        assert got[0]["bus"] == "ft" and got[0]["counter"] == 7
        tap.send(2, p.SYNC_ID, codec.encode_sync(9))
        arb, dlc, data = struct.unpack("=IB3x8s", fake_can_sockets["vcan2"].recv(64))
        assert arb == p.SYNC_ID and data[:dlc] == codec.encode_sync(9)
    finally:
        tap.close()


def test_acceptance_sniffer_reads_raw_can_frames_on_socketcan_buses(fake_can_sockets):
    from drivers import codec
    from drivers import protocol as p
    from tests.hil_acceptance_observers import CanSniffer, decode_frames
    sn = CanSniffer(_vcan_buses())
    try:
        sn.start()
        fake_can_sockets["vcan0"].send(ct.can_frame(p.SYNC_ID, codec.encode_sync(3)))
        sn.wait(lambda: sn.counts[0] >= 1, 5.0, "the SYNC")
        frames = decode_frames(sn.names, sn.stop())
        assert [(f["bus"], f["kind"], f["counter"]) for f in frames] == [("leg_l_upper", "sync", 3)]
    finally:
        sn.close()
