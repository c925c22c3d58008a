"""``hil check-signs`` in one process: the shared sequence, the judging on synthetic
samples (PASS, inverted sign, wrong joint, no motion), the model-derived
descriptions, the fake robot's gantry script against the routine's detection, the
sim config's opt-in arguments, and the options (exit 2) / held buses (exit 1)."""
from __future__ import annotations

import numpy as np
import pytest

from hil import check_signs as cs
from hil.check_signs_judge import Follower, judge
from robot import sign_check as sc
from robot.config import ConfigError
from robot.types import JOINT_NAMES, ImuData, SensorData, Wrench

RATE = 500.0
TIMEOUT = 1.0


def _rest() -> SensorData:
    z = np.zeros(len(JOINT_NAMES))
    return SensorData(0.0, z.copy(), z.copy(), z.copy(), Wrench(np.array([0, 0, 30.0]), np.zeros(3)),
                      Wrench(np.array([0, 0, 30.0]), np.zeros(3)),
                      ImuData(np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0, 0, 9.81])))


def _play(motion: sc.Motion, change, ticks: int = 100) -> list[dict]:
    """``change(s, f)`` applied with f rising 0 -> 1 -> 0 over ``ticks`` after a rest."""
    f = Follower(motion, RATE, TIMEOUT)
    n = 0
    while True:
        s = _rest()
        k = n - 50
        if 0 <= k < ticks:
            change(s, np.sin(np.pi * k / ticks))
        n += 1
        if f.feed(s):
            return judge(f.rec, TIMEOUT)
        assert n < 10 * RATE * TIMEOUT


def _motion(name: str) -> sc.Motion:
    return next(m for m in sc.SEQUENCE if m.name == name)


def _joint(j: str, amount: float):
    def change(s, f):
        s.q[JOINT_NAMES.index(j)] += amount * f
    return change


# ------------------------------------------------------------------ the sequence
def test_the_sequence_covers_every_joint_axis_and_imu_motion_once():
    rows = sc.rows()
    assert len(rows) == len(set(rows))
    assert [m.joint for m in sc.SEQUENCE if m.group == "joints"] == list(JOINT_NAMES)
    checks = {c.row: c for m in sc.SEQUENCE for c in m.checks}
    for side in sc.FT_SIDES:
        assert {checks[f"{side}.{a}"].sign for a in ("fx", "fy", "fz", "mx")} == {+1}
        assert checks[f"{side}.my"].sign == -1          # press under the toe: CoP forward, My < 0
    assert checks["imu.nose_down.accel"].channel == "imu.accel_x" and checks["imu.nose_down.accel"].sign == -1
    assert checks["imu.left_up.accel"].channel == "imu.accel_y" and checks["imu.left_up.accel"].sign == +1
    assert "imu.turn_left.accel" not in checks           # a turn about the vertical leaves +g alone
    assert sc.select(("joints",), ("l_knee",)) == (_motion("l_knee"),)


def test_rotation_between_is_the_body_frame_rotation_vector():
    q0 = sc.quat_axis_angle((0, 0, 1), 0.7)
    q1 = sc.quat_mul(q0, sc.quat_axis_angle((0, 1, 0), 0.1))
    np.testing.assert_allclose(sc.rotation_between(q0, q1), [0, 0.1, 0], atol=1e-12)


# ------------------------------------------------------------------ judging
def test_a_joint_moved_the_right_way_passes():
    (r,) = _play(_motion("l_knee"), _joint("l_knee", 0.1))
    assert r["result"] == "PASS" and r["peak"] == pytest.approx(0.1, abs=1e-3) and r["fix"] == ""


def test_an_inverted_joint_fails_naming_the_board_direction_setting():
    (r,) = _play(_motion("l_knee"), _joint("l_knee", -0.1))
    assert r["result"] == "FAIL" and r["fix"].startswith("sign inverted")
    assert "direction setting" in r["fix"] and "no per-joint sign in its config" in r["fix"]


def test_the_wrong_joint_responding_fails_naming_both():
    (r,) = _play(_motion("l_knee"), _joint("l_hip_pitch", 0.1))
    assert r["result"] == "FAIL" and r["top"] == "l_hip_pitch"
    assert r["fix"].startswith("moved l_knee but l_hip_pitch responded") and "node ids" in r["fix"]


