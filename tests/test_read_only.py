"""``hil controller --read-only``: every device read, the estimator run, telemetry and
status published, the motors never enabled.

In-process and lock-step like ``tests/test_hil_loop.py``: ``ControllerProcess`` over
``RobotBus`` on python-can ``virtual`` against the CAN emulator around the MuJoCo
robot, LCM on ``memq://``. A tap on every bus records each frame the host sends;
every MOTOR_CMD / MOTOR_MODE is decoded with ``drivers.codec`` (``drivers/PROTOCOL.md``)."""
from __future__ import annotations

import uuid
from contextlib import contextmanager

import can
import lcm
import numpy as np
import pytest

from drivers import codec
from drivers import protocol as p
from drivers.factory import close_buses, open_buses
from drivers.robot_bus import RobotBus
from hil.console import ConsoleModel, render_lines
from hil.controller_loop import ControllerProcess
from hil.controller_process import check_read_only_script, main as controller_main
from hil.operator_script import ScriptError, parse_script
from hil.robot_io import CanRobotIO
from hil.state_machine import READ_ONLY, State, StateMachine, StateMachineSpec
from lcmtypes import channels
from lcmtypes import codec as lcm_codec
from lcmtypes.command_channel import MessageCollector
from lcmtypes.messages import ControllerStatus, OperatorCommand, OperatorCommandKind as K, PushParams
from robot.types import JointMode
from sim_target.can_emulator import CanEmulator, EmulatorConfig
from sim_target.robot_sim import RobotSim
from tests.test_hil_loop import OperatorAcks, RecordingPlant, Rig, _config

pytestmark = pytest.mark.timeout(300)
HOST_FUNCS = {p.Func.MOTOR_CMD, p.Func.MOTOR_MODE}


class BusTap:
    """A listener on every virtual bus: the host's MOTOR_CMD / MOTOR_MODE frames, decoded."""

    def __init__(self, channels_: list[str]):
        self.buses = [can.Bus(interface="virtual", channel=ch, ignore_config=True)
                      for ch in channels_]
        self.cmds: list[codec.MotorCmd] = []
        self.modes: list[codec.MotorMode] = []
        self.other_host = 0           # SYNC, ESTOP, CLEAR_FAULT frames

    def drain(self) -> None:
        for b in self.buses:
            while (m := b.recv(timeout=0)) is not None:
                func = m.arbitration_id >> 7
                if func == p.Func.MOTOR_CMD:
                    self.cmds.append(codec.decode_motor_cmd(bytes(m.data)))
                elif func == p.Func.MOTOR_MODE:
                    self.modes.append(codec.decode_motor_mode(bytes(m.data)))
                elif func < p.Func.MOTOR_FB:
                    self.other_host += 1

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


@contextmanager
def read_only_rig(read_only: bool = True):
    cfg, params, buses = _config()
    vb = buses.as_virtual(f"ro-{uuid.uuid4().hex}")
    emu_buses = open_buses(vb)
    tap = BusTap([b.channel for b in vb.buses])
    lc = lcm.LCM("memq://")
    plant = RecordingPlant(lambda: RobotSim(), lc=lc, gt_rate_hz=20.0, log=lambda s: None)
    emu = CanEmulator(plant, vb, EmulatorConfig(), buses=emu_buses)
    bus = RobotBus(vb, poll=emu.poll)
    lines: list[str] = []
    proc = ControllerProcess(cfg, params, CanRobotIO(bus), lc, out=lines.append,
                             lease_clock=lambda: proc.t, read_only=read_only)
    r = Rig(proc, emu, plant, lc, lines)
    try:
        yield r, tap
    finally:
        proc.close()
        bus.close()
        close_buses(emu_buses)
        tap.close()


def _ticks(r: Rig, tap: BusTap, n: int) -> None:
    for _ in range(n):
        if r.proc.tick_index % 25 == 0 and r._taken:     # the operator's heartbeat
            r._rid += 1
            r._publish(OperatorCommand(K.HEARTBEAT, request_id=r._rid, lease_id=r.lease))
        r.proc.tick()
        tap.drain()


def _never_enabled(r: Rig, tap: BusTap) -> None:
    assert tap.cmds and tap.modes, "the tap saw no MOTOR_CMD / MOTOR_MODE frame"
    assert all(m.mode != int(JointMode.IMPEDANCE) for m in tap.modes), tap.modes
    assert {m.mode for m in tap.modes} <= {int(JointMode.DAMPING)}
    # the safe command: no stiffness, no damping gain, no feed-forward, no target
    assert all(c.kp == 0 and c.kd == 0 and c.torque_ff == 0 and c.position == 0
               and c.velocity == 0 for c in tap.cmds)
    assert all(not np.any(m == int(JointMode.IMPEDANCE)) for m in r.plant.modes)


