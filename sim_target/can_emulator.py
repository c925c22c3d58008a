"""The fake robot on the CAN bus: every device of a ``BusConfig`` emulated with the
*same* codec as the host drivers (``drivers.codec``), around a *plant*.

The concerns, one module each:

- the plant and its adapter to the devices (commands in, samples through the sensor
  model out): ``sim_target.plant``, ``sim_target.sensor_model``;
- the devices on the protocol (motor driver state machine, watchdog, e-stop, conflict
  rules; F/T bias and tare): ``sim_target.devices``;
- the SYNC sequence the devices follow and the lock-step clock: ``sim_target.sync``;
  the real-time clock: ``sim_target.realtime``;
- fault injection: ``sim_target.faults``;
- the bus side (frames in, checked and queued; replies out, per device or in the
  grouped layout's board / wrench / IMU frames): ``sim_target.bus_io``;
- configuration and statistics: ``sim_target.emulator_config``.

Clocks:
- ``lockstep``: when SYNC k has arrived on *every* bus, the plant advances exactly one
  control period, the devices sample and reply on every bus (``sim_target.sync``).
- ``realtime``: free-running physics paced by the wall clock (``run_realtime``);
  frames take effect on receipt; devices sample and reply on their bus's SYNC.

Motor drivers: mode requests, impedance command, watchdog (no valid command for
``watchdog_ms`` in IMPEDANCE => DAMPING with fault TIMEOUT, latched until
CLEAR_FAULT; a repeated counter is not a valid command), e-stop (fault ESTOP),
status/heartbeat every ``1/status_rate_hz`` (staggered) and on every state change.
F/T and IMU: sampled on SYNC through the sensor model, the codec's quantisation and a
latency in ticks; F/T bias + tare.
"""
from __future__ import annotations

import math
import select
import time
from typing import Callable

import can

from drivers import protocol as p
from drivers.bus_config import BusConfig, DeviceSpec
from drivers.factory import close_buses, open_buses
from drivers.frame_io import frame_io
from robot.types import JointCommands, JointMode

from .bus_io import BusIO, BusSide
from .devices import EmulatedBoard, EmulatedFt, EmulatedMotor
from .emulator_config import EmulatorConfig, EmulatorStats
from .faults import FaultInjector, check_fault_labels
from .plant import Plant, PlantAdapter
from .realtime import RealtimeLoop
from .sync import SyncFollower

__all__ = ["CanEmulator", "EmulatorConfig", "EmulatorStats", "seconds_to_steps"]

CLOCKS = ("lockstep", "realtime")
IDLE_WAIT_S = 0.05        # lock-step: a wait for frames between two idle checks

