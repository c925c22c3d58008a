"""``hil doctor`` in-process: each check on synthetic inputs (pass and fail), the
JSON shape, the exit codes, and the robot config on this machine (no CAN)."""
from __future__ import annotations

import json
import resource
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from drivers.bus_config import BusSpec
from hil import doctor
from hil.doctor_checks import (CAN_UP_FIX, check_can_interface, check_can_interfaces, check_lcm,
                               check_lcmtypes, check_realtime, link_info)
from hil.doctor_checks_devices import (DeviceSample, Samples, SensorMeans, check_devices,
                                       check_ft, check_imu, check_joints, check_sensors, tilt_of)
from hil.process_config import RealtimeSpec
from hil.safety import SafetySpec
from robot.types import JOINT_NAMES, JointMode

ROOT = Path(__file__).resolve().parents[1]
ROBOT_CONFIG = ROOT / "config" / "controller_process_robot.toml"
Q_LO = np.array([-0.6, -0.5, -1.8, 0.0, -1.0, -0.5] * 2)
Q_HI = np.array([0.6, 0.5, 0.8, 2.4, 1.0, 0.5] * 2)
STAND_Q = np.array([0.0, 0.0, -0.4, 0.8, -0.4, 0.0] * 2)
BUS = BusSpec(name="leg_l_upper", interface="socketcan", channel="can0", bitrate=1_000_000)
UP = {"kind": "can", "operstate": "UP", "bitrate": 1_000_000, "dbitrate": None, "fd": False,
      "state": "ERROR-ACTIVE"}


# ------------------------------------------------------------------ CAN interfaces
def test_can_interface_up_at_the_bitrate_passes():
    c = check_can_interface(BUS, UP)
    assert c.ok and "can0" in c.detail and c.line().startswith("PASS can can0:")


@pytest.mark.parametrize("info, words", [
    (None, "no interface can0"),
    ({**UP, "operstate": "DOWN"}, "DOWN"),
    ({**UP, "bitrate": 500_000}, "bitrate 500000"),
    ({**UP, "state": "BUS-OFF"}, "BUS-OFF"),
    ({**UP, "state": "ERROR-PASSIVE"}, "ERROR-PASSIVE"),
    ({**UP, "fd": True}, "fd on"),
    ({**UP, "bitrate": None}, "bitrate unknown"),
])
def test_can_interface_faults_fail_naming_the_channel_and_the_fix(info, words):
    c = check_can_interface(BUS, info)
    assert not c.ok and words in c.detail and "can0" in c.name
    assert "deploy/can-up.sh" in c.fix
    assert c.line().startswith("FAIL can can0:") and " -- fix: " in c.line()


def test_can_fd_data_bitrate_is_checked():
    fd = BusSpec(name="b", interface="socketcan", channel="can1", fd=True, data_bitrate=5_000_000)
    good = {**UP, "fd": True, "dbitrate": 5_000_000}
    assert check_can_interface(fd, good).ok
    assert not check_can_interface(fd, {**good, "dbitrate": 2_000_000}).ok


def test_vcan_needs_no_bit_timing():
    assert check_can_interface(BUS, {**UP, "kind": "vcan", "bitrate": None, "operstate": "UNKNOWN"}).ok


def test_only_socketcan_buses_are_checked():
    udp = SimpleNamespace(buses=(BusSpec(name="a", interface="udp_multicast", channel="239.74.163.1",
                                         port=43101),))
    [c] = check_can_interfaces(udp, info_of=lambda ch: pytest.fail("no socketcan bus to look up"))
    assert c.ok and "udp_multicast" in c.detail


def test_link_info_reads_ip_json_and_sys(tmp_path):
    (tmp_path / "can0").mkdir()
    (tmp_path / "can0" / "operstate").write_text("up\n")
    ipj = [{"operstate": "UP", "flags": ["UP"], "linkinfo": {"info_kind": "can", "info_data": {
        "state": "ERROR-ACTIVE", "bittiming": {"bitrate": 1000000}, "ctrlmode": ["FD"],
        "data_bittiming": {"bitrate": 5000000}}}}]
    info = link_info("can0", tmp_path, ip_json=lambda ch: ipj)
    assert info == {"kind": "can", "operstate": "UP", "bitrate": 1000000, "dbitrate": 5000000,
                    "fd": True, "state": "ERROR-ACTIVE"}
    assert link_info("can9", tmp_path, ip_json=lambda ch: ipj) is None
    (tmp_path / "can0" / "can_bittiming").mkdir()
    (tmp_path / "can0" / "can_bittiming" / "bitrate").write_text("500000\n")
    assert link_info("can0", tmp_path, ip_json=lambda ch: None)["bitrate"] == 500000


