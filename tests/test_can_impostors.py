"""Attacks on the CAN buses by a second sender, in-process and lock-step: the host
(``RobotBus`` + ``CanRobotIO``), the fake robot (``CanEmulator`` around the fake
plant) and an *attacker*: a third python-can ``virtual`` bus on one of the buses'
channels, which hears everything and can send anything. Each attack is judged from
the fake robot's state (its drivers' modes and faults, the commands it handed to the
plant, the plant's time) and from the bus, not from what the host believes; the host's
detection is checked on top (the reason the controller would FAULT with). After each
attack stops, the operator's ``clear`` recovers without a restart.

And the other side of it: a long run with frame loss (host -> devices, dropped on
purpose with a seeded generator, as udp_multicast can), device -> host loss, delay
and silence raises no conflict anywhere, and neither does a restarted host or fake
robot -- the latter is reported as a driver mode nobody requested.

Each test prints a line ``attack: ...`` (input, expected, observed, detection in
ticks, resulting state) for the issue's table.
"""
from __future__ import annotations

import random
import uuid

import can
import numpy as np
import pytest

from drivers import codec
from drivers import protocol as p
from drivers.factory import close_buses, open_buses
from drivers.robot_bus import CONFLICT_QUIET_TICKS, RobotBus
from hil.control.params import ControllerParams
from robot.types import JOINT_NAMES, JointMode
from hil.robot_io import CanRobotIO
from hil.safety import SafetyMonitor, SafetySpec
from sim_target.can_emulator import CanEmulator, EmulatorConfig
from sim_target.devices import CONFLICT_EVIDENCE
from sim_target.faults import DeviceFault, FaultSpec, Window
from tests.test_can_fakeplant import FakePlant
from tests.test_can_robot_bus import DT, base_config, impedance, rig, run

KNEE = JOINT_NAMES.index("l_knee")
KNEE_NODE = p.MOTOR_NODES["l_knee"]
KNEE_BUS = "leg_l_lower"
LEG_L_LOWER = ("l_knee", "l_ankle_pitch", "l_ankle_roll")


def monitor() -> SafetyMonitor:
    """The controller's device checks (joint ranges are not what is tested here)."""
    params = ControllerParams(robot_model="robot/hubo.xml")
    return SafetyMonitor(SafetySpec(), params, -np.full(12, 9.0), np.full(12, 9.0))


def attacker(host: RobotBus, bus: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=host.cfg.bus(bus).channel, ignore_config=True)


def send(bus: can.BusABC, arb: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=arb, is_extended_id=False, data=data))


def report(attack: str, expected: str, observed: str, ticks, state: str) -> None:
    print(f"\nattack: {attack} | expected: {expected} | observed: {observed} | "
          f"detection: {ticks} ticks | state: {state}")


def settle(host, robot, cmd, n=3):
    """A few controller-order ticks (read, write)."""
    for _ in range(n):
        host.read(host.tick_count * DT)
        host.write(cmd)