class CanEmulator(BusIO, SyncFollower, RealtimeLoop):
    """Emulates every device of ``bus_cfg`` on its buses around ``plant``.

    ``buses``: already-open python-can buses by name (default: opened from
    ``bus_cfg``, closed by ``close()``).
    """

    def __init__(self, plant: Plant, bus_cfg: BusConfig, cfg: EmulatorConfig | None = None,
                 buses: dict[str, can.BusABC] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic):
        self.bus_cfg = bus_cfg
        self.cfg = cfg or EmulatorConfig()
        if self.cfg.clock not in CLOCKS:
            raise ValueError(f"clock = {self.cfg.clock!r}: must be lockstep or realtime")
        check_fault_labels(self.cfg.faults, {d.label for d in bus_cfg.devices},
                           {b.name for b in bus_cfg.buses})
        self._owns = buses is None
        self._raw = open_buses(bus_cfg) if buses is None else buses
        self._wall = wall_clock
        self.stats = EmulatorStats()
        model = self.cfg.noise.model()
        self.injector = FaultInjector(self.cfg.faults, self.cfg.noise.seed, self.stats)
        self.status_every = max(1, round(self.cfg.control_rate_hz
                                         / bus_cfg.protocol.status_rate_hz))
        self.motors: dict[str, EmulatedMotor] = {}
        self.fts: dict[str, EmulatedFt] = {}
        self.imu_spec: DeviceSpec | None = None
        self.sides: list[BusSide] = [self._open_side(spec, model) for spec in bus_cfg.buses]
        motor_order = [m for s in self.sides for m in s.motors]
        self.adapter = PlantAdapter(plant, model, motor_order, self.fts,
                                    self.imu_spec is not None, self.cfg.faults.saturate)
        self._poller = None
        self._side_by_fd: dict[int, BusSide] = {}
        if all(sd.fio.fileno is not None for sd in self.sides):
            self._poller = select.poll()
            for sd in self.sides:
                self._poller.register(sd.fio.fileno, select.POLLIN)
                self._side_by_fd[sd.fio.fileno] = sd
        self._stagger = {m.index: k for k, m in enumerate(motor_order)}
        # feedback ids by (function, node), computed once (IntEnum arithmetic is slow)
        self._fid = {(func, d.node): p.frame_id(func, d.node) for d in bus_cfg.devices
                     for func in (p.Func.MOTOR_FB, p.Func.FT_FORCE, p.Func.FT_TORQUE,
                                  p.Func.IMU_QUAT, p.Func.IMU_GYRO, p.Func.IMU_ACCEL,
                                  p.Func.GROUPED_FB)}
        self._fid.update({(p.Func.GROUPED_FB, n): p.frame_id(p.Func.GROUPED_FB, n)
                          for n in p.BOARD_NODES.values()})
        self._grouped = bus_cfg.protocol.grouped
        self._pending_counter: int | None = None   # lock-step: gathering; real time: last
        self._stepped: int | None = None           # lock-step: counter of the last step
        self._pending_since = 0.0
        self._sync_wall: float | None = None   # realtime: wall time of the latest new SYNC
        self._prepared: tuple | None = None    # realtime: (counter, sample, frames by bus)
        self._uncommitted: tuple | None = None  # realtime: a prepared reply's sample
        self._reply_frames: tuple | None = None   # realtime: (counter, frames) being sent
        self._prep_refused: int | None = None
        self._has_faults = self.cfg.faults.on_frames
        self._lockstep = self.cfg.clock == "lockstep"

    def _open_side(self, spec, model) -> BusSide:
        """The devices of bus ``spec`` (F/T biases drawn in bus order) and its frame I/O."""
        watchdog_s = self.bus_cfg.protocol.watchdog_ms * 1e-3
        motors, fts, has_imu = [], [], False
        for d in spec.devices:
            if d.kind == "motor":
                m = EmulatedMotor(d, watchdog_s, self.cfg.driver, self.stats)
                motors.append(m)
                self.motors[d.name] = m
            elif d.kind == "ft":
                f = EmulatedFt(d, model.ft_bias())
                fts.append(f)
                self.fts[d.name] = f
            else:
                has_imu = True
                self.imu_spec = d
        bus = self._raw[spec.name]
        rejected = self.stats.rejected[spec.name] = {}   # shared with the transport
        self.stats.syncs_ignored_by_bus[spec.name] = 0
        side = BusSide(spec.name, bus, spec.fd, motors, fts, has_imu, rejected=rejected,
                       fio=frame_io(bus, spec.interface, spec.channel, spec.port, spec.fd,
                                    drop_own="device", rejected=rejected))
        for m in motors:                 # a device hears only its own bus
            node = m.spec.node
            side.cmd_ids[p.frame_id(p.Func.MOTOR_CMD, node)] = ("cmd", m)
            side.cmd_ids[p.frame_id(p.Func.MOTOR_MODE, node)] = ("mode", m)
            side.cmd_ids[p.frame_id(p.Func.CLEAR_FAULT, node)] = ("clear", m)
        for f in fts:
            side.cmd_ids[p.frame_id(p.Func.FT_TARE, f.spec.node)] = ("tare", f)
        if self.bus_cfg.protocol.grouped:   # a board's motors are on one bus (bus_config)
            by_joint = {m.spec.name: m for m in motors}
            for board, joints in p.BOARD_SLOTS.items():
                if joints[0] in by_joint:
                    b = EmulatedBoard(board, [by_joint[j] for j in joints], self.stats)
                    side.boards.append(b)
                    side.cmd_ids[p.frame_id(p.Func.BOARD_CMD, b.node)] = ("board", b)
        return side

    @property
    def plant(self) -> Plant:
        return self.adapter.plant

    @plant.setter
    def plant(self, plant: Plant) -> None:
        self.adapter.plant = plant

    @property
    def applied(self) -> JointCommands:
        """The last commands handed to the plant."""
        return self.adapter.applied

    def _sample_all(self) -> None:
        """Sample every device from the plant's true state."""
        self._flush_commit()
        self.adapter.commit(self.adapter.measure(self.stats.steps))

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
            self._wait(IDLE_WAIT_S)

    def plant_reset(self) -> None:
        """The plant was replaced under the drivers (the fake robot's sim reset): every
        joint a driver was holding in IMPEDANCE jumped to the fresh plant's pose
        without being driven there, which a real driver sees as its encoder jumping.
        Those drivers latch ENCODER and damp (cleared by CLEAR_FAULT, as any fault);
        drivers in OFF / DAMPING drive nothing and carry on."""
        for m in self.motors.values():
            if m.mode == JointMode.IMPEDANCE:
                m.fault = p.Fault.ENCODER
                m.mode = int(JointMode.DAMPING)
                m.status_due = True
        self._invalidate()

    def close(self) -> None:
        for s in self.sides:
            s.fio.close()
        if self._owns:
            close_buses(self._raw)


def seconds_to_steps(seconds: float, rate_hz: float) -> int:
    return int(math.ceil(seconds * rate_hz))
