"""The devices of the fake robot as they behave on the CAN protocol
(``drivers/PROTOCOL.md``): the motor driver's state machine (mode requests, impedance
command, watchdog, e-stop, latched faults, status / heartbeat) with its conflict rules,
and the six-axis F/T sensor (bias, tare, overload). The IMU has no state of its own
(its samples are the plant's, ``sim_target.plant``).

Conflict rules of a driver: a MOTOR_CMD with another counter than its bus's SYNC is not
acted on; ``CONFLICT_EVIDENCE`` such frames within ``CONFLICT_WINDOW`` periods (a
counter up to ``LOSS_GAP`` ahead is explained by lost SYNCs and not counted), two
different MOTOR_CMD frames with one counter or two different MOTOR_MODE requests in
one SYNC period latch ``Fault.BUS_CONFLICT`` (DAMPING, cleared by CLEAR_FAULT).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers import codec
from drivers import grouped_codec as gc
from drivers import protocol as p
from drivers.bus_config import DeviceSpec
from robot.types import JOINT_NAMES, JointMode


@dataclass(frozen=True)
class DriverSpec:
    temperature_c: float = 35.0
    bus_voltage_v: float = 48.0
    torque_limit_nm: float = 300.0   # |tau| at or above sets the TORQUE_LIMITED bit


# Conflict detection (module docstring). One lost SYNC makes one frame mismatch, so a
# latch needs more than that; an impostor that sends every tick reaches it in 3 ticks.
CONFLICT_EVIDENCE = 3      # mismatched command counters on one driver ...
CONFLICT_WINDOW = 64       # ... within this many SYNC periods of its bus latch BUS_CONFLICT
SYNC_CONFLICT_EVENTS = 2   # SYNC periods with another sequence's SYNCs, within the window
LOSS_GAP = 4               # a command counter this little ahead of its bus's SYNC: lost SYNCs
COUNTER_MASK = 0xFF        # the 8-bit rolling counters (SYNC, MOTOR_MODE, CLEAR_FAULT, status)
CMD_COUNTER_MASK = 0xF     # MOTOR_CMD's 4-bit counter: the SYNC counter mod 16

_MODES = tuple(int(m) for m in JointMode)   # what a MOTOR_MODE request may ask
_FB_MODE_MASK = int(p.FbStatus.MODE_MASK)
_FB_FAULT = int(p.FbStatus.FAULT)
_FB_TIMEOUT = int(p.FbStatus.TIMEOUT)
_FB_TORQUE_LIMITED = int(p.FbStatus.TORQUE_LIMITED)
_FB_CMD_STALE = int(p.FbStatus.CMD_STALE)


class EmulatedMotor:
    """One motor driver's state machine (mode, watchdog, latched fault)."""

    def __init__(self, spec: DeviceSpec, watchdog_s: float, driver: DriverSpec,
                 stats: Any):
        self.spec = spec
        self.index = JOINT_NAMES.index(spec.name)
        self.watchdog_s = watchdog_s
        self.driver = driver
        self.stats = stats
        self.mode = int(JointMode.OFF)
        self.fault = p.Fault.NONE
        self.cmd = codec.MotorCmd(0.0, 0.0, 0.0, 0.0, 0.0, -1)
        self.last_counter: int | None = None
        self.last_valid = 0.0
        self.cmd_stale = False
        self.status_counter = 0
        self.status_due = True          # announce the initial state
        self.history: deque = deque(maxlen=64)
        # conflict detection: bus SYNC periods (accepted SYNCs) of the events
        self.cmd_period = -1            # of the last accepted command
        self.mode_period = -1           # of the last mode request taken, and its mode
        self.mode_req = -1
        self.estop_period = -1
        self.evidence: deque = deque(maxlen=CONFLICT_EVIDENCE)   # mismatched frames

    def on_cmd(self, v: codec.MotorCmd, now: float, period: int = 0,
               sync: int | None = -1) -> None:
        """A MOTOR_CMD received in bus SYNC period ``period`` after the SYNC with
        counter ``sync`` (None: no SYNC yet; -1: not checked, for direct calls)."""
        if v.counter == self.last_counter:
            if period == self.cmd_period and v != self.cmd:
                self.stats.commands_conflicting += 1    # two senders, one counter
                self.latch_conflict()
                return
            self.cmd_stale = True
            self.stats.commands_repeated += 1
            return
        if sync != -1 and (sync is None or v.counter != sync & CMD_COUNTER_MASK):
            self.stats.commands_mismatched += 1
            if sync is None or not 1 <= (v.counter - sync) & CMD_COUNTER_MASK <= LOSS_GAP:
                self._mismatch(period)        # not explained by lost SYNCs
            return
        self.last_counter = v.counter
        self.cmd = v
        self.cmd_stale = False
        self.last_valid = now
        self.cmd_period = period
        self.stats.commands_accepted += 1

    def on_mode(self, mode: int, now: float, counter: int | None = None, period: int = 0,
                sync: int | None = None) -> None:
        """A MOTOR_MODE request received after the SYNC ``sync`` of bus SYNC period
        ``period`` (``counter`` None: not checked, for direct calls)."""
        if counter is not None and counter != sync:
            self.stats.events_mismatched += 1
            self._mismatch_event(counter, period, sync)
            return
        if mode not in _MODES:
            self.stats.malformed += 1
            return
        if counter is not None:
            if period == self.mode_period and mode != self.mode_req:
                self.latch_conflict()             # two different requests in one period
                return
            self.mode_period, self.mode_req = period, mode
        if self.fault != p.Fault.NONE and mode == JointMode.IMPEDANCE:
            self.stats.mode_refused += 1      # latched: only OFF / DAMPING allowed
            return
        if mode != self.mode:
            if mode == JointMode.IMPEDANCE:
                self.last_valid = now         # grace period starts now
            self.mode = mode
            self.status_due = True

    def on_clear(self, now: float, counter: int | None = None, period: int = 0,
                 sync: int | None = None) -> None:
        if counter is not None and counter != sync:
            self.stats.events_mismatched += 1
            self._mismatch_event(counter, period, sync)
            return
        if counter is not None and period == self.estop_period:
            self.stats.clears_refused += 1    # the e-stop holds for its SYNC period
            return
        if self.fault != p.Fault.NONE:
            self.fault = p.Fault.NONE
            self.mode = int(JointMode.DAMPING)
            self.status_due = True
        self.evidence.clear()
        self.last_valid = now

    def on_estop(self, period: int = -1) -> None:
        self.fault = p.Fault.ESTOP
        self.mode = int(JointMode.DAMPING)
        self.status_due = True
        self.estop_period = period

    def _mismatch_event(self, counter: int, period: int, sync: int | None) -> None:
        """A MOTOR_MODE / CLEAR_FAULT with another counter than the bus's SYNC: not
        acted on; evidence unless lost SYNCs explain it (a little ahead)."""
        if sync is None or not 1 <= (counter - sync) & COUNTER_MASK <= LOSS_GAP:
            self._mismatch(period)

    def _mismatch(self, period: int) -> None:
        ev = self.evidence
        ev.append(period)
        if len(ev) == CONFLICT_EVIDENCE and period - ev[0] < CONFLICT_WINDOW:
            self.latch_conflict()

    def latch_conflict(self) -> None:
        """BUS_CONFLICT: DAMPING, latched until CLEAR_FAULT; the command in hand is
        dropped (it may be either sender's). It replaces only a TIMEOUT (which INIT
        clears by itself) so another latched fault keeps its code."""
        self.stats.bus_conflicts += 1
        if self.fault in (p.Fault.NONE, p.Fault.TIMEOUT):
            self.fault = p.Fault.BUS_CONFLICT
        self.mode = int(JointMode.DAMPING)
        self.cmd = codec.MotorCmd(0.0, 0.0, 0.0, 0.0, 0.0, self.cmd.counter)
        self.status_due = True

    def check_watchdog(self, now: float) -> None:
        if self.mode == JointMode.IMPEDANCE and now - self.last_valid > self.watchdog_s + 1e-9:
            self.mode = int(JointMode.DAMPING)
            self.fault = p.Fault.TIMEOUT
            self.status_due = True

    def fb_status(self, tau: float) -> int:
        s = self.mode & _FB_MODE_MASK              # plain ints: IntFlag operations are slow
        if self.fault != p.Fault.NONE:
            s |= _FB_FAULT
            if self.fault == p.Fault.TIMEOUT:
                s |= _FB_TIMEOUT
        if abs(tau) >= self.driver.torque_limit_nm:
            s |= _FB_TORQUE_LIMITED
        if self.cmd_stale:
            s |= _FB_CMD_STALE
        return s

    def status_frame(self) -> tuple[int, bytes]:
        flags = p.StatusFlags.FAULT_LATCHED if self.fault != p.Fault.NONE else 0
        data = codec.encode_motor_status(self.mode, int(self.fault), self.driver.temperature_c,
                                         self.driver.bus_voltage_v, int(flags),
                                         self.status_counter)
        self.status_counter = (self.status_counter + 1) & COUNTER_MASK
        self.status_due = False
        return p.frame_id(p.Func.MOTOR_STATUS, self.spec.node), data


