"""RobotBus (host) + CanEmulator (fake robot) in one process on python-can
``virtual`` (unique channels per test), lock-step with the fake plant: every frame
of a tick is produced by the emulator's ``poll`` inside the host's drain, so the
runs are deterministic and need no sleeps."""
from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import can
import numpy as np
import pytest

from drivers import codec
from drivers import protocol as p
from drivers.bus_config import load_bus_config
from drivers.errors import BusState
from drivers.factory import close_buses, open_buses
from drivers.robot_bus import RobotBus
from robot.types import JOINT_NAMES, JointCommands, JointMode
from hil.robot_io import CanRobotIO
from sim_target.can_emulator import CanEmulator, EmulatorConfig
from sim_target.emulator_config import LatencySpec
from sim_target.faults import DeviceFault, ErrorFrameFault, FaultSpec, Window
from sim_target.sensor_model import EXACT, SensorNoise
from tests.test_can_fakeplant import FakePlant

ROOT = Path(__file__).resolve().parents[1]
DT = 0.002
POS_RES = 2.0 ** -13


def base_config():
    return load_bus_config(ROOT / "config" / "buses.toml")


@contextmanager
def rig(emu_cfg: EmulatorConfig | None = None, echo: bool = False, poll: bool = True,
        plant: FakePlant | None = None):
    cfg = base_config().as_virtual(f"rb-{uuid.uuid4().hex}", receive_own_messages=echo)
    emu_buses = open_buses(cfg)
    plant = plant or FakePlant()
    emu = CanEmulator(plant, cfg, emu_cfg or EmulatorConfig(), buses=emu_buses)
    host = RobotBus(cfg, poll=emu.poll if poll else None)
    try:
        yield host, emu, plant
    finally:
        host.close()
        close_buses(emu_buses)


def impedance(q=0.2, kp=100.0, kd=8.0, tau=0.0) -> JointCommands:
    c = JointCommands.safe()
    c.mode[:] = JointMode.IMPEDANCE
    c.q_des[:] = q
    c.kp[:] = kp
    c.kd[:] = kd
    c.tau_ff[:] = tau
    return c


def run(host, cmd, n, start=0):
    out = []
    for k in range(start, start + n):
        out.append(host.tick(cmd, k * DT))
    return out


# ------------------------------------------------------------ happy path
def test_commands_arrive_quantised_and_feedback_decodes_to_sensor_data():
    with rig() as (host, emu, plant):
        cmd = impedance()
        cmd.q_des[:] = np.linspace(-0.5, 0.5, 12)
        cmd.tau_ff[:] = np.linspace(-20, 20, 12)
        cmd.qd_des[:] = 0.1
        # ankles torque-controlled: kp = kd = 0 (and no net torque: they stay put)
        for i in (4, 5, 10, 11):
            cmd.kp[i] = cmd.kd[i] = cmd.tau_ff[i] = 0.0
        sensors = run(host, cmd, 300)
        s = sensors[-1]
        assert s.fresh and host.health().all_fresh
        applied = plant.commands[-1]
        for i in range(12):
            sent = codec.decode_motor_cmd(codec.encode_motor_cmd(
                cmd.q_des[i], cmd.qd_des[i], cmd.kp[i], cmd.kd[i], cmd.tau_ff[i], 0))
            assert applied.mode[i] == JointMode.IMPEDANCE
            assert (applied.q_des[i], applied.qd_des[i], applied.kp[i], applied.kd[i],
                    applied.tau_ff[i]) == sent[:5]
        # feedback == plant truth through the codec's quantisation
        truth = plant.sensors(plant.time)
        assert np.all(np.abs(s.q - truth.q) <= POS_RES / 2 + 1e-12)
        assert np.allclose(s.qd, truth.qd, atol=2 ** -10)
        assert np.allclose(s.tau, truth.tau, atol=2 ** -7)   # half of 1/64
        assert np.allclose(s.ft_left.force, truth.ft_left.force, atol=1 / 16)
        assert np.allclose(s.ft_right.torque, truth.ft_right.torque, atol=1 / 256)
        assert np.allclose(s.imu.quat_wxyz, truth.imu.quat_wxyz, atol=2e-4)
        assert np.isclose(np.linalg.norm(s.imu.quat_wxyz), 1.0)
        assert np.allclose(s.imu.accel, truth.imu.accel, atol=2 ** -8)
        # the servo joints track their targets
        servo = [i for i in range(12) if i not in (4, 5, 10, 11)]
        eq = cmd.q_des + (cmd.kd * cmd.qd_des + cmd.tau_ff) / 100.0
        assert np.allclose(s.q[servo], eq[servo], atol=0.005)
        h = host.health()
        assert all(d.stale_frames == 0 and d.duplicate_frames == 0 and d.missed_ticks <= 1
                   for d in h.devices)
        assert all(m.mode == JointMode.IMPEDANCE and not m.latched for m in h.motors)
        # heartbeat: every 50 ticks at 10 Hz / 500 Hz, plus the initial and the mode change
        assert all(300 // 50 <= m.status_frames <= 300 // 50 + 2 and m.status_missed == 0
                   and m.temperature_c == 35.0 and m.bus_voltage_v == 48.0 for m in h.motors)
        assert emu.stats.steps == 300 and emu.stats.commands_repeated == 0