# ---------------------------------------------------------------- the 10 s run
def test_ten_seconds_read_only_refuses_enabling_commands_and_never_enables():
    with read_only_rig() as (r, tap):
        acks = OperatorAcks(r.lc)
        status = MessageCollector(r.lc, channels.STATUS)
        tel = MessageCollector(r.lc, channels.TELEMETRY)
        rate = int(r.proc.rate_hz)
        _ticks(r, tap, rate)                                    # 1 s: INIT -> READY
        assert r.proc.sm.state is State.READY
        ready = r.proc.sm.transitions[-1]
        assert (ready.src, ready.dst) == (State.INIT, State.READY) and READ_ONLY in ready.reason
        sent = [(11, OperatorCommand(K.STAND)), (12, OperatorCommand(K.WALK, steps=4, step_length=0.1)),
                (13, OperatorCommand(K.PUSH, push=PushParams(50.0, "left", 0.1))),
                (14, OperatorCommand(K.STOP))]
        for rid, cmd in sent:
            r.send(cmd, rid=rid)
            _ticks(r, tap, 2 * rate)
        assert r.proc.sm.state is State.READY
        assert not r.plant.bridge.pushes                    # nothing forwarded
        acks.drain()
        got = {a.request_id: a for a in acks.messages}
        for rid in (11, 12, 13):
            assert not got[rid].accepted and "read-only" in got[rid].reason, got[rid]
        assert not got[14].accepted and "not walking" in got[14].reason
        assert r.proc.commands_refused >= 4
        _ticks(r, tap, 10 * rate - r.proc.tick_index)           # to 10 s
        _never_enabled(r, tap)
        assert len(tap.cmds) >= 10 * rate                       # every tick's commands
        assert r.proc.observe_errors == 0
        assert r.proc.publisher.flush(5.0)
        status.drain(), tel.drain()
        assert len(tel.messages) > 900                      # decimated to ~100 Hz after INIT
        assert all(s.read_only for s in status.messages) and len(status.messages) > 90
        assert {s.state for s in status.messages} >= {"init", "ready"}
        assert r.proc.summary()["read_only"] == {"observe_errors": 0}
        assert not any(t.dst in (State.STAND, State.WALK) for t in r.proc.sm.transitions)


def test_read_only_estop_acts_and_clear_returns_to_ready_without_enabling():
    with read_only_rig() as (r, tap):
        acks = OperatorAcks(r.lc)
        _ticks(r, tap, 100)
        assert r.proc.sm.state is State.READY
        r.send(OperatorCommand(K.ESTOP), rid=21)
        _ticks(r, tap, 5)
        assert r.proc.sm.state is State.ESTOP
        assert all(mm.fault == p.Fault.ESTOP for mm in r.emu.motors.values())
        r.send(OperatorCommand(K.CLEAR), rid=22)
        _ticks(r, tap, 200)
        assert r.proc.sm.state is State.READY
        r.send(OperatorCommand(K.STAND), rid=23)
        _ticks(r, tap, 5)
        acks.drain()
        assert [(a.request_id, a.accepted) for a in acks.messages] == \
            [(21, True), (22, True), (23, False)]
        assert "read-only" in acks.messages[-1].reason
        names = [(t.src.name, t.dst.name) for t in r.proc.sm.transitions]
        assert names == [("INIT", "READY"), ("READY", "ESTOP"), ("ESTOP", "INIT"), ("INIT", "READY")]
        _never_enabled(r, tap)


def test_default_mode_is_not_read_only():
    with read_only_rig(read_only=False) as (r, tap):
        r.send(OperatorCommand(K.STAND), rid=31)
        _ticks(r, tap, 100)
        assert r.proc.sm.state is State.STAND
        assert any(m.mode == int(JointMode.IMPEDANCE) for m in tap.modes)
        assert not r.proc.status().read_only and "read_only" not in r.proc.summary()


# ---------------------------------------------------------------- state machine
def _ready(sm: StateMachine) -> None:
    for k in range(40):
        sm.begin_tick(k, k / 500.0)
        sm.update_init(True, {})
    assert sm.state is State.READY