def test_no_motion_before_the_timeout_fails():
    (r,) = _play(_motion("l_knee"), lambda s, f: None)
    assert r["result"] == "FAIL" and r["seen"] == "no motion seen" and "hil device query l_knee" in r["fix"]


def test_a_press_on_the_other_foot_names_swapped_sensors():
    def change(s, f):
        s.ft_right.force = s.ft_right.force + np.array([0, 0, 60.0 * f])
    (r,) = _play(_motion("ft_left.up"), change)
    assert r["result"] == "FAIL" and r["top"] == "ft_right.fz" and "swapped" in r["fix"]


def test_a_toe_press_loads_fz_too_and_passes_on_the_torque_sign():
    def change(s, f):
        s.ft_left.force = s.ft_left.force + np.array([0, 0, 60.0 * f])
        s.ft_left.torque = s.ft_left.torque + np.array([0, -5.4 * f, 0])
    (r,) = _play(_motion("ft_left.toe"), change)
    assert r["result"] == "PASS" and r["row"] == "ft_left.my"


def test_a_gyro_out_and_back_is_judged_on_its_way_out():
    """Tilted slowly, put back fast: the gyro's largest reading is on the way back."""
    m = _motion("imu.nose_down")
    f = Follower(m, RATE, TIMEOUT)
    n = 0
    while True:
        s = _rest()
        k = n - 50
        rate = 0.0
        if 0 <= k < 100:
            rate = 0.5
        elif 100 <= k < 125:
            rate = -2.0
        a = 0.1 * (min(max(k, 0), 100) / 100 - max(min(k, 125) - 100, 0) / 25)
        s.imu.quat_wxyz = sc.quat_axis_angle((0, 1, 0), a)
        s.imu.gyro = np.array([0, rate, 0])
        s.imu.accel = np.array([-9.81 * np.sin(a), 0, 9.81 * np.cos(a)])
        n += 1
        if f.feed(s):
            break
    rows = {r["row"]: r for r in judge(f.rec, TIMEOUT)}
    assert {r["result"] for r in rows.values()} == {"PASS"}, rows
    assert rows["imu.nose_down.gyro"]["peak"] == pytest.approx(0.5)


# ------------------------------------------------------------------ the model's words
@pytest.fixture(scope="module")
def kin():
    from robot import MODEL_PATH
    from robot.kinematics import LegKinematics
    return LegKinematics(MODEL_PATH)


def test_descriptions_come_from_the_model(kin):
    q = np.zeros(len(JOINT_NAMES))
    knee = cs.joint_description(kin, q, "l_knee", 0.1)
    assert knee.startswith("the left foot moves back") and "up" not in knee   # legs straight
    bent = q.copy()
    bent[JOINT_NAMES.index("l_knee")] = 0.6
    assert "moves back" in cs.joint_description(kin, bent, "l_knee", 0.1).split(";")[0]
    assert " and up " in cs.joint_description(kin, bent, "l_knee", 0.1)
    assert cs.joint_description(kin, q, "r_hip_yaw", 0.1) == "the toes turn left 6 deg"
    assert "moves left" in cs.joint_description(kin, q, "r_hip_roll", 0.1)
    assert "moves right" in cs.joint_description(kin, q, "r_hip_roll", -0.1)
    texts = cs.prompts(sc.select(("joints",), ("l_knee",)), q, kin)
    assert texts == [f"{_motion('l_knee').prompt} ({knee})"]


# ------------------------------------------------------------------ the gantry script
def _scripted_rows(miswire: tuple[str, ...]) -> list[dict]:
    from sim_target.gantry_script import GantryScript
    from sim_target.lcm_sim_bridge import GRAVITY, _sole_offsets
    from sim_target.robot_sim import RobotSim
    sim = RobotSim()
    g = GantryScript(miswire, _sole_offsets(sim))
    t = [0.0]

    def sample():
        s = sim.sensors(t[0])
        g.move(s, t[0])
        w, x, y, z = s.imu.quat_wxyz
        s.imu.accel = GRAVITY * np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
        g.miswire(s)
        t[0] += 1.0 / RATE
        return s

    rows = []
    for m in sc.SEQUENCE:
        f = Follower(m, RATE, TIMEOUT)
        while not f.feed(sample()):
            pass
        rows += judge(f.rec, TIMEOUT)
    return rows


