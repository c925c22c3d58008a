"""The grouped CAN FD layout end to end: its bus config (validation, the file kept in
step with buses_fd.toml) and RobotBus + CanEmulator in one process on python-can
``virtual``, lock-step with the fake plant (as tests/test_can_robot_bus.py): the same
SensorData as the per_joint layout for the same commands, 17 frames per tick instead
of 37, a missing board frame staling its 3 motors, conflicts per grouped frame."""
from __future__ import annotations

import copy
import uuid
from contextlib import contextmanager
from pathlib import Path

import can
import numpy as np
import pytest

from drivers import codec
from drivers import grouped_codec as gc
from drivers import protocol as p
from drivers.bus_config import ConfigError, load_bus_config, parse_bus_config
from drivers.factory import close_buses, open_buses
from drivers.frame_io import frame_io
from drivers.robot_bus import RobotBus
from robot.config import read_toml
from robot.types import JOINT_NAMES, JointMode
from sim_target.can_emulator import CanEmulator, EmulatorConfig
from sim_target.faults import DeviceFault, FaultSpec, Window
from sim_target.sensor_model import SensorNoise
from tests.test_can_fakeplant import FakePlant
from tests.test_can_robot_bus import DT, impedance

ROOT = Path(__file__).resolve().parents[1]
FD = ROOT / "config" / "buses_fd.toml"
GROUPED = ROOT / "config" / "buses_fd_grouped.toml"
SHANK_L = p.BOARD_SLOTS["l_shank"]


# ------------------------------------------------------------------ config
def test_grouped_config_is_buses_fd_plus_the_layout_key():
    fd, grouped = read_toml(FD), read_toml(GROUPED)
    assert grouped["protocol"].pop("layout") == "grouped"
    assert grouped == fd
    assert load_bus_config(GROUPED).protocol.grouped
    assert load_bus_config(FD).protocol.layout == "per_joint"     # the default
    assert not load_bus_config(ROOT / "config" / "buses.toml").protocol.grouped


def _grouped_doc() -> dict:
    return copy.deepcopy(read_toml(GROUPED))


def test_grouped_needs_fd_on_every_bus_with_a_device():
    d = _grouped_doc()
    b = d["bus"][4]                   # the F/T bus
    b["fd"] = False
    del b["data_bitrate"], b["data_sample_point"]
    with pytest.raises(ConfigError, match=r"bus\[ft\]\.fd = false: protocol\.layout = "
                                          r"\"grouped\" needs fd = true"):
        parse_bus_config(d, "g.toml")
    d["protocol"]["layout"] = "per_joint"
    parse_bus_config(d, "g.toml")     # classical CAN is fine per joint


def test_a_board_cannot_span_buses_or_be_partial():
    d = _grouped_doc()
    d["bus"][0]["motors"] = ["l_hip_yaw", "l_hip_roll", "l_knee"]
    d["bus"][1]["motors"] = ["l_hip_pitch", "l_ankle_pitch", "l_ankle_roll"]
    with pytest.raises(ConfigError, match=r"board 'l_hip' spans buses \(l_hip_yaw on "
                                          r"'leg_l_upper', .*l_hip_pitch on 'leg_l_lower'\)"):
        parse_bus_config(d, "g.toml")
    d = _grouped_doc()
    d["complete"] = False
    d["bus"][1]["motors"] = ["l_knee", "l_ankle_pitch"]
    with pytest.raises(ConfigError, match=r"board 'l_shank' .*l_ankle_roll on no bus"):
        parse_bus_config(d, "g.toml")
    d["bus"][1]["motors"] = []        # a partial bench without that board is fine
    assert len(parse_bus_config(d, "g.toml").devices) == 12


def test_unknown_layout_refused_naming_the_field():
    d = _grouped_doc()
    d["protocol"]["layout"] = "boards"
    with pytest.raises(ConfigError, match=r"g\.toml: protocol\.layout = 'boards' must be one "
                                          r"of per_joint \| grouped"):
        parse_bus_config(d, "g.toml")


# -------------------------------------------------------------- the rig
@contextmanager
def rig(path: Path, emu_cfg: EmulatorConfig | None = None):
    cfg = load_bus_config(path).as_virtual(f"gr-{uuid.uuid4().hex}")
    emu_buses = open_buses(cfg)
    spy_buses = open_buses(cfg)          # hears every frame of every bus
    plant = FakePlant()
    emu = CanEmulator(plant, cfg, emu_cfg or EmulatorConfig(), buses=emu_buses)
    host = RobotBus(cfg, poll=emu.poll)
    try:
        yield host, emu, plant, spy_buses
    finally:
        host.close()
        close_buses(emu_buses)
        close_buses(spy_buses)


