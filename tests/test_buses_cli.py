"""``hil buses`` (hil/buses_cli.py) and the SocketCAN link settings of the bus config."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers.bus_config import ConfigError, load_bus_config, parse_bus_config
from hil import buses_cli

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "config"
ROBOT, FD, UDP = (str(CFG / n) for n in ("buses_robot.toml", "buses_fd.toml", "buses.toml"))


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = buses_cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_robot_buses_listed_with_devices_and_record_commands(capsys):
    rc, out, err = run(capsys, "--config", ROBOT)
    assert rc == 0 and err == ""
    for k, (name, dev) in enumerate([("leg_l_upper", "l_hip_yaw (node 0x01)"),
                                     ("leg_l_lower", "l_knee (node 0x04)"),
                                     ("leg_r_upper", "r_hip_pitch (node 0x09)"),
                                     ("leg_r_lower", "r_ankle_roll (node 0x0c)"),
                                     ("ft", "ft_right (node 0x21)"), ("imu", "imu (node 0x30)")]):
        assert (f"{name}: socketcan can{k}, 1000000 bit/s, sample-point 0.875, restart-ms 100, "
                "txqueuelen 1000") in out
        assert dev in out
        assert f"candump -L can{k} > {name}.log" in out
        assert f"can_logger -i socketcan -c can{k} -f {name}.blf" in out
    assert "6 buses, 15 devices" in out
    assert "cantools decode drivers/hubo.dbc" in out


def test_default_config_is_the_development_machines_as_for_every_tool(capsys):
    from hil import check_signs, device_cli, doctor
    assert run(capsys)[1] == run(capsys, "--config", UDP)[1].replace(UDP, str(
        buses_cli.DEFAULT_CONFIG))
    # the process-config tools default to the process config whose buses these are
    for mod in (doctor, device_cli, check_signs):
        assert mod.DEFAULT_CONFIG.name == "controller_process.toml", mod.__name__


def test_fd_buses_show_the_data_phase(capsys):
    rc, out, _ = run(capsys, "--config", FD)
    assert rc == 0
    assert ("leg_l_upper: socketcan can0, 1000000 bit/s, FD data 5000000 bit/s, sample-point 0.8, "
            "dsample-point 0.75, restart-ms 100, txqueuelen 1000") in out
    assert "can_logger -i socketcan -c can0 --fd --data-bitrate 5000000 -f leg_l_upper.blf" in out


def test_udp_multicast_buses_record_with_group_and_port(capsys):
    rc, out, _ = run(capsys, "--config", UDP)
    assert rc == 0
    assert "leg_l_upper: udp_multicast 239.74.163.1:43101, 1000000 bit/s" in out
    assert ("can_logger -i udp_multicast -c 239.74.163.6 --bus-kwargs port=43106 hop_limit=0 "
            "-f imu.blf") in out
    assert "candump -L" not in out


@pytest.mark.parametrize("path", [ROBOT, FD, UDP])
def test_json_keys(capsys, path):
    rc, out, _ = run(capsys, "--config", path, "--json")
    assert rc == 0
    doc = json.loads(out.splitlines()[-1])
    assert set(doc) == {"config", "buses"} and doc["config"] == path
    cfg = load_bus_config(path)
    assert [b["name"] for b in doc["buses"]] == [b.name for b in cfg.buses]
    for b, spec in zip(doc["buses"], cfg.buses):
        assert set(b) == {"name", "interface", "channel", "port", "bitrate", "fd", "data_bitrate",
                          "sample_point", "data_sample_point", "restart_ms", "txqueuelen",
                          "devices", "record"}
        assert b["interface"] == spec.interface and b["channel"] == spec.channel
        assert b["port"] == spec.port and b["fd"] == spec.fd
        assert [d["name"] for d in b["devices"]] == [d.label for d in spec.devices]
        assert all(set(d) == {"name", "kind", "node"} for d in b["devices"])
        assert b["record"] == buses_cli.record_commands(spec)
    assert sum(len(b["devices"]) for b in doc["buses"]) == 15


def test_ip_commands_classical(capsys):
    rc, out, err = run(capsys, "--config", ROBOT, "--ip-commands")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert len(lines) == 24
    for k in range(6):
        assert lines[4 * k:4 * k + 4] == [
            f"ip link set dev can{k} down",
            f"ip link set dev can{k} type can bitrate 1000000 sample-point 0.875 fd off "
            "restart-ms 100",
            f"ip link set dev can{k} txqueuelen 1000",
            f"ip link set dev can{k} up"]


def test_ip_commands_fd(capsys):
    rc, out, _ = run(capsys, "--config", FD, "--ip-commands")
    assert rc == 0
    assert ("ip link set dev can5 type can bitrate 1000000 sample-point 0.8 dbitrate 5000000 "
            "dsample-point 0.75 fd on restart-ms 100") in out.splitlines()


def test_ip_commands_without_socketcan_bus_exit_2(capsys):
    rc, out, err = run(capsys, "--config", UDP, "--ip-commands")
    assert rc == 2 and out == ""
    assert "no socketcan bus" in err and "udp_multicast" in err and "--vcan" in err


def test_vcan_layout(capsys):
    for path in (UDP, ROBOT):
        rc, out, _ = run(capsys, "--config", path, "--vcan")
        assert rc == 0
        lines = out.splitlines()
        assert len(lines) == 12
        assert lines[:2] == ["ip link show dev vcan0 >/dev/null 2>&1 || "
                             "ip link add dev vcan0 type vcan", "ip link set dev vcan0 up"]
        assert lines[-1] == "ip link set dev vcan5 up"


def test_vcan_channel_gets_vcan_commands(capsys, write_toml):
    d = {"complete": False, "bus": [{"name": "a", "interface": "socketcan", "channel": "vcan3",
                                     "motors": ["l_knee"]}]}
    rc, out, _ = run(capsys, "--config", str(write_toml("v.toml", d)), "--ip-commands")
    assert rc == 0
    assert out.splitlines() == buses_cli.vcan_commands("vcan3")


@pytest.mark.parametrize("argv, named", [
    (["--bogus"], "--bogus"),
    (["--config", "/nonexistent/buses.toml"], "--config"),
    (["--config"], "--config"),
    (["--vcan", "--ip-commands"], "--ip-commands"),
    (["--json", "--vcan"], "--vcan"),
])
def test_bad_options_exit_2(capsys, argv, named):
    rc, _, err = run(capsys, *argv)
    assert rc == 2
    assert named in err and "Traceback" not in err


def test_bad_config_exit_2(capsys, tmp_path):
    bad = tmp_path / "b.toml"
    bad.write_text("[[bus]]\nname = 'x'\n")
    rc, _, err = run(capsys, "--config", str(bad))
    assert rc == 2 and str(bad) in err and "Traceback" not in err


# ---------------------------------------------------------------- the link settings
def _one_bus(**kw) -> dict:
    bus = {"name": "a", "interface": "socketcan", "channel": "can0", "motors": ["l_knee"]}
    return {"complete": False, "bus": [{**bus, **kw}]}


@pytest.mark.parametrize("field, value", [("sample_point", 0.875), ("restart_ms", 100),
                                          ("txqueuelen", 1000)])
def test_link_settings_only_for_socketcan(field, value):
    d = _one_bus(interface="udp_multicast", channel="239.74.163.1", port=43101,
                 **{field: value})
    with pytest.raises(ConfigError, match=rf"bus\[a\]\.{field}: only for socketcan"):
        parse_bus_config(d, "x.toml")
    assert getattr(parse_bus_config(_one_bus(**{field: value})).buses[0], field) == value


def test_data_sample_point_only_with_fd():
    with pytest.raises(ConfigError, match=r"bus\[a\]\.data_sample_point: only with fd = true"):
        parse_bus_config(_one_bus(data_sample_point=0.75), "x.toml")
    b = parse_bus_config(_one_bus(fd=True, data_bitrate=5_000_000, data_sample_point=0.75)).buses[0]
    assert buses_cli.link_commands(b)[1] == ("ip link set dev can0 type can bitrate 1000000 "
                                             "dbitrate 5000000 dsample-point 0.75 fd on")


@pytest.mark.parametrize("field, value, shown", [
    ("sample_point", 0.99, "[0.5, 0.95] fraction of the nominal bit time"),
    ("restart_ms", -1, "[0, 60000] ms"),
    ("txqueuelen", 5, "[10, 100000] frames"),
    ("sample_point", "0.8", "must be a number"),
])
def test_link_settings_limits_named(field, value, shown):
    with pytest.raises(ConfigError) as e:
        parse_bus_config(_one_bus(**{field: value}), "x.toml")
    assert f"x.toml: bus[a].{field}" in str(e.value) and shown in str(e.value)


def test_unset_link_settings_leave_the_kernel_alone():
    b = parse_bus_config(_one_bus()).buses[0]
    assert buses_cli.link_commands(b) == ["ip link set dev can0 down",
                                          "ip link set dev can0 type can bitrate 1000000 fd off",
                                          "ip link set dev can0 up"]