@pytest.mark.parametrize("kind", [K.STAND, K.WALK, K.PUSH])
@pytest.mark.parametrize("where", ["init", "ready"])
def test_state_machine_refuses_every_enabling_command(kind, where):
    sm = StateMachine(StateMachineSpec(), 500.0, read_only=True)
    if where == "ready":
        _ready(sm)
    push = PushParams(50.0) if kind is K.PUSH else None
    d = sm.command(OperatorCommand(kind, steps=2, push=push))
    assert not d.accepted and READ_ONLY in d.reason and kind.value in d.reason
    assert not d.forward_push
    if where == "init":
        _ready(sm)                                   # nothing was queued
    assert sm.state is State.READY


def test_state_machine_read_only_ignores_auto_stand_and_says_so():
    sm = StateMachine(StateMachineSpec(auto_stand=True), 500.0, read_only=True)
    _ready(sm)
    assert [(t.src, t.dst) for t in sm.transitions] == [(State.INIT, State.READY)]
    assert READ_ONLY in sm.transitions[0].reason
    default = StateMachine(StateMachineSpec(auto_stand=True), 500.0)
    for k in range(40):
        default.begin_tick(k, k / 500.0)
        default.update_init(True, {})
    assert default.state is State.STAND


def test_state_machine_read_only_estop_and_clear_still_act():
    sm = StateMachine(StateMachineSpec(), 500.0, read_only=True)
    _ready(sm)
    d = sm.command(OperatorCommand(K.ESTOP))
    assert d.accepted and d.estop_frame and sm.state is State.ESTOP
    d = sm.command(OperatorCommand(K.CLEAR))
    assert d.accepted and d.clear_faults and sm.state is State.INIT


def test_state_machine_read_only_cannot_enter_a_control_state():
    sm = StateMachine(StateMachineSpec(), 500.0, read_only=True)
    _ready(sm)
    with pytest.raises(RuntimeError, match="read-only"):
        sm._go(State.STAND, "a bug")
    assert sm.state is State.READY


# ---------------------------------------------------------------- status, console
def test_status_read_only_round_trips_through_lcm_both_ways():
    for flag in (True, False):
        m = lcm_codec.status_to_lcm(ControllerStatus("ready", read_only=flag), seq=1, utime=2)
        assert m.read_only is flag
        back = lcm_codec.decode(m.encode())
        assert back.read_only is flag and back.state == "ready"
    assert ControllerStatus().read_only is False


def test_console_header_shows_read_only():
    m = ConsoleModel()
    m.status, m.status_wall = ControllerStatus("ready", read_only=True), 10.0
    assert "READ-ONLY" in render_lines(m, now=10.1, width=200)[0]
    m.status = ControllerStatus("ready")
    assert "READ-ONLY" not in "\n".join(render_lines(m, now=10.1, width=200))


# ---------------------------------------------------------------- bad use
ENABLING_SCRIPT = '[[command]]\ncommand = "stop"\n\n[[command]]\ncommand = "stand"\nat_s = 1.0\n'


def test_read_only_with_an_enabling_script_exits_2_naming_the_entry(tmp_path, capsys):
    f = tmp_path / "stand.toml"
    f.write_text(ENABLING_SCRIPT)
    rc = controller_main(["--read-only", "--script", str(f), "--no-rt"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "command[1].command = 'stand'" in err and "read-only" in err
    assert "Traceback" not in err


def test_read_only_script_check_accepts_safe_entries_only():
    check_read_only_script(parse_script({"command": [{"command": c} for c in
                                                     ("stop", "estop", "clear", "shutdown")]}),
                           "s", "--read-only")
    for e in ({"command": "walk", "steps": 2}, {"command": "push", "impulse_ns": 20.0}):
        with pytest.raises(ScriptError, match=rf"command\[0\].command = '{e['command']}'"):
            check_read_only_script(parse_script({"command": [e]}), "s", "--read-only")


def test_the_config_field_is_the_same_switch_as_the_option(tmp_path, capsys, write_toml):
    from pathlib import Path

    from robot.config import read_toml
    root = Path(__file__).resolve().parents[1]
    d = read_toml(root / "config" / "controller_process.toml")
    d["controller"] = str(root / "config" / "controller.toml")
    d["buses"] = str(root / "config" / "buses.toml")
    d["state_machine"]["read_only"] = True
    cfg = write_toml("ro.toml", d)
    f = tmp_path / "stand.toml"
    f.write_text(ENABLING_SCRIPT)
    rc = controller_main(["--config", str(cfg), "--script", str(f), "--no-rt"])
    err = capsys.readouterr().err
    assert rc == 2 and "state_machine.read_only" in err and "command[1].command = 'stand'" in err
    d["state_machine"]["read_only"] = "yes"
    bad = write_toml("bad.toml", d)
    assert controller_main(["--config", str(bad), "--no-rt"]) == 2
    assert "state_machine.read_only" in capsys.readouterr().err
