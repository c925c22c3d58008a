"""``hil device`` in-process (hil/device_cli.py) and the buses' lock (hil/device_lock.py):
what needs no bus. Against the fake robot: tests/test_device_netns.py."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from hil import controller_process, device_cli, device_lock
from hil import cli

ROOT = Path(__file__).resolve().parents[1]
PROCESS = str(ROOT / "config" / "controller_process.toml")
BUSES = ROOT / "config" / "buses.toml"


@pytest.fixture(autouse=True)
def runtime_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    return tmp_path


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = device_cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_list_names_every_device_with_bus_node_kind(capsys):
    rc, out, err = run(capsys, "--config", PROCESS, "list")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert lines[3].split() == ["l_knee", "motor", "bus", "leg_l_lower", "node", "0x04"]
    assert lines[12].split() == ["ft_left", "ft", "bus", "ft", "node", "0x20"]
    assert lines[14].split() == ["imu", "imu", "bus", "imu", "node", "0x30"]
    assert lines[15] == f"15 devices on 6 buses ({BUSES})"


def test_list_json_and_the_default_config(capsys):
    import json
    rc, out, _ = run(capsys, "list", "--json")
    devs = json.loads(out.splitlines()[-1])["devices"]
    assert rc == 0 and len(devs) == 15
    assert devs[9] == {"name": "r_knee", "kind": "motor", "bus": "leg_r_lower", "node": 10}


def test_registered_as_hil_device(capsys):
    assert cli.main(["device", "--config", PROCESS, "list"]) == 0
    assert "15 devices" in capsys.readouterr().out


@pytest.mark.parametrize("argv, words", [
    (("query", "l_kne"), ["unknown device 'l_kne'", "l_knee", "ft_left", "imu"]),
    (("clear", "nope"), ["unknown device 'nope'", "r_ankle_roll"]),
    (("mode", "l_knee", "impedance"), ["IMPEDANCE refused", "off, damping"]),
    (("mode", "l_knee", "IMPEDANCE"), ["IMPEDANCE refused"]),
    (("mode", "l_knee", "fast"), ["must be one of off, damping, got 'fast'"]),
    (("mode", "imu", "off"), ["imu is not a motor driver"]),
    (("clear", "ft_left"), ["ft_left is not a motor driver"]),
    (("tare", "l_knee"), ["l_knee is not an F/T sensor"]),
])
def test_bad_requests_exit_2_naming_the_reason(capsys, argv, words):
    rc, out, err = run(capsys, "--config", PROCESS, *argv)
    assert rc == 2 and out == "" and "Traceback" not in err
    assert err.startswith("hil device: error: ")
    for w in words:
        assert w in err, err


def test_bad_option_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        device_cli.main(["--port-base", "80", "list"])
    assert e.value.code == 2 and "--port-base" in capsys.readouterr().err


@pytest.fixture
def holder(runtime_dir):
    """Another process holding the buses' lock of config/buses.toml (its pid)."""
    code = ("import sys; from hil import device_lock; "
            f"device_lock.acquire({str(BUSES)!r}); print('held', flush=True); sys.stdin.read()")
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        assert p.stdout.readline().strip() == "held"
        yield p.pid
    finally:
        p.stdin.close()
        p.wait(30)


@pytest.mark.parametrize("argv", [("clear", "l_knee"), ("mode", "l_knee", "off"),
                                  ("query", "imu"), ("tare", "ft_right")])
def test_refused_naming_the_pid_while_the_buses_are_held(capsys, holder, argv):
    rc, out, err = run(capsys, "--config", PROCESS, *argv)
    assert rc == 1 and out == ""
    assert f"buses held by pid {holder}" in err and "hil console" in err, err


def test_list_works_while_the_buses_are_held(capsys, holder):
    rc, out, _ = run(capsys, "--config", PROCESS, "list")
    assert rc == 0 and "15 devices" in out


def test_a_second_controller_exits_1_naming_the_holder(capsys, holder):
    rc = controller_process.main(["--config", PROCESS, "--max-ticks", "1", "--no-rt"])
    err = capsys.readouterr().err
    assert rc == 1 and f"hil controller: error: buses held by pid {holder}" in err, err


def test_lock_file_dir_0700_pid_inside_released_on_close(runtime_dir):
    fd = device_lock.acquire(BUSES)
    path = device_lock.lock_path(BUSES)
    try:
        assert path.parent == runtime_dir / "hubo-hil"
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
        assert device_lock.holder(path) == os.getpid()
        with pytest.raises(device_lock.BusesHeld) as e:
            device_lock.acquire(BUSES)            # another open file: flock conflicts
        assert e.value.pid == os.getpid()
    finally:
        device_lock.release(fd)
    device_lock.release(device_lock.acquire(BUSES))


def test_lock_key_is_the_absolute_bus_config_and_port_base(monkeypatch, tmp_path):
    monkeypatch.chdir(BUSES.parent)
    assert device_lock.lock_path("buses.toml") == device_lock.lock_path(BUSES)
    assert device_lock.lock_path(BUSES, 17000) != device_lock.lock_path(BUSES)
    assert device_lock.lock_path(BUSES) != device_lock.lock_path(BUSES.parent / "buses_robot.toml")
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert device_lock.lock_path(BUSES).parent == Path(f"/tmp/hubo-hil-{os.getuid()}")


def test_a_lock_dir_open_to_others_is_refused(runtime_dir, capsys):
    d = runtime_dir / "hubo-hil"
    d.mkdir(mode=0o755)
    d.chmod(0o755)
    with pytest.raises(PermissionError, match="mode 0700"):
        device_lock.acquire(BUSES)
    rc, out, err = run(capsys, "--config", PROCESS, "clear", "l_knee")
    assert rc == 1 and "cannot take the buses' lock" in err and "mode 0700" in err
