"""The fake robot on the CAN bus: every device of a ``BusConfig`` emulated with the
*same* codec as the host drivers (``drivers.codec``), around a *plant*.

Plant interface (``sim_target.robot_sim.RobotSim`` or any fake with the same)::

    plant.time                      # s
    plant.set_commands(cmd)         # JointCommands (mode per joint: OFF/DAMPING/IMPEDANCE)
    plant.advance(duration_s)
    plant.sensors(t) -> SensorData  # true values

Clocks:
- ``lockstep``: when SYNC k has arrived on *every* bus, the plant advances exactly one
  control period, the devices sample and reply on every bus. Frames that arrive on a
  bus after its SYNC k take effect at SYNC k+1 (per-bus FIFO makes this exact, so
  the result does not depend on how the buses interleave). If a SYNC goes missing on
  a bus, the step happens after ``sync_gather_ms`` anyway.
- ``realtime``: free-running physics paced by the wall clock (``run_realtime``);
  frames take effect on receipt; devices sample and reply on their bus's SYNC.

Motor drivers: mode requests, impedance command, watchdog (no valid command for
``watchdog_ms`` in IMPEDANCE => DAMPING with fault TIMEOUT, latched until
CLEAR_FAULT; a repeated counter is not a valid command), e-stop (fault ESTOP),
status/heartbeat every ``1/status_rate_hz`` (staggered) and on every state change.
F/T and IMU: sampled on SYNC with seeded noise, the codec's quantisation and a
latency in ticks; F/T bias + tare. Fault injection: drop a fraction of the device
frames, silence / delay a device, inject error frames, saturate a sensor.
"""
from __future__ import annotations

import math
import select
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import can
import numpy as np

from drivers import codec
from drivers import protocol as p
from drivers.bus_config import BusConfig, DeviceSpec
from drivers.errors import ERROR_KINDS, make_error_frame
from drivers.factory import close_buses, open_buses
from hil.control.types import JOINT_NAMES, N_JOINTS, JointCommands, JointMode, SensorData


class Plant(Protocol):
    time: float

    def set_commands(self, cmd: JointCommands) -> None: ...

    def advance(self, duration_s: float) -> None: ...

    def sensors(self, t: float) -> SensorData: ...


# ------------------------------------------------------------------ config
@dataclass(frozen=True)
class Window:
    """Steps (SYNCs handled by the emulator, from 1) in which a fault is active."""

    from_step: int = 0
    to_step: int | None = None      # inclusive; None = forever

    def active(self, step: int) -> bool:
        return step >= self.from_step and (self.to_step is None or step <= self.to_step)


@dataclass(frozen=True)
class DeviceFault:
    device: str                     # joint name, ft_left, ft_right, imu
    window: Window = Window()
    ticks: int = 0                  # delay only


@dataclass(frozen=True)
class ErrorFrameFault:
    bus: str
    kind: str                       # drivers.errors.ERROR_KINDS
    at_step: int = 1
    every_steps: int = 0            # 0 = once
    count: int = 1                  # frames per injection


@dataclass(frozen=True)
class FaultSpec:
    drop_fraction: float = 0.0      # of the device -> host frames
    silence: tuple[DeviceFault, ...] = ()
    delay: tuple[DeviceFault, ...] = ()
    saturate: tuple[DeviceFault, ...] = ()
    error_frames: tuple[ErrorFrameFault, ...] = ()


@dataclass(frozen=True)
class NoiseSpec:
    """Standard deviations (0 = exact). Seeded: the same seed gives the same run."""

    seed: int = 0
    q_rad: float = 0.0
    qd_rad_s: float = 0.0
    tau_nm: float = 0.0
    force_n: float = 0.0
    torque_nm: float = 0.0
    force_bias_n: float = 0.0       # constant per-sensor bias (removed by tare)
    torque_bias_nm: float = 0.0
    quat_rad: float = 0.0           # small-angle orientation noise
    gyro_rad_s: float = 0.0
    accel_m_s2: float = 0.0