# ------------------------------------------------------------------ LCM
def test_lcm_ttl0_passes_without_a_route():
    assert check_lcm("udpm://239.255.76.67:7667?ttl=0", 0, routes=lambda: "").ok


def test_lcm_ttl_above_max_fails_naming_the_limit():
    c = check_lcm("udpm://239.255.76.67:7667?ttl=1", 0, routes=lambda: "")
    assert not c.ok and "lcm.max_ttl = 0" in c.detail


def test_lcm_ttl1_needs_a_multicast_route():
    url = "udpm://239.255.76.68:7668?ttl=1"
    c = check_lcm(url, 1, routes=lambda: "default via 192.0.2.1 dev eth0\n")
    assert not c.ok and "deploy/network-lcm.sh" in c.fix
    assert check_lcm(url, 1, routes=lambda: "224.0.0.0/4 dev eth1 scope link\n").ok
    assert check_lcm(url, 1, routes=lambda: "multicast 239.255.76.68 dev eth1 table local\n").ok


def test_lcm_bad_url_fails():
    assert not check_lcm("http://x", 1, routes=lambda: "").ok


# ------------------------------------------------------------------ real time
def _rt(**kw):
    base = dict(fifo=lambda prio: None, memlock=(resource.RLIM_INFINITY, resource.RLIM_INFINITY),
                is_root=False, govs={"cpu0": "performance"}, clocksource="tsc", slack=lambda ns: ns)
    base.update(kw)
    return {c.name: c for c in check_realtime(RealtimeSpec(), **base)}


def test_realtime_all_permitted_passes():
    cs = _rt()
    assert set(cs) == {"rt sched_fifo", "rt memlock", "rt governor", "rt clocksource", "rt timerslack"}
    assert all(c.ok for c in cs.values()), cs


def test_realtime_failures_name_their_fix():
    cs = _rt(fifo=lambda prio: "Operation not permitted", memlock=(65536, 65536),
             govs={"cpu0": "performance", "cpu1": "powersave"}, slack=lambda ns: 50000)
    assert not cs["rt sched_fifo"].ok and "deploy/limits.conf" in cs["rt sched_fifo"].fix
    assert not cs["rt memlock"].ok and "LimitMEMLOCK=infinity" in cs["rt memlock"].fix
    assert not cs["rt governor"].ok and "cpu1=powersave" in cs["rt governor"].detail
    assert "cpupower" in cs["rt governor"].fix
    assert not cs["rt timerslack"].ok


def test_realtime_warnings_pass_with_detail():
    cs = _rt(govs={}, clocksource="hpet", memlock=(65536, 65536), is_root=True)
    assert cs["rt governor"].ok and cs["rt governor"].detail == "no cpufreq"
    assert cs["rt clocksource"].ok and "hpet" in cs["rt clocksource"].detail
    assert "tsc preferred" in cs["rt clocksource"].detail
    assert cs["rt memlock"].ok


def test_real_fifo_probe_runs_and_leaves_this_thread_alone():
    import os

    from hil.doctor_checks import try_fifo
    before = os.sched_getscheduler(0)
    res = try_fifo(1)
    assert res is None or isinstance(res, str)
    assert os.sched_getscheduler(0) == before


# ------------------------------------------------------------------ LCM types
def test_lcmtypes_up_to_date_and_stale():
    assert check_lcmtypes(lambda: []).ok
    c = check_lcmtypes(lambda: ["differs: x.py\n- a\n+ b"])
    assert not c.ok and "differs: x.py" in c.detail and c.fix == "python -m lcmtypes.regen"

    def boom():
        raise RuntimeError("lcm-gen failed (1)")
    assert not check_lcmtypes(boom).ok


# ------------------------------------------------------------------ devices, sensors
def _samples(**overrides) -> Samples:
    devs = [DeviceSample(j, "b", fresh_ticks=100, ever_fresh=True, mode=int(JointMode.DAMPING))
            for j in JOINT_NAMES]
    devs += [DeviceSample(x, "ft", fresh_ticks=100, ever_fresh=True) for x in ("ft_left", "ft_right")]
    devs.append(DeviceSample("imu", "imu", fresh_ticks=100, ever_fresh=True))
    for d in devs:
        for k, v in overrides.get(d.label, {}).items():
            setattr(d, k, v)
    m = SensorMeans(q=STAND_Q.copy(), ft_fz=(1.0, -2.0), ft_force_max=3.0,
                    accel=np.array([0.0, 0.0, 9.81]), quat=np.array([1.0, 0, 0, 0]), samples=50)
    return Samples(100, devs, m)


