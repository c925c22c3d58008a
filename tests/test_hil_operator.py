"""Operator side: ``hil cmd`` (one-shot, bounded ack wait, exit codes), the console's
key map and screen, command scripts; and the fake robot's LCM bridge (push, reset,
ground truth, gantry). LCM on ``memq://`` (one instance shared in-process)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import lcm
import numpy as np
import pytest

from robot.types import JointCommands, JointMode, Telemetry
from lcmtypes.command_channel import MessageCollector
from hil.console import ConsoleLink, ConsoleModel, console_main, key_to_command, render_lines
from hil.operator_cmd import cmd_main
from hil.operator_script import Observation, Script, ScriptError, parse_script
from lcmtypes import channels, codec
from lcmtypes.hubo_lcm import operator_command_t
from lcmtypes.messages import (CommandAck, ControllerStatus, DeviceHealth, GroundTruth,
                               LoopStats, LoopTiming, OperatorCommandKind as K, SimCommand,
                               SimCommandKind, PushParams, TelemetrySample)
from sim_target.lcm_sim_bridge import BridgedPlant, LcmSimBridge
from sim_target.robot_sim import RobotSim

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[1]


class Responder:
    """Answers operator commands on the same memq LCM (refuses walk, accepts the rest)."""

    def __init__(self, lc):
        self.lc, self.got, self.leases = lc, [], []
        lc.subscribe(channels.OPERATOR_COMMAND, self._on)

    def _on(self, ch, data):
        m = operator_command_t.decode(data)
        if m.command in ("take", "release", "heartbeat"):
            self.leases.append(m)
        else:
            self.got.append(m)
        ok = m.command != "walk"
        a = CommandAck(m.request_id, ok, "" if ok else "walk refused in FAULT (fall); send clear first",
                       m.lease_id)
        self.lc.publish(channels.OPERATOR_ACK, codec.ack_to_lcm(a).encode())


def test_cmd_accepted_refused_and_no_ack_exit_codes(capsys):
    lc = lcm.LCM("memq://")
    r = Responder(lc)
    assert cmd_main(["stand"], lc=lc) == 0
    assert "stand: accepted" in capsys.readouterr().out
    assert cmd_main(["walk", "--steps", "4", "--step-length", "0.1"], lc=lc) == 1
    err = capsys.readouterr().err
    assert "walk: refused: walk refused in FAULT" in err
    assert r.got[-1].steps == 4 and abs(r.got[-1].step_length - 0.1) < 1e-12
    assert cmd_main(["push", "--impulse", "30", "--direction", "left"], lc=lc) == 0
    assert r.got[-1].command == "push" and r.got[-1].impulse_ns == 30.0
    silent = lcm.LCM("memq://")
    assert cmd_main(["--timeout", "0.05", "--retries", "1", "stop"], lc=silent) == 3
    assert "no answer" in capsys.readouterr().err
    # each command took a lease of its own, sent under it, and gave it back
    takes = [m for m in r.leases if m.command == "take"]
    assert len(takes) == 3 and all(m.lease_id > 0 for m in takes)
    assert [m.lease_id for m in r.got] == [m.lease_id for m in takes]
    assert [m.command for m in r.leases].count("release") == 3


def test_cmd_estop_needs_no_lease_and_uses_a_given_one(capsys):
    lc = lcm.LCM("memq://")
    r = Responder(lc)
    assert cmd_main(["estop"], lc=lc) == 0
    assert r.leases == [] and r.got[-1].command == "estop"
    assert cmd_main(["--lease", "77", "stand"], lc=lc) == 0
    assert r.leases == [] and r.got[-1].lease_id == 77


@pytest.mark.parametrize("argv,words", [
    (["push", "--impulse", "500", "--direction", "left"], "--impulse: must be a finite number in (0.0, 200.0] N*s"),
    (["walk", "--step-length", "0.9"], "--step-length: must be a finite number in [-0.35, 0.35] m"),
    (["walk", "--steps", "-1"], "--steps: must be an integer in [0, 1000]"),
    (["push", "--impulse", "10", "--direction", "left", "--push-duration", "0"], "--push-duration: must be"),
    (["push", "--impulse", "10", "--direction", "left", "--duration", "0.1"],
     "--duration was renamed --push-duration"),
    (["--url", "memq://", "stand"], "--url was renamed --lcm-url"),
])
def test_cmd_checks_arguments_before_sending(capsys, argv, words):
    lc = lcm.LCM("memq://")
    r = Responder(lc)
    assert cmd_main(argv, lc=lc) == 2
    assert words in capsys.readouterr().err
    assert r.got == []


def test_cmd_usage_errors_exit_2():
    assert cmd_main(["dance"], lc=lcm.LCM("memq://")) == 2
    r = subprocess.run([sys.executable, "-m", "hil.operator", "cmd", "push", "--direction", "up",
                        "--impulse", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_console_keys_map_to_commands_and_settings():
    m = ConsoleModel()
    assert key_to_command("s", m).command is K.STAND
    w = key_to_command("w", m)
    assert w.command is K.WALK and w.steps == m.steps
    assert key_to_command("x", m).command is K.STOP
    assert key_to_command(" ", m).command is K.ESTOP and key_to_command("e", m).command is K.ESTOP
    assert key_to_command("c", m).command is K.CLEAR
    assert key_to_command("r", m).command is SimCommandKind.RESET
    assert key_to_command("q", m) == "quit"
    assert key_to_command("+", m) is None and m.impulse_ns == 35.0
    p = key_to_command("KEY_LEFT", m)
    assert p.command is K.PUSH and p.push.direction == "left" and p.push.impulse_ns == 35.0
    assert key_to_command("KEY_UP", m).push.direction == "forward"
    assert key_to_command("]", m) is None and m.steps == 5
    assert key_to_command("z", m) is None


def test_console_screen_shows_state_fault_cp_czmp_and_timing():
    m = ConsoleModel()
    assert "no status" in render_lines(m, now=0.0)[0]
    m.status = ControllerStatus("fault", None, "fall: IMU tilt 0.9 rad",
                                [DeviceHealth("imu", 3, 7, 0), DeviceHealth("l_knee", 0, 0, 0)],
                                LoopStats(1000, 310, 620, 900, 80, 120, 5), 2.0, 1000, 0)
    m.status_wall = 10.0
    tel = Telemetry(cp=np.array([0.01, 0.05]), czmp=np.array([0.02, -0.03]), steps_completed=3)
    m.telemetry = TelemetrySample(tel, np.zeros(12), np.zeros(12), np.zeros(12), np.zeros(4),
                                  LoopTiming())
    m.truth = GroundTruth(sim_time=2.0, fallen=True)
    m.note("walk: REFUSED - walk refused in FAULT")
    text = "\n".join(render_lines(m, now=10.5, width=200))
    assert "state: FAULT" in text and "fall: IMU tilt 0.9 rad" in text
    assert "CP     (+0.010, +0.050)" in text and "cZMP   (+0.020, -0.030)" in text
    assert "p50   310 us" in text and "overruns 5 (0.50 %)" in text
    assert "imu age 3 missed 7" in text and "fallen=YES" in text
    assert "walk refused in FAULT" in text and "steps completed 3" in text


def test_console_link_collects_status_and_acks_and_plain_mode_prints(capsys):
    lc = lcm.LCM("memq://")
    m = ConsoleModel()
    link = ConsoleLink(lc, m, ack_timeout_s=0.05)
    r = Responder(lc)
    lc.publish(channels.STATUS, codec.encode(ControllerStatus("stand", None, "", [], LoopStats(),
                                                              1.0, 500, 0)))
    link.send(key_to_command("w", m))             # refused by the responder
    link.send(key_to_command("s", m))             # accepted
    link.pump(0)
    assert m.status.state == "stand" and len(r.got) == 2
    assert any("walk: REFUSED - walk refused in FAULT" in a for a in m.acks)
    assert any(a == "stand: accepted" for a in m.acks)
    assert "state: STAND" in "\n".join(render_lines(m))
    assert console_main(["--plain", "--duration", "0.2", "--interval", "0.1"],
                        lc=lcm.LCM("memq://")) == 0
    out = capsys.readouterr().out
    assert "no status received" in out and "s stand" in out


def test_script_fires_in_order_on_triggers_one_per_poll():
    s = Script(parse_script({"command": [
        {"command": "stand"},
        {"command": "walk", "when_state": "stand", "for_s": 0.5, "steps": 6},
        {"command": "push", "after_steps": 2, "swing": "left", "swing_delay_s": 0.2,
         "impulse_ns": 30, "direction": "left"},
        {"command": "stop", "at_s": 5.0},
        {"command": "shutdown", "after_s": 1.0}]}))
    assert [e.command for e in s.poll(Observation(0.0, "init"))] == ["stand"]
    assert s.poll(Observation(0.0, "init")) == []              # one per poll
    assert s.poll(Observation(1.0, "stand", state_since=0.7)) == []   # only 0.3 s standing
    assert [e.command for e in s.poll(Observation(1.2, "stand", state_since=0.7))] == ["walk"]
    assert s.poll(Observation(2.0, "walk", 2, support=1, support_since=1.9)) == []  # right swing
    assert s.poll(Observation(2.0, "walk", 2, support=2, support_since=1.9)) == []  # too early
    e = s.poll(Observation(2.2, "walk", 2, support=2, support_since=1.9))
    assert e[0].operator_command().push == PushParams(30.0, "left", 0.1)
    assert s.poll(Observation(4.9, "walk")) == []
    assert [x.command for x in s.poll(Observation(5.0, "walk"))] == ["stop"]
    assert s.poll(Observation(5.5, "stand")) == []
    assert [x.command for x in s.poll(Observation(6.0, "stand"))] == ["shutdown"] and s.done


@pytest.mark.parametrize("entry,words", [
    ({"command": "dance"}, "command[0].command = 'dance': must be one of"),
    ({"command": "walk", "speed": 1}, "command[0].speed: unknown field"),
    ({"command": "walk", "steps": -2}, "command[0].steps = -2: must be an integer >= 0"),
    ({"command": "push", "impulse_ns": 900, "direction": "left"}, "impulse_ns=900.0"),
    ({"command": "stand", "swing": "up"}, "swing = 'up': must be left or right"),
    ({"command": "stand", "at_s": -1}, "at_s = -1: must be >= 0 s"),
])
def test_script_errors_name_the_entry_and_field(entry, words):
    with pytest.raises(ScriptError) as e:
        parse_script({"command": [entry]}, "s.toml")
    assert words in str(e.value) and "s.toml" in str(e.value)


# ---------------------------------------------------------------- sim bridge
class FakePlant:
    def __init__(self):
        self.time = 0.0
        self.pushed = []
        self.reset_calls = 0

    def push(self, force, duration):
        self.pushed.append((np.asarray(force), duration))

    def ground_truth(self):
        from sim_target.robot_sim import GroundTruth as GT
        return GT(self.time, np.zeros(3), np.zeros(3), np.zeros(2), (True, True), None, 0.8, False)


def _sim_cmd(lc, cmd: SimCommand, rid: int):
    from dataclasses import replace
    lc.publish(channels.SIM_COMMAND, codec.sim_command_to_lcm(replace(cmd, request_id=rid)).encode())


def test_bridge_applies_pushes_acks_and_refuses_terrain():
    lc = lcm.LCM("memq://")
    plant = FakePlant()
    b = LcmSimBridge(plant, lc, gt_rate_hz=0.0, log=lambda s: None)
    acks = MessageCollector(lc, channels.SIM_ACK)
    plant.time = 1.234
    _sim_cmd(lc, SimCommand(SimCommandKind.PUSH, push=PushParams(30.0, "left", 0.1)), 1)
    _sim_cmd(lc, SimCommand(SimCommandKind.PUSH, push=PushParams(20.0, "backward", 0.2)), 2)
    _sim_cmd(lc, SimCommand(SimCommandKind.TERRAIN, block_height=0.02), 3)
    _sim_cmd(lc, SimCommand(SimCommandKind.RESET), 4)
    assert b.poll() == 4
    np.testing.assert_allclose(plant.pushed[0][0], (0.0, 300.0, 0.0))
    assert plant.pushed[0][1] == 0.1
    np.testing.assert_allclose(plant.pushed[1][0], (-100.0, 0.0, 0.0))
    acks.drain()
    by = {a.request_id: a for a in acks.messages}
    assert by[1].accepted and "from sim t=1.234 s" in by[1].reason
    assert not by[3].accepted and "terrain" in by[3].reason
    assert not by[4].accepted and "cannot be reset" in by[4].reason


def test_bridge_publishes_ground_truth_at_its_rate_in_sim_time():
    lc = lcm.LCM("memq://")
    plant = FakePlant()
    b = LcmSimBridge(plant, lc, gt_rate_hz=20.0, log=lambda s: None)
    col = MessageCollector(lc, channels.GROUND_TRUTH)
    for k in range(500):                   # 1 s at 500 Hz
        plant.time = k * 0.002
        b.poll()
    col.drain()
    assert len(col.messages) == 20
    assert [round(g.sim_time, 3) for g in col.messages[:3]] == [0.0, 0.05, 0.1]


def test_bridged_plant_gantry_and_reset():
    lc = lcm.LCM("memq://")
    bp = BridgedPlant(lambda: RobotSim(), lc=lc, gt_rate_hz=0.0, log=lambda s: None)
    q0 = bp.sensors().q.copy()
    damp = JointCommands.safe()
    for _ in range(50):                    # damping, on the gantry: hangs still
        bp.set_commands(damp)
        bp.advance(0.002)
    assert bp.on_gantry and abs(bp.time - 0.1) < 1e-9
    np.testing.assert_array_equal(bp.sensors().q, q0)
    hold = JointCommands.safe()
    hold.mode[:] = int(JointMode.IMPEDANCE)
    hold.q_des[:] = q0
    hold.kp[:] = 5000.0
    hold.kd[:] = 40.0
    bp.set_commands(hold)
    assert not bp.on_gantry
    bp.set_commands(damp)
    for _ in range(100):                   # off the gantry, damping only: it sags
        bp.advance(0.002)
    assert np.max(np.abs(bp.sensors().q - q0)) > 1e-3
    inner = bp.plant
    _sim_cmd(lc, SimCommand(SimCommandKind.RESET), 8)
    acks = MessageCollector(lc, channels.SIM_ACK)
    bp.advance(0.002)
    assert bp.plant is not inner and bp.on_gantry and bp.bridge.resets == 1
    assert abs(bp.time - 0.302) < 1e-9       # same time base
    np.testing.assert_allclose(bp.sensors().q, q0, atol=1e-12)
    acks.drain()
    assert acks.messages and acks.messages[0].accepted
