"""Every number of every config file kind has limits and a unit in its one table, and
each limit holds: for every entry, NaN, infinity, and a value just below and just
above the limit are refused with a ConfigError that names the file, the field, the
value and the limit. Paths must exist and load, enumerations are checked, the fake
robot's plant is one of the project's own by name. The cases of issue 14 are
reproduced here against the shipped files."""
from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import tomllib
import uuid
from pathlib import Path

import pytest

from drivers import bus_config
from drivers.protocol import MOTOR_CMD, MOTOR_FB
from hil import controller_config, process_config
from robot import config
from robot.config import ConfigError, build, limit_text, missing_limits
from hil.control.params import ControllerParams
from sim_target import emulator_config, faults, hil_sim, sim_config
from sim_target import devices as sim_devices
from sim_target.sensor_model import NoiseParams

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "config"


def toml(name: str) -> dict:
    with open(CFG / name, "rb") as fh:
        return tomllib.load(fh)


def _set(d: dict, dotted: str, value) -> None:
    *path, last = dotted.split(".")
    for k in path:
        d = d.setdefault(k, {})
    if isinstance(d.get(last), list):      # a list of numbers: the first one
        d[last] = [value, *d[last][1:]]
    else:
        d[last] = value


def _outside(lim: tuple) -> list:
    """NaN, +inf, just below and just above [lo, hi] (integers: by one)."""
    lo, hi = lim[0], lim[1]
    if isinstance(lo, int) and isinstance(hi, int):
        return [lo - 1, hi + 1]
    step = max(abs(lo), abs(hi), 1.0) * 1e-6
    return [float("nan"), float("inf"), lo - step, hi + step]


def _assert_names(err: ConfigError, src: str, field: str, value, lim) -> None:
    msg = str(err)
    assert msg.startswith(f"{src}: {field}"), msg
    if isinstance(value, float) and not math.isfinite(value):
        assert "must be a finite number" in msg, msg
    else:
        assert f"= {value!r} is outside {limit_text(lim)}" in msg, msg


def _limit_cases(limits: dict, keys=None):
    return [pytest.param(k, v, id=f"{k}={v!r}") for k in (keys or limits)
            for v in _outside(limits[k])]


# ---------------------------------------------------------------- the tables
def test_every_numeric_field_of_every_file_kind_has_limits_and_a_unit():
    assert missing_limits(ControllerParams, controller_config.LIMITS) == []
    assert missing_limits(process_config.ProcessConfig, process_config.LIMITS) == []
    assert missing_limits(bus_config.ProtocolSpec, bus_config.LIMITS, "protocol.") == []
    assert missing_limits(bus_config.HostSpec, bus_config.LIMITS, "host.") == []
    assert missing_limits(bus_config.BusSpec, bus_config.LIMITS, "bus.") == []
    sim = {"clock.": sim_config.ClockSpec, "noise.": sim_config.NoiseRun,
           "latency.": emulator_config.LatencySpec, "driver.": sim_devices.DriverSpec,
           "run.": sim_config.RunSpec, "fault.": sim_config.DelayFault,
           "faults.error_frames.": faults.ErrorFrameFault}
    for prefix, cls in sim.items():
        assert missing_limits(cls, sim_config.LIMITS, prefix) == [], prefix
    assert missing_limits(NoiseParams, sim_config.LIMITS, "noise.") == []
    assert "faults.drop_fraction" in sim_config.LIMITS
    for plant in sim_config.PLANTS.values():
        assert missing_limits(plant.args, sim_config.LIMITS, "plant.args.") == []


def test_the_tables_have_no_entries_for_fields_that_do_not_exist():
    def names(cls, prefix=""):
        return set(config.numeric_fields(cls, prefix))
    assert set(controller_config.LIMITS) == names(ControllerParams)
    assert set(process_config.LIMITS) == names(process_config.ProcessConfig)
    assert set(bus_config.LIMITS) == (names(bus_config.ProtocolSpec, "protocol.")
                                      | names(bus_config.HostSpec, "host.")
                                      | names(bus_config.BusSpec, "bus."))