@dataclass(frozen=True)
class LatencySpec:
    """Sample age in ticks when a device replies to a SYNC."""

    motor_ticks: int = 0
    ft_ticks: int = 0
    imu_ticks: int = 0


@dataclass(frozen=True)
class DriverSpec:
    temperature_c: float = 35.0
    bus_voltage_v: float = 48.0
    torque_limit_nm: float = 300.0   # |tau| at or above sets the TORQUE_LIMITED bit


@dataclass(frozen=True)
class EmulatorConfig:
    clock: str = "lockstep"         # lockstep | realtime
    control_rate_hz: float = 500.0
    physics_dt_s: float = 0.001     # realtime only: plant step
    sync_gather_ms: float = 50.0    # lockstep: wait this long for a bus's SYNC
    noise: NoiseSpec = NoiseSpec()
    latency: LatencySpec = LatencySpec()
    faults: FaultSpec = FaultSpec()
    driver: DriverSpec = DriverSpec()

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz


@dataclass
class EmulatorStats:
    steps: int = 0
    frames_in: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0
    frames_delayed: int = 0
    frames_silenced: int = 0
    error_frames_sent: int = 0
    commands_accepted: int = 0
    commands_repeated: int = 0
    mode_refused: int = 0
    malformed: int = 0
    late_syncs: int = 0
    gather_timeouts: int = 0
    send_errors: int = 0


# ----------------------------------------------------------------- devices
class EmulatedMotor:
    """One motor driver's state machine (mode, watchdog, latched fault)."""

    def __init__(self, spec: DeviceSpec, watchdog_s: float, driver: DriverSpec,
                 stats: EmulatorStats):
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

    def on_cmd(self, v: codec.MotorCmd, now: float) -> None:
        if v.counter == self.last_counter:
            self.cmd_stale = True
            self.stats.commands_repeated += 1
            return
        self.last_counter = v.counter
        self.cmd = v
        self.cmd_stale = False
        self.last_valid = now
        self.stats.commands_accepted += 1

    def on_mode(self, mode: int, now: float) -> None:
        if mode not in (0, 1, 2):
            self.stats.malformed += 1
            return
        if self.fault != p.Fault.NONE and mode == JointMode.IMPEDANCE:
            self.stats.mode_refused += 1      # latched: only OFF / DAMPING allowed
            return
        if mode != self.mode:
            if mode == JointMode.IMPEDANCE:
                self.last_valid = now         # grace period starts now
            self.mode = mode
            self.status_due = True

    def on_clear(self, now: float) -> None:
        if self.fault != p.Fault.NONE:
            self.fault = p.Fault.NONE
            self.mode = int(JointMode.DAMPING)
            self.status_due = True
        self.last_valid = now

    def on_estop(self) -> None:
        self.fault = p.Fault.ESTOP
        self.mode = int(JointMode.DAMPING)
        self.status_due = True

    def check_watchdog(self, now: float) -> None:
        if self.mode == JointMode.IMPEDANCE and now - self.last_valid > self.watchdog_s + 1e-9:
            self.mode = int(JointMode.DAMPING)
            self.fault = p.Fault.TIMEOUT
            self.status_due = True

    def fb_status(self, tau: float) -> int:
        s = self.mode & p.FbStatus.MODE_MASK
        if self.fault != p.Fault.NONE:
            s |= p.FbStatus.FAULT
        if self.fault == p.Fault.TIMEOUT:
            s |= p.FbStatus.TIMEOUT
        if abs(tau) >= self.driver.torque_limit_nm:
            s |= p.FbStatus.TORQUE_LIMITED
        if self.cmd_stale:
            s |= p.FbStatus.CMD_STALE
        return int(s)

    def status_frame(self) -> tuple[int, bytes]:
        flags = p.StatusFlags.FAULT_LATCHED if self.fault != p.Fault.NONE else 0
        data = codec.encode_motor_status(self.mode, int(self.fault), self.driver.temperature_c,
                                         self.driver.bus_voltage_v, int(flags),
                                         self.status_counter)
        self.status_counter = (self.status_counter + 1) & 0xFF
        self.status_due = False
        return p.frame_id(p.Func.MOTOR_STATUS, self.spec.node), data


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

    def measure(self, force: np.ndarray, torque: np.ndarray, noise: np.ndarray,
                saturate: bool) -> np.ndarray:
        raw = np.concatenate((force, torque)) + self.bias + noise
        self.last_raw = raw
        if self.tare_pending:
            self.offset = raw.copy()
            self.tare_pending = False
        out = raw - self.offset
        if saturate:
            out = out + _OVERLOAD_FT
        return out