def heard(spy_buses) -> list[can.Message]:
    out = []
    for bus in spy_buses.values():
        while (m := bus.recv(0)) is not None:
            out.append(m)
    return out


def _event(arb: int) -> bool:
    """Frames outside the per-tick budget: mode requests, status / heartbeat."""
    func = arb >> 7
    return func in (p.Func.MOTOR_MODE, p.Func.CLEAR_FAULT, p.Func.MOTOR_STATUS)


def commands():
    cmd = impedance()
    cmd.q_des[:] = np.linspace(-0.5, 0.5, 12)
    cmd.tau_ff[:] = np.linspace(-20, 20, 12)
    cmd.qd_des[:] = 0.1
    return cmd


def run_layout(path: Path, n: int, emu_cfg: EmulatorConfig | None = None):
    with rig(path, emu_cfg) as (host, emu, plant, spy):
        cmd = commands()
        sensors = [host.tick(cmd, k * DT) for k in range(n)]
        frames = heard(spy)
        return sensors, frames, host.health(), [c.q_des.copy() for c in plant.commands]


def same_sensor_data(a, b) -> bool:
    return (a.t == b.t and a.fresh == b.fresh
            and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("q", "qd", "tau"))
            and all(np.array_equal(getattr(getattr(a, w), v), getattr(getattr(b, w), v))
                    for w in ("ft_left", "ft_right") for v in ("force", "torque"))
            and all(np.array_equal(getattr(a.imu, v), getattr(b.imu, v))
                    for v in ("quat_wxyz", "gyro", "accel")))


@pytest.mark.parametrize("noise", [False, True])
def test_grouped_gives_the_same_sensor_data_as_per_joint_in_17_frames_not_37(noise):
    emu_cfg = EmulatorConfig(noise=SensorNoise(seed=3)) if noise else None
    n = 60
    a, fa, ha, qa = run_layout(FD, n, emu_cfg)
    b, fb, hb, qb = run_layout(GROUPED, n, emu_cfg)
    assert a[-1].fresh and b[-1].fresh and ha.all_fresh and hb.all_fresh
    assert all(same_sensor_data(x, y) for x, y in zip(a, b))
    assert len(qa) == len(qb) and all(np.array_equal(x, y) for x, y in zip(qa, qb))
    per_tick_a = sum(not _event(m.arbitration_id) for m in fa) / n
    per_tick_b = sum(not _event(m.arbitration_id) for m in fb) / n
    # 6 SYNC + 12 MOTOR_CMD + 12 MOTOR_FB + 2 x 2 F/T + 3 IMU; grouped:
    # 6 SYNC + 4 BOARD_CMD + 4 BOARD_FB + 2 FT_WRENCH + 1 IMU_ALL
    assert (per_tick_a, per_tick_b) == (37.0, 17.0)
    grouped = [m for m in fb if not _event(m.arbitration_id) and m.arbitration_id != p.SYNC_ID]
    assert all(m.is_fd and m.bitrate_switch for m in grouped)
    assert {len(m.data) for m in grouped} == {16, 24}
    assert {codec.kind_of(m.arbitration_id) for m in grouped} == {
        "board_cmd", "board_fb", "ft_wrench", "imu_all"}
    assert all(d.stale_frames == d.duplicate_frames == d.decode_errors == 0
               for d in hb.devices)


def test_missing_board_frame_stales_its_three_motors_only():
    fault = DeviceFault("l_knee", Window(30, 40))
    sensors, _, h, _ = run_layout(GROUPED, 35, EmulatorConfig(faults=FaultSpec(silence=(fault,))))
    assert not sensors[-1].fresh
    for j in JOINT_NAMES:
        d = h.device(j)
        assert (d.age_ticks, d.missed_ticks) == ((6, 6) if j in SHANK_L else (0, 0)), j
    assert h.device("ft_left").fresh and h.device("imu").fresh
    assert sensors[-1].q[JOINT_NAMES.index("l_knee")] == sensors[-7].q[JOINT_NAMES.index("l_knee")]


def _rogue(host: RobotBus, bus: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=host.cfg.bus(bus).channel, ignore_config=True)


def _send(bus: can.BusABC, arb: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=arb, is_extended_id=False, data=data, is_fd=True,
                         bitrate_switch=True))