def test_servo_limits_are_what_the_motor_command_frame_carries():
    kp = next(f for f in MOTOR_CMD.fields if f.name == "kp")
    kd = next(f for f in MOTOR_CMD.fields if f.name == "kd")
    tau = next(f for f in MOTOR_CMD.fields if f.name == "torque_ff")
    L = controller_config.LIMITS
    assert L["servo.kp"][:2] == L["servo.yaw_kp"][:2] == (kp.scale, kp.maximum)
    assert L["servo.kd"][:2] == L["servo.yaw_kd"][:2] == (kd.scale, kd.maximum)
    assert L["servo.ankle_pitch_limit"][:2] == L["servo.ankle_roll_limit"][:2] == \
        (tau.scale, tau.maximum)
    fb = next(f for f in MOTOR_FB.fields if f.name == "torque")
    assert process_config.LIMITS["safety.torque_limit_nm"][:2] == (fb.scale, fb.maximum)


def test_one_config_error_class_and_drivers_do_not_load_the_control_core():
    assert bus_config.ConfigError is ConfigError and hil_sim.ConfigError is ConfigError
    code = ("import sys, drivers.bus_config, sim_target.hil_sim; "
            "print(sorted(m for m in sys.modules if m.startswith('hil')))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    loaded = json.loads(r.stdout.replace("'", '"'))
    # the shared vocabulary is robot/: nothing of hil is loaded
    assert loaded == [], loaded


# ---------------------------------------------------------------- every limit holds
@pytest.mark.parametrize("field, value", _limit_cases(controller_config.LIMITS))
def test_controller_toml_limits(field, value):
    d = toml("controller.toml")
    _set(d, field, value)
    with pytest.raises(ConfigError) as e:
        build(ControllerParams, d, controller_config.LIMITS, "controller.toml")
    _assert_names(e.value, "controller.toml", field, value, controller_config.LIMITS[field])


@pytest.mark.parametrize("name", ["controller_process.toml", "controller_process_robot.toml"])
@pytest.mark.parametrize("field, value", _limit_cases(process_config.LIMITS))
def test_process_toml_limits(name, field, value):
    d = toml(name)
    _set(d, field, value)
    with pytest.raises(ConfigError) as e:
        build(process_config.ProcessConfig, d, process_config.LIMITS, name,
              choices=process_config.CHOICES)
    _assert_names(e.value, name, field, value, process_config.LIMITS[field])


@pytest.mark.parametrize("name", ["buses.toml", "buses_robot.toml", "buses_fd.toml"])
@pytest.mark.parametrize("field, value", _limit_cases(bus_config.LIMITS))
def test_bus_toml_limits(name, field, value):
    d = toml(name)
    section, key = field.split(".")
    if section == "bus":
        d["bus"][0][key] = value
        shown = f"bus[{d['bus'][0]['name']}].{key}"
    else:
        d.setdefault(section, {})[key] = value
        shown = field
    with pytest.raises(ConfigError) as e:
        bus_config.parse_bus_config(d, name)
    _assert_names(e.value, name, shown, value, bus_config.LIMITS[field])


def _sim_doc(field: str, value) -> tuple[dict, str]:
    d = toml("sim_can.toml")
    section, _, key = field.partition(".")
    if section == "fault":
        d["faults"]["delay"] = [{"device": "imu", "ticks": 1, key: value}]
        return d, f"faults.delay[0].{key}"
    if field.startswith("faults.error_frames."):
        d["faults"]["error_frames"] = [{"bus": "ft", "kind": "bus_off", field.split(".")[-1]: value}]
        return d, f"faults.error_frames[0].{field.split('.')[-1]}"
    if section == "plant":
        d["plant"] = {"name": "bridged_robot_sim", "args": {key.split(".")[-1]: value}}
        return d, field
    d.setdefault(section, {})[key] = value
    return d, field


@pytest.mark.parametrize("field, value", _limit_cases(sim_config.LIMITS))
def test_sim_toml_limits(field, value):
    d, shown = _sim_doc(field, value)
    buses = bus_config.load_bus_config(CFG / "buses.toml").as_virtual(f"lim-{uuid.uuid4().hex}")
    with pytest.raises(ConfigError) as e:
        sim_config.parse_sim_config(d, CFG, "sim_can.toml", buses=buses)
    _assert_names(e.value, "sim_can.toml", shown, value, sim_config.LIMITS[field])


def test_shipped_files_load():
    controller_config.load_controller_params()
    for name in ("controller_process.toml", "controller_process_robot.toml"):
        process_config.load_process_config(CFG / name)
    for name in ("buses.toml", "buses_robot.toml", "buses_fd.toml"):
        bus_config.load_bus_config(CFG / name)
    assert hil_sim.load_sim_config(CFG / "sim_can.toml").plant == "robot_sim"


# ---------------------------------------------------------------- the reproduced cases
def _controller(tmp_path: Path, edit) -> str:
    d = toml("controller.toml")
    edit(d)
    d["robot_model"] = d["robot_model"] if d["robot_model"].startswith("/") or \
        d["robot_model"] == "" else str(ROOT / d["robot_model"])
    from tomli_w import dumps as toml_dumps
    p = tmp_path / "controller.toml"
    p.write_text(toml_dumps(d))
    return str(p)


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["servo"].update(kp=-5000.0), "servo.kp = -5000.0 is outside [4.0, 8188.0] N*m/rad"),
    (lambda d: d["servo"].update(kp=1e12), "servo.kp = 1000000000000.0 is outside [4.0, 8188.0]"),
    (lambda d: d["servo"].update(kd=0.0), "servo.kd = 0.0 is outside [0.25, 127.75] N*m*s/rad"),
    (lambda d: d["servo"].update(ankle_pitch_limit=-150.0),
     "servo.ankle_pitch_limit = -150.0 is outside [0.25, 511.75] N*m"),
    (lambda d: d["servo"].update(ankle_roll_limit=-1.0), "servo.ankle_roll_limit = -1.0 is outside"),
    (lambda d: d.update(robot_model="/etc/passwd"),
     "robot_model = '/etc/passwd': not an XML robot description"),
    (lambda d: d.update(robot_model="/nonexistent/hubo.xml"),
     "robot_model = '/nonexistent/hubo.xml': file not found"),
    (lambda d: d.update(robot_model="/"), "robot_model = '/': not a regular file"),
    (lambda d: d.update(robot_model=str(CFG / "..")), "not a regular file"),
])
def test_issue_cases_controller_toml(tmp_path, edit, words):
    with pytest.raises(ConfigError) as e:
        controller_config.load_controller_params(_controller(tmp_path, edit))
    assert words in str(e.value) and str(tmp_path) in str(e.value), str(e.value)