def test_joint_order_and_node_map_parity():
    """Each joint's command reaches the same joint of the plant (no sign/order tables)."""
    with rig() as (host, emu, plant):
        cmd = impedance(kp=0.0, kd=0.0)
        cmd.tau_ff[:] = np.arange(12) + 1.0
        run(host, cmd, 3)
        assert list(plant.commands[-1].tau_ff) == list(np.arange(12) + 1.0)
        s = run(host, cmd, 1, 3)[0]
        assert np.all(np.diff(s.tau) > 0)
        for j in JOINT_NAMES:
            assert host.motors[JOINT_NAMES.index(j)].node == p.MOTOR_NODES[j]


def test_split_read_write_command_acts_in_the_next_period():
    """read(k) -> compute -> write(cmd_k): cmd_k drives the physics step that ends at
    SYNC k+1 (with tick(cmd, t) the cmd argument is the one computed from the
    previous tick's sensors, so it acts one period later)."""
    with rig() as (host, emu, plant):
        cmd = impedance()
        s = host.read(0.0)
        assert len(plant.commands) == 1 and plant.commands[-1].mode[0] == JointMode.OFF
        host.write(cmd)
        s = host.read(DT)
        assert plant.commands[-1].mode[0] == JointMode.IMPEDANCE
        assert plant.commands[-1].kp[0] == 100.0 and plant.time == pytest.approx(2 * DT)
        assert s.fresh


def test_runs_are_deterministic_with_noise():
    noise = SensorNoise(dataclasses.replace(EXACT, qd_rad_s=0.01, tau_nm=0.5, force_n=2.0, torque_nm=0.2,
                                            quat_rad=0.003, gyro_rad_s=0.01, accel_m_s2=0.1, force_bias_n=3.0),
                        seed=7)
    cfg = EmulatorConfig(noise=noise, faults=FaultSpec(drop_fraction=0.05))
    results = []
    for _ in range(2):
        with rig(cfg) as (host, emu, plant):
            s = run(host, impedance(), 120)
            results.append((np.concatenate([s[-1].q, s[-1].tau, s[-1].ft_left.force,
                                            s[-1].imu.quat_wxyz]),
                            [d.missed_ticks for d in host.health().devices]))
    assert np.array_equal(results[0][0], results[1][0])
    assert results[0][1] == results[1][1]


# ------------------------------------------------------------- watchdog
def test_watchdog_latches_damping_timeout_until_clear_fault():
    with rig() as (host, emu, plant):
        cmd = impedance()
        run(host, cmd, 20)
        assert all(m.mode == JointMode.IMPEDANCE for m in host.health().motors)
        # the controller stops sending commands: only SYNC (read) from now on
        watchdog_ticks = host.cfg.protocol.watchdog_ms * 1e-3 / DT
        latched_at = None
        for k in range(30):
            host.read((20 + k) * DT)
            if host.health().motor("l_knee").latched:
                latched_at = k + 1
                break
        print("watchdog latched after", latched_at, "silent ticks")
        assert latched_at is not None and watchdog_ticks <= latched_at <= watchdog_ticks + 2
        host.read(0.0)  # the event-triggered status frame is in by now
        h = host.health()
        assert all(m.mode == JointMode.DAMPING and m.latched and m.timeout for m in h.motors)
        assert all(m.fault == p.Fault.TIMEOUT for m in h.motors)
        assert set(h.latched_faults.values()) == {p.Fault.TIMEOUT}
        assert all(c == JointMode.DAMPING for c in plant.commands[-1].mode)
        # commands again: the fault stays latched, IMPEDANCE is refused
        run(host, cmd, 60)
        h = host.health()
        assert all(m.mode == JointMode.DAMPING and m.latched for m in h.motors)
        assert emu.stats.mode_refused >= 12
        # explicit clear: back to DAMPING without fault, then IMPEDANCE on request
        host.clear_faults()
        run(host, cmd, 4)
        h = host.health()
        assert not h.latched_faults
        assert all(m.mode == JointMode.IMPEDANCE and m.fault == p.Fault.NONE for m in h.motors)


