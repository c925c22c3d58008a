"""Acceptance of the CAN room against the real MuJoCo plant (``RobotSim``).

Parity (in-process, python-can ``virtual``, lock-step): the fake robot on the bus
and the host drivers agree with MuJoCo on joint order, signs and units. Every check
reads MuJoCo *by name* (``d.joint(name)``, ``d.actuator(name)``, ``d.sensor(name)``),
not through the index tables of ``RobotSim`` or the emulator, and uses values that
are distinct in magnitude and mixed in sign, so a permutation, a flipped sign or a
wrong unit (deg, rev, mrad, ...) fails.

Lock-step backlog (in-process): a stalled fake robot that finds several ticks queued
steps once per SYNC (regression test for the emulator).

Cross-process (private network namespace, ``udp_multicast`` with hop_limit 0):
``hil sim`` (RobotSim, lock-step) in one process, a scripted client on ``RobotBus``
in another (``tests/can_acceptance_client.py``, run by the test in the namespace):
enable, stand, ankle torque seen by the F/T, IMU, a silenced device, the watchdog
latch, and a run with 1 % injected frame loss. The traffic of two buses is captured
with a sniffer socket into a python-can ``can.Logger`` candump log and decoded with
the DBC by the ``cantools decode`` CLI. Every subprocess has a timeout and is killed
on failure; no sleeps synchronise anything (``select`` on the simulator's "ready"
line).
"""
from __future__ import annotations

import functools
import json
import math
import re
import tomllib
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from drivers.protocol import Fault
from robot.types import JOINT_NAMES, JointMode
from sim_target.robot_sim import RobotSim
from tests.can_acceptance_client import ANKLE, ANKLE_TAU, DT, _hold
from tests.test_can_netns import _netns_available, _run_in_netns
from tests.test_can_robot_bus import rig, run

ROOT = Path(__file__).resolve().parents[1]
POS_RES = 2.0 ** -13          # MOTOR_FB.position
VEL_RES = 2.0 ** -10          # MOTOR_FB.velocity
TAU_RES = 2.0 ** -6           # MOTOR_FB.torque
SOLE_TO_ANKLE = 0.04          # m, F/T origin (top of the sole plate) below the ankle axes

# distinct magnitudes, both signs, inside every joint's range (knees 0..2.4 rad)
TARGETS = {"l_hip_yaw": 0.10, "l_hip_roll": -0.12, "l_hip_pitch": -0.30, "l_knee": 0.55,
           "l_ankle_pitch": 0.20, "l_ankle_roll": -0.08, "r_hip_yaw": -0.14,
           "r_hip_roll": 0.16, "r_hip_pitch": 0.18, "r_knee": 0.35, "r_ankle_pitch": -0.22,
           "r_ankle_roll": 0.06}
RATES = {n: (0.05 + 0.04 * k) * (1 if k % 3 else -1) for k, n in enumerate(JOINT_NAMES)}
FLOAT_KP, FLOAT_KD = 1000.0, 60.0   # floating-robot servo gains: settled within the 300-tick hold
TORQUES = {n: (2.0 + 0.75 * k) * (-1 if k % 2 else 1) for k, n in enumerate(JOINT_NAMES)}


def _floating(sim: RobotSim) -> None:
    """No gravity, lifted 0.5 m: no contact, every joint moves on its own."""
    sim.m.opt.gravity[:] = 0.0
    sim.d.qpos[2] += 0.5
    sim.d.qvel[:] = 0.0
    mujoco.mj_forward(sim.m, sim.d)


def _weights() -> tuple[float, float]:
    """(total weight, weight above the F/T sensors) from the MuJoCo model."""
    m = mujoco.MjModel.from_xml_path(str(ROOT / "robot" / "hubo.xml"))
    g = -float(m.opt.gravity[2])
    total = float(m.body_subtreemass[0])
    soles = sum(float(m.body_subtreemass[m.body(n).id]) for n in ("l_sole", "r_sole"))
    return total * g, (total - soles) * g