class EmulatedBoard:
    """A motor board of the grouped layout: one BOARD_CMD carries its motors'
    MOTOR_CMDs (slot order), each judged by its motor with every rule above; two
    different BOARD_CMD frames with the counter taken in one SYNC period (no single
    sender does that) latch BUS_CONFLICT on all the board's motors."""

    def __init__(self, name: str, motors: list[EmulatedMotor], stats: Any):
        self.name = name
        self.node = p.BOARD_NODES[name]
        self.motors = motors              # slot order
        self.stats = stats
        self.period = -1                  # SYNC period of the last frame taken ...
        self.values: tuple = ()           # ... and its slots

    def on_cmd(self, values: tuple, now: float, period: int = 0,
               sync: int | None = -1) -> None:
        if (period == self.period and values != self.values
                and values[0].counter == self.values[0].counter):
            self.stats.commands_conflicting += 1
            for m in self.motors:
                m.latch_conflict()
            return
        for m, v in zip(self.motors, values):
            m.on_cmd(v, now, period, sync)
        if sync == -1 or (sync is not None
                          and values[0].counter == sync & CMD_COUNTER_MASK):
            self.period, self.values = period, values


DECODE = {"cmd": codec.decode_motor_cmd, "mode": codec.decode_motor_mode,
           "clear": codec.decode_clear_fault, "tare": codec.decode_ft_tare,
           "board": gc.decode_board_cmd}

