"""The controller process's loop in lock-step, in one process: ``ControllerProcess``
over ``RobotBus`` on python-can ``virtual`` (unique channels per test) against the
CAN emulator around the real MuJoCo robot (``RobotSim`` behind ``BridgedPlant``),
LCM on ``memq://``. The emulator runs inside the host's drain (``poll``), so every
tick is deterministic and nothing sleeps.

Safety faults (stale device, NaN, joint / torque limit, fall, latched driver fault)
must turn the commands into the safe state within one tick: the command written in
the fault's own tick is ``JointCommands.safe()`` and the plant gets DAMPING from
the next physics step on."""
from __future__ import annotations

import dataclasses
import uuid
from contextlib import contextmanager
from pathlib import Path

import lcm
import numpy as np
import pytest

from drivers import protocol as p
from drivers.factory import close_buses, open_buses
from drivers.robot_bus import RobotBus
from hil.control.controller import ControllerError
from robot.types import JointMode
from hil.controller_loop import ControllerProcess
from hil.process_config import load_process_config
from lcmtypes.command_channel import MessageCollector
from hil.operator_script import parse_script
from hil.robot_io import CanRobotIO
from hil.state_machine import State
from lcmtypes import channels, codec
from lcmtypes.messages import OperatorCommand, OperatorCommandKind as K, PushParams
from sim_target.can_emulator import CanEmulator, EmulatorConfig
from sim_target.faults import DeviceFault, FaultSpec, Window
from sim_target.lcm_sim_bridge import BridgedPlant
from sim_target.robot_sim import RobotSim

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "controller_process.toml"


class RecordingPlant(BridgedPlant):
    """BridgedPlant that records the joint modes the emulator applies each step."""

    def __init__(self, *a, **kw):
        self.modes: list[np.ndarray] = []
        super().__init__(*a, **kw)

    def set_commands(self, cmd):
        self.modes.append(np.asarray(cmd.mode).copy())
        super().set_commands(cmd)


LEASE = 4242                    # the operator lease the rig takes at start


class OperatorAcks(MessageCollector):
    """The operator acks, without the answer to the rig's own take (request id 1)."""

    def __init__(self, lc):
        super().__init__(lc, channels.OPERATOR_ACK)

    def _on(self, channel, data):
        super()._on(channel, data)
        if self.messages and self.messages[-1].request_id == 1 \
                and self.messages[-1].lease_id == LEASE:
            self.messages.pop()


@dataclasses.dataclass
class Rig:
    proc: ControllerProcess
    emu: CanEmulator
    plant: RecordingPlant
    lc: lcm.LCM
    lines: list[str]
    lease: int = LEASE          # the test's operator lease (0: send without one)
    heartbeat: bool = True      # renew it every 25 ticks while running
    _rid: int = 1_000_000
    _taken: bool = False        # the lease is taken before the first command needing it

    def run_until(self, cond, max_ticks: int, what: str = "") -> int:
        for n in range(max_ticks):
            if cond():
                return n
            if self.heartbeat and self._taken and self.proc.tick_index % 25 == 0:
                self._rid += 1
                self._publish(OperatorCommand(K.HEARTBEAT, request_id=self._rid,
                                              lease_id=self.lease))
            if not self.proc.tick():
                break
        if cond():
            return max_ticks
        raise AssertionError(f"not {what or cond} within {max_ticks} ticks; state "
                             f"{self.proc.sm.state}, fault {self.proc.sm.fault_reason!r}\n"
                             + "\n".join(self.lines[-15:]))

    def state_is(self, s: State):
        return lambda: self.proc.sm.state is s

    def send(self, cmd: OperatorCommand, rid: int, lease: int | None = None) -> None:
        lease = self.lease if lease is None else lease
        if cmd.command is not K.ESTOP and not cmd.lease_id:
            cmd = dataclasses.replace(cmd, lease_id=lease)
        if lease == self.lease and not self._taken and cmd.command is not K.ESTOP:
            self._taken = True
            self._publish(OperatorCommand(K.TAKE, request_id=1, lease_id=self.lease,
                                          operator="test"))
        self._publish(dataclasses.replace(cmd, request_id=rid))

    def _publish(self, cmd: OperatorCommand) -> None:
        self.lc.publish(channels.OPERATOR_COMMAND, codec.operator_command_to_lcm(cmd).encode())

    def fault_tick(self) -> int:
        return next(t.tick for t in reversed(self.proc.sm.transitions) if t.dst is State.FAULT)