# ================================================================ MOTOR_FB
@pytest.mark.parametrize("when", ["before", "after"])
def test_impostor_motor_fb_latches_a_host_conflict_naming_id_and_bus(when):
    """A second MOTOR_FB sender for l_knee with the current counter and a false
    position, answering before the real driver (it used to win every tick) or after
    it (its frame is read in the next tick, with the counter the real one had)."""
    with rig() as (host, emu, plant):
        robot = CanRobotIO(host)
        cmd = impedance()
        run(host, cmd, 20)
        atk = attacker(host, KNEE_BUS)
        fb_id = p.frame_id(p.Func.MOTOR_FB, KNEE_NODE)
        try:
            detected = None
            for k in range(1, 11):
                host.sync()
                if when == "before":
                    send(atk, fb_id, codec.encode_motor_fb(1.0, 0.0, 0.0, 2, host.counter))
                host.write(cmd)
                host.drain()
                if when == "after":
                    send(atk, fb_id, codec.encode_motor_fb(1.0, 0.0, 0.0, 2, host.counter))
                if detected is None and robot.conflict_reason():
                    detected = k
            reason = "bus conflict: l_knee id 0x404 on bus leg_l_lower (2 senders)"
            assert robot.conflict_reason() == reason
            assert detected == (1 if when == "before" else 2)
            assert robot.latched()["l_knee"] == "BUS_CONFLICT"
            assert monitor().check_devices(robot) == reason
            counts = robot.conflicts()
            assert counts["l_knee"] == (10 if when == "before" else 9)
            assert all(v == 0 for lbl, v in counts.items() if lbl != "l_knee")
            d = host.health().device("l_knee")
            assert d.conflict_latched and d.conflicts == counts["l_knee"]
            # ground truth: the fake robot saw nothing wrong and drives the knee with
            # the host's command; the host's knee reading was the lie in those ticks
            m = emu.motors["l_knee"]
            assert m.mode == JointMode.IMPEDANCE and m.fault == p.Fault.NONE
            a = plant.commands[-1]
            assert (a.kp[KNEE], a.q_des[KNEE]) == (100.0, pytest.approx(0.2, abs=1e-3))
            assert abs(plant.q[KNEE] - 1.0) > 0.5
            # a clear while the impostor goes on changes nothing
            host.clear_faults()
            for _ in range(5):
                host.sync()
                send(atk, fb_id, codec.encode_motor_fb(1.0, 0.0, 0.0, 2, host.counter))
                host.write(cmd)
                host.drain()
            host.clear_faults()
            assert robot.conflict_reason() == reason
        finally:
            atk.shutdown()
        # the impostor stops: not quiet long enough yet, then quiet -> clear works
        run(host, cmd, CONFLICT_QUIET_TICKS - 10, host.tick_count)
        host.clear_faults()
        assert robot.conflict_reason() == reason
        run(host, cmd, 10, host.tick_count)
        host.clear_faults()
        assert robot.conflict_reason() is None and robot.latched() == {}
        assert monitor().check_devices(robot) is None
        s = run(host, cmd, 2, host.tick_count)[-1]
        assert s.fresh and abs(s.q[KNEE] - plant.q[KNEE]) < 1e-3
        report(f"impostor MOTOR_FB l_knee 0x404, current counter, {when} the driver",
               "host latches bus conflict naming id and bus; clear recovers once quiet",
               reason, detected, "FAULT reason from check_devices; recovered after clear")


# =============================================================== MOTOR_CMD
@pytest.mark.parametrize("counter", ["own", "copied_after", "copied_before"])
def test_forged_motor_cmd_never_drives_the_joint_and_latches_bus_conflict(counter):
    """Forged MOTOR_CMD for l_knee (q = 1.5 rad, kp = 8000): with the attacker's own
    counter sequence, or with the SYNC counter copied from the bus, sent after the
    host's command or before it. The driver must never apply it and must latch
    BUS_CONFLICT (DAMPING); the other joints go on."""
    forged_q, forged_kp = 1.5, 8000.0
    with rig() as (host, emu, plant):
        robot = CanRobotIO(host)
        cmd = impedance()
        run(host, cmd, 20)
        first = len(plant.commands)
        atk = attacker(host, KNEE_BUS)
        cmd_id = p.frame_id(p.Func.MOTOR_CMD, KNEE_NODE)
        try:
            def forged() -> bytes:
                c = (host.counter + 8) & 0xF if counter == "own" else host.counter & 0xF
                return codec.encode_motor_cmd(forged_q, 0.0, forged_kp, 0.0, 0.0, c)
            for k in range(20):
                if counter == "copied_before":
                    host.sync()
                    send(atk, cmd_id, forged())
                    host.write(cmd)
                    host.drain()
                else:
                    host.tick(cmd, host.tick_count * DT)
                    send(atk, cmd_id, forged())
        finally:
            atk.shutdown()
        applied = plant.commands[first:]
        # the forged command never reached the plant as an active command
        assert not any(a.mode[KNEE] == JointMode.IMPEDANCE and a.kp[KNEE] == forged_kp
                       for a in applied)
        assert all(a.q_des[KNEE] != forged_q for a in applied)
        damped = [k for k, a in enumerate(applied) if a.mode[KNEE] == JointMode.DAMPING]
        # applied[i] is the step that acts on the i-th forged frame (i >= 1): the
        # number of forged frames until the knee is damped
        detected = damped[0]
        assert detected == (CONFLICT_EVIDENCE if counter == "own" else 1)
        m = emu.motors["l_knee"]
        assert m.fault == p.Fault.BUS_CONFLICT and m.mode == JointMode.DAMPING
        assert emu.stats.bus_conflicts >= 1
        assert all(emu.motors[j].mode == JointMode.IMPEDANCE and emu.motors[j].fault ==
                   p.Fault.NONE for j in JOINT_NAMES if j != "l_knee")
        assert all(a.mode[KNEE] == JointMode.DAMPING for a in applied[damped[0]:])
        # the host sees the driver's fault (feedback bit + the status frame)
        assert robot.latched() == {"l_knee": "BUS_CONFLICT"}
        assert monitor().check_devices(robot) == "driver fault latched: l_knee=BUS_CONFLICT"
        # the attack stops: clear, and the knee is driven by the host again
        host.clear_faults()
        settle(host, robot, cmd, 4)
        assert m.fault == p.Fault.NONE and m.mode == JointMode.IMPEDANCE
        assert robot.latched() == {} and monitor().check_devices(robot) is None
        assert plant.commands[-1].kp[KNEE] == 100.0
        report(f"forged MOTOR_CMD l_knee q=1.5 kp=8000, counter {counter}",
               "never applied; driver latches BUS_CONFLICT -> DAMPING",
               f"never applied; l_knee {m.fault.name if m.fault else 'BUS_CONFLICT'} "
               f"after {detected} periods", detected,
               "host: driver fault latched: l_knee=BUS_CONFLICT; recovered after clear")


