"""The fake robot's config loader (``sim_target.sim_config``): typed tables, limits
with units for every number, the [noise] table of the one sensor model, and the
``hil sim`` options that choose the noise (``--noise-scale``, ``--seed``)."""
from __future__ import annotations

import copy
import dataclasses
import tomllib
from pathlib import Path

import pytest

from robot import config
from robot.config import ConfigError, missing_limits
from sim_target import hil_sim, sim_config
from sim_target.devices import DriverSpec
from sim_target.emulator_config import LatencySpec
from sim_target.faults import ErrorFrameFault
from sim_target.sensor_model import EXACT, NoiseParams, SensorNoise

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "config" / "sim_can.toml"
TABLES = {"clock.": sim_config.ClockSpec, "noise.": sim_config.NoiseRun,
          "latency.": LatencySpec, "driver.": DriverSpec, "run.": sim_config.RunSpec,
          "fault.": sim_config.DelayFault, "faults.error_frames.": ErrorFrameFault,
          "faults.": sim_config.FaultsTable}


def raw() -> dict:
    with open(SIM, "rb") as fh:
        return tomllib.load(fh)


def parse(d: dict):
    return sim_config.parse_sim_config(d, SIM.parent, "sim_can.toml")


def test_every_number_has_limits_with_a_unit_and_no_limit_is_for_nothing():
    names = set()
    for prefix, cls in TABLES.items():
        assert missing_limits(cls, sim_config.LIMITS, prefix) == [], prefix
        names |= set(config.numeric_fields(cls, prefix))
    assert missing_limits(NoiseParams, sim_config.LIMITS, "noise.") == []
    names |= set(config.numeric_fields(NoiseParams, "noise."))
    for plant in sim_config.PLANTS.values():
        assert missing_limits(plant.args, sim_config.LIMITS, "plant.args.") == []
        names |= set(config.numeric_fields(plant.args, "plant.args."))
    assert set(sim_config.LIMITS) == names


def test_shipped_noise_is_the_sensor_model_with_its_figures():
    n = sim_config.load_sim_config(SIM).emulator.noise
    assert isinstance(n, SensorNoise) and n.seed == 1 and n.scale == 1.0
    assert n.params.encoder_resolution_rad == 0.0 and n.params.qd_rad_s == raw()["noise"]["qd_rad_s"]


def test_a_noise_figure_left_out_is_zero_and_no_noise_table_is_exact():
    d = raw()
    d["noise"] = {"seed": 4, "force_n": 0.5}
    n = parse(d).emulator.noise
    assert n.params == dataclasses.replace(EXACT, force_n=0.5) and n.seed == 4 and n.scale == 1.0
    del d["noise"]
    assert parse(d).emulator.noise == SensorNoise()


@pytest.mark.parametrize("noise, match", [
    ({"colour": 1}, r"unknown field\(s\) noise\.colour \(allowed: accel_m_s2, "),
    ({"scale": 11.0}, r"noise\.scale = 11\.0 is outside \[0\.0, 10\.0\]"),
    ({"scale": float("nan")}, r"noise\.scale must be a finite number"),
    ({"seed": -1}, r"noise\.seed = -1 is outside \[0, "),
    ({"seed": 1.5}, r"noise\.seed must be an integer"),
    ({"encoder_resolution_rad": 0.001, "q_rad": 0.01},
     r"sim_can\.toml: noise: NoiseParams\.q_rad = 0\.01 needs encoder_resolution_rad = 0"),
    ({"encoder_resolution_rad": "fine"}, r"noise\.encoder_resolution_rad must be a number"),
])
def test_bad_noise_tables_name_the_field_and_the_limit(noise, match):
    d = raw()
    d["noise"] = noise
    with pytest.raises(ConfigError, match=match):
        parse(d)


@pytest.mark.parametrize("table, match", [
    ({"plant": {"name": "robot_sim", "colour": 1}}, r"unknown field\(s\) plant\.colour"),
    ({"plant": {"name": 3}}, r"plant\.name must be a string"),
    ({"plant": []}, r"\[plant\] must be a table"),
    ({"faults": {"drop_fraction": "some"}}, r"faults\.drop_fraction must be a number"),
    ({"faults": {"burst": 1}}, r"unknown field\(s\) faults\.burst"),
    ({"run": {"max_steps": 1.5}}, r"run\.max_steps must be an integer"),
    ({"wiring": 1}, r"wiring: unknown field"),
])
def test_every_table_is_typed_and_strict(table, match):
    d = copy.deepcopy(raw())
    d.update(table)
    with pytest.raises(ConfigError, match=match):
        parse(d)


