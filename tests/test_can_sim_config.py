"""``hil sim`` configuration (config/sim_can.toml) and its runner."""
from __future__ import annotations

import copy
import dataclasses
import io
import json
import signal
import threading
import tomllib
import uuid
from pathlib import Path

import pytest

from drivers.bus_config import load_bus_config
from drivers.robot_bus import RobotBus
from robot.config import ConfigError
from robot.types import JointCommands, JointMode
from sim_target import hil_sim, sim_config
from tests.test_can_fakeplant import FakePlant

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "config" / "sim_can.toml"


def raw() -> dict:
    with open(SIM, "rb") as fh:
        return tomllib.load(fh)


def test_shipped_sim_config_loads():
    cfg = sim_config.load_sim_config(SIM)
    assert cfg.emulator.clock == "lockstep" and cfg.emulator.control_rate_hz == 500
    assert cfg.plant == "robot_sim" and cfg.plant_args == {}
    assert cfg.buses.buses[0].interface == "udp_multicast"
    assert cfg.emulator.latency.ft_ticks == 1
    assert cfg.emulator.faults.drop_fraction == 0.0


def _bad(mutate, match):
    d = copy.deepcopy(raw())
    mutate(d)
    with pytest.raises(ConfigError, match=match):
        sim_config.parse_sim_config(d, SIM.parent, "sim_can.toml")


def test_sim_config_errors_name_field_and_limit():
    _bad(lambda d: d["clock"].update(mode="fast"),
         r"sim_can\.toml: clock\.mode = 'fast' must be one of lockstep \| realtime")
    _bad(lambda d: d["clock"].update(control_rate_hz=0),
         r"clock\.control_rate_hz = 0\.0 is outside \[1\.0, 10000\.0\] Hz")
    _bad(lambda d: d["faults"].update(drop_fraction=1.5),
         r"faults\.drop_fraction = 1\.5 is outside \[0\.0, 1\.0\]")
    _bad(lambda d: d["latency"].update(ft_ticks=100), r"latency\.ft_ticks = 100 is outside \[0, 60\] ticks")
    _bad(lambda d: d["noise"].update(force_n=-1.0), r"noise\.force_n = -1\.0 is outside \[0\.0, 500\.0\] N")
    _bad(lambda d: d["noise"].update(q_rad=float("nan")), r"noise\.q_rad must be a finite number, got nan")
    _bad(lambda d: d["noise"].update(gyro_rad_s=float("inf")), r"noise\.gyro_rad_s must be a finite number")
    _bad(lambda d: d["noise"].update(colour=1), r"unknown field\(s\) noise\.colour")
    _bad(lambda d: d["faults"].update(delay=[{"device": "imu"}]), r"missing field faults\.delay\[0\]\.ticks")
    _bad(lambda d: d["faults"].update(silence=[{"device": "r_elbow"}]),
         r"faults\.silence\[0\]\.device = 'r_elbow' must be one of")
    _bad(lambda d: d["faults"].update(saturate=[{"device": "r_knee"}]),
         r"faults\.saturate\[0\]\.device = 'r_knee' must be one of ft_left, ft_right, imu")
    _bad(lambda d: d["faults"].update(error_frames=[{"bus": "ft", "kind": "fire"}]),
         r"faults\.error_frames\[0\]\.kind = 'fire' must be one of")
    _bad(lambda d: d["faults"].update(error_frames=[{"bus": "nope", "kind": "bus_off"}]),
         r"faults\.error_frames\[0\]\.bus = 'nope' must be one of")
    _bad(lambda d: d.update(buses="missing.toml"), r"missing\.toml: file not found")


@pytest.mark.parametrize("plant, match", [
    ({"factory": "os:system", "args": {"command": "touch /tmp/pwned"}},
     r"plant\.factory = 'os:system': not one of the project's plants"),
    ({"factory": "nocolon"}, r"plant\.factory = 'nocolon': not one of the project's plants"),
    ({"name": "os:system"}, r"plant\.name = 'os:system' must be one of robot_sim \| bridged_robot_sim"),
    ({"name": "robot_sim", "args": {"model_path": "/etc/passwd"}},
     r"unknown field\(s\) plant\.args\.model_path"),
    ({"name": "robot_sim", "args": {"payload_kg": 100.0}},
     r"plant\.args\.payload_kg = 100\.0 is outside \[0\.0, 40\.0\] kg"),
    ({"name": "robot_sim", "args": {"url": "udpm://239.255.76.67:7667?ttl=0"}},
     r"unknown field\(s\) plant\.args\.url"),
    ({"name": "bridged_robot_sim", "args": {"url": "udpm://239.255.76.67:7667?ttl=16"}},
     r"plant\.args\.url = .*ttl = 16 is above lcm\.max_ttl = 0"),
    ({"name": "bridged_robot_sim", "args": {"gantry": 1}}, r"plant\.args\.gantry must be true or false"),
])
def test_plant_is_one_of_the_projects_plants_with_checked_arguments(plant, match):
    _bad(lambda d: d.update(plant=plant), match)


def test_old_factory_form_names_a_project_plant():
    d = raw()
    d["plant"] = {"factory": "sim_target.lcm_sim_bridge:bridged_robot_sim",
                  "args": {"url": "udpm://239.255.76.67:7667?ttl=0", "gantry": True}}
    cfg = sim_config.parse_sim_config(d, SIM.parent)
    assert cfg.plant == "bridged_robot_sim"
    assert cfg.plant_args == {"url": "udpm://239.255.76.67:7667?ttl=0", "gantry": True}