def test_robot_model_must_be_an_mjcf_the_kinematics_loads(tmp_path):
    urdf = tmp_path / "robot.urdf"
    urdf.write_text('<robot name="r"><link name="base"/></robot>')
    with pytest.raises(ConfigError, match=r"robot_model = .*robot\.urdf': not an MJCF model "
                                          r"\(root element <robot>"):
        controller_config.load_controller_params(
            _controller(tmp_path, lambda d: d.update(robot_model=str(urdf))))
    arm = tmp_path / "arm.xml"
    arm.write_text('<mujoco><worldbody><body name="b"><joint name="j" type="hinge"/>'
                   '<geom size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(ConfigError, match=r"arm\.xml': the kinematic model does not load: .*"
                                          r"expected a floating base and 12 joints"):
        controller_config.load_controller_params(
            _controller(tmp_path, lambda d: d.update(robot_model=str(arm))))


def _process(tmp_path: Path, edit, controller_edit=None) -> Path:
    from tomli_w import dumps as toml_dumps
    d = toml("controller_process.toml")
    d["controller"] = _controller(tmp_path, controller_edit or (lambda c: None))
    d["buses"] = str(CFG / "buses.toml")
    edit(d)
    p = tmp_path / "process.toml"
    p.write_text(toml_dumps(d))
    return p