def test_the_gantry_script_plays_the_routine_sequence():
    rows = _scripted_rows(())
    assert [r["row"] for r in rows] == list(sc.rows())
    assert all(r["result"] == "PASS" for r in rows), [r for r in rows if r["result"] != "PASS"]


def test_a_miswired_script_fails_exactly_those_rows():
    rows = _scripted_rows(("r_hip_roll", "ft_right.my", "imu.accel_y"))
    failed = {r["row"] for r in rows if r["result"] != "PASS"}
    assert failed == {"r_hip_roll", "ft_right.my", "imu.left_up.accel"}


def test_the_sim_config_keeps_the_script_off_by_default_and_checks_it():
    from sim_target.sim_config import BridgedRobotSimArgs, plant_args
    assert BridgedRobotSimArgs().gantry_script == "" and BridgedRobotSimArgs().gantry_miswire == ()
    assert "gantry_script" not in plant_args("bridged_robot_sim", {"gantry": True}, "t.toml")
    ok = {"gantry_script": "check-signs", "gantry_miswire": ["l_knee", "imu.gyro_y"]}
    assert plant_args("bridged_robot_sim", ok, "t.toml") == ok          # a second check agrees
    for bad, word in (({"gantry_script": "dance"}, "gantry_script"),
                      ({"gantry_miswire": ["l_kneee"]}, "l_kneee"),
                      ({"gantry_miswire": ["imu.rot_x"]}, "imu.rot_x"),
                      ({"gantry_miswire": "l_knee"}, "list of strings"),
                      ({"gantry_script": "check-signs", "gantry": False}, "gantry = true")):
        with pytest.raises(ConfigError, match=word):
            plant_args("bridged_robot_sim", bad, "t.toml")


# ------------------------------------------------------------------ the command
@pytest.mark.parametrize("argv, word", [
    (["--only", "feet"], "--only"), (["--joints", "l_kneee"], "--joints"),
    (["--timeout-s", "0"], "--timeout-s"), (["--config", "/nonexistent.toml"], "--config"),
    (["--only", "ft", "--joints", "l_knee"], "--joints"), (["--port-base", "80"], "--port-base")])
def test_bad_options_exit_2_without_a_traceback(argv, word, capsys):
    try:
        rc = cs.main(argv)
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2 and word in err and "Traceback" not in err


def test_a_bad_config_exits_2_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "p.toml"
    bad.write_text("[loop]\nrate_hz = -1\n")
    assert cs.main(["--config", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err


def test_held_buses_exit_1_naming_the_pid(tmp_path, monkeypatch, capsys):
    import os

    from hil import device_lock
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    loaded_source = __import__("hil.process_config", fromlist=["x"]).load_process_config(
        cs.DEFAULT_CONFIG).buses.source
    fd = device_lock.acquire(loaded_source)
    try:
        assert cs.main(["--only", "imu"]) == 1
    finally:
        device_lock.release(fd)
    assert f"buses held by pid {os.getpid()}" in capsys.readouterr().err


def test_the_table_counts_the_failures():
    rows = _play(_motion("l_knee"), _joint("l_knee", -0.1))
    lines = cs.table(rows)
    assert lines[-1] == "0/1 PASS, 1 FAIL" and "sign inverted" in lines[2]


@pytest.mark.parametrize("argv, says", [
    (["--gantry-miswire", "l_knee"], "--gantry-miswire: only with --gantry-script"),
    (["--gantry-script", "check-signs", "--gantry-miswire", "bogus"], "'bogus' is not a channel"),
    (["--gantry-script", "check-signs", "--plant", "robot_sim"], "needs --plant bridged_robot_sim"),
    (["--gantry-script", "dance"], "invalid choice"),
])
def test_hil_sim_gantry_options_refuse_bad_input_with_exit_2(argv, says, capsys):
    from sim_target import hil_sim
    with pytest.raises(SystemExit) as e:
        rc = hil_sim.main(argv)
        raise SystemExit(rc)
    assert e.value.code == 2
    assert says in capsys.readouterr().err