# ============================================================== MOTOR_MODE
@pytest.mark.parametrize("counter", ["own", "copied"])
def test_motor_mode_off_flood_is_detected(counter):
    """MOTOR_MODE OFF for l_knee every 5 ticks (10 ms at 500 Hz). With a counter of
    its own the driver never acts on it and latches BUS_CONFLICT; with the SYNC
    counter copied the driver goes OFF, and the host sees a mode it did not request
    in the next tick (the controller's device check FAULTs on it)."""
    with rig() as (host, emu, plant):
        robot = CanRobotIO(host)
        mon = monitor()
        cmd = impedance()
        settle(host, robot, cmd, 20)
        assert robot.mode_mismatch() == []
        atk = attacker(host, KNEE_BUS)
        mode_id = p.frame_id(p.Func.MOTOR_MODE, KNEE_NODE)
        m = emu.motors["l_knee"]
        detected = reason = None
        went_off = False
        try:
            for k in range(1, 41):
                host.read(host.tick_count * DT)
                went_off |= m.mode == JointMode.OFF
                why = mon.check_devices(robot)
                if why and detected is None:
                    detected, reason = k, why
                host.write(cmd)
                if k % 5 == 1:
                    c = host.counter if counter == "copied" else (host.counter + 100) & 0xFF
                    send(atk, mode_id, codec.encode_motor_mode(int(JointMode.OFF), c))
        finally:
            atk.shutdown()
        if counter == "own":
            assert not went_off and emu.stats.events_mismatched >= CONFLICT_EVIDENCE
            assert m.fault == p.Fault.BUS_CONFLICT
            # the frames of ticks 1, 6, 11 act at the next SYNC; the host reads the
            # latched fault in the tick after that
            assert detected == 5 * (CONFLICT_EVIDENCE - 1) + 2
            assert reason == "driver fault latched: l_knee=BUS_CONFLICT"
            host.clear_faults()
        else:
            assert went_off                    # ground truth: it did switch the knee off
            assert detected == 2               # sent in tick 1, OFF at SYNC 2, seen there
            assert reason in ("driver mode: l_knee reports OFF after confirming IMPEDANCE "
                              "(changed without a request)",
                              "driver fault latched: l_knee=BUS_CONFLICT")
            if m.fault != p.Fault.NONE:
                host.clear_faults()
        settle(host, robot, cmd, 4 + host.cfg.host.mode_retry_ticks)
        assert m.mode == JointMode.IMPEDANCE and m.fault == p.Fault.NONE
        assert robot.mode_mismatch() == [] and mon.check_devices(robot) is None
        report(f"MOTOR_MODE OFF l_knee every 5 ticks, counter {counter}",
               "never acted on + BUS_CONFLICT (own) / FAULT on unrequested mode (copied)",
               reason, detected, "recovered after clear / the host's mode retry")