def test_the_bench_plant_factory_form_still_loads():
    """bench/bench_hil.py writes ``factory = "module:callable"`` naming a project plant."""
    d = raw()
    d["plant"] = {"factory": "sim_target.robot_sim:RobotSim", "args": {"payload_kg": 2.0}}
    cfg = parse(d)
    assert cfg.plant == "robot_sim" and cfg.plant_args == {"payload_kg": 2.0}


def test_with_noise_gives_direct_modes_model_and_seed():
    cfg = sim_config.load_sim_config(SIM)
    assert sim_config.with_noise(cfg, None, None) == cfg
    n = sim_config.with_noise(cfg, 2.0, None).emulator.noise
    assert n == SensorNoise(NoiseParams(), 2.0, 1)
    n = sim_config.with_noise(cfg, None, 7).emulator.noise
    assert n == dataclasses.replace(cfg.emulator.noise, seed=7)
    assert sim_config.with_noise(cfg, 0.0, 3).emulator.noise == SensorNoise(NoiseParams(), 0.0, 3)


def _main_cfg(monkeypatch, argv):
    seen = {}

    def serve(cfg, should_stop, out=None, factory=None):
        seen["cfg"] = cfg
        return {"steps": 0}
    monkeypatch.setattr(hil_sim, "run", serve)
    assert hil_sim.main(["--config", str(SIM), *argv]) == hil_sim.EXIT_OK
    return seen["cfg"]


def test_hil_sim_noise_options(monkeypatch, capsys):
    shipped = sim_config.load_sim_config(SIM).emulator.noise
    assert _main_cfg(monkeypatch, []).emulator.noise == shipped
    assert _main_cfg(monkeypatch, ["--noise-scale", "1", "--seed", "3"]).emulator.noise == \
        SensorNoise(NoiseParams(), 1.0, 3)
    assert _main_cfg(monkeypatch, ["--seed", "4294967295"]).emulator.noise.seed == 2 ** 32 - 1


@pytest.mark.parametrize("argv, words", [
    (["--noise-scale", "nan"], "--noise-scale"),
    (["--noise-scale", "10.5"], "--noise-scale"),
    (["--noise-scale", "-1"], "--noise-scale"),
    (["--seed", "-1"], "--seed"),
    (["--seed", "4294967296"], "--seed"),
    (["--seed", "1.5"], "--seed"),
])
def test_hil_sim_refuses_bad_noise_options_with_status_2(argv, words, capsys):
    with pytest.raises(SystemExit) as e:
        hil_sim.main(["--config", str(SIM), *argv])
    assert e.value.code == hil_sim.EXIT_USAGE
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


def test_hil_sim_buses_option_replaces_the_configs_buses(monkeypatch, capsys):
    grouped = ROOT / "config" / "buses_fd_grouped.toml"
    cfg = _main_cfg(monkeypatch, ["--buses", str(grouped)])
    assert cfg.buses.protocol.layout == "grouped" and cfg.buses.source == str(grouped)
    assert [b.interface for b in cfg.buses.buses] == ["socketcan"] * 6
    shipped = _main_cfg(monkeypatch, [])
    assert shipped.buses.protocol.layout == "per_joint"
    assert Path(shipped.buses.source).name == "buses.toml"
    # everything else is the sim config's
    assert dataclasses.replace(cfg, buses=shipped.buses) == shipped


@pytest.mark.parametrize("content, words", [
    (None, "--buses: no such file"),
    ("not = [toml\n", "--buses: "),
    ('[[bus]]\nname = "a"\ninterface = "virtual"\nchannel = "a"\nmotors = ["l_knee"]\n',
     "--buses: "),                                   # valid TOML, an incomplete robot
])
def test_hil_sim_refuses_a_bad_buses_file_with_status_2(tmp_path, content, words, capsys):
    path = tmp_path / "buses.toml"
    if content is not None:
        path.write_text(content)
    try:
        rc = hil_sim.main(["--config", str(SIM), "--buses", str(path)])
    except SystemExit as e:
        rc = e.code
    assert rc == hil_sim.EXIT_USAGE
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    if content is not None:
        assert str(path) in err