# ================================================================ parity
def test_parity_mujoco_joint_state_and_pelvis_motion_read_back_through_can():
    """A known state set in MuJoCo (by joint name) comes back through the emulator's
    encoder and the drivers' decoder with the same sign, value and unit."""
    sim = RobotSim()
    _floating(sim)
    d = sim.d
    for name in JOINT_NAMES:
        d.joint(name).qpos[0] = TARGETS[name]
        d.joint(name).qvel[0] = RATES[name]
    roll, omega = 0.1, np.array([0.2, -0.3, 0.4])
    d.joint("root").qpos[3:7] = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
    d.joint("root").qvel[3:6] = omega          # free joint: body-frame angular velocity
    mujoco.mj_forward(sim.m, d)
    with rig(plant=sim) as (host, emu, _):
        s = host.read(0.0)                     # motors OFF: the joints coast one period
        assert s.fresh
        for i, name in enumerate(JOINT_NAMES):
            q, qd = float(d.joint(name).qpos[0]), float(d.joint(name).qvel[0])
            assert abs(s.q[i] - q) <= POS_RES / 2 + 1e-12, name
            assert abs(s.qd[i] - qd) <= VEL_RES / 2 + 1e-12, name
            # ... and that is the state we set: coasting moves it by ~qd * T
            assert abs(s.q[i] - TARGETS[name]) < 2e-3, (name, s.q[i])
            assert abs(s.qd[i] - RATES[name]) < 0.01, (name, s.qd[i])
            assert np.sign(s.q[i]) == np.sign(TARGETS[name]) and \
                np.sign(s.qd[i]) == np.sign(RATES[name])
        assert np.allclose(s.imu.quat_wxyz, d.sensor("imu_quat").data, atol=2e-4)
        assert np.allclose(s.imu.quat_wxyz, [math.cos(roll / 2), math.sin(roll / 2), 0, 0],
                           atol=2e-3)
        assert np.allclose(s.imu.gyro, d.sensor("imu_gyro").data, atol=2 ** -10)
        assert np.allclose(s.imu.gyro, omega, atol=0.02)


def test_parity_standing_wrenches_gravity_and_a_push_through_can():
    """Standing in MuJoCo: each foot's F/T (MuJoCo sensor by name, project sign: the
    ground's wrench on the robot, Fz > 0 loaded) and the IMU's specific force arrive
    on the right device with the right sign; a push to the left (+y) loads the left
    foot and shows as a -y ground force."""
    weight, above = _weights()
    sim = RobotSim()
    d = sim.d
    with rig(plant=sim) as (host, emu, _):
        q0 = host.read(0.0).q
        s = run(host, _hold(q0), 400)[-1]
        assert s.fresh
        for side, w in (("l", s.ft_left), ("r", s.ft_right)):
            assert np.allclose(w.force, -d.sensor(f"{side}_ft_force").data, atol=1 / 16)
            assert np.allclose(w.torque, -d.sensor(f"{side}_ft_torque").data, atol=1 / 256)
            assert abs(w.force[2] - above / 2) < 0.05 * above, (side, w.force)
        assert abs(s.ft_left.force[2] + s.ft_right.force[2] - above) < 0.01 * weight
        assert np.allclose(s.imu.accel, d.sensor("imu_accel").data, atol=2 ** -9)
        assert abs(s.imu.accel[2] - 9.81) < 0.1 and s.imu.quat_wxyz[0] > 0.999
        before = s.ft_left.force[2] - s.ft_right.force[2]
        sim.push(np.array([0.0, 10.0, 0.0]), 5.0)
        s = run(host, _hold(q0), 300, 401)[-1]
        assert s.ft_left.force[2] - s.ft_right.force[2] > before + 20.0
        assert abs(s.ft_left.force[1] + s.ft_right.force[1] + 10.0) < 2.0
        assert not sim.ground_truth().fallen