# ==================================================================== SYNC
@pytest.mark.parametrize("counters", ["own", "next"])
def test_rogue_sync_flood_steps_nothing_and_recovers_with_clear(counters):
    """50 SYNCs on one bus in a burst between two host ticks: counters of the
    attacker's own (0..49), or copies of the next 50 the host will send. Physics
    steps exactly once per host SYNC; the drivers of the other buses never notice;
    once quiet, the host's clear brings every driver back."""
    with rig() as (host, emu, plant):
        robot = CanRobotIO(host)
        cmd = impedance()
        run(host, cmd, 20)
        atk = attacker(host, KNEE_BUS)
        try:
            base = host.counter + 1 if counters == "next" else 0
            for i in range(50):
                send(atk, p.SYNC_ID, codec.encode_sync((base + i) & 0xFF))
        finally:
            atk.shutdown()
        faulted_at = None
        for k in range(1, 101):
            host.tick(cmd, host.tick_count * DT)
            if faulted_at is None and robot.latched():
                faulted_at = k
            # ground truth: one plant step per host SYNC, never more
            assert emu.stats.steps == host.tick_count
            assert plant.time == pytest.approx(host.tick_count * DT)
        # the rogue SYNCs the devices could not take, and the host's that the rogue
        # copies had taken already, are ignored there, and only there
        assert emu.stats.syncs_ignored_by_bus[KNEE_BUS] >= 20
        assert all(v == 0 for b, v in emu.stats.syncs_ignored_by_bus.items() if b != KNEE_BUS)
        others = [j for j in JOINT_NAMES if j not in LEG_L_LOWER]
        assert all(emu.motors[j].fault == p.Fault.NONE and emu.motors[j].mode ==
                   JointMode.IMPEDANCE for j in others)
        faults = {j: emu.motors[j].fault.name for j in LEG_L_LOWER}
        host.clear_faults()
        settle(host, robot, cmd, 4)
        assert all(m.fault == p.Fault.NONE and m.mode == JointMode.IMPEDANCE
                   for m in emu.motors.values())
        assert robot.latched() == {} and host.health().all_fresh
        report(f"50 rogue SYNCs on {KNEE_BUS}, counters {counters}",
               "no physics step from them; other buses untouched; clear recovers",
               f"steps == host SYNCs; ignored {emu.stats.syncs_ignored_by_bus[KNEE_BUS]}; "
               f"{KNEE_BUS} drivers {faults}", faulted_at,
               "all IMPEDANCE after clear")


# ======================================================= no false positives
def lossy(host: RobotBus, rng: random.Random, fraction: float) -> dict[str, int]:
    """Drop ``fraction`` of the host's frames to the devices (SYNC, commands, mode
    requests), seeded: the frame loss udp_multicast can have, on a lossless bus."""
    lost = {"sync": 0, "cmd": 0, "other": 0}

    def wrap(fn, kind):
        def send(*a, **kw):
            if rng.random() < fraction:
                lost[kind] += 1
                return
            fn(*a, **kw)
        return send
    for io in host._io:
        io.send_sync = wrap(io.send_sync, "sync")
        io.send = wrap(io.send, "other")
    host._cmd_tx = [(m, io, i, wrap(tx, "cmd")) for m, io, i, tx in host._cmd_tx]
    return lost