def _config(**sections):
    L = load_process_config(CONFIG)
    cfg = L.process
    for name, kw in sections.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name), **kw)})
    return cfg, L.params, L.buses


@contextmanager
def rig(script=None, emu_cfg: EmulatorConfig | None = None, wrap=None, **sections):
    cfg, params, buses = _config(**sections)
    vb = buses.as_virtual(f"hil-{uuid.uuid4().hex}")
    emu_buses = open_buses(vb)
    lc = lcm.LCM("memq://")
    plant = RecordingPlant(lambda: RobotSim(), lc=lc, gt_rate_hz=20.0, log=lambda s: None)
    emu = CanEmulator(plant, vb, emu_cfg or EmulatorConfig(), buses=emu_buses)
    bus = RobotBus(vb, poll=emu.poll)
    robot = CanRobotIO(bus)
    if wrap is not None:
        robot = wrap(robot)
    lines: list[str] = []
    proc = ControllerProcess(cfg, params, robot, lc,
                             script=parse_script({"command": script}) if script else None,
                             out=lines.append, lease_clock=lambda: proc.t)
    r = Rig(proc, emu, plant, lc, lines)
    try:
        yield r
    finally:
        proc.close()
        bus.close()
        close_buses(emu_buses)


STAND_SCRIPT = [{"command": "stand"}]


def _standing(r: Rig, ticks: int = 100) -> None:
    r.run_until(r.state_is(State.STAND), 200, "STAND")
    for _ in range(ticks):
        r.proc.tick()
    assert r.proc.sm.state is State.STAND, r.proc.sm.fault_reason


def _safe_within_one_tick(r: Rig) -> None:
    """The fault tick wrote the safe command; the plant got DAMPING on the next step."""
    k = r.fault_tick()
    assert r.proc.last_cmd is r.proc._safe
    n_before = len(r.plant.modes)
    r.proc.tick()                        # SYNC k+1: the emulator applies tick k's command
    applied = r.plant.modes[n_before]
    assert np.all(applied == int(JointMode.DAMPING)), applied
    assert r.proc.tick_index - 1 == k + 1