def test_parity_can_commands_move_the_mujoco_joints_by_name():
    """Commands through the drivers and the emulator reach MuJoCo's joint of the same
    name, in the same direction and unit: position targets, feed-forward torques (the
    actuator force equals the command), and a torque on one joint turns that joint
    its own way."""
    sim = RobotSim()
    _floating(sim)
    d = sim.d
    start = {n: float(d.joint(n).qpos[0]) for n in JOINT_NAMES}
    targets = np.array([TARGETS[n] for n in JOINT_NAMES])
    with rig(plant=sim) as (host, emu, _):
        s = run(host, _hold(targets, kp=FLOAT_KP, kd=FLOAT_KD), 300)[-1]
        for i, n in enumerate(JOINT_NAMES):
            q = float(d.joint(n).qpos[0])
            assert abs(q - TARGETS[n]) < 2e-3, (n, q)
            assert (q - start[n]) * (TARGETS[n] - start[n]) > 0, n
            assert abs(s.q[i] - q) <= POS_RES / 2 + 1e-12, n
        # feed-forward torque only (kp = kd = 0): the actuator force is the command
        tq = _hold(targets, kp=0.0, kd=0.0)
        tq.tau_ff[:] = [TORQUES[n] for n in JOINT_NAMES]
        s = run(host, tq, 2, 300)[-1]           # acts in the period ending at SYNC 2
        for i, n in enumerate(JOINT_NAMES):
            assert float(d.actuator(n).force[0]) == TORQUES[n], n
            assert abs(s.tau[i] - TORQUES[n]) <= TAU_RES / 2 + 1e-12, n
        # one joint at a time under torque while the others hold: it turns its own way
        k = 302
        for i, n in enumerate(JOINT_NAMES):
            run(host, _hold(targets, kp=FLOAT_KP, kd=FLOAT_KD), 60, k)
            k += 60
            q_before = float(d.joint(n).qpos[0])
            push = _hold(targets, kp=FLOAT_KP, kd=FLOAT_KD)
            sign = -1.0 if i % 2 else 1.0
            push.kp[i] = push.kd[i] = 0.0
            push.tau_ff[i] = 8.0 * sign
            s = run(host, push, 6, k)[-1]
            k += 6
            moved = float(d.joint(n).qpos[0]) - q_before
            assert moved * sign > 1e-4, (n, moved)
            assert (s.q[i] - q_before) * sign > 0, n


# ======================================================= lock-step backlog
def test_lockstep_emulator_works_off_a_backlog_one_step_per_sync():
    """A stalled fake robot (the host went on after its receive deadline) finds several
    ticks of SYNC + commands queued on every bus: it steps once per SYNC, each
    command in its own period (regression: it used to step once per SYNC *per bus*).
    A SYNC lost on one bus still steps at once when that bus's next SYNC comes."""
    from tests.test_can_robot_bus import impedance
    with rig(poll=False) as (host, emu, plant):
        cmds = [impedance(q=0.1 * (k + 1)) for k in range(4)]
        for c in cmds:                       # nobody serves the buses meanwhile
            host.sync()
            host.write(c)
        while emu.poll():
            pass
        assert emu.stats.steps == 4 and plant.time == pytest.approx(4 * DT)
        assert emu.stats.gather_timeouts == 0
        # the commands of tick k drove the period ending at SYNC k+1
        assert [c.q_des[0] for c in plant.commands[1:]] == pytest.approx([0.1, 0.2, 0.3], abs=1e-3)
        host.drain()                         # only tick 4's feedback is current
        assert host.sensors(0.0).fresh
        assert all(d.stale_frames >= 3 for d in host.devices)
        # SYNC 5 lost on the imu bus: SYNC 6 there closes step 5, then step 6
        host.sync()
        imu = next(sd for sd in emu.sides if sd.name == "imu")
        assert imu.bus.recv(0).arbitration_id == 0x001
        host.sync()
        while emu.poll():
            pass
        assert emu.stats.steps == 6 and emu.stats.gather_timeouts == 1


