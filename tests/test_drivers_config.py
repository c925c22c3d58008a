"""Bus configuration: the shipped files load, bad values are rejected naming the
field and its limit, and the factory passes the right arguments to ``can.Bus``."""
from __future__ import annotations

import copy
import tomllib
import uuid
import ast
from pathlib import Path

import can
import pytest

from drivers import factory
from drivers import protocol as p
from drivers import bus_config
from drivers.bus_config import ConfigError, load_bus_config, parse_bus_config
from robot import config as robot_config
from robot.config import missing_limits
from robot.types import JOINT_NAMES

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ["buses.toml", "buses_robot.toml", "buses_fd.toml"]


def raw(name: str = "buses.toml") -> dict:
    with open(ROOT / "config" / name, "rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize("name", CONFIGS)
def test_shipped_configs_load_with_every_device_once(name):
    cfg = load_bus_config(ROOT / "config" / name)
    labels = [d.label for d in cfg.devices]
    assert sorted(labels) == sorted([*JOINT_NAMES, "ft_left", "ft_right", "imu"])
    for d in cfg.devices:
        assert d.node == {"motor": p.MOTOR_NODES, "ft": p.FT_NODES,
                          "imu": p.IMU_NODES}[d.kind][d.name]


def test_robot_and_sim_configs_differ_only_in_transport_and_host_timing():
    sim, robot = load_bus_config(ROOT / "config/buses.toml"), \
        load_bus_config(ROOT / "config/buses_robot.toml")
    assert sim.protocol == robot.protocol
    for a, b in zip(sim.buses, robot.buses, strict=True):
        assert (a.name, a.motors, a.ft, a.imu, a.bitrate) == (b.name, b.motors, b.ft, b.imu,
                                                              b.bitrate)
        assert a.interface == "udp_multicast" and b.interface == "socketcan"
        assert a.hop_limit == 0


def test_udp_buses_use_multicast_groups_and_unique_ports():
    cfg = load_bus_config(ROOT / "config/buses.toml")
    ports = [b.port for b in cfg.buses]
    assert len(set(ports)) == len(ports)
    assert all(b.channel.startswith("239.") for b in cfg.buses)
    moved = cfg.with_ports(50000)
    assert [b.port for b in moved.buses] == list(range(50000, 50000 + len(cfg.buses)))


def _bad(mutate, match):
    d = copy.deepcopy(raw())
    mutate(d)
    with pytest.raises(ConfigError, match=match):
        parse_bus_config(d, "buses.toml")


def test_validation_errors_name_field_and_limit():
    _bad(lambda d: d["protocol"].update(watchdog_ms=0.1),
         r"buses\.toml: protocol\.watchdog_ms = 0\.1 is outside \[1\.0, 1000\.0\] ms")
    _bad(lambda d: d["protocol"].update(watchdog_ms=float("nan")),
         r"protocol\.watchdog_ms must be a finite number, got nan")
    _bad(lambda d: d["host"].update(rx_deadline_ms=-1),
         r"host\.rx_deadline_ms = -1\.0 is outside \[0\.05, 1000\.0\] ms")
    _bad(lambda d: d["host"].update(mode_retry_ticks=2.5),
         r"host\.mode_retry_ticks must be an integer, got 2\.5")
    _bad(lambda d: d["bus"][0].update(port=80),
         r"bus\[leg_l_upper\]\.port = 80 is outside \[1024, 65535\]")
    _bad(lambda d: d["bus"][1].update(port=43101), r"port = 43101: already used by bus 'leg_l_upper'")
    _bad(lambda d: d["bus"][0].update(hop_limit=1), r"hop_limit = 1 is outside \[0, 0\] hops")
    _bad(lambda d: d["bus"][0].update(hop_limit=True), r"hop_limit must be an integer, got True")
    _bad(lambda d: d["bus"][0].update(channel="10.0.0.1"), r"channel = '10\.0\.0\.1': must be a multicast")
    _bad(lambda d: d["bus"][0].update(bitrate=2_000_000),
         r"bitrate = 2000000 is outside \[10000, 1000000\] bit/s")
    _bad(lambda d: d["bus"][0].update(interface="pcan"), r"interface = 'pcan' must be one of")
    _bad(lambda d: d["bus"][0].update(name=""), r"bus\[0\]\.name = '': must be a non-empty string")
    _bad(lambda d: d["bus"][0].update(motors=["l_hip_yaw", "l_elbow"]), r"unknown joint 'l_elbow'")
    _bad(lambda d: d["bus"][0].update(motors="l_knee"), r"motors must be a list of strings")
    _bad(lambda d: d["bus"][1]["motors"].append("l_hip_yaw"),
         r"device 'l_hip_yaw' is already on bus 'leg_l_upper'")
    _bad(lambda d: d["bus"][5].update(imu=[]), r"devices missing from every bus: imu")
    _bad(lambda d: d["bus"][0].update(colour="red"), r"unknown field\(s\) bus\[leg_l_upper\]\.colour")
    _bad(lambda d: d["bus"][0].update(fd=True), r"data_bitrate = None: required with fd = true")
    _bad(lambda d: d.update(bus=[]), r"at least one bus")


def test_partial_bench_config_allowed_when_not_complete():
    d = {"complete": False, "bus": [{"name": "bench", "interface": "virtual",
                                     "channel": "bench", "motors": ["r_knee"]}]}
    cfg = parse_bus_config(d)
    assert [x.label for x in cfg.devices] == ["r_knee"]


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_bus_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[[bus]\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_bus_config(bad)


def test_factory_kwargs_per_interface_ignore_config():
    cfg = load_bus_config(ROOT / "config/buses.toml")
    kw = factory.bus_kwargs(cfg.buses[1])
    assert kw == {"interface": "udp_multicast", "channel": "239.74.163.2", "port": 43102,
                  "hop_limit": 0, "fd": False, "ignore_config": True}
    kw = factory.bus_kwargs(load_bus_config(ROOT / "config/buses_robot.toml").buses[0])
    assert kw == {"interface": "socketcan", "channel": "can0", "fd": False,
                  "receive_own_messages": False, "ignore_config": True}
    kw = factory.bus_kwargs(load_bus_config(ROOT / "config/buses_fd.toml").buses[0])
    assert kw["fd"] is True
    virt = cfg.as_virtual("x")
    assert factory.bus_kwargs(virt.buses[0])["channel"] == "x-leg_l_upper"


def test_open_buses_calls_can_bus_with_config_kwargs(monkeypatch):
    calls = []

    class FakeBus:
        def __init__(self, **kw):
            calls.append(kw)

        def shutdown(self):
            pass

    monkeypatch.setattr(can, "Bus", FakeBus)
    cfg = load_bus_config(ROOT / "config/buses.toml")
    buses = factory.open_buses(cfg)
    assert list(buses) == [b.name for b in cfg.buses]
    assert all(c["ignore_config"] and c["hop_limit"] == 0 for c in calls)
    assert sorted(c["port"] for c in calls) == [b.port for b in cfg.buses]


def test_open_buses_failure_closes_the_opened_ones(monkeypatch):
    closed = []

    class FlakyBus:
        n = 0

        def __init__(self, **kw):
            FlakyBus.n += 1
            if FlakyBus.n == 3:
                raise OSError("no such device")

        def shutdown(self):
            closed.append(self)

    monkeypatch.setattr(can, "Bus", FlakyBus)
    with pytest.raises(can.CanInitializationError, match="bus leg_r_upper: cannot open"):
        factory.open_buses(load_bus_config(ROOT / "config/buses_robot.toml"))
    assert len(closed) == 2


def test_open_virtual_buses_for_real():
    cfg = load_bus_config(ROOT / "config/buses.toml").as_virtual(f"cfg-{uuid.uuid4().hex}")
    a, b = factory.open_buses(cfg), factory.open_buses(cfg)
    try:
        a["imu"].send(can.Message(arbitration_id=1, data=b"\x05", is_extended_id=False))
        msg = b["imu"].recv(timeout=1.0)
        assert msg is not None and msg.arbitration_id == 1 and bytes(msg.data) == b"\x05"
        assert b["ft"].recv(0) is None
    finally:
        factory.close_buses(a)
        factory.close_buses(b)


def test_drivers_have_one_loader_one_error_class_and_every_number_a_limit_and_unit():
    """drivers/ loads TOML only through robot.config (its one ConfigError); every
    numeric field of a bus config has a (lo, hi, unit) entry."""
    assert bus_config.ConfigError is robot_config.ConfigError
    for path in sorted((ROOT / "drivers").glob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                assert not node.name.endswith("ConfigError"), (path.name, node.name)
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                assert not {"tomllib", "tomli", "toml"} & set(names), (path.name, names)
    for prefix, cls in (("protocol.", bus_config.ProtocolSpec), ("host.", bus_config.HostSpec),
                        ("bus.", bus_config.BusSpec)):
        assert missing_limits(cls, bus_config.LIMITS, prefix) == [], prefix
    for key, (lo, hi, unit) in bus_config.LIMITS.items():
        assert lo <= hi and isinstance(unit, str) and unit.strip(), key