# ---------------------------------------------------------------- sequence
def test_init_ready_stand_walk_stand_over_can_with_telemetry_and_status():
    script = [{"command": "stand"},
              {"command": "walk", "when_state": "stand", "for_s": 0.3, "steps": 2},
              {"command": "shutdown", "when_state": "stand", "for_s": 0.2}]
    with rig(script) as r:
        status = MessageCollector(r.lc, channels.STATUS)
        tel = MessageCollector(r.lc, channels.TELEMETRY)
        truth = MessageCollector(r.lc, channels.GROUND_TRUTH)
        assert r.proc.run(max_ticks=4000) == 0
        pr = r.proc
        got = [(t.src.name, t.dst.name) for t in pr.sm.transitions]
        assert got == [("INIT", "READY"), ("READY", "STAND"), ("STAND", "WALK"), ("WALK", "STAND"),
                       ("STAND", "SHUTDOWN"), ("SHUTDOWN", "DAMPING"), ("DAMPING", "EXIT")]
        assert pr.ctrl.steps_completed == 2
        assert not r.plant.ground_truth().fallen
        # the motors were enabled only after the stop cycles: every step before the
        # first IMPEDANCE command had no joint in IMPEDANCE, and at least stop_cycles
        # of them were DAMPING
        first = next(i for i, m in enumerate(r.plant.modes) if np.all(m == int(JointMode.IMPEDANCE)))
        before = r.plant.modes[:first]
        assert all(not np.any(m == int(JointMode.IMPEDANCE)) for m in before)
        assert sum(np.all(m == int(JointMode.DAMPING)) for m in before) >= \
            pr.cfg.state_machine.stop_cycles
        # LCM out: status ~10 Hz with state names and loop stats, telemetry decimated
        assert pr.publisher.flush(5.0)
        status.drain(), tel.drain(), truth.drain()
        states = {s.state for s in status.messages}
        assert {"init", "stand", "walk"} <= states
        last = status.messages[-1]
        assert last.loop.ticks > 1000 and last.loop.compute_us_p50 > 0
        assert last.loop.compute_us_max >= last.loop.compute_us_p99 >= last.loop.compute_us_p50
        assert len(last.devices) == 15 and all(d.age_ticks == 0 for d in last.devices)
        assert len(tel.messages) > 100
        assert max(m.telemetry.steps_completed for m in tel.messages) == 2
        assert truth.messages and not any(g.fallen for g in truth.messages)
        summ = pr.summary()
        assert summ["loop"]["busy_us"]["p99"] >= summ["loop"]["busy_us"]["p50"] > 0
        assert summ["loop"]["overruns"] == 0          # lock-step: no deadlines


def test_lockstep_runs_are_deterministic():
    def once():
        script = [{"command": "stand"},
                  {"command": "walk", "when_state": "stand", "for_s": 0.1, "steps": 1}]
        with rig(script) as r:
            for _ in range(600):
                r.proc.tick()
            s = r.proc.last_sensors
            return s.q.copy(), r.proc.ctrl.telemetry.cp.copy()
    q1, cp1 = once()
    q2, cp2 = once()
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(cp1, cp2)


# ---------------------------------------------------------------- safety faults
def test_stale_device_faults_and_commands_safe_within_one_tick():
    silence = FaultSpec(silence=(DeviceFault("imu", Window(from_step=150)),))
    with rig(STAND_SCRIPT, emu_cfg=EmulatorConfig(faults=silence)) as r:
        r.run_until(r.state_is(State.FAULT), 400, "FAULT")
        k = r.fault_tick()
        K_ = r.proc.cfg.safety.stale_ticks
        # emulator steps count from 1 (controller tick k is step k+1): the IMU is silent
        # from tick 149 on, and tick 149 + K is the (K+1)-th tick without a sample
        assert k == 149 + K_
        assert "stale device: imu" in r.proc.sm.fault_reason
        _safe_within_one_tick(r)


class Inject:
    """RobotIO wrapper that edits the sensor sample from tick ``at`` on."""

    def __init__(self, robot, at: int, edit):
        self.robot, self.at, self.edit, self.k = robot, at, edit, 0

    def read(self, t):
        s = self.robot.read(t)
        if self.k >= self.at:
            self.edit(s)
        self.k += 1
        return s

    def __getattr__(self, name):
        return getattr(self.robot, name)


@pytest.mark.parametrize("where", ["q", "ft", "imu"])
def test_nan_sample_faults_within_one_tick(where):
    def edit(s):
        if where == "q":
            s.q[3] = np.nan
        elif where == "ft":
            s.ft_right.force[2] = np.nan
        else:
            s.imu.gyro[0] = np.inf
    with rig(STAND_SCRIPT, wrap=lambda rb: Inject(rb, 120, edit)) as r:
        r.run_until(r.state_is(State.FAULT), 300, "FAULT")
        assert r.fault_tick() == 120
        assert "non-finite sensor value" in r.proc.sm.fault_reason
        _safe_within_one_tick(r)