def test_no_conflict_under_loss_delay_silence_and_mode_changes():
    """3000 ticks with 2 % of the host's frames lost, 5 % of the devices' frames
    dropped, two delay windows and a silence window, and mode changes: no conflict on
    either side, no mismatched command, no mode complaint, no SYNC taken as another
    sequence's."""
    faults = FaultSpec(drop_fraction=0.05,
                       delay=(DeviceFault("ft_left", Window(100, 400), ticks=3),
                              DeviceFault("l_knee", Window(600, 900), ticks=2)),
                       silence=(DeviceFault("imu", Window(1000, 1040)),))
    with rig(EmulatorConfig(faults=faults)) as (host, emu, plant):
        robot = CanRobotIO(host)
        lost = lossy(host, random.Random(14), 0.02)
        damp = impedance()
        damp.mode[:] = JointMode.DAMPING
        complaints = []
        for k in range(3000):
            cmd = damp if (k // 400) % 3 == 2 else impedance(q=0.1 + 0.05 * ((k // 400) % 3))
            host.read(k * DT)
            wrong = robot.mode_mismatch()
            if wrong:
                complaints.append((k, wrong))
            host.write(cmd)
        st = emu.stats
        assert lost["sync"] > 50 and lost["cmd"] > 300 and st.frames_dropped > 1000
        assert st.frames_delayed > 500 and st.frames_silenced > 0
        assert all(d.conflicts == 0 for d in host.devices) and robot.conflict_reason() is None
        assert st.bus_conflicts == 0 and st.commands_conflicting == 0
        assert st.syncs_ignored == 0 and st.resyncs == 0
        # a lost SYNC makes the command after it not fit (not acted on, one piece of
        # evidence); never enough of them to latch
        assert st.commands_mismatched <= lost["sync"] * 3
        assert complaints == []
        assert not any(m.fault == p.Fault.BUS_CONFLICT for m in emu.motors.values())
        report("none: 3000 ticks, 2 % host frames lost, 5 % device frames dropped, delay, "
               "silence, mode changes", "no conflict, no mode complaint",
               f"0 conflicts; {st.commands_mismatched} commands after a lost SYNC ignored "
               f"({lost['sync']} SYNCs lost)", "-", "no fault")


def test_restarted_host_is_taken_up_without_conflict():
    """A new host process (counters from 1 again) against a running fake robot: the
    devices take up the new SYNC sequence at its second SYNC, nothing is latched."""
    cfg = base_config().as_virtual(f"rs-{uuid.uuid4().hex}")
    emu_buses = open_buses(cfg)
    plant = FakePlant()
    emu = CanEmulator(plant, cfg, EmulatorConfig(), buses=emu_buses)
    try:
        with RobotBus(cfg, poll=emu.poll) as host:
            run(host, impedance(), 37)
        with RobotBus(cfg, poll=emu.poll) as host:
            s = run(host, impedance(), 10)
            # SYNC 1 is not taken (another sequence); SYNC 2 continues it on every bus
            assert not s[0].fresh and all(x.fresh for x in s[1:])
            assert emu.stats.resyncs == 1 and emu.stats.bus_conflicts == 0
            assert emu.stats.steps == 37 + 9
            # the frames before the SYNC taken up (the old host's last commands, the
            # new host's first commands and mode requests) are dropped, not judged
            assert emu.stats.commands_mismatched == 0 and emu.stats.frames_unsynced == 36
            assert all(m.mode == JointMode.IMPEDANCE and m.fault == p.Fault.NONE
                       for m in emu.motors.values())
            assert not host.health().latched_faults
    finally:
        emu.close()
        close_buses(emu_buses)
    report("none: host restarted (SYNC counters from 1) under a running fake robot",
           "new sequence taken up, no conflict", "taken up at the 2nd SYNC, 0 conflicts",
           "-", "IMPEDANCE")


def test_restarted_fake_robot_is_a_mode_nobody_requested():
    """The fake robot restarts under a running host (its drivers come up OFF): the
    host reports every joint's unrequested mode in the first tick it hears them."""
    with rig() as (host, emu, plant):
        robot = CanRobotIO(host)
        cmd = impedance()
        settle(host, robot, cmd, 30)
        emu.close()
        emu2 = CanEmulator(FakePlant(), host.cfg, EmulatorConfig(), buses=emu._raw)
        host._poll = emu2.poll
        host.read(host.tick_count * DT)
        wrong = dict(robot.mode_mismatch())
        assert set(wrong) == set(JOINT_NAMES)
        assert wrong["l_knee"] == "reports OFF after confirming IMPEDANCE (changed without a request)"
        why = monitor().check_devices(robot)
        assert why.startswith("driver mode: l_hip_yaw reports OFF after confirming IMPEDANCE")
        assert all(m.mode == JointMode.OFF for m in emu2.motors.values())
        report("none: fake robot restarted under a running host", "FAULT naming the joints",
               why[:60] + " ...", 1, "FAULT (controller)")