def test_repeated_command_counter_does_not_feed_the_watchdog():
    with rig() as (host, emu, plant):
        cmd = impedance()
        run(host, cmd, 10)
        # a stuck host re-sends the same frames (same counter) without new SYNCs' counters
        frozen = host._cmd_counter
        for k in range(20):
            host.sync()
            host._cmd_counter = frozen
            host.write(cmd)
            host.drain()
        h = host.health()
        assert emu.stats.commands_repeated >= 12 * 19
        assert all(m.latched and m.fault == p.Fault.TIMEOUT for m in h.motors)


def test_estop_latches_every_driver():
    with rig() as (host, emu, plant):
        run(host, impedance(), 5)
        host.estop()
        run(host, impedance(), 3, 5)
        h = host.health()
        assert all(m.mode == JointMode.DAMPING and m.fault == p.Fault.ESTOP for m in h.motors)
        host.clear_faults()
        run(host, impedance(), 3, 8)
        assert all(m.mode == JointMode.IMPEDANCE for m in host.health().motors)


def test_nan_command_raises_naming_joint_and_sends_nothing():
    with rig() as (host, emu, plant):
        run(host, impedance(), 2)
        before = emu.stats.frames_in
        cmd = impedance()
        cmd.q_des[3] = np.nan
        host.sync()
        with pytest.raises(ValueError, match=r"joint l_knee: motor_cmd\.position is not finite"):
            host.write(cmd)
        host.drain()
        assert emu.stats.frames_in == before + len(host.cfg.buses)   # only the SYNCs


# ------------------------------------------------- echoes, stale, duplicates
def test_own_echoes_ignored_and_counted():
    with rig(echo=True) as (host, emu, plant):
        s = run(host, impedance(), 50)
        h = host.health()
        assert s[-1].fresh and h.all_fresh
        assert sum(b.echoes_ignored for b in h.buses) >= 50 * (6 + 12) - 30
        assert all(d.stale_frames == 0 and d.duplicate_frames == 0 for d in h.devices)
        assert h.bus("leg_l_upper").unknown_frames == 0


def test_duplicate_and_stale_counters_ignored():
    with rig() as (host, emu, plant):
        run(host, impedance(), 10)
        rogue = can.Bus(interface="virtual", ignore_config=True,
                        channel=host.cfg.bus("leg_l_upper").channel)
        try:
            fb_id = p.frame_id(p.Func.MOTOR_FB, p.MOTOR_NODES["l_hip_yaw"])
            host.sync()
            c = host.counter
            rogue.send(can.Message(arbitration_id=fb_id, is_extended_id=False,
                                   data=codec.encode_motor_fb(1.0, 0, 0, 2, c)))
            rogue.send(can.Message(arbitration_id=fb_id, is_extended_id=False,
                                   data=codec.encode_motor_fb(3.0, 0, 0, 2, c - 1)))
            rogue.send(can.Message(arbitration_id=fb_id, is_extended_id=False, data=bytes(5)))
            host.write(impedance())
            host.drain()
            s = host.sensors(0.0)
            d = host.health().device("l_hip_yaw")
            assert (d.duplicate_frames, d.stale_frames, d.decode_errors) == (1, 1, 1)
            assert s.q[0] == 1.0          # the first frame of the tick won
            assert s.fresh
        finally:
            rogue.shutdown()


def test_dropped_frames_counted_as_stale_and_values_held():
    cfg = EmulatorConfig(faults=FaultSpec(drop_fraction=0.2))
    with rig(cfg) as (host, emu, plant):
        sensors = run(host, impedance(), 200)
        h = host.health()
        missed = sum(d.missed_ticks for d in h.devices)
        assert emu.stats.frames_dropped > 0
        assert 0 < missed <= emu.stats.frames_dropped
        assert sum(not s.fresh for s in sensors) > 50
        assert sum(b.incomplete_ticks for b in h.buses) > 0
        assert all(np.all(np.isfinite(s.q)) for s in sensors)