# ---------------------------------------------------------------- emulator
@dataclass
class _BusSide:
    name: str
    bus: can.BusABC
    fd: bool
    motors: list[EmulatedMotor]
    fts: list[EmulatedFt]
    has_imu: bool
    cmd_ids: dict[int, tuple[str, Any]] = field(default_factory=dict)
    inbox: list[tuple[str, Any]] = field(default_factory=list)
    sync_count: int = 0              # SYNCs seen on this bus
    last_sync: int | None = None     # counter of the last SYNC
    outbox: list[tuple[int, bytes]] = field(default_factory=list)  # lockstep late reply
    outbox_counter: int | None = None
    held: can.Message | None = None  # lockstep: next SYNC, waiting for the pending step


class CanEmulator:
    """Emulates every device of ``bus_cfg`` on its buses around ``plant``.

    ``buses``: already-open python-can buses by name (default: opened from
    ``bus_cfg``, closed by ``close()``).
    """

    def __init__(self, plant: Plant, bus_cfg: BusConfig, cfg: EmulatorConfig | None = None,
                 buses: dict[str, can.BusABC] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic):
        self.plant = plant
        self.bus_cfg = bus_cfg
        self.cfg = cfg or EmulatorConfig()
        if self.cfg.clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock = {self.cfg.clock!r}: must be lockstep or realtime")
        self._owns = buses is None
        self._raw = open_buses(bus_cfg) if buses is None else buses
        self._wall = wall_clock
        self.stats = EmulatorStats()
        n = self.cfg.noise
        self._noise = np.random.default_rng(n.seed)
        self._faults_rng = np.random.default_rng([n.seed, 1])
        watchdog_s = bus_cfg.protocol.watchdog_ms * 1e-3
        self.status_every = max(1, round(self.cfg.control_rate_hz
                                         / bus_cfg.protocol.status_rate_hz))
        self.sides: list[_BusSide] = []
        self.motors: dict[str, EmulatedMotor] = {}
        self.fts: dict[str, EmulatedFt] = {}
        self.imu_spec: DeviceSpec | None = None
        bias_rng = np.random.default_rng([n.seed, 2])
        for spec in bus_cfg.buses:
            motors, fts, has_imu = [], [], False
            for d in spec.devices:
                if d.kind == "motor":
                    m = EmulatedMotor(d, watchdog_s, self.cfg.driver, self.stats)
                    motors.append(m)
                    self.motors[d.name] = m
                elif d.kind == "ft":
                    bias = bias_rng.normal(0.0, 1.0, 6) * np.array(
                        [n.force_bias_n] * 3 + [n.torque_bias_nm] * 3)
                    f = EmulatedFt(d, bias)
                    fts.append(f)
                    self.fts[d.name] = f
                else:
                    has_imu = True
                    self.imu_spec = d
            self.sides.append(_BusSide(spec.name, self._raw[spec.name], spec.fd, motors, fts,
                                       has_imu))
        self._motor_order = [m for s in self.sides for m in s.motors]
        self._stagger = {m.index: k for k, m in enumerate(self._motor_order)}
        for side in self.sides:          # a device hears only its own bus
            for m in side.motors:
                node = m.spec.node
                side.cmd_ids[p.frame_id(p.Func.MOTOR_CMD, node)] = ("cmd", m)
                side.cmd_ids[p.frame_id(p.Func.MOTOR_MODE, node)] = ("mode", m)
                side.cmd_ids[p.frame_id(p.Func.CLEAR_FAULT, node)] = ("clear", m)
            for f in side.fts:
                side.cmd_ids[p.frame_id(p.Func.FT_TARE, f.spec.node)] = ("tare", f)
        self._imu_history: deque = deque(maxlen=64)
        self._delayed: list[tuple[int, _BusSide, int, bytes]] = []
        self._pending_counter: int | None = None
        self._pending_since = 0.0
        self._check_fault_labels()
        self._lockstep = self.cfg.clock == "lockstep"
        self.applied = JointCommands.safe()   # the last commands handed to the plant

    def _check_fault_labels(self) -> None:
        labels = {d.label for d in self.bus_cfg.devices}
        f = self.cfg.faults
        for group in (f.silence, f.delay, f.saturate):
            for e in group:
                if e.device not in labels:
                    raise ValueError(f"fault injection: unknown device {e.device!r} "
                                     f"(one of {', '.join(sorted(labels))})")
        for e in f.saturate:
            if not (e.device.startswith("ft_") or e.device == "imu"):
                raise ValueError(f"fault saturate: {e.device!r} is not a sensor (ft_*, imu)")
        buses = {b.name for b in self.bus_cfg.buses}
        for e in f.error_frames:
            if e.bus not in buses:
                raise ValueError(f"fault error_frames: unknown bus {e.bus!r}")
            if e.kind not in ERROR_KINDS:
                raise ValueError(f"fault error_frames: kind {e.kind!r} not one of "
                                 f"{', '.join(ERROR_KINDS)}")

    # ------------------------------------------------------------ receive
    def poll(self) -> bool:
        """Handle every frame waiting on every bus (non-blocking). Returns True if
        anything was received or sent (used as ``RobotBus(poll=...)`` in tests).

        Lock-step: a bus that brings the next SYNC while the pending step still waits
        for other buses is not read further until that step is done (its SYNC is held),
        so a backlog (a stalled emulator, the host gone on after its deadline) is worked
        off one step per SYNC, with every frame in its own period."""
        did = False
        progress = True
        while progress:
            progress = False
            for side in self.sides:
                if side.held is not None:
                    if self._ahead(side, side.held):
                        continue
                    msg, side.held = side.held, None
                    progress = True
                    self._on_frame(side, msg)
                while side.held is None:
                    msg = side.bus.recv(0)
                    if msg is None:
                        break
                    progress = True
                    self._on_frame(side, msg)
            if self._lockstep and self._pending_counter is not None:
                waited = self._wall() - self._pending_since
                if waited * 1e3 >= self.cfg.sync_gather_ms:
                    self.stats.gather_timeouts += 1
                    self._step()
                    progress = True
            did = did or progress
        return did

    def _ahead(self, side: _BusSide, msg: can.Message) -> bool:
        """Lock-step: ``msg`` is a SYNC for a later tick on a bus that already has the
        pending SYNC (its queue ran ahead of the other buses')."""
        if (not self._lockstep or self._pending_counter is None
                or msg.arbitration_id != p.SYNC_ID or msg.is_error_frame
                or side.last_sync != self._pending_counter):
            return False
        try:
            return codec.decode_sync(bytes(msg.data)).counter != self._pending_counter
        except codec.FrameError:
            return False

    def _on_frame(self, side: _BusSide, msg: can.Message) -> None:
        arb = msg.arbitration_id
        if msg.is_error_frame or arb & p.FEEDBACK_BIT or msg.is_extended_id:
            return                        # own feedback echo / other devices / errors
        if self._ahead(side, msg):
            side.held = msg               # read on once the pending step is done
            return
        self.stats.frames_in += 1
        data = bytes(msg.data)
        try:
            if arb == p.SYNC_ID:
                self._on_sync(side, codec.decode_sync(data).counter)
                return
            if arb == p.ESTOP_ID:
                codec.decode_estop(data)
                side.inbox.append(("estop", None))
            else:
                entry = side.cmd_ids.get(arb)
                if entry is None:
                    return                # a device not emulated on this bus
                kind, dev = entry
                value = {"cmd": codec.decode_motor_cmd, "mode": codec.decode_motor_mode,
                         "clear": codec.decode_clear_fault,
                         "tare": codec.decode_ft_tare}[kind](data)
                side.inbox.append((kind, (dev, value)))
        except codec.FrameError:
            self.stats.malformed += 1
            return
        if not self._lockstep:
            self._apply_inbox(side, self._wall())

    def _apply_inbox(self, side: _BusSide, now: float) -> None:
        for kind, payload in side.inbox:
            if kind == "estop":
                for m in side.motors:       # each driver hears the e-stop on its own bus
                    m.on_estop()
                continue
            dev, value = payload
            if kind == "cmd":
                dev.on_cmd(value, now)
            elif kind == "mode":
                dev.on_mode(value.mode, now)
            elif kind == "clear":
                dev.on_clear(now)
            elif kind == "tare":
                dev.tare_pending = True
        side.inbox.clear()

    def _on_sync(self, side: _BusSide, counter: int) -> None:
        if self._lockstep:
            # frames after the previous SYNC on this bus take effect now, stamped with
            # the time of that SYNC (one period per SYNC: deterministic)
            self._apply_inbox(side, side.sync_count * self.cfg.period_s)
        side.sync_count += 1
        side.last_sync = counter
        if not self._lockstep:
            if counter != self._pending_counter:
                self._pending_counter = counter
                self.stats.steps += 1
                self._sample_all()
            self._reply(side, counter)
            return
        if side.outbox_counter == counter:
            self.stats.late_syncs += 1        # this bus's SYNC came after the step
            self._send_outbox(side)
            return
        if self._pending_counter is not None and counter != self._pending_counter:
            self.stats.gather_timeouts += 1   # a SYNC was lost on some bus
            self._step()
        if self._pending_counter is None:
            self._pending_counter = counter
            self._pending_since = self._wall()
        if all(s.last_sync == counter for s in self.sides):
            self._step()

    # ------------------------------------------------------------ stepping
    def _step(self) -> None:
        """Lock-step: watchdogs, advance one period, sample, reply on every bus."""
        counter = self._pending_counter
        self._pending_counter = None
        self.stats.steps += 1
        now = self.stats.steps * self.cfg.period_s
        self.plant.set_commands(self._effective_commands(now))
        self.plant.advance(self.cfg.period_s)
        self._sample_all()
        for side in self.sides:
            side.outbox = []
            side.outbox_counter = counter
            self._reply(side, counter, buffer=side.last_sync != counter)

    def _effective_commands(self, now: float) -> JointCommands:
        cmd = JointCommands.safe()
        cmd.mode[:] = int(JointMode.OFF)
        for m in self._motor_order:
            m.check_watchdog(now)
            i = m.index
            cmd.mode[i] = m.mode
            c = m.cmd
            cmd.q_des[i], cmd.qd_des[i], cmd.kp[i], cmd.kd[i], cmd.tau_ff[i] = (
                c.position, c.velocity, c.kp, c.kd, c.torque_ff)
        self.applied = cmd
        return cmd

    def _sample_all(self) -> None:
        """Sample every device from the plant's true state (noise drawn in a fixed
        order every step, whatever is dropped or silenced)."""
        s = self.plant.sensors(self.plant.time)
        n = self.cfg.noise
        rng = self._noise
        step = self.stats.steps
        q = s.q + rng.normal(0.0, 1.0, N_JOINTS) * n.q_rad
        qd = s.qd + rng.normal(0.0, 1.0, N_JOINTS) * n.qd_rad_s
        tau = s.tau + rng.normal(0.0, 1.0, N_JOINTS) * n.tau_nm
        for m in self._motor_order:
            i = m.index
            m.history.append((float(q[i]), float(qd[i]), float(tau[i])))
        sigma_ft = np.array([n.force_n] * 3 + [n.torque_nm] * 3)
        for side_name in ("left", "right"):
            w = s.ft_left if side_name == "left" else s.ft_right
            noise = rng.normal(0.0, 1.0, 6) * sigma_ft
            ft = self.fts.get(side_name)
            if ft is not None:
                sat = self._active(self.cfg.faults.saturate, ft.spec.label, step)
                ft.history.append(ft.measure(np.asarray(w.force), np.asarray(w.torque), noise,
                                             sat))
        dtheta = rng.normal(0.0, 1.0, 3) * n.quat_rad
        gyro = np.asarray(s.imu.gyro) + rng.normal(0.0, 1.0, 3) * n.gyro_rad_s
        accel = np.asarray(s.imu.accel) + rng.normal(0.0, 1.0, 3) * n.accel_m_s2
        quat = _quat_mul(np.asarray(s.imu.quat_wxyz, dtype=float),
                         np.array([1.0, *(0.5 * dtheta)]))
        quat /= np.linalg.norm(quat)
        if self.imu_spec is not None and self._active(self.cfg.faults.saturate, "imu", step):
            gyro = gyro + 2.0 * codec.VEC3_LIMITS["imu_gyro"][2]
            accel = accel + 2.0 * codec.VEC3_LIMITS["imu_accel"][2]
        self._imu_history.append((quat, gyro, accel))

    @staticmethod
    def _active(group: tuple[DeviceFault, ...], label: str, step: int) -> bool:
        return any(e.device == label and e.window.active(step) for e in group)

    @staticmethod
    def _aged(history: deque, ticks: int) -> Any:
        return history[-1 - min(ticks, len(history) - 1)]

    def _device_frames(self, side: _BusSide, counter: int) -> list[tuple[str, int, bytes]]:
        lat = self.cfg.latency
        out: list[tuple[str, int, bytes]] = []
        for m in side.motors:
            q, qd, tau = self._aged(m.history, lat.motor_ticks)
            node = m.spec.node
            out.append((m.spec.label, p.frame_id(p.Func.MOTOR_FB, node),
                        codec.encode_motor_fb(q, qd, tau, m.fb_status(tau), counter)))
        for ft in side.fts:
            v = self._aged(ft.history, lat.ft_ticks)
            node = ft.spec.node
            fs = codec.saturation_bits("ft_force", *v[:3])
            ts = codec.saturation_bits("ft_torque", *v[3:])
            out.append((ft.spec.label, p.frame_id(p.Func.FT_FORCE, node),
                        codec.encode_ft_force(*v[:3], fs, counter)))
            out.append((ft.spec.label, p.frame_id(p.Func.FT_TORQUE, node),
                        codec.encode_ft_torque(*v[3:], ts, counter)))
        if side.has_imu and self.imu_spec is not None:
            quat, gyro, accel = self._aged(self._imu_history, lat.imu_ticks)
            node = self.imu_spec.node
            out.append(("imu", p.frame_id(p.Func.IMU_QUAT, node),
                        codec.encode_imu_quat(*quat, counter)))
            out.append(("imu", p.frame_id(p.Func.IMU_GYRO, node),
                        codec.encode_imu_gyro(*gyro, codec.saturation_bits("imu_gyro", *gyro),
                                              counter)))
            out.append(("imu", p.frame_id(p.Func.IMU_ACCEL, node),
                        codec.encode_imu_accel(*accel,
                                               codec.saturation_bits("imu_accel", *accel),
                                               counter)))
        # status / heartbeat: staggered low rate, plus on every state change
        step = self.stats.steps
        for m in side.motors:
            if m.status_due or (step + self._stagger[m.index]) % self.status_every == 0:
                arb, data = m.status_frame()
                out.append((m.spec.label, arb, data))
        return out

    def _reply(self, side: _BusSide, counter: int, buffer: bool = False) -> None:
        """Build this bus's frames for ``counter``, apply the fault injection, send
        (or keep them for a SYNC that has not arrived yet on this bus)."""
        step = self.stats.steps
        f = self.cfg.faults
        frames: list[tuple[int, bytes]] = []
        for label, arb, data in self._device_frames(side, counter):
            if self._active(f.silence, label, step):
                self.stats.frames_silenced += 1
                continue
            if f.drop_fraction > 0.0 and self._faults_rng.random() < f.drop_fraction:
                self.stats.frames_dropped += 1
                continue
            delay = next((e.ticks for e in f.delay
                          if e.device == label and e.window.active(step)), 0)
            if delay > 0:
                self._delayed.append((step + delay, side, arb, data))
                self.stats.frames_delayed += 1
                continue
            frames.append((arb, data))
        due = [d for d in self._delayed if d[0] <= step and d[1] is side]
        if due:
            self._delayed = [d for d in self._delayed if not (d[0] <= step and d[1] is side)]
            frames += [(arb, data) for _, _, arb, data in due]
        if buffer:
            side.outbox = frames
        else:
            for arb, data in frames:
                self._send(side, arb, data)
        for e in f.error_frames:
            if e.bus == side.name and (step == e.at_step or (
                    e.every_steps > 0 and step > e.at_step
                    and (step - e.at_step) % e.every_steps == 0)):
                arb, data = make_error_frame(e.kind)
                for _ in range(e.count):
                    self._send(side, arb, data, error=True)

    def _send_outbox(self, side: _BusSide) -> None:
        for arb, data in side.outbox:
            self._send(side, arb, data)
        side.outbox = []

    def _send(self, side: _BusSide, arb: int, data: bytes, error: bool = False) -> None:
        msg = can.Message(arbitration_id=arb, is_extended_id=False, data=data,
                          is_error_frame=error, is_fd=side.fd and not error,
                          bitrate_switch=side.fd and not error)
        try:
            side.bus.send(msg, timeout=0.01)
        except can.CanError:
            self.stats.send_errors += 1
            return
        if error:
            self.stats.error_frames_sent += 1
        else:
            self.stats.frames_sent += 1

    # ------------------------------------------------------------- running
    def _wait(self, timeout: float) -> None:
        filenos = []
        for s in self.sides:
            try:
                fd = s.bus.fileno()
            except (NotImplementedError, AttributeError, OSError, ValueError):
                fd = -1
            if not isinstance(fd, int) or fd < 0:
                filenos = []
                break
            filenos.append(fd)
        if filenos:
            select.select(filenos, [], [], max(0.0, timeout))
        elif timeout > 0:
            time.sleep(min(timeout, 2e-4))

    def run_lockstep(self, should_stop: Callable[[], bool], idle_timeout_s: float = 0.0,
                     max_steps: int = 0) -> None:
        """Serve SYNCs until ``should_stop()``, ``max_steps`` steps, or no frame for
        ``idle_timeout_s`` (0 = forever)."""
        last = self._wall()
        while not should_stop():
            if self.poll():
                last = self._wall()
                if max_steps and self.stats.steps >= max_steps:
                    return
                continue
            if idle_timeout_s and self._wall() - last > idle_timeout_s:
                return
            self._wait(0.05)

    def run_realtime(self, should_stop: Callable[[], bool], duration_s: float = 0.0) -> None:
        """Free-running physics paced by the wall clock; devices sample on SYNC and
        commands take effect on receipt."""
        dt = self.cfg.physics_dt_s
        t0 = self._wall()
        sim0 = self.plant.time
        next_t = t0
        while not should_stop():
            now = self._wall()
            if duration_s and now - t0 >= duration_s:
                return
            self.poll()
            if now >= next_t:
                self.plant.set_commands(self._effective_commands(now))
                target = sim0 + (now - t0)
                while self.plant.time + 0.5 * dt <= target:
                    self.plant.advance(dt)
                next_t += dt
                if next_t < now - 10 * dt:   # fell behind: resynchronise, don't spiral
                    next_t = now + dt
            self._wait(next_t - self._wall())

    def close(self) -> None:
        if self._owns:
            close_buses(self._raw)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def seconds_to_steps(seconds: float, rate_hz: float) -> int:
    return int(math.ceil(seconds * rate_hz))
