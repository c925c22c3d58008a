"""``hil sim`` configuration (config/sim_can.toml) and its runner."""
from __future__ import annotations

import copy
import dataclasses
import io
import threading
import tomllib
import uuid
from pathlib import Path

import pytest

from drivers.bus_config import ConfigError, load_bus_config
from drivers.robot_bus import RobotBus
from hil.control.types import JointCommands, JointMode
from sim_target import hil_sim

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "config" / "sim_can.toml"


def raw() -> dict:
    with open(SIM, "rb") as fh:
        return tomllib.load(fh)


def test_shipped_sim_config_loads():
    cfg = hil_sim.load_sim_config(SIM)
    assert cfg.emulator.clock == "lockstep" and cfg.emulator.control_rate_hz == 500
    assert cfg.plant_factory == "sim_target.robot_sim:RobotSim"
    assert cfg.buses.buses[0].interface == "udp_multicast"
    assert cfg.emulator.latency.ft_ticks == 1
    assert cfg.emulator.faults.drop_fraction == 0.0


def _bad(mutate, match):
    d = copy.deepcopy(raw())
    mutate(d)
    with pytest.raises(ConfigError, match=match):
        hil_sim.parse_sim_config(d, SIM.parent, "sim_can.toml")


def test_sim_config_errors_name_field_and_limit():
    _bad(lambda d: d["clock"].update(mode="fast"), r"clock\.mode = 'fast': must be lockstep")
    _bad(lambda d: d["clock"].update(control_rate_hz=0), r"clock\.control_rate_hz = 0: must be in 1\.\.10000")
    _bad(lambda d: d["faults"].update(drop_fraction=1.5), r"faults\.drop_fraction = 1\.5: must be in 0\.\.1")
    _bad(lambda d: d["latency"].update(ft_ticks=100), r"latency\.ft_ticks = 100: must be in 0\.\.60")
    _bad(lambda d: d["noise"].update(force_n=-1.0), r"noise\.force_n = -1\.0: must be >= 0")
    _bad(lambda d: d["noise"].update(colour=1), r"noise\.colour: unknown field")
    _bad(lambda d: d["faults"].update(delay=[{"device": "imu"}]), r"faults\.delay\[0\]\.ticks: required")
    _bad(lambda d: d["plant"].update(factory="nocolon"), r"plant\.factory = 'nocolon'")
    _bad(lambda d: d.update(buses="missing.toml"), r"missing\.toml: file not found")


def test_fault_tables_parse():
    d = raw()
    d["faults"] = {"drop_fraction": 0.01,
                   "silence": [{"device": "r_knee", "from_step": 10, "to_step": 20}],
                   "delay": [{"device": "ft_left", "ticks": 2}],
                   "saturate": [{"device": "imu"}],
                   "error_frames": [{"bus": "ft", "kind": "bus_off", "at_step": 3}]}
    f = hil_sim.parse_sim_config(d, SIM.parent).emulator.faults
    assert f.silence[0].window.active(15) and not f.silence[0].window.active(21)
    assert f.delay[0].ticks == 2 and f.error_frames[0].kind == "bus_off"


def test_main_reports_bad_config(tmp_path, capsys):
    bad = tmp_path / "sim.toml"
    bad.write_text('buses = "nope.toml"\n')
    assert hil_sim.main(["--config", str(bad)]) == 2
    assert "nope.toml: file not found" in capsys.readouterr().err
    assert hil_sim.main(["--config", str(SIM), "--plant", "no_such_module:X"]) == 2
    assert "cannot import no_such_module" in capsys.readouterr().err


def test_run_serves_lockstep_in_a_thread_until_max_steps():
    buses = load_bus_config(ROOT / "config/buses.toml").as_virtual(f"sim-{uuid.uuid4().hex}")
    cfg = hil_sim.parse_sim_config(raw(), SIM.parent, buses=buses)
    cfg = dataclasses.replace(cfg, plant_factory="tests.test_can_fakeplant:FakePlant",
                              run=hil_sim.RunSpec(idle_timeout_s=5.0, max_steps=40))
    result: dict = {}
    out = io.StringIO()

    def serve():
        result.update(hil_sim.run(cfg, out=out))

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