def test_fault_tables_parse():
    d = raw()
    d["faults"] = {"drop_fraction": 0.01,
                   "silence": [{"device": "r_knee", "from_step": 10, "to_step": 20}],
                   "delay": [{"device": "ft_left", "ticks": 2}],
                   "saturate": [{"device": "imu"}],
                   "error_frames": [{"bus": "ft", "kind": "bus_off", "at_step": 3}]}
    f = sim_config.parse_sim_config(d, SIM.parent).emulator.faults
    assert f.silence[0].window.active(15) and not f.silence[0].window.active(21)
    assert f.delay[0].ticks == 2 and f.error_frames[0].kind == "bus_off"


def test_main_reports_bad_config(tmp_path, capsys):
    bad = tmp_path / "sim.toml"
    bad.write_text('buses = "nope.toml"\n')
    assert hil_sim.main(["--config", str(bad)]) == 2
    assert "nope.toml: file not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        hil_sim.main(["--config", str(SIM), "--plant", "os:system"])
    assert e.value.code == 2
    assert "--plant: invalid choice: 'os:system'" in capsys.readouterr().err


def test_run_serves_lockstep_in_a_thread_until_max_steps():
    buses = load_bus_config(ROOT / "config/buses.toml").as_virtual(f"sim-{uuid.uuid4().hex}")
    cfg = sim_config.parse_sim_config(raw(), SIM.parent, buses=buses)
    cfg = dataclasses.replace(cfg, run=sim_config.RunSpec(idle_timeout_s=5.0, max_steps=40))
    result: dict = {}
    out = io.StringIO()

    def serve():
        result.update(hil_sim.run(cfg, out=out, factory=FakePlant))

    host = RobotBus(buses)
    th = threading.Thread(target=serve, daemon=True)
    try:
        th.start()
        # wait for the emulator's buses (the "ready" line) without sleeping blindly
        for _ in range(2000):
            if "ready" in out.getvalue():
                break
            th.join(timeout=0.005)
        assert "ready" in out.getvalue()
        cmd = JointCommands.safe()
        cmd.mode[:] = JointMode.DAMPING
        fresh = sum(host.tick(cmd, k * 0.002).fresh for k in range(40))
        th.join(timeout=10.0)
    finally:
        host.close()
    assert not th.is_alive()
    assert result["steps"] == 40 and fresh >= 35


# ---------------------------------------------------------------- hil sim exit codes
def _virtual_sim_config(tmp_path: Path) -> Path:
    """sim_can.toml on python-can ``virtual`` buses (unique channels): in-process, no
    traffic leaves this process."""
    from tomli_w import dumps as toml_dumps
    buses = tomllib.load(open(ROOT / "config" / "buses.toml", "rb"))
    tag = uuid.uuid4().hex
    for b in buses["bus"]:
        b.update(interface="virtual", channel=f"simexit-{tag}-{b['name']}")
        b.pop("port"), b.pop("hop_limit")
    (tmp_path / "buses.toml").write_text(toml_dumps(buses))
    sim = raw()
    sim["buses"] = "buses.toml"
    (tmp_path / "sim.toml").write_text(toml_dumps(sim))
    return tmp_path / "sim.toml"


def test_exit_0_after_a_clean_stop_with_the_statistics_last(tmp_path, capsys):
    cfg = _virtual_sim_config(tmp_path)
    assert hil_sim.main(["--config", str(cfg), "--idle-timeout", "0.05"]) == hil_sim.EXIT_OK
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].startswith("hil sim: ready clock=lockstep")
    assert json.loads(out[-1])["steps"] == 0


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, hil_sim.EXIT_INTERRUPTED),
                                       (signal.SIGTERM, hil_sim.EXIT_OK)])
def test_exit_130_when_interrupted_0_when_asked_to_stop(tmp_path, monkeypatch, capsys, sig, code):
    seen = {}

    def serve(cfg, should_stop, out=None, factory=None):
        signal.raise_signal(sig)            # delivered to main's handler, as from a shell
        seen["stop"] = should_stop()
        return {"steps": 0}

    monkeypatch.setattr(hil_sim, "run", serve)
    assert hil_sim.main(["--config", str(_virtual_sim_config(tmp_path))]) == code
    assert seen["stop"] is True
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored


def test_exit_1_on_an_error_while_running_naming_it(tmp_path, monkeypatch, capsys):
    def serve(*a, **k):
        raise OSError(19, "No such device")

    monkeypatch.setattr(hil_sim, "run", serve)
    assert hil_sim.main(["--config", str(_virtual_sim_config(tmp_path))]) == hil_sim.EXIT_ERROR
    err = capsys.readouterr().err
    assert "hil sim: error: OSError: [Errno 19] No such device (at test_can_sim_config.py:" in err
    assert "Traceback" not in err


def test_exit_2_on_bad_arguments_or_config(tmp_path, capsys):
    bad = tmp_path / "sim.toml"
    bad.write_text('buses = "buses.toml"\n[noise]\nq_rad = nan\n')
    (tmp_path / "buses.toml").write_text((ROOT / "config" / "buses.toml").read_text())
    assert hil_sim.main(["--config", str(bad)]) == hil_sim.EXIT_USAGE
    assert "noise.q_rad must be a finite number, got nan" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        hil_sim.main(["--idle-timeout", "nan"])
    assert e.value.code == hil_sim.EXIT_USAGE