def test_conflicting_second_board_cmd_latches_bus_conflict_on_the_board_motors():
    with rig(GROUPED) as (host, emu, plant, _):
        cmd = impedance()
        for k in range(20):
            host.tick(cmd, k * DT)
        rogue = _rogue(host, "leg_l_lower")
        arb = p.frame_id(p.Func.BOARD_CMD, p.BOARD_NODES["l_shank"])
        try:
            host.tick(cmd, 20 * DT)
            c = host.counter & 0xF
            # only slot 1 differs: the board rule latches all three motors
            _send(rogue, arb, gc.encode_board_cmd([(0.2, 0, 100.0, 8.0, 0, c),
                                                     (1.5, 0, 8000.0, 0, 0, c),
                                                     (0.2, 0, 100.0, 8.0, 0, c)]))
            host.tick(cmd, 21 * DT)
            host.tick(cmd, 22 * DT)
        finally:
            rogue.shutdown()
        for j in JOINT_NAMES:
            m = emu.motors[j]
            if j in SHANK_L:
                assert m.fault == p.Fault.BUS_CONFLICT and m.mode == JointMode.DAMPING, j
            else:
                assert m.fault == p.Fault.NONE and m.mode == JointMode.IMPEDANCE, j
        assert emu.stats.commands_conflicting == 1 and emu.stats.bus_conflicts == 3
        assert not any(a.kp[JOINT_NAMES.index("l_ankle_pitch")] == 8000.0 for a in plant.commands)
        # the host sees the drivers' latched fault
        assert all(host.motors[JOINT_NAMES.index(j)].latched for j in SHANK_L)


def test_impostor_board_fb_latches_a_host_conflict_on_the_board_motors():
    with rig(GROUPED) as (host, emu, plant, _):
        for k in range(10):
            host.tick(impedance(), k * DT)
        rogue = _rogue(host, "leg_l_lower")
        arb = p.frame_id(p.Func.GROUPED_FB, p.BOARD_NODES["l_shank"])
        try:
            host.sync()
            c = host.counter
            _send(rogue, arb, gc.encode_board_fb([(1.0, 0, 0, 2, c)] * 3))
            host.write(impedance())
            host.drain()
        finally:
            rogue.shutdown()
        h = host.health()
        for j in JOINT_NAMES:
            assert h.device(j).conflict_latched == (j in SHANK_L), j
            assert h.device(j).duplicate_frames == (1 if j in SHANK_L else 0), j
        assert f"id 0x{arb:03X} on bus leg_l_lower" in host.conflict_reason()
        assert host.sensors(0.0).q[JOINT_NAMES.index("l_knee")] == 1.0   # the first won


def test_stale_duplicate_and_malformed_grouped_frames_counted_per_device():
    with rig(GROUPED) as (host, emu, plant, _):
        for k in range(10):
            host.tick(impedance(), k * DT)
        rogue = _rogue(host, "ft")
        arb = p.frame_id(p.Func.GROUPED_FB, p.FT_NODES["left"])
        try:
            host.sync()
            c = host.counter
            _send(rogue, arb, gc.encode_ft_wrench((1, 2, 3, 0, c - 1), (0, 0, 0, 0, c - 1)))
            _send(rogue, arb, gc.encode_ft_wrench((1, 2, 3, 0, c), (0, 0, 0, 0, c - 1)))
            _send(rogue, arb, bytes(12))
            host.write(impedance())
            host.drain()
        finally:
            rogue.shutdown()
        d = host.health().device("ft_left")
        assert (d.stale_frames, d.decode_errors) == (1, 2)
        assert d.fresh and host.health().device("ft_right").decode_errors == 0


def test_nan_command_raises_naming_the_joint_and_sends_nothing():
    with rig(GROUPED) as (host, emu, plant, spy):
        host.tick(impedance(), 0.0)
        heard(spy)
        cmd = impedance()
        cmd.q_des[JOINT_NAMES.index("r_ankle_pitch")] = float("nan")
        host.sync()
        with pytest.raises(ValueError, match="joint r_ankle_pitch: motor_cmd.position"):
            host.write(cmd)
        assert [m.arbitration_id for m in heard(spy)] == [p.SYNC_ID] * 6