# ====================================================== cross-process tests
@functools.lru_cache(maxsize=1)
def _netns_reason() -> str | None:
    return _netns_available()


def _files(tmp_path: Path, port_base: int, faults: dict) -> tuple[Path, Path]:
    """A copy of config/buses.toml on this test's own ports, and a sim config for
    RobotSim in lock-step with light seeded noise (no bias, no latency) and ``faults``."""
    import tomli_w
    cfg = tomllib.loads((ROOT / "config" / "buses.toml").read_text())
    for i, bus in enumerate(cfg["bus"]):
        bus["port"] = port_base + i
    buses = tmp_path / "buses.toml"
    buses.write_text(tomli_w.dumps(cfg))
    sim = tmp_path / "sim.toml"
    sim.write_text(tomli_w.dumps({
        "buses": str(buses),
        "plant": {"factory": "sim_target.robot_sim:RobotSim"},
        "clock": {"mode": "lockstep", "control_rate_hz": 500.0},
        "noise": {"seed": 11, "qd_rad_s": 0.002, "tau_nm": 0.05, "force_n": 0.5, "torque_nm": 0.05,
                  "quat_rad": 0.0005, "gyro_rad_s": 0.002, "accel_m_s2": 0.02},
        "faults": faults}))
    return buses, sim


def _client(args: list[str], timeout: float) -> dict:
    code = ("import sys; from tests.can_acceptance_client import client_main; "
            "sys.exit(client_main(sys.argv[1:]))")
    r = _run_in_netns([sys.executable, "-c", code, *args], timeout=timeout)
    assert r.returncode == 0, f"rc={r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"
    return json.loads(r.stdout.strip().splitlines()[-1])