def test_silenced_device_goes_stale_then_recovers():
    fault = DeviceFault("r_knee", Window(50, 80))
    with rig(EmulatorConfig(faults=FaultSpec(silence=(fault,)))) as (host, emu, plant):
        sensors = run(host, impedance(), 60)
        d = host.health().device("r_knee")
        assert not sensors[-1].fresh and d.age_ticks == 11 and not d.fresh
        q_held = sensors[-1].q[JOINT_NAMES.index("r_knee")]
        assert sensors[-5].q[JOINT_NAMES.index("r_knee")] == q_held
        assert host.max_age_ticks == 11 and not host.all_fresh_now
        robot = CanRobotIO(host)        # its per-tick queries read the tick's summary
        assert robot.stale(10) == [("r_knee", 11)] and robot.stale(11) == []
        assert not robot.all_fresh() and robot.missing() == ("r_knee",)
        sensors = run(host, impedance(), 40, 60)
        d = host.health().device("r_knee")
        assert sensors[-1].fresh and d.fresh and d.missed_ticks == 31
        assert host.health().device("l_knee").missed_ticks == 0
        assert host.max_age_ticks == 0 and host.all_fresh_now
        assert robot.all_fresh() and robot.stale(0) == [] and robot.missing() == ()


def test_delayed_frames_arrive_with_old_counters_and_are_stale():
    fault = DeviceFault("ft_left", Window(1, None), ticks=2)
    with rig(EmulatorConfig(faults=FaultSpec(delay=(fault,)))) as (host, emu, plant):
        run(host, impedance(), 30)
        d = host.health().device("ft_left")
        assert d.missed_ticks == 30 and d.stale_frames >= 2 * 27
        assert host.health().device("ft_right").missed_ticks == 0


# ------------------------------------------------------ errors, sensors
def test_error_frames_decoded_and_surfaced():
    errs = (ErrorFrameFault("leg_l_lower", "error_passive", at_step=5),
            ErrorFrameFault("leg_l_lower", "bus_off", at_step=10),
            ErrorFrameFault("leg_l_lower", "restarted", at_step=12),
            ErrorFrameFault("imu", "warning", at_step=3, every_steps=10))
    with rig(EmulatorConfig(faults=FaultSpec(error_frames=errs))) as (host, emu, plant):
        run(host, impedance(), 8)
        b = host.health().bus("leg_l_lower")
        assert b.state == BusState.PASSIVE and b.passive_frames == 1
        assert "TX_PASSIVE" in b.last_error
        run(host, impedance(), 3, 8)
        assert host.health().bus("leg_l_lower").state == BusState.BUS_OFF
        run(host, impedance(), 10, 11)
        h = host.health()
        b = h.bus("leg_l_lower")
        assert (b.error_frames, b.passive_frames, b.bus_off_frames) == (3, 1, 1)
        assert b.state == BusState.ACTIVE and "RESTARTED" in b.last_error
        assert h.bus("imu").warning_frames == 2 and h.bus("imu").state == BusState.WARNING
        assert h.bus("ft").error_frames == 0
        assert h.error_frames == 5


def test_saturated_sensor_flag_and_range_limit():
    sat = DeviceFault("ft_right", Window(10, None))
    with rig(EmulatorConfig(faults=FaultSpec(saturate=(sat,)))) as (host, emu, plant):
        s = run(host, impedance(), 9)[-1]
        assert not host.health().device("ft_right").saturated
        s = run(host, impedance(), 3, 9)[-1]
        d = host.health().device("ft_right")
        assert d.saturated and s.fresh
        assert np.all(s.ft_right.force == codec.VEC3_LIMITS["ft_force"][2])
        assert np.all(s.ft_right.torque == codec.VEC3_LIMITS["ft_torque"][2])
        assert not host.health().device("ft_left").saturated


def test_tare_removes_the_bias_and_latency_delays_the_sample():
    noise = SensorNoise(dataclasses.replace(EXACT, force_bias_n=20.0, torque_bias_nm=2.0), seed=3)
    cfg = EmulatorConfig(noise=noise, latency=LatencySpec(ft_ticks=2))
    with rig(cfg) as (host, emu, plant):
        s = run(host, impedance(), 10)[-1]
        truth = plant.sensors(plant.time - 2 * DT)
        bias = s.ft_left.force - truth.ft_left.force
        assert np.linalg.norm(bias) > 5.0
        host.tare()
        s = run(host, impedance(), 5, 10)[-1]
        assert np.linalg.norm(s.ft_left.force) < 1.0          # zeroed at the tare sample
        s = run(host, impedance(), 1, 15)[-1]
        truth_now, truth_late = plant.sensors(plant.time), plant.sensors(plant.time - 2 * DT)
        tared = truth_late.ft_left.force - emu.fts["left"].offset[:3] + emu.fts["left"].bias[:3]
        assert np.allclose(s.ft_left.force, tared, atol=1 / 8)
        assert not np.allclose(truth_now.ft_left.force, truth_late.ft_left.force)