def test_controller_error_faults_within_one_tick():
    with rig(STAND_SCRIPT) as r:
        _standing(r, 20)
        def boom(s, intent):
            raise ControllerError("estimator produced a non-finite state")
        r.proc.ctrl.step = boom
        r.proc.tick()
        assert r.proc.sm.state is State.FAULT
        assert r.proc.sm.fault_reason == "controller: estimator produced a non-finite state"
        _safe_within_one_tick(r)


def test_joint_limit_faults_within_one_tick():
    def edit(s):
        s.q[3] = 2.6           # l_knee range is 0 .. 2.4 rad
    # (a teleported knee is also a joint jump: that check is opened wide here)
    with rig(STAND_SCRIPT, wrap=lambda rb: Inject(rb, 100, edit),
             safety={"joint_jump_rad": 10.0}) as r:
        r.run_until(r.state_is(State.FAULT), 300, "FAULT")
        assert r.fault_tick() == 100
        assert r.proc.sm.fault_reason.startswith("joint limit: l_knee = 2.600 rad")
        _safe_within_one_tick(r)


def test_a_joint_jump_the_velocity_does_not_explain_faults_within_one_tick():
    """The measured state changed under the controller (a plant reset, an encoder
    fault): a knee 0.15 rad away from where it was 2 ms before, at rest."""
    def edit(s):
        s.q[9] += 0.15
    with rig(STAND_SCRIPT, wrap=lambda rb: Inject(rb, 100, edit)) as r:
        r.run_until(r.state_is(State.FAULT), 300, "FAULT")
        assert r.fault_tick() == 100
        assert r.proc.sm.fault_reason.startswith("joint jump: r_knee moved 0.15")
        _safe_within_one_tick(r)


def test_torque_limit_faults_within_one_tick():
    limits = (150.0, 300.0, 300.0, 300.0, 1.0, 100.0) * 2   # ankle pitch limited to 1 N*m
    with rig(STAND_SCRIPT, safety={"torque_limit_nm": limits}) as r:
        r.run_until(r.state_is(State.FAULT), 600, "FAULT")
        assert "torque limit: commanded tau_ff" in r.proc.sm.fault_reason
        assert "ankle_pitch" in r.proc.sm.fault_reason
        _safe_within_one_tick(r)


def test_push_forwarded_to_the_simulator_and_a_fall_is_detected():
    with rig(STAND_SCRIPT) as r:
        acks = OperatorAcks(r.lc)
        _standing(r, 50)
        r.send(OperatorCommand(K.PUSH, push=PushParams(150.0, "left", 0.1)), rid=77)
        r.run_until(lambda: acks.messages, 10, "push ack")
        a = acks.messages[0]
        assert a.request_id == 77 and a.accepted and "sim t=" in a.reason
        assert len(r.plant.bridge.pushes) == 1
        t_push, force, dur = r.plant.bridge.pushes[0]
        np.testing.assert_allclose(force, (0.0, 1500.0, 0.0))
        r.run_until(r.state_is(State.FAULT), 600, "FAULT")
        assert r.proc.sm.fault_reason.startswith("fall: "), r.proc.sm.fault_reason
        _safe_within_one_tick(r)


def test_latched_driver_fault_then_walk_refused_then_clear():
    with rig(STAND_SCRIPT) as r:
        acks = OperatorAcks(r.lc)
        _standing(r, 30)
        m = r.emu.motors["r_knee"]
        m.fault = p.Fault.OVER_CURRENT
        m.status_due = True
        r.run_until(r.state_is(State.FAULT), 10, "FAULT")
        assert r.proc.sm.fault_reason == "driver fault latched: r_knee=OVER_CURRENT"
        _safe_within_one_tick(r)
        r.send(OperatorCommand(K.WALK, steps=4), rid=5)
        r.run_until(lambda: acks.messages, 5, "walk ack")
        a = acks.messages.pop(0)
        assert a.request_id == 5 and not a.accepted
        assert "walk refused in FAULT" in a.reason and "OVER_CURRENT" in a.reason
        r.send(OperatorCommand(K.CLEAR), rid=6)
        r.run_until(lambda: acks.messages, 5, "clear ack")
        assert acks.messages.pop(0).accepted
        r.run_until(r.state_is(State.READY), 200, "READY after clear")
        assert m.fault == p.Fault.NONE          # CLEAR_FAULT reached the driver