def _quat_rot(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_cross_process_mujoco_stand_ankle_torque_imu_stale_watchdog_and_dbc_capture(tmp_path):
    reason = _netns_reason()
    if reason:
        pytest.skip(reason)
    silence_from = 600
    buses, sim = _files(tmp_path, 44101, {"silence": [{"device": "r_knee", "from_step": silence_from,
                                                        "to_step": silence_from + 9}]})
    log = tmp_path / "capture.log"
    res = _client(["acceptance", "--sim-config", str(sim), "--buses", str(buses),
                   "--capture", str(log), "--silence-from", str(silence_from)], timeout=150)
    print(json.dumps({k: res[k] for k in ("ticks", "elapsed_s", "missed_ticks",
                                          "stale_frames", "captured_frames", "watchdog",
                                          "stale")}))
    print(json.dumps({"hold_fz": [res["hold"]["fl"][2], res["hold"]["fr"][2],
                                  res["hold"]["fz_sum_min_after_settle"],
                                  res["hold"]["fz_sum_max_after_settle"]],
                      "ankle_tau_fb": res["ankle"]["tau"][ANKLE],
                      "ankle_ft_left_ty_fx": [res["ankle"]["tl"][1], res["ankle"]["fl"][0]],
                      "imu": [res["hold"]["quat"], res["hold"]["accel"], res["hold"]["gyro"]]}))
    weight, above = _weights()
    assert res["emulator_rc"] == 0
    assert res["modes_before"] == [JointMode.OFF] * 12
    # enabled, holding the standing posture for 2 s: it stands (the F/T carry the
    # weight above the sensors, the joints hold), IMPEDANCE everywhere, nothing latched
    hold = res["hold"]
    assert hold["modes"] == [JointMode.IMPEDANCE] * 12 and hold["latched"] == []
    fz = hold["fl"][2] + hold["fr"][2]
    assert abs(fz - above) < 0.02 * weight, (fz, above)
    assert 0.9 * above < hold["fz_sum_min_after_settle"] <= hold["fz_sum_max_after_settle"] \
        < 1.1 * above
    assert abs(hold["fl"][2] - hold["fr"][2]) < 0.05 * above
    assert np.max(np.abs(np.array(hold["q"]) - hold["q0"])) < 0.03
    # IMU: upright, gravity as the specific force, consistent with the orientation
    quat, accel = np.array(hold["quat"]), np.array(hold["accel"])
    tilt = 2 * math.acos(min(1.0, abs(quat[0]) / np.linalg.norm(quat)))
    assert tilt < math.radians(3) and quat[0] > 0
    assert abs(np.linalg.norm(accel) - 9.81) < 0.1 and accel[2] > 9.7
    assert np.allclose(_quat_rot(quat / np.linalg.norm(quat)).T @ [0, 0, 9.81], accel,
                       atol=0.1)
    assert np.all(np.abs(hold["gyro"]) < 0.1)    # a slow, decaying fore-aft rock is allowed
    # torque mode on the left ankle pitch: the motor reports it, and the left F/T
    # sees it: the ground's torque about the ankle axis is -tau (friction 0.2 N*m)
    ank = res["ankle"]
    assert abs(ank["tau"][ANKLE] - ANKLE_TAU) < 0.05
    ty_ankle = ank["tl"][1] - SOLE_TO_ANKLE * ank["fl"][0]
    ty_ankle_hold = hold["tl"][1] - SOLE_TO_ANKLE * hold["fl"][0]
    assert abs(ty_ankle + ANKLE_TAU) < 0.6, ty_ankle
    assert (ty_ankle - ty_ankle_hold) < -0.8 * (ANKLE_TAU - hold["tau"][ANKLE])
    assert abs(ank["fl"][2] + ank["fr"][2] - above) < 0.03 * weight   # still standing
    # a silenced device is reported stale within 3 ticks and while it is silent, then
    # fresh again (on a loaded machine the host's 20 ms receive deadline can expire too,
    # so other ticks may be stale as well; the silent window always is)
    st = res["stale"]
    seen = {int(k): v for k, v in st["fresh"].items()}
    first = min(k for k in range(silence_from, silence_from + 31) if not seen[k])
    assert first <= silence_from + 2, seen
    assert all(not seen[k] for k in range(first, silence_from + 10)), seen
    assert any(seen[k] for k in range(silence_from + 10, silence_from + 31)), seen
    assert st["missed"] >= 10
    # watchdog: no commands for watchdog_ms => DAMPING + TIMEOUT on every driver,
    # latched through commands until CLEAR_FAULT
    wd = res["watchdog"]
    ticks = wd["watchdog_ms"] * 1e-3 / DT
    first = wd["first_latched"]
    assert len(first) == 12 and ticks <= min(first.values()) <= ticks + 2, wd
    assert wd["modes"] == [JointMode.DAMPING] * 12 and all(wd["timeout"])
    assert wd["after_resume_modes"] == [JointMode.DAMPING] * 12
    assert wd["after_resume_faults"] == [Fault.TIMEOUT] * 12     # from the status frames
    assert wd["after_resume_latched"] == 12
    assert wd["after_clear_modes"] == [JointMode.IMPEDANCE] * 12
    assert wd["after_clear_latched"] == 0 and wd["after_clear_fresh_ticks"] > 0
    emu = res["emulator"]
    assert emu["mode_refused"] >= 12 and emu["malformed"] == 0
    # udp echoes every frame to its sender: the socket filter drops our own in the kernel
    assert res["duplicate_frames"] == 0 and res["kernel_filter"] and res["echoes"] == 0
    # the capture decodes with the DBC through the cantools CLI
    assert res["captured_frames"] > 1000
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", "-s",
                        str(ROOT / "drivers" / "hubo.dbc")], stdin=log.open(),
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == res["captured_frames"]
    assert not [x for x in lines if "::" not in x or "Unknown" in x][:1]
    out = r.stdout
    for needle in ("SYNC(counter:", "MOTOR_CMD_L_KNEE(position:", "torque_ff:", "kp:",
                   "MOTOR_FB_L_ANKLE_PITCH(position:", "MOTOR_MODE_L_ANKLE_ROLL(mode: IMPEDANCE",
                   "MOTOR_STATUS_L_KNEE(state:", "CLEAR_FAULT_L_KNEE(key: 193",
                   "FT_FORCE_LEFT(fx:", "fz:", "FT_TORQUE_RIGHT(tx:", "bus_voltage: 48.0 V"):
        assert needle in out, needle
    assert re.search(r"MOTOR_CMD_L_ANKLE_PITCH\(position: [-\d.]+ rad, velocity: 0.0 rad/s, "
                     r"kp: 0 N\*m/rad, kd: 0\.0 N\*m\*s/rad, torque_ff: 20\.0 N\*m", out)
    assert re.search(r"MOTOR_STATUS_L_KNEE\(state: DAMPING, flags: 1, fault: TIMEOUT,", out)
    fz_left = [float(v) for v in re.findall(r"FT_FORCE_LEFT\(.*?fz: ([-\d.]+) N", out)]
    assert len(fz_left) > 1000 and abs(np.median(fz_left) - above / 2) < 0.05 * above
    # a few decoded lines: standing, the ankle torque command and the F/T 0.3 s later,
    # the watchdog's status frame, the clear
    first_tau = next(i for i, x in enumerate(lines) if "torque_ff: 20.0" in x)
    for start, pat in ((0, r"SYNC\(counter: 200\)"), (0, r"MOTOR_FB_L_KNEE\(.*counter: 200\)"),
                       (0, r"FT_FORCE_LEFT\(.*counter: 200\)"), (first_tau, "torque_ff: 20"),
                       (first_tau + 150 * 12, r"FT_TORQUE_LEFT\("), (0, "fault: TIMEOUT"),
                       (0, "CLEAR_FAULT_L_KNEE")):
        print(next((x for x in lines[start:] if re.search(pat, x)), f"(no line for {pat})"))