def test_both_transports_carry_24_byte_fd_frames_both_ways():
    """PythonCanIO (virtual) here; UdpMulticastIO with the same frames on loopback."""
    cfg = load_bus_config(GROUPED).as_virtual(f"tx-{uuid.uuid4().hex}")
    spec = cfg.buses[0]
    a, b = open_buses(cfg), open_buses(cfg)
    try:
        host = frame_io(a[spec.name], spec.interface, spec.channel, spec.port, spec.fd)
        dev = frame_io(b[spec.name], spec.interface, spec.channel, spec.port, spec.fd)
        cmd = gc.encode_board_cmd([(0.1, 0, 10, 1, 0, 3)] * 3)
        fb = gc.encode_board_fb([(0.1, 0, 0, 2, 3)] * 3)
        host.sender(p.frame_id(p.Func.BOARD_CMD, 0x41), 24)(cmd, 0.0)
        dev.send(p.frame_id(p.Func.GROUPED_FB, 0x41), fb)
        got_dev, got_host = dev.recv(), host.recv()
        assert got_dev[:2] == (0x2C1, cmd) and got_host[:2] == (0x7C1, fb)
        from drivers.frame import F_FD
        assert got_dev[2] & F_FD and got_host[2] & F_FD
    finally:
        close_buses(a)
        close_buses(b)


UDP_FD = r'''
import dataclasses, json, time
from drivers.bus_config import load_bus_config
from drivers.factory import close_buses, open_buses
from drivers.frame_io import frame_io
from drivers import codec
from drivers import grouped_codec as gc

def wait(fn):
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        r = fn()
        if r is not None:
            return [r[0], list(r[1]), r[2]]
        time.sleep(0.001)

base = load_bus_config(sys_argv_buses)
buses = tuple(dataclasses.replace(b, fd=True, data_bitrate=5_000_000) for b in base.buses)
cfg = dataclasses.replace(base, buses=buses).with_ports(47600)
spec = cfg.bus("leg_l_lower")
a, b = open_buses(cfg), open_buses(cfg)
host = frame_io(a[spec.name], spec.interface, spec.channel, spec.port, True, drop_own="host")
dev = frame_io(b[spec.name], spec.interface, spec.channel, spec.port, True, drop_own="device")
cmd = gc.encode_board_cmd([(0.1, 0, 10, 1, 0, 3)] * 3)
fb = gc.encode_board_fb([(0.1, 0, 0, 2, 3)] * 3)
host.sender(0x2C1, 24)(cmd, 0.0)
got_dev = wait(dev.recv)
dev.send(0x7C1, fb)
got_host = wait(host.recv)
print(json.dumps({"kind": host.kind, "dev": got_dev, "host": got_host,
                  "cmd": list(cmd), "fb": list(fb)}))
host.close(); dev.close(); close_buses(a); close_buses(b)
'''


def test_udp_multicast_carries_24_byte_fd_frames_both_ways_in_private_netns(tmp_path):
    from tests.test_can_frame_io import _run_script_in_netns
    from drivers.frame import F_FD
    res = _run_script_in_netns(tmp_path, "udp_fd.py", UDP_FD)
    assert res["kind"] == "udp_multicast"
    assert res["dev"] == [0x2C1, res["cmd"], F_FD] and res["host"] == [0x7C1, res["fb"], F_FD]


def test_realtime_prepared_sample_gives_the_same_grouped_frames_as_sampling_at_the_sync():
    """Real time: with a reply prepared before the SYNC (``_prepare``), a grouped bus
    sends the frames of the same sample (its board frames are encoded at the SYNC, so
    a mode change in between shows in their status bits)."""
    from sim_target.emulator_config import LatencySpec
    out = []
    for _ in range(2):
        cfg = load_bus_config(GROUPED).as_virtual(f"rtg-{uuid.uuid4().hex}")
        buses = open_buses(cfg)
        emu = CanEmulator(FakePlant(q0=0.1), cfg, EmulatorConfig(
            clock="realtime", latency=LatencySpec(motor_ticks=1, ft_ticks=2),
            noise=SensorNoise(seed=3)), buses=buses)
        sent: list = []
        emu._send = lambda side, arb, data, error=False, sent=sent: sent.append(
            (side.name, arb, bytes(data)))
        out.append((emu, buses, sent))
    (a, ba, sa), (b, bb, sb) = out
    try:
        for k in range(1, 12):
            for emu in (a, b):
                emu.plant.advance(DT)
            a._prepare(k)
            if k == 7:
                for emu in (a, b):
                    emu.motors["l_knee"].on_mode(int(JointMode.IMPEDANCE), 0.0)
            for side_a, side_b in zip(a.sides, b.sides):
                a._on_sync(side_a, k)
                b._on_sync(side_b, k)
            a._flush_commit()
            assert sa == sb and len(sa) >= 7, k
            assert {codec.kind_of(arb) for _, arb, _ in sa} >= {"board_fb", "ft_wrench", "imu_all"}
            sa.clear()
            sb.clear()
        assert a.stats.prepared_replies == 11 and b.stats.prepared_replies == 0
    finally:
        for emu, buses, _ in out:
            emu.close()
            close_buses(buses)