def test_estop_latches_the_drivers_and_clear_returns_through_init():
    with rig(STAND_SCRIPT) as r:
        acks = OperatorAcks(r.lc)
        _standing(r, 20)
        r.send(OperatorCommand(K.ESTOP), rid=9)
        r.run_until(r.state_is(State.ESTOP), 5, "ESTOP")
        for _ in range(3):
            r.proc.tick()
        assert all(mm.fault == p.Fault.ESTOP for mm in r.emu.motors.values())
        assert r.proc.last_cmd is r.proc._safe
        r.send(OperatorCommand(K.CLEAR), rid=10)
        r.run_until(r.state_is(State.READY), 200, "READY")
        acks.drain()
        assert [(a.request_id, a.accepted) for a in acks.messages] == [(9, True), (10, True)]
        names = [(t.src.name, t.dst.name) for t in r.proc.sm.transitions]
        assert names[-3:] == [("STAND", "ESTOP"), ("ESTOP", "INIT"), ("INIT", "READY")]


def test_init_clears_a_previous_sessions_watchdog_timeout():
    with rig(STAND_SCRIPT) as r:
        for m in r.emu.motors.values():
            m.fault = p.Fault.TIMEOUT
            m.mode = int(JointMode.DAMPING)
        r.run_until(r.state_is(State.STAND), 300, "STAND")
        assert any("clearing latched watchdog TIMEOUT" in ln for ln in r.lines)
        assert r.proc.fault_count == 0


def test_init_timeout_when_a_device_never_answers():
    silence = FaultSpec(silence=(DeviceFault("ft_left", Window(from_step=0)),))
    with rig(None, emu_cfg=EmulatorConfig(faults=silence),
             state_machine={"init_timeout_s": 0.1}) as r:
        r.run_until(r.state_is(State.FAULT), 100, "FAULT")
        assert r.proc.sm.fault_reason == "init: devices not fresh within 0.1 s: ft_left"


def test_shutdown_stop_cycles_then_damping_then_exit():
    with rig(STAND_SCRIPT) as r:
        _standing(r, 20)
        r.proc.request_shutdown("signal SIGTERM")
        n0 = len(r.plant.modes)
        rc = r.proc.run(max_ticks=200)
        assert rc == 0 and r.proc.sm.state is State.EXIT
        names = [(t.src.name, t.dst.name) for t in r.proc.sm.transitions]
        assert names[-3:] == [("STAND", "SHUTDOWN"), ("SHUTDOWN", "DAMPING"), ("DAMPING", "EXIT")]
        damped = r.plant.modes[n0 + 1:]      # from the step after the request
        assert len(damped) >= r.proc.cfg.state_machine.stop_cycles
        assert all(np.all(m == int(JointMode.DAMPING)) for m in damped)
        assert all(mm.mode == int(JointMode.DAMPING) for mm in r.emu.motors.values())


def test_an_exception_in_the_loop_sends_stop_cycles_and_exits_1():
    with rig(STAND_SCRIPT) as r:
        _standing(r, 10)
        real_write = r.proc.robot.write
        calls = {"n": 0}

        def flaky(cmd):
            calls["n"] += 1
            if calls["n"] == 3:
                raise RuntimeError("bus gone")
            real_write(cmd)
        r.proc.robot.write = flaky
        n0 = len(r.plant.modes)
        assert r.proc.run(max_ticks=100) == 1
        assert any("exception in the loop: RuntimeError: bus gone" in ln for ln in r.lines)
        assert any("stop cycles sent after the exception" in ln for ln in r.lines)
        after = r.plant.modes[n0 + 3:]
        assert after and np.all(after[-1] == int(JointMode.DAMPING))