def test_cross_process_one_percent_frame_loss_is_counted_and_nothing_hangs(tmp_path):
    reason = _netns_reason()
    if reason:
        pytest.skip(reason)
    buses, sim = _files(tmp_path, 44201, {"drop_fraction": 0.01})
    ticks = 500
    t0 = time.monotonic()
    res = _client(["loss", "--sim-config", str(sim), "--buses", str(buses),
                   "--ticks", str(ticks)], timeout=120)
    wall = time.monotonic() - t0
    print(json.dumps({k: res[k] for k in ("elapsed_s", "missed_ticks", "stale_frames",
                                          "incomplete_ticks", "status_missed")}),
          json.dumps({k: res["emulator"][k] for k in ("steps", "frames_sent",
                                                      "frames_dropped")}),
          f"fresh {res['loss']['fresh_ticks']}/{ticks}")
    emu = res["emulator"]
    _, above = _weights()
    assert res["emulator_rc"] == 0 and ticks < res["ticks"] <= ticks + 10
    # one physics step per SYNC (a SYNC lost by udp on some bus still steps)
    assert res["ticks"] - 2 <= emu["steps"] <= res["ticks"]
    # ~1 % of the feedback dropped, and it shows in the host's counters
    sent = emu["frames_sent"] + emu["frames_dropped"]
    assert 0.004 * sent < emu["frames_dropped"] < 0.02 * sent
    assert res["missed_ticks"] > 0 and res["incomplete_ticks"] > 0
    assert res["missed_ticks"] + res["status_missed"] >= 0.8 * emu["frames_dropped"]
    # ... while the client runs on: most ticks complete, IMPEDANCE held, still standing
    assert 0.5 * ticks <= res["loss"]["fresh_ticks"] < ticks
    assert res["loss"]["modes"] == [JointMode.IMPEDANCE] * 12
    fz = res["loss"]["fl"][2] + res["loss"]["fr"][2]
    assert abs(fz - above) < 0.05 * above
    assert emu["commands_accepted"] >= 0.95 * 12 * ticks
    # nothing hangs: a lost frame costs at most one receive deadline (20 ms) per tick
    assert res["elapsed_s"] < 5.0 + ticks * 0.020 and wall < 90.0