def test_realtime_clock_free_running_physics():
    cfg = EmulatorConfig(clock="realtime", physics_dt_s=0.001)
    with rig(cfg, poll=False) as (host, emu, plant):
        stop = threading.Event()
        th = threading.Thread(target=emu.run_realtime, args=(stop.is_set, 5.0), daemon=True)
        th.start()
        try:
            t0 = time.monotonic()
            fresh = 0
            n = 0
            while time.monotonic() - t0 < 0.3:
                s = host.tick(impedance(), n * DT)
                fresh += s.fresh
                n += 1
        finally:
            stop.set()
            th.join(timeout=5.0)
        assert not th.is_alive()
        elapsed = time.monotonic() - t0
        # wall-clock paced: loose bounds (shared CPU), the point is free-running physics
        assert fresh >= n // 4 and n > 10
        assert 0.3 * elapsed < plant.time < 2.0 * elapsed + 0.05
        assert any(c == JointMode.IMPEDANCE for c in plant.commands[-1].mode)


def test_fault_injection_config_errors_name_the_device():
    bad = EmulatorConfig(faults=FaultSpec(silence=(DeviceFault("r_elbow"),)))
    with pytest.raises(ValueError, match="unknown device 'r_elbow'"):
        with rig(bad):
            pass
    bad = EmulatorConfig(faults=FaultSpec(saturate=(DeviceFault("r_knee"),)))
    with pytest.raises(ValueError, match="not a sensor"):
        with rig(bad):
            pass


def test_emulator_config_is_frozen_dataclass():
    cfg = EmulatorConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.clock = "realtime"  # type: ignore[misc]


def _realtime_pair(latency: LatencySpec):
    """Two real-time emulators on their own virtual buses, same seed and plant."""
    out = []
    for _ in range(2):
        cfg = base_config().as_virtual(f"rt-{uuid.uuid4().hex}")
        buses = open_buses(cfg)
        emu = CanEmulator(FakePlant(q0=0.1), cfg,
                          EmulatorConfig(clock="realtime", latency=latency,
                                         noise=SensorNoise(dataclasses.replace(
                                             EXACT, qd_rad_s=0.01, force_n=1.0, gyro_rad_s=0.01), seed=3)),
                          buses=buses)
        sent: list = []
        emu._send = lambda side, arb, data, error=False, sent=sent: sent.append(
            (side.name, arb, bytes(data)))
        out.append((emu, buses, sent))
    return out


@pytest.mark.parametrize("latency", [LatencySpec(), LatencySpec(motor_ticks=1, ft_ticks=2,
                                                                imu_ticks=1)])
def test_prepared_reply_sends_the_same_frames_as_sampling_at_the_sync(latency):
    """Real time: the reply prepared before the SYNC (sample + encode, see
    ``CanEmulator._prepare``) is byte-for-byte the reply sampled at the SYNC, with
    sample latency, and also when a mode request lands in between (status bits)."""
    (a, ba, sa), (b, bb, sb) = _realtime_pair(latency)
    try:
        for k in range(1, 12):
            counter = k & 0xFF
            for emu in (a, b):
                emu.plant.advance(DT)
            a._prepare(counter)                      # a: prepared, b: plain
            if k == 7:                               # a mode request after the prepare
                for emu in (a, b):
                    m = emu.motors["l_knee"]
                    m.on_mode(int(JointMode.IMPEDANCE), 0.0)
                    m.on_cmd(codec.MotorCmd(0.0, 0.0, 0.0, 0.0, 0.0, 3), 0.0)
                    m.on_cmd(codec.MotorCmd(0.0, 0.0, 0.0, 0.0, 0.0, 3), 0.0)  # repeated
            for side_a, side_b in zip(a.sides, b.sides):
                a._on_sync(side_a, counter)
                b._on_sync(side_b, counter)
            a._flush_commit()
            assert sa == sb, k
            sa.clear()
            sb.clear()
        assert a.stats.prepared_replies == 11 and b.stats.prepared_replies == 0
    finally:
        for emu, buses, _ in ((a, ba, sa), (b, bb, sb)):
            emu.close()
            close_buses(buses)
