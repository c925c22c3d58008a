"""One CLI vocabulary: the renamed options are refused naming their new names, every
usage line says ``hil ...``, ``hil --version``, and ``hil run`` / ``hil scenario``
report the same JSON keys with the same definitions."""
from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path
from types import SimpleNamespace

import pytest

from hil import cli

ROOT = Path(__file__).resolve().parents[1]
# the keys of the scenario JSON every transport reports (hil.scenarios.ScenarioResult)
SCENARIO_KEYS = {"scenario", "survived", "fall_time_s", "sim_time_s", "steps_completed", "distance_m",
                 "max_cp_error_m", "wall_time_s"}


def _main(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("argv, old, new", [
    (["scenario", "stand", "--push-impulse", "10"], "--push-impulse", "--impulse"),
    (["scenario", "stand", "--push-direction=left"], "--push-direction", "--direction"),
    (["scenario", "push", "--direction", "left", "--push-impulse", "10"], "--push-impulse", "--impulse"),
    (["run", "--push-impulse", "10"], "--push-impulse", "--impulse"),
    (["run", "--push-direction", "left"], "--push-direction", "--direction"),
    (["run", "--lcm-port", "7667"], "--lcm-port", "--lcm-url"),
    (["cmd", "--url", "memq://", "stand"], "--url", "--lcm-url"),
    (["cmd", "push", "--impulse", "10", "--direction", "left", "--duration", "0.1"], "--duration",
     "--push-duration"),
    (["console", "--url", "memq://"], "--url", "--lcm-url"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_an_old_option_name_is_refused_naming_the_new_one(argv, old, new, capsys, monkeypatch):
    monkeypatch.setattr("hil.netns.exec_inside", lambda *a, **k: pytest.fail("accepted"))
    monkeypatch.setattr("hil.operator_client.open_lcm", lambda *a, **k: pytest.fail("accepted"))
    rc, _, err = _main(argv, capsys)
    assert rc == 2 and "Traceback" not in err
    assert f"error: {old} was renamed {new}" in err, err


@pytest.mark.parametrize("argv", [[], ["scenario", "stand"], ["scenario", "walk"], ["scenario", "push"],
                                  ["scenario", "terrain"], ["identify", "com-model"], ["run"], ["cmd"],
                                  ["cmd", "push"], ["console"], ["plot"], ["netns"]],
                         ids=lambda v: " ".join(v) or "hil")
def test_every_usage_line_says_hil(argv, capsys):
    rc, out, _ = _main([*argv, "--help"], capsys)
    assert rc == 0
    assert out.startswith("usage: hil " if argv else "usage: hil ["), out[:200]
    assert "python -m" not in out.split("\n\n")[0]


def test_hil_run_module_usage_says_hil_run():
    r = subprocess.run([sys.executable, "-m", "hil.hil_run", "--bogus"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("usage: hil run ")


def test_version_prints_the_installed_package_version():
    r = subprocess.run([sys.executable, "-m", "hil.cli", "--version"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"hil {version('hubo-hil')}"


# ---------------------------------------------------------------- one JSON
def test_hil_run_counts_the_commanded_steps_that_landed():
    """hil run stops its walk after --steps touchdowns; the stop adds one step to bring the
    feet together, which the controller counts and steps_completed does not."""
    from hil.hil_run_result import add_controller_summary
    ctl = {"steps_completed": 11, "state": "exit", "faults": 0, "fault_reason": "", "loop": {}}
    info = {"controller": ctl, "survived_truth": True}
    add_controller_summary(info, 10)
    assert info["steps_completed"] == 10 and info["survived"] is True
    assert info["controller"]["steps_completed"] == 11         # the raw count stays
    short = {"controller": dict(ctl, steps_completed=7), "survived_truth": True}
    add_controller_summary(short, 10)
    assert short["steps_completed"] == 7 and short["survived"] is False
    fell = {"controller": ctl, "survived_truth": False}
    add_controller_summary(fell, 10)
    assert fell["survived"] is False


def _fake_run(result: dict):
    def run(argv, **kw):
        run.argv = argv
        return SimpleNamespace(returncode=0, stdout="summary\n" + json.dumps(result) + "\n", stderr="")
    return run


@pytest.mark.parametrize("scenario", [["walk", "--steps", "3"],
                                      ["push", "--direction", "right", "--impulse", "20", "--phase", "0.4"]])
def test_a_scenario_over_can_reports_the_scenario_keys_from_hil_runs_json(scenario, capsys, monkeypatch):
    run_json = {"ok": True, "survived": True, "fall_time_s": None, "sim_time_s": 9.5, "steps_completed": 3,
                "distance_m": 0.01, "max_cp_error_m": 0.02, "wall_time_s": 12.5, "max_delta_xi_eos_m": [0, 0],
                "fault_reason": "", "loop": {}, "sim_commands": 1, "max_delta_t_s": 0.0,
                "steps_to_recover": 2, "czmp_saturated_s": 0.1}
    fake = _fake_run(run_json)
    monkeypatch.setattr(subprocess, "run", fake)
    rc, out, err = _main(["scenario", *scenario, "--transport", "can", "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out.strip().splitlines()[-1])
    assert SCENARIO_KEYS <= set(d)
    for k in SCENARIO_KEYS - {"scenario"}:
        assert d[k] == run_json[k], k
    argv = fake.argv
    assert "--impulse" in argv and "--push-impulse" not in argv
    if scenario[0] == "push":
        assert argv[argv.index("--direction") + 1] == "right"
        assert d["steps_to_recover"] == 2 and d["pushed"] is True


@pytest.mark.parametrize("extra, passed", [([], []), (["--noise-scale", "1", "--seed", "3"],
                                                       ["--noise-scale", "1.0", "--seed", "3"])])
def test_noise_over_can_reaches_the_fake_robot_only_when_asked(extra, passed, capsys, monkeypatch):
    """No --noise-scale: the fake robot keeps its configured noise (what a CAN run has
    always had); given, hil run passes it to ``python -m sim_target.hil_sim``."""
    fake = _fake_run({"ok": True, "survived": True, "steps_completed": 3})
    monkeypatch.setattr(subprocess, "run", fake)
    rc, _, err = _main(["scenario", "walk", "--steps", "3", "--transport", "can", *extra], capsys)
    assert rc == 0, err
    got = [x for x in fake.argv if x in ("--noise-scale", "--seed")]
    assert got == passed[::2]
    for opt, v in zip(passed[::2], passed[1::2]):
        assert fake.argv[fake.argv.index(opt) + 1] == v
    from hil.hil_run import build_parser
    from hil.hil_run_config import fake_robot_argv
    sim = fake_robot_argv(build_parser().parse_args(extra), Path("sim.toml"))
    assert sim[sim.index("--config") + 2:] == passed


def test_the_direct_scenario_json_has_the_scenario_keys():
    from hil.scenarios import ScenarioResult
    d = ScenarioResult("walk", True, None, 1.0, 2, 0.0, 0.01, 0.5).to_json()
    assert set(d) == SCENARIO_KEYS


# ---------------------------------------------------------------- parameters, configs
def test_scenario_options_take_controller_params_instead_of_toml_text(tmp_path):
    from hil.controller_config import load_controller_params
    from hil.scenarios import ScenarioOptions, controller_params
    p = dataclasses.replace(load_controller_params(), liftoff_hold_max=0.0)
    got = controller_params(ScenarioOptions(params=p, ablation="no-step-time"))
    assert got.liftoff_hold_max == 0.0 and got.use_step_time is False
    assert controller_params(ScenarioOptions(params=p)) is p
    with pytest.raises(ValueError, match="config .* or params, not both"):
        controller_params(ScenarioOptions(params=p, config=str(tmp_path / "c.toml")))


def test_hil_run_writes_its_configs_with_tomli_w(tmp_path):
    from hil.hil_run import build_parser
    from hil.hil_run_config import command_sequence, sim_config, write_toml
    from hil.operator_script import load_script
    sim = sim_config("udpm://239.255.76.67:7667?ttl=0", "lockstep", 10.0)
    with open(write_toml(tmp_path / "sim.toml", sim), "rb") as fh:
        assert tomllib.load(fh) == sim
    a = build_parser().parse_args(["--impulse", "25", "--direction", "right", "--steps", "6"])
    entries = load_script(write_toml(tmp_path / "script.toml", {"command": command_sequence(a)}))
    push = next(e for e in entries if e.command == "push")
    assert (push.impulse_ns, push.direction, push.swing, push.after_steps) == (25.0, "right", "right", 4)
    assert [e.command for e in entries] == ["stand", "walk", "push", "stop", "shutdown"]
    assert next(e for e in entries if e.command == "stop").after_steps == 6


def test_hil_run_lcm_url_keeps_ttl_0():
    from hil.hil_run import build_parser
    from lcmtypes import channels
    ap = build_parser()
    assert ap.parse_args([]).lcm_url == channels.DEFAULT_HIL_URL
    assert ap.parse_args(["--lcm-url", "udpm://239.255.76.67:7700?ttl=0"]).lcm_url.endswith(":7700?ttl=0")
    for bad in ("udpm://239.255.76.67:7667?ttl=1", "memq://"):
        with pytest.raises(SystemExit):
            ap.parse_args(["--lcm-url", bad])
    assert isinstance(ap, argparse.ArgumentParser)


def test_hil_run_buses_go_to_both_children_on_udp_multicast(tmp_path):
    from drivers.bus_config import load_bus_config
    from hil.hil_run import build_parser
    from hil.hil_run_config import buses_on_udp_multicast, controller_argv, fake_robot_argv
    src = ROOT / "config" / "buses_fd_grouped.toml"
    udp_src = ROOT / "config" / "buses.toml"
    a = build_parser().parse_args(["--buses", str(src)])
    path = buses_on_udp_multicast(a.buses, tmp_path / "buses.toml")
    got, orig, udp = (load_bus_config(p) for p in (path, src, udp_src))
    assert got.protocol == orig.protocol and got.protocol.layout == "grouped"

    def layout(c):
        return [(b.name, b.motors, b.ft, b.imu, b.fd, b.bitrate, b.data_bitrate) for b in c.buses]

    def transport(c):
        return [(b.interface, b.channel, b.port, b.hop_limit) for b in c.buses]
    assert layout(got) == layout(orig) and transport(got) == transport(udp)
    # the fake robot steps physics before replying: the simulation's lock-step deadline
    assert got.host == dataclasses.replace(orig.host, rx_deadline_ms=udp.host.rx_deadline_ms)
    assert all(b.sample_point is None and b.restart_ms is None for b in got.buses)
    # a config already on udp_multicast is used as it is
    assert buses_on_udp_multicast(udp_src, tmp_path / "x.toml") == udp_src.resolve()
    assert not (tmp_path / "x.toml").exists()
    url = "udpm://239.255.76.67:7667?ttl=0"
    for argv in (controller_argv(a, url, None, path), fake_robot_argv(a, Path("sim.toml"), path)):
        assert argv[argv.index("--buses") + 1] == str(path)
    assert "--buses" not in controller_argv(a, url, None) + fake_robot_argv(a, Path("sim.toml"))


@pytest.mark.parametrize("content", [None, "not = [toml\n", "[[bus]]\n"])
def test_hil_run_refuses_a_bad_buses_file_before_starting_anything(tmp_path, content, capsys,
                                                                   monkeypatch):
    from hil import hil_run, netns
    monkeypatch.setattr(netns, "exec_inside", lambda *a, **k: pytest.fail("started"))
    path = tmp_path / "b.toml"
    if content is not None:
        path.write_text(content)
    with pytest.raises(SystemExit) as e:
        hil_run.main(["--buses", str(path)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "hil run: error: --buses: " in err and "Traceback" not in err