@pytest.mark.parametrize("edit, controller_edit, words", [
    (lambda d: d["lcm"].update(url="udpm://239.255.76.67:7667?ttl=16"), None,
     "lcm.url = 'udpm://239.255.76.67:7667?ttl=16': ttl = 16 is above lcm.max_ttl = 0"),
    (lambda d: d["lcm"].update(url="bogus://x"), None, "lcm.url = 'bogus://x': not an LCM URL"),
    (lambda d: d["operator"].update(on_lease_loss="panic"), None,
     "operator.on_lease_loss = 'panic' must be one of stop | damping"),
    (lambda d: d["loop"].update(clock="fast"), None, "loop.clock = 'fast' must be one of"),
    (lambda d: d.update(controller="/nonexistent.toml"), None,
     "controller = '/nonexistent.toml': file not found"),
    (lambda d: d.update(buses=str(CFG)), None, "buses = '" + str(CFG) + "': not a regular file"),
    (lambda d: d["safety"].update(torque_limit_nm=[150.0, 300.0, 300.0, 300.0, 100.0, 100.0,
                                                   150.0, 300.0, 300.0, 300.0, 150.0, 100.0]),
     None, "servo.ankle_pitch_limit = 150 N*m of the controller config is above "
           "safety.torque_limit_nm[l_ankle_pitch] = 100 N*m"),
])
def test_issue_cases_process_toml(tmp_path, edit, controller_edit, words):
    with pytest.raises(ConfigError) as e:
        process_config.load_process_config(_process(tmp_path, edit, controller_edit))
    assert words in str(e.value), str(e.value)
    assert str(e.value).startswith(str(tmp_path)), str(e.value)


def test_issue_case_plant_factory_runs_nothing(tmp_path):
    """``factory = "os:system"`` ran a shell command: now the name is checked against the
    project's plants before anything is imported or called."""
    marker = tmp_path / "pwned"
    d = toml("sim_can.toml")
    d["plant"] = {"factory": "os:system", "args": {"command": f"touch {marker}"}}
    buses = bus_config.load_bus_config(CFG / "buses.toml").as_virtual(f"p-{uuid.uuid4().hex}")
    with pytest.raises(ConfigError, match="plant.factory = 'os:system': not one of the project's"):
        sim_config.parse_sim_config(d, CFG, "sim_can.toml", buses=buses)
    with pytest.raises(ConfigError, match="must be one of robot_sim"):
        hil_sim.resolve_plant("os:system")
    assert not marker.exists()


def test_issue_case_noise_nan(tmp_path):
    d = toml("sim_can.toml")
    d["noise"]["q_rad"] = float("nan")
    with pytest.raises(ConfigError, match=r"sim_can\.toml: noise\.q_rad must be a finite number"):
        sim_config.parse_sim_config(d, CFG, "sim_can.toml")
    from sim_target.sensor_model import NoiseParams
    with pytest.raises(ValueError, match="NoiseParams.qd_rad_s must be a finite number >= 0"):
        NoiseParams(qd_rad_s=float("nan"))


def test_hil_sim_main_reports_a_bad_config_with_status_2(tmp_path, capsys):
    d = toml("sim_can.toml")
    d["buses"] = str(CFG / "buses.toml")
    d["noise"]["q_rad"] = float("inf")
    from tomli_w import dumps as toml_dumps
    text = toml_dumps({k: v for k, v in d.items() if k != "noise"}) + "\n[noise]\nq_rad = inf\n"
    p = tmp_path / "sim.toml"
    p.write_text(text)
    assert hil_sim.main(["--config", str(p)]) == hil_sim.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"hil sim: error: {p}: noise.q_rad must be a finite number, got inf" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("text, words", [
    ("[[bus]\n", "not valid TOML"),
    (b"\xff\xfe".decode("latin-1"), "not valid TOML"),
])
def test_unreadable_files_are_config_errors(tmp_path, text, words):
    p = tmp_path / "x.toml"
    p.write_text(text, encoding="latin-1")
    for load in (controller_config.load_controller_params, bus_config.load_bus_config,
                 hil_sim.load_sim_config, process_config.load_process_config):
        with pytest.raises(ConfigError, match=words):
            load(p)
    for load in (controller_config.load_controller_params, bus_config.load_bus_config):
        with pytest.raises(ConfigError, match="is a directory"):
            load(tmp_path)


def test_a_message_names_the_file_field_value_and_limit_with_its_unit():
    d = toml("controller_process.toml")
    d = copy.deepcopy(d)
    d["lcm"]["status_rate_hz"] = 500.0
    with pytest.raises(ConfigError) as e:
        build(process_config.ProcessConfig, d, process_config.LIMITS, "p.toml")
    assert str(e.value) == "p.toml: lcm.status_rate_hz = 500.0 is outside [0.1, 100.0] Hz"