def test_devices_all_fresh_pass():
    assert check_devices(_samples(), 5).ok


@pytest.mark.parametrize("label, change, words", [
    ("r_knee", {"ever_fresh": False, "fresh_ticks": 0}, "r_knee (bus b): no reply"),
    ("imu", {"max_age": 12, "fresh_ticks": 40}, "imu (bus imu): stale for 12 ticks"),
    ("l_hip_yaw", {"fault": "OVER_TEMPERATURE"}, "l_hip_yaw: fault OVER_TEMPERATURE"),
    ("l_knee", {"mode": int(JointMode.IMPEDANCE)}, "l_knee: mode IMPEDANCE"),
    ("ft_left", {"conflict": True}, "ft_left: bus conflict"),
])
def test_devices_fail_naming_the_device(label, change, words):
    c = check_devices(_samples(**{label: change}), 5)
    assert not c.ok and words in c.detail, c
    others = [d for d in JOINT_NAMES if d != label and f"{d} " in c.detail]
    assert others == []


def test_a_latched_watchdog_timeout_is_a_note_not_a_failure():
    c = check_devices(_samples(r_knee={"fault": "TIMEOUT"}), 5)
    assert c.ok and "TIMEOUT latched on r_knee" in c.detail


def test_ft_unloaded_and_loaded_pass():
    m = _samples().sensors
    assert check_ft(m, 80.0, []).ok
    m.ft_fz = (400.0, 385.0)
    assert check_ft(m, 80.0, []).ok


@pytest.mark.parametrize("fz, words", [((-60.0, 0.0), "left Fz -60.0 N"),
                                       ((700.0, 700.0), "above 1.5 x weight")])
def test_ft_untared_or_overloaded_fails(fz, words):
    m = _samples().sensors
    m.ft_fz = fz
    c = check_ft(m, 80.0, [])
    assert not c.ok and words in c.detail


def test_ft_saturated_fails():
    assert not check_ft(_samples().sensors, 80.0, ["ft_right"]).ok


def test_imu_gravity_and_tilt():
    m = _samples().sensors
    assert check_imu(m, 0.6, False).ok
    m.accel = np.array([0.0, 0.0, 0.0])
    assert "|accel| 0.00" in check_imu(m, 0.6, False).detail
    m.accel = np.array([0.0, 0.0, np.nan])
    assert not check_imu(m, 0.6, False).ok
    m.accel = np.array([0.0, 0.0, 9.81])
    a = 0.8
    m.quat = np.array([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])
    c = check_imu(m, 0.6, False)
    assert not c.ok and "tilt 0.80" in c.detail
    assert tilt_of([0.0, 0.0, 0.0, 0.0]) == float("inf")


def test_joints_standing_pass_and_bad_poses_fail():
    assert check_joints(STAND_Q, Q_LO, Q_HI, 0.05).ok
    q = STAND_Q.copy()
    q[JOINT_NAMES.index("l_knee")] = -0.3              # outside the range, and bent backwards
    c = check_joints(q, Q_LO, Q_HI, 0.05)
    assert not c.ok and "l_knee -0.300 outside" in c.detail
    q = STAND_Q.copy()
    q[JOINT_NAMES.index("r_hip_roll")] = 0.45          # within range, but not standing
    assert "r_hip_roll 0.45 beyond" in check_joints(q, Q_LO, Q_HI, 0.05).detail
    q = STAND_Q.copy()
    q[JOINT_NAMES.index("r_hip_pitch")] = 0.2          # legs unlike each other
    assert "hip_pitch left - right" in check_joints(q, Q_LO, Q_HI, 0.05).detail


def test_sensor_checks_leave_out_a_silent_device():
    s = _samples(r_knee={"ever_fresh": False})
    s.sensors.q[JOINT_NAMES.index("r_knee")] = 0.0     # never heard: the held default
    kin = SimpleNamespace(mass=80.0, q_lo=Q_LO, q_hi=Q_HI)
    cs = {c.name: c for c in check_sensors(s, kin, SafetySpec())}
    assert all(c.ok for c in cs.values()), cs
    assert "r_knee" in cs["joints"].detail