# a saturated ("overloaded") F/T reads twice its range on every axis
_OVERLOAD_FT = 2.0 * np.array([codec.VEC3_LIMITS["ft_force"][2]] * 3
                              + [codec.VEC3_LIMITS["ft_torque"][2]] * 3)


class EmulatedFt:
    """A six-axis F/T sensor: bias, noise, tare offset, codec quantisation."""

    def __init__(self, spec: DeviceSpec, bias: np.ndarray):
        self.spec = spec
        self.bias = bias                  # (6,)
        self.offset = np.zeros(6)         # tare
        self.last_raw = np.zeros(6)
        self.tare_pending = False
        self.history: deque = deque(maxlen=64)

    def raw(self, force: np.ndarray, torque: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return np.concatenate((force, torque)) + self.bias + noise

    def apply(self, raw: np.ndarray, saturate: bool) -> np.ndarray:
        """The reading of ``raw`` (tare taken now if requested)."""
        self.last_raw = raw
        if self.tare_pending:
            self.offset = raw.copy()
            self.tare_pending = False
        return self.peek(raw, saturate)

    def peek(self, raw: np.ndarray, saturate: bool) -> np.ndarray:
        """What ``apply`` returns, without side effects (no tare pending)."""
        out = raw - self.offset
        if saturate:
            out = out + _OVERLOAD_FT
        return out

    def measure(self, force: np.ndarray, torque: np.ndarray, noise: np.ndarray,
                saturate: bool) -> np.ndarray:
        return self.apply(self.raw(force, torque, noise), saturate)