def test_sample_runs_safe_ticks_on_a_bus(monkeypatch):
    """``sample`` over a stand-in bus: only damping commands are written."""
    from hil import doctor_checks_devices as dd

    class FakeDev:
        def __init__(self, label):
            self.label, self.spec = label, SimpleNamespace(bus="b")
            self.age_ticks, self.ever_fresh, self.saturated, self.conflict_latched = 0, True, False, False

    class FakeBus:
        devices = [FakeDev("imu")]
        writes: list = []

        def read(self, t):
            from robot.types import ImuData, SensorData, Wrench
            return SensorData(t, STAND_Q, np.zeros(12), np.zeros(12), Wrench.zero(), Wrench.zero(),
                              ImuData(np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0, 0, 9.81])))

        def write(self, cmd):
            self.writes.append(cmd)
    bus = FakeBus()
    loaded = SimpleNamespace(process=SimpleNamespace(loop=SimpleNamespace(rate_hz=500.0, clock="lockstep")))
    res = dd.sample(loaded, 20, robot_bus=bus)
    assert res.ticks == 20 and res.devices[0].fresh_ticks == 20 and res.sensors.samples == 10
    assert len(bus.writes) == 20
    assert all(np.all(c.mode == int(JointMode.DAMPING)) and not np.any(c.tau_ff) for c in bus.writes)


# ------------------------------------------------------------------ the command
def test_robot_config_here_fails_naming_can0_with_the_fix(capsys):
    rc = doctor.main(["--config", str(ROBOT_CONFIG), "--json", "--quick"])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 1
    report = json.loads(out[-1])
    assert set(report) == {"ok", "checks"} and report["ok"] is False
    for c in report["checks"]:
        assert set(c) == {"name", "ok", "detail", "fix"}
    can0 = next(c for c in report["checks"] if c["name"] == "can can0")
    assert not can0["ok"] and "can0" in can0["detail"] and CAN_UP_FIX in can0["fix"]
    assert any(ln.startswith("FAIL can can0:") and "deploy/can-up.sh" in ln for ln in out)
    assert [c["name"] for c in report["checks"]][:2] == ["config", "can can0"]
    assert not any(c["name"] == "devices" for c in report["checks"])     # --quick: no bus traffic


def test_robot_config_without_quick_does_not_touch_the_buses(capsys):
    rc = doctor.main(["--config", str(ROBOT_CONFIG)])
    out = capsys.readouterr().out
    assert rc == 1
    assert "FAIL devices: not checked: a CAN interface is not ready" in out


def test_subprocess_has_no_traceback_and_loads_no_mujoco():
    code = ("import sys; from hil import doctor; rc = doctor.main(sys.argv[1:]); "
            "print('mujoco loaded' if 'mujoco' in sys.modules else 'no mujoco'); sys.exit(rc)")
    r = subprocess.run([sys.executable, "-c", code, "--config", str(ROBOT_CONFIG), "--json"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r
    assert "Traceback" not in r.stderr and "can0" in r.stdout
    assert r.stdout.strip().splitlines()[-1] == "no mujoco"
    r = subprocess.run([sys.executable, "-m", "hil.doctor", "--config", str(ROBOT_CONFIG)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "FAIL can can0" in r.stdout


@pytest.mark.parametrize("argv, words", [(["--bogus"], "--bogus"),
                                         (["--config", "/no/such.toml"], "--config"),
                                         (["--json=1"], "--json")])
def test_bad_options_exit_2(argv, words, capsys):
    with pytest.raises(SystemExit) as e:
        doctor.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "hil doctor: error:" in err and words in err


def test_an_invalid_config_is_a_failed_config_check_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "config" / "controller_process.toml").read_text()
                   .replace("rate_hz = 500.0", "rate_hz = 5.0", 1)
                   .replace('"controller.toml"', f'"{ROOT / "config" / "controller.toml"}"')
                   .replace('"buses.toml"', f'"{ROOT / "config" / "buses.toml"}"'))
    rc = doctor.main(["--config", str(bad), "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 2
    report = json.loads(out[-1])
    assert report["ok"] is False and [c["name"] for c in report["checks"]] == ["config"]
    assert "loop.rate_hz" in report["checks"][0]["detail"] and out[0].startswith("FAIL config:")


def test_the_device_checks_never_send_on_the_buses_of_a_running_controller(monkeypatch, tmp_path):
    # a running controller holds the buses' lock; the doctor must not SYNC beside it
    from hil import device_lock
    from hil.process_config import load_process_config
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    tmp_path.chmod(0o700)
    loaded = load_process_config(Path(__file__).resolve().parents[1] / "config" / "controller_process.toml")
    sent: list = []
    monkeypatch.setattr("hil.doctor_checks_devices.sample", lambda *a, **k: sent.append(a))
    fd = device_lock.acquire(loaded.buses.source)
    try:
        (check,) = doctor._bus_checks(loaded)
    finally:
        device_lock.release(fd)
    assert sent == [] and not check.ok and check.name == "devices"
    assert f"buses held by pid {__import__('os').getpid()}" in check.detail and "hil console" in check.fix
