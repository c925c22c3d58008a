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
  a bus, the step happens when that bus's next SYNC comes, or after
  ``sync_gather_ms``.
- ``realtime``: free-running physics paced by the wall clock (``run_realtime``);
  frames take effect on receipt; devices sample and reply on their bus's SYNC. The
  loop keeps physics out of the way of the SYNC it expects (one period after the
  last), has the reply sampled and encoded just before it (``_prepare``: the same
  bytes as sampling at the SYNC), busy-polls the buses around it, reads the buses
  round robin, runs without automatic GC, and records the stretches in which its
  thread was not run (``stats.stalls``).

Bus I/O goes through ``drivers.frame_io`` (python-can's bytes on udp_multicast, the
devices' own feedback echoes dropped by a socket filter in the kernel).

Motor drivers: mode requests, impedance command, watchdog (no valid command for
``watchdog_ms`` in IMPEDANCE => DAMPING with fault TIMEOUT, latched until
CLEAR_FAULT; a repeated counter is not a valid command), e-stop (fault ESTOP),
status/heartbeat every ``1/status_rate_hz`` (staggered) and on every state change.

Counters and conflicts (``drivers/PROTOCOL.md``, "Conflicting senders"): per bus, a
SYNC counts only if it continues the sequence the devices follow -- the next counter,
or in lock-step one up to ``FORWARD`` ahead, at which its bus waits (``_ahead``: lost
SYNCs, or a backlog) and counts as ready for the steps before it; a step needs a bus
that took its counter, so SYNCs ahead on one bus step nothing. A repeat or a counter
of another sequence is ignored and counted (``syncs_ignored``). A new sequence (the
host restarted) is taken up once every bus has seen ``RESYNC_SYNCS`` consecutive
counters of it. A command frame is judged against the last SYNC its bus took: a
MOTOR_CMD counter must be that SYNC's counter mod 16, a MOTOR_MODE / CLEAR_FAULT /
FT_TARE counter that SYNC's counter, else the frame is not acted on
(``commands_mismatched``, ``events_mismatched``). A driver latches
``Fault.BUS_CONFLICT`` (DAMPING, its command dropped, cleared by CLEAR_FAULT) on two
different MOTOR_CMD frames with its period's counter or two different MOTOR_MODE
requests in one SYNC period (no single sender does that), on ``CONFLICT_EVIDENCE``
mismatched frames within ``CONFLICT_WINDOW`` periods (a counter up to ``LOSS_GAP``
ahead is explained by lost SYNCs and not counted), and with every driver of its bus
on SYNCs of another sequence interleaved with its own in ``SYNC_CONFLICT_EVENTS``
periods of that window. ESTOP is acted on whatever its counter; a CLEAR_FAULT in the
SYNC period of an ESTOP is refused.

The receive path never raises: the transport checks every frame
(``drivers.frame_io``; drops counted per bus and reason in ``stats.rejected``), the
decoders' ``FrameError`` is counted (``malformed``), and the frames waiting for the
next lock-step SYNC are bounded (``MAX_INBOX``; an e-stop always gets in).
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
from drivers.frame_io import F_ERROR, F_EXTENDED, R_EXTENDED, Frame, frame_io
from robot.types import JOINT_NAMES, N_JOINTS, JointCommands, JointMode, SensorData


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
    sync_guard_us: float = 400.0    # realtime: no physics step starts this close before the
    #                                 expected SYNC (it waits until the SYNC is answered)
    sync_hold_us: float = 500.0     # realtime: ... nor until this long after it (a SYNC
    #                                 later than that: physics goes on without it)
    sync_spin_us: float = 150.0     # realtime: busy-poll from this long before the expected
    #                                 SYNC (no wake-up latency); 0 = block in select only
    gc_every_s: float = 1.0         # realtime: automatic GC off (gc.freeze); a generation-0
    #                                 collection this often, in the slack after a reply (0 = leave GC)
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
    prepared_replies: int = 0        # realtime: SYNCs answered with the prepared frames
    gc_runs: int = 0                 # realtime: generation-0 collections in the slack
    physics_skipped_s: float = 0.0   # realtime: wall time the process lost (> 20 ms behind)
    #                                  that physics did not simulate
    stalls: int = 0                  # realtime: stretches between two waits in which the
    stall_ms: float = 0.0            # thread got > STALL_US less CPU than wall time (not run)
    stall_spans: list = field(default_factory=list)   # first STALL_SPANS (start ns, end ns,
    #                                  CLOCK_MONOTONIC, not-run us)
    stalls_preempted_in_guest: int = 0   # of the stalls: with an involuntary switch of the
    #                                  thread (the guest kernel, e.g. RT throttling; the
    #                                  host stopping the VM does not show)
    gather_timeouts: int = 0
    send_errors: int = 0
    # transport boundary and conflicts (module docstring)
    rejected: dict = field(default_factory=dict)   # bus -> reason -> frames dropped
    error_frames_in: int = 0         # error frames received (ignored by the devices)
    feedback_ignored: int = 0        # device -> host ids heard (echoes, other devices)
    unknown_ids: int = 0             # command ids of devices not emulated on that bus
    syncs_ignored: int = 0           # SYNCs that did not continue the sequence
    syncs_ignored_by_bus: dict = field(default_factory=dict)
    resyncs: int = 0                 # new SYNC sequences taken up (restart, total loss)
    frames_unsynced: int = 0         # ... frames from before the SYNC taken up: dropped
    commands_mismatched: int = 0     # MOTOR_CMD counter != SYNC counter mod 16: ignored
    commands_conflicting: int = 0    # a second, different MOTOR_CMD with the period's counter
    events_mismatched: int = 0       # MOTOR_MODE / CLEAR_FAULT / FT_TARE counter != SYNC's
    clears_refused: int = 0          # CLEAR_FAULT in the SYNC period of an ESTOP
    bus_conflicts: int = 0           # BUS_CONFLICT latched (per driver)
    inbox_overflows: int = 0         # frames dropped: MAX_INBOX waiting for the next SYNC


STALL_US = 300.0     # realtime: a stretch of work whose wall time exceeds its CPU time by more
STALL_SPANS = 2000   # stall spans kept in the statistics (benchmarks line them up)

# Conflict detection (module docstring). One lost SYNC makes one frame mismatch, so a
# latch needs more than that; an impostor that sends every tick reaches it in 3 ticks.
CONFLICT_EVIDENCE = 3      # mismatched command counters on one driver ...
CONFLICT_WINDOW = 64       # ... within this many SYNC periods of its bus latch BUS_CONFLICT
SYNC_CONFLICT_EVENTS = 2   # SYNC periods with another sequence's SYNCs, within the window
RESYNC_SYNCS = 2           # consecutive counters of a new sequence on every bus to take it up
LOSS_GAP = 4               # a command counter this little ahead of its bus's SYNC: lost SYNCs
FORWARD = 64               # a SYNC this far ahead of the sequence follows lost SYNCs
MAX_INBOX = 256            # lock-step: frames kept per bus until its next SYNC (the host
#                            sends a command, a mode request and a clear per motor at most)

# ----------------------------------------------------------------- devices
_FB_MODE_MASK = int(p.FbStatus.MODE_MASK)
_FB_FAULT = int(p.FbStatus.FAULT)
_FB_TIMEOUT = int(p.FbStatus.TIMEOUT)
_FB_TORQUE_LIMITED = int(p.FbStatus.TORQUE_LIMITED)
_FB_CMD_STALE = int(p.FbStatus.CMD_STALE)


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
        if sync != -1 and (sync is None or v.counter != sync & 0xF):
            self.stats.commands_mismatched += 1
            if sync is None or not 1 <= (v.counter - sync) & 0xF <= LOSS_GAP:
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
        if mode not in (0, 1, 2):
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
        if sync is None or not 1 <= (counter - sync) & 0xFF <= LOSS_GAP:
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
        s = self.mode & _FB_MODE_MASK              # plain ints: IntFlag ops cost ~1 us each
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
        self.status_counter = (self.status_counter + 1) & 0xFF
        self.status_due = False
        return p.frame_id(p.Func.MOTOR_STATUS, self.spec.node), data


_DECODE = {"cmd": codec.decode_motor_cmd, "mode": codec.decode_motor_mode,
           "clear": codec.decode_clear_fault, "tare": codec.decode_ft_tare}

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
    inbox_estop: bool = False        # an e-stop is in the inbox (one is enough)
    sync_count: int = 0              # SYNCs taken on this bus (its SYNC periods)
    last_sync: int | None = None     # counter of the last SYNC taken
    evidence: int = 0                # SYNCs of another sequence since the last one taken
    interleaved: deque = field(default_factory=lambda: deque(maxlen=SYNC_CONFLICT_EVENTS))
    cand: int | None = None          # the last SYNC not taken (a new sequence?) ...
    cand_run: int = 0                # ... how many consecutive counters end with it ...
    cand_mark: int = 0               # ... and the inbox frames received before it
    rejected: dict = field(default_factory=dict)   # reason -> frames dropped
    outbox: list[tuple[int, bytes]] = field(default_factory=list)  # lockstep late reply
    outbox_counter: int | None = None
    held: Frame | None = None        # lockstep: next SYNC, waiting for the pending step
    fio: Any = None                  # drivers.frame_io: the hot-path frame I/O of ``bus``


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
            bus = self._raw[spec.name]
            rejected = self.stats.rejected[spec.name] = {}   # shared with the transport
            self.stats.syncs_ignored_by_bus[spec.name] = 0
            self.sides.append(_BusSide(spec.name, bus, spec.fd, motors, fts, has_imu,
                                       rejected=rejected,
                                       fio=frame_io(bus, spec.interface, spec.channel,
                                                    spec.port, spec.fd, drop_own="device",
                                                    rejected=rejected)))
        self._motor_order = [m for s in self.sides for m in s.motors]
        self._poller = None
        self._side_by_fd: dict[int, _BusSide] = {}
        if all(sd.fio.fileno is not None for sd in self.sides):
            self._poller = select.poll()
            for sd in self.sides:
                self._poller.register(sd.fio.fileno, select.POLLIN)
                self._side_by_fd[sd.fio.fileno] = sd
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
        # feedback ids by (function, node), computed once (IntEnum arithmetic is slow)
        self._fid = {(func, d.node): p.frame_id(func, d.node) for d in bus_cfg.devices
                     for func in (p.Func.MOTOR_FB, p.Func.FT_FORCE, p.Func.FT_TORQUE,
                                  p.Func.IMU_QUAT, p.Func.IMU_GYRO, p.Func.IMU_ACCEL)}
        self._delayed: list[tuple[int, _BusSide, int, bytes]] = []
        self._pending_counter: int | None = None   # lock-step: gathering; real time: last
        self._stepped: int | None = None           # lock-step: counter of the last step
        self._pending_since = 0.0
        self._sync_wall: float | None = None   # realtime: wall time of the latest new SYNC
        self._prepared: tuple | None = None    # realtime: (counter, sample, frames by bus)
        self._uncommitted: tuple | None = None  # realtime: a prepared reply's sample
        self._reply_frames: tuple | None = None   # realtime: (counter, frames) being sent
        self._prep_refused: int | None = None
        self._check_fault_labels()
        f = self.cfg.faults
        self._has_faults = bool(f.drop_fraction > 0.0 or f.silence or f.delay or f.error_frames)
        self._sigma_ft = np.array([n.force_n] * 3 + [n.torque_nm] * 3)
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
        off one step per SYNC, with every frame in its own period.

        Real time: one frame per bus per pass (round robin), so the SYNCs of all
        buses are answered before the echoes of the first replies are read (each bus
        hears its own frames back on udp_multicast)."""
        if not self._lockstep:
            return self._poll_round_robin()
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
                recv = side.fio.recv
                while side.held is None:
                    msg = recv()
                    if msg is None:
                        break
                    progress = True
                    self._on_frame(side, msg)
            if not progress and any(sd.held is not None for sd in self.sides):
                stepped = self._stepped      # a step made every bus wait ahead: go on
                self._maybe_step()
                progress = self._stepped != stepped
            if self._lockstep and self._pending_counter is not None:
                waited = self._wall() - self._pending_since
                if waited * 1e3 >= self.cfg.sync_gather_ms:
                    self.stats.gather_timeouts += 1
                    self._step()
                    progress = True
            did = did or progress
        return did

    def _poll_round_robin(self) -> bool:
        if self._poller is not None:      # one poll syscall says which buses have frames
            did = False
            ready_now = self._poller.poll
            by_fd = self._side_by_fd
            while True:
                got = False
                for fd, _ in ready_now(0):
                    side = by_fd[fd]
                    msg = side.fio.recv()
                    if msg is not None:
                        got = True
                        self._on_frame(side, msg)
                if not got:                   # (also an error condition on a socket)
                    return did
                did = True
        did = False
        progress = True
        sides = self.sides
        while progress:
            progress = False
            for side in sides:
                msg = side.fio.recv()
                if msg is not None:
                    progress = True
                    self._on_frame(side, msg)
            did = did or progress
        return did

    def _ahead(self, side: _BusSide, msg: Frame) -> bool:
        """Lock-step: ``msg`` is a SYNC 2..``FORWARD`` counters after the last step:
        its bus lost the SYNCs before it, or its queue ran ahead of the other buses'
        (a backlog after a stall). The bus waits there, unread, until the steps before
        it are done, and counts as ready for them (``_maybe_step``)."""
        if (not self._lockstep or msg[0] != p.SYNC_ID or msg[2] & F_ERROR
                or len(msg[1]) != p.SYNC.dlc):
            return False
        nxt = self._next_sync()
        return nxt is not None and 1 <= (msg[1][0] - nxt) & 0xFF < FORWARD

    def _on_frame(self, side: _BusSide, msg: Frame) -> None:
        """One received frame (checked by the transport). Every frame lands in one
        counter; nothing raises."""
        arb, data, flags = msg
        if flags & F_ERROR:
            self.stats.error_frames_in += 1
            return
        if flags & F_EXTENDED:
            side.rejected[R_EXTENDED] = side.rejected.get(R_EXTENDED, 0) + 1
            return
        if arb & p.FEEDBACK_BIT:
            self.stats.feedback_ignored += 1  # own feedback echo / other devices
            return
        if self._ahead(side, msg):
            side.held = msg               # read on once the steps before it are done
            self._maybe_step()
            return
        self.stats.frames_in += 1
        if arb == p.SYNC_ID:
            if len(data) != p.SYNC.dlc:
                self.stats.malformed += 1
                return
            self._on_sync(side, data[0])
            return
        if arb == p.ESTOP_ID:
            try:
                codec.decode_estop(data)
            except codec.FrameError:
                self.stats.malformed += 1
                return
            if not side.inbox_estop:      # never dropped; a second one adds nothing
                side.inbox.append(("estop", None))
                side.inbox_estop = True
        else:
            entry = side.cmd_ids.get(arb)
            if entry is None:
                self.stats.unknown_ids += 1   # a device not emulated on this bus
                return
            kind, dev = entry
            try:
                value = _DECODE[kind](data)
            except codec.FrameError:
                self.stats.malformed += 1
                return
            if len(side.inbox) >= MAX_INBOX:
                self.stats.inbox_overflows += 1
                return
            side.inbox.append((kind, (dev, value)))
        if not self._lockstep:
            self._apply_inbox(side, self._wall())

    def _apply_inbox(self, side: _BusSide, now: float) -> None:
        """The frames received since the bus's last SYNC taken, judged against it."""
        period, sync = side.sync_count, side.last_sync
        for kind, payload in side.inbox:
            if kind == "estop":
                for m in side.motors:       # each driver hears the e-stop on its own bus
                    m.on_estop(period)
                continue
            dev, value = payload
            if kind == "cmd":
                dev.on_cmd(value, now, period, sync)
            elif kind == "mode":
                dev.on_mode(value.mode, now, value.counter, period, sync)
            elif kind == "clear":
                dev.on_clear(now, value.counter, period, sync)
            elif kind == "tare":
                if value.counter != sync:
                    self.stats.events_mismatched += 1
                    continue
                dev.tare_pending = True
                self._invalidate()            # the prepared F/T values are pre-tare
        side.inbox.clear()
        side.inbox_estop = False

    # --------------------------------------------------------------- SYNC
    def _take_sync(self, side: _BusSide, counter: int) -> None:
        """``counter`` continues this bus's sequence: the frames since its last SYNC
        take effect (lock-step: stamped with that SYNC's time, one period per SYNC),
        then it is the bus's SYNC. SYNCs of another sequence seen since the last one
        taken make an interleave; ``SYNC_CONFLICT_EVENTS`` of them within
        ``CONFLICT_WINDOW`` periods latch BUS_CONFLICT on the bus's drivers."""
        if self._lockstep:
            self._apply_inbox(side, side.sync_count * self.cfg.period_s)
        if side.evidence:
            side.evidence = 0
            il = side.interleaved
            il.append(side.sync_count)
            if len(il) == SYNC_CONFLICT_EVENTS and side.sync_count - il[0] < CONFLICT_WINDOW:
                il.clear()
                for m in side.motors:
                    m.latch_conflict()
        side.cand, side.cand_run, side.cand_mark = None, 0, 0
        side.sync_count += 1
        side.last_sync = counter

    def _ignore_sync(self, side: _BusSide, counter: int) -> bool:
        """A SYNC that does not continue the sequence (a repeat, or a counter that is
        neither next nor a little ahead): counted, evidence of a second sequence.
        Returns True when every bus has now seen ``RESYNC_SYNCS`` consecutive counters
        ending with ``counter``: the devices take up that sequence."""
        self.stats.syncs_ignored += 1
        self.stats.syncs_ignored_by_bus[side.name] += 1
        side.evidence += 1
        if side.cand is not None and counter == (side.cand + 1) & 0xFF:
            side.cand_run += 1
        else:
            side.cand_run = 1
        side.cand = counter
        side.cand_mark = len(side.inbox)
        return all(sd.cand == counter and sd.cand_run >= RESYNC_SYNCS for sd in self.sides)

    def _resync(self, counter: int) -> None:
        """Take up a new SYNC sequence on every bus (the host restarted, or every bus
        lost SYNCs): not an interleave. Lock-step: the frames that came after the
        taken SYNC stay for the next period; the ones before it belong to no SYNC the
        devices took and are dropped (``frames_unsynced``), except an e-stop."""
        self.stats.resyncs += 1
        for sd in self.sides:
            before, sd.inbox = sd.inbox[:sd.cand_mark], sd.inbox[sd.cand_mark:]
            for kind, _ in before:
                if kind == "estop":
                    for m in sd.motors:
                        m.on_estop(sd.sync_count)
                else:
                    self.stats.frames_unsynced += 1
            sd.inbox_estop = any(kind == "estop" for kind, _ in sd.inbox)
            sd.evidence = 0
            sd.cand, sd.cand_run, sd.cand_mark = None, 0, 0
            sd.sync_count += 1
            sd.last_sync = counter

    def _on_sync(self, side: _BusSide, counter: int) -> None:
        if counter == side.last_sync:         # a repeat: another sender, or a copy
            self._ignore_sync(side, counter)  # (a repeat starts no new sequence)
            return
        if not self._lockstep:
            self._on_sync_realtime(side, counter)
            return
        if side.outbox_counter == counter:    # this bus's SYNC came after the step
            self.stats.late_syncs += 1
            self._take_sync(side, counter)
            self._send_outbox(side)
            return
        nxt = self._next_sync()
        if nxt is None or counter == nxt:
            self._take_sync(side, counter)
            if self._pending_counter is None:
                self._pending_counter = counter
                self._pending_since = self._wall()
            self._maybe_step()
            return
        if self._ignore_sync(side, counter):
            self._pending_counter = None
            self._resync(counter)
            self._stepped = (counter - 1) & 0xFF
            self._pending_counter = counter
            self._maybe_step()

    def _next_sync(self) -> int | None:
        """Lock-step: the counter of the next step (None before the first SYNC)."""
        if self._stepped is None:
            return self._pending_counter
        return (self._stepped + 1) & 0xFF

    def _maybe_step(self) -> None:
        """Lock-step: step once every bus is ready for the next counter -- it took
        that SYNC, or it waits at a SYNC ahead of it (lost SYNCs) -- and at least one
        took it (so SYNCs ahead on every bus, which a sender on one bus cannot make,
        are the only way to skip counters: then the sequence goes on at the nearest)."""
        nxt = self._next_sync()
        if nxt is None:
            return
        took = False
        for sd in self.sides:
            if sd.last_sync == nxt:
                took = True
            elif sd.held is None or sd.held[1][0] == nxt:
                return           # nothing for it yet, or its SYNC is waiting to be read
        if took:
            if any(sd.last_sync != nxt for sd in self.sides):
                self.stats.gather_timeouts += 1   # a SYNC lost on some bus
            self._pending_counter = nxt
            self._step()
            return
        gaps = [(sd.held[1][0] - nxt) & 0xFF for sd in self.sides]
        self.stats.resyncs += 1                # every bus lost SYNCs: skip to the nearest
        self._stepped = (nxt + min(gaps) - 1) & 0xFF
        self._pending_counter = None

    def _on_sync_realtime(self, side: _BusSide, counter: int) -> None:
        """Real time: a SYNC that continues its bus's sequence (the next counter, or a
        few ahead after lost ones) samples every device if it is a new counter, and
        the bus replies; anything else is ignored (or, on every bus consecutively, a
        new sequence)."""
        last = side.last_sync
        if last is not None and not 1 <= (counter - last) & 0xFF <= FORWARD:
            if self._ignore_sync(side, counter):
                self._resync(counter)
                self._take_sample(counter)
                for sd in self.sides:
                    self._reply(sd, counter)
            return
        self._take_sync(side, counter)
        if counter != self._pending_counter:
            self._take_sample(counter)
        self._reply(side, counter)

    def _take_sample(self, counter: int) -> None:
        """Real time: a new SYNC counter: the prepared sample if it is this one's, else
        sample now."""
        self._pending_counter = counter
        self._sync_wall = self._wall()
        self.stats.steps += 1
        pr, self._prepared = self._prepared, None
        self._flush_commit()
        if pr is not None and pr[0] == counter:
            # sampled just before, the plant has not moved since; the histories
            # take the sample once the replies are out (_flush_commit)
            self._uncommitted = pr[1]
            self._reply_frames = (counter, pr[2])
            self.stats.prepared_replies += 1
        else:
            self._reply_frames = None
            self._sample_all()

    # ------------------------------------------------------------ stepping
    def _step(self) -> None:
        """Lock-step: watchdogs, advance one period, sample, reply on every bus."""
        counter = self._pending_counter
        self._pending_counter = None
        self._stepped = counter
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
        self._flush_commit()
        self._commit(self._measure(self.stats.steps))

    def _flush_commit(self) -> None:
        """Real time: put the sample of a prepared reply into the histories."""
        if self._uncommitted is not None:
            sample, self._uncommitted = self._uncommitted, None
            self._commit(sample)

    def _measure(self, step: int) -> tuple:
        """One sample of every device, not yet in the histories: (motor (q, qd, tau)
        in ``_motor_order``, [(F/T, raw 6-vector, saturated)], IMU (quat, gyro, accel)).
        The noise: q, qd, tau (12 each), F/T left, right (6 each), IMU orientation, gyro,
        accel (3 each), one draw of 57 standard normals -- the same numbers as drawing
        them one group at a time. Plain floats (what the codec's encoders take)."""
        s = self.plant.sensors(self.plant.time)
        n = self.cfg.noise
        z = self._noise.standard_normal(_NOISE_DRAWS)
        q = (s.q + z[0:12] * n.q_rad).tolist()
        qd = (s.qd + z[12:24] * n.qd_rad_s).tolist()
        tau = (s.tau + z[24:36] * n.tau_nm).tolist()
        motors = [(q[m.index], qd[m.index], tau[m.index]) for m in self._motor_order]
        sat_faults = self.cfg.faults.saturate
        fts = []
        for k, (side_name, w) in enumerate((("left", s.ft_left), ("right", s.ft_right))):
            ft = self.fts.get(side_name)
            if ft is not None:
                noise = z[36 + 6 * k:42 + 6 * k] * self._sigma_ft
                sat = bool(sat_faults) and self._active(sat_faults, ft.spec.label, step)
                fts.append((ft, ft.raw(np.asarray(w.force), np.asarray(w.torque), noise), sat))
        dtheta = z[48:51] * n.quat_rad
        gyro = np.asarray(s.imu.gyro) + z[51:54] * n.gyro_rad_s
        accel = np.asarray(s.imu.accel) + z[54:57] * n.accel_m_s2
        quat = _quat_mul(np.asarray(s.imu.quat_wxyz, dtype=float),
                         np.array([1.0, *(0.5 * dtheta)]))
        quat /= np.linalg.norm(quat)
        if self.imu_spec is not None and sat_faults and self._active(sat_faults, "imu", step):
            gyro = gyro + 2.0 * codec.VEC3_LIMITS["imu_gyro"][2]
            accel = accel + 2.0 * codec.VEC3_LIMITS["imu_accel"][2]
        return motors, fts, (quat.tolist(), gyro.tolist(), accel.tolist())

    def _commit(self, sample: tuple) -> None:
        motors, fts, imu = sample
        for m, v in zip(self._motor_order, motors):
            m.history.append(v)
        for ft, raw, sat in fts:
            ft.history.append(ft.apply(raw, sat).tolist())
        self._imu_history.append(imu)

    def _pending_view(self, sample: tuple) -> dict:
        """Age-0 values of ``sample`` per device, as ``_commit`` would store them."""
        motors, fts, imu = sample
        view: dict = {id(m.history): v for m, v in zip(self._motor_order, motors)}
        for ft, raw, sat in fts:
            view[id(ft.history)] = ft.peek(raw, sat).tolist()
        view[id(self._imu_history)] = imu
        return view

    # ------------------------------------------------- real time: prepared reply
    def _prepare(self, counter: int) -> None:
        """Real time, just before the SYNC with ``counter`` is due: take the sample
        and encode every bus's feedback now (the plant does not move until that SYNC
        is answered, see ``run_realtime``), so the reply is only the sends. Anything
        that could change a frame's values before the SYNC (a physics step, a tare)
        throws it away and the SYNC samples as usual; a command, mode request, clear
        or e-stop in between only changes a driver's status bits, which are checked
        at the SYNC (that driver's frame re-encoded if they differ). Not with fault
        injection or a tare pending (those keep the plain path)."""
        if self._has_faults or self.cfg.faults.saturate or any(
                ft.tare_pending for ft in self.fts.values()):
            self._prep_refused = counter
            return
        self._flush_commit()
        sample = self._measure(self.stats.steps + 1)
        view = self._pending_view(sample)
        lat = self.cfg.latency.motor_ticks
        frames = {}
        for side in self.sides:
            fr = [(arb, data) for _, arb, data in
                  self._device_frames(side, counter, view, status=False)]
            checks = []
            for i, m in enumerate(side.motors):     # the motor frames come first
                q, qd, tau = self._aged(m.history, lat, view)
                checks.append((i, m, q, qd, tau, m.fb_status(tau)))
            frames[id(side)] = (fr, checks)
        self._prepared = (counter, sample, frames)

    def _invalidate(self) -> None:
        self._prepared = None
        self._reply_frames = None

    @staticmethod
    def _active(group: tuple[DeviceFault, ...], label: str, step: int) -> bool:
        return any(e.device == label and e.window.active(step) for e in group)

    @staticmethod
    def _aged(history: deque, ticks: int, pending: dict | None = None) -> Any:
        """The sample ``ticks`` old; with ``pending`` (``_pending_view``) as if that
        sample had been committed."""
        if pending is None:
            return history[-1 - min(ticks, len(history) - 1)]
        k = min(ticks, len(history))
        return pending[id(history)] if k == 0 else history[-k]

    def _device_frames(self, side: _BusSide, counter: int, pending: dict | None = None,
                       status: bool = True) -> list[tuple[str, int, bytes]]:
        lat = self.cfg.latency
        out: list[tuple[str, int, bytes]] = []
        fid = self._fid
        aged = self._aged
        for m in side.motors:
            q, qd, tau = aged(m.history, lat.motor_ticks, pending)
            node = m.spec.node
            out.append((m.spec.label, fid[p.Func.MOTOR_FB, node],
                        codec.encode_motor_fb(q, qd, tau, m.fb_status(tau), counter)))
        for ft in side.fts:
            v = aged(ft.history, lat.ft_ticks, pending)
            node = ft.spec.node
            fs = codec.saturation_bits("ft_force", *v[:3])
            ts = codec.saturation_bits("ft_torque", *v[3:])
            out.append((ft.spec.label, fid[p.Func.FT_FORCE, node],
                        codec.encode_ft_force(*v[:3], fs, counter)))
            out.append((ft.spec.label, fid[p.Func.FT_TORQUE, node],
                        codec.encode_ft_torque(*v[3:], ts, counter)))
        if side.has_imu and self.imu_spec is not None:
            quat, gyro, accel = aged(self._imu_history, lat.imu_ticks, pending)
            node = self.imu_spec.node
            out.append(("imu", fid[p.Func.IMU_QUAT, node],
                        codec.encode_imu_quat(*quat, counter)))
            out.append(("imu", fid[p.Func.IMU_GYRO, node],
                        codec.encode_imu_gyro(*gyro, codec.saturation_bits("imu_gyro", *gyro),
                                              counter)))
            out.append(("imu", fid[p.Func.IMU_ACCEL, node],
                        codec.encode_imu_accel(*accel,
                                               codec.saturation_bits("imu_accel", *accel),
                                               counter)))
        if status:
            out += self._status_frames(side)
        return out

    def _status_frames(self, side: _BusSide) -> list[tuple[str, int, bytes]]:
        """Status / heartbeat: staggered low rate, plus on every state change."""
        out = []
        step = self.stats.steps
        for m in side.motors:
            if m.status_due or (step + self._stagger[m.index]) % self.status_every == 0:
                arb, data = m.status_frame()
                out.append((m.spec.label, arb, data))
        return out

    def _reply(self, side: _BusSide, counter: int, buffer: bool = False) -> None:
        """Build this bus's frames for ``counter``, apply the fault injection, send
        (or keep them for a SYNC that has not arrived yet on this bus)."""
        if not self._has_faults:          # the common case: every frame, now
            prepared = self._reply_frames
            if prepared is not None and not buffer and prepared[0] == counter:
                fr, checks = prepared[1][id(side)]
                for i, m, q, qd, tau, st in checks:
                    now_st = m.fb_status(tau)
                    if now_st != st:      # a command / mode / e-stop since: re-encode
                        fr[i] = (fr[i][0], codec.encode_motor_fb(q, qd, tau, now_st, counter))
                for arb, data in fr:
                    self._send(side, arb, data)
                for _, arb, data in self._status_frames(side):
                    self._send(side, arb, data)
                return
            self._flush_commit()
            if buffer:
                side.outbox = [(arb, data) for _, arb, data in self._device_frames(side, counter)]
            else:
                for _, arb, data in self._device_frames(side, counter):
                    self._send(side, arb, data)
            return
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
        try:
            side.fio.send(arb, data, error, 0.01)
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
            fd = s.fio.fileno
            if fd is None:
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
        commands take effect on receipt.

        The host sends SYNC at a fixed rate, so the next one is expected one control
        period after the last: a physics step (35..300 us of MuJoCo) due within
        ``sync_guard_us`` before that waits until the SYNC is answered (or
        ``sync_hold_us`` after the expected time, if it does not come), so a SYNC never
        waits for a step in progress; from ``sync_spin_us`` before it the loop polls
        the sockets instead of sleeping in ``select`` (a wake-up from ``select`` costs
        ~100 us on this VM). The deferred step runs right after the reply and the
        plant's time catches up with the wall clock (``target``), so physics keeps
        the wall-clock pace: a step is at most ``sync_guard_us + sync_hold_us`` late,
        never lost. One step per pass of the loop, so after a stall the catch-up is
        interleaved with the SYNCs instead of a burst that makes the next ones wait;
        a stall of more than 20 ms (the process did not run) is not simulated
        (``stats.physics_skipped_s``): the world stood still with the process."""
        import gc
        gc_every = self.cfg.gc_every_s
        if gc_every > 0:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            self._run_realtime(should_stop, duration_s, gc_every)
        finally:
            if gc_every > 0:
                gc.enable()
                gc.unfreeze()

    def _run_realtime(self, should_stop: Callable[[], bool], duration_s: float,
                      gc_every: float) -> None:
        import gc
        dt = self.cfg.physics_dt_s
        period = self.cfg.period_s
        guard = self.cfg.sync_guard_us * 1e-6
        hold = self.cfg.sync_hold_us * 1e-6
        spin = self.cfg.sync_spin_us * 1e-6
        wall = self._wall
        t0 = wall()
        sim0 = self.plant.time
        next_t = t0
        next_gc = t0 + gc_every
        max_lag = max(0.02, 10 * dt)
        mono, cpu = time.monotonic_ns, time.thread_time_ns
        import resource
        rusage, RUSAGE_THREAD = resource.getrusage, resource.RUSAGE_THREAD
        nivcsw = [rusage(RUSAGE_THREAD).ru_nivcsw]
        seg = [mono(), cpu()]
        stall_ns = int(STALL_US * 1000)
        stats = self.stats

        def wait(timeout: float) -> None:
            """``_wait``, and the stretch since the last one checked for a stall: this
            thread (SCHED_FIFO on its own CPU, not blocking in between) not run."""
            w, c = mono(), cpu()
            gap = (w - seg[0]) - (c - seg[1])
            if gap > stall_ns:
                stats.stalls += 1
                stats.stall_ms += gap * 1e-6
                n = rusage(RUSAGE_THREAD).ru_nivcsw
                if n != nivcsw[0]:           # preempted by the guest kernel itself
                    stats.stalls_preempted_in_guest += 1
                nivcsw[0] = n
                if len(stats.stall_spans) < STALL_SPANS:
                    stats.stall_spans.append((seg[0], w, round(gap * 1e-3)))
            self._wait(timeout)
            seg[0], seg[1] = mono(), cpu()

        while not should_stop():
            now = wall()
            if duration_s and now - t0 >= duration_s:
                return
            self.poll()
            self._flush_commit()             # the replies are out: histories now
            now = wall()
            expect = None if self._sync_wall is None else self._sync_wall + period
            soon = expect is not None and expect - guard <= now <= expect + hold
            if soon:
                self._prepare_if_needed()
            if now >= next_t:
                if soon:
                    if spin <= 0.0:          # the SYNC first; the step right after it
                        wait(expect + hold - now)
                    continue
                self._invalidate()           # the plant moves: a prepared sample is old
                self.plant.set_commands(self._effective_commands(now))
                target = sim0 + (now - t0)
                lag = target - self.plant.time
                if lag > max_lag:            # this process did not run (a stall of the
                    sim0 -= lag - dt         # machine): the world stood still with it
                    target -= lag - dt
                    self.stats.physics_skipped_s += lag - dt
                if self.plant.time + 0.5 * dt <= target:
                    self.plant.advance(dt)   # one step per pass: a SYNC waits for one
                    #                          step at most, even while catching up
                if self.plant.time + 0.5 * dt <= target:
                    next_t = now             # still behind: again after the next poll
                else:
                    next_t += dt
                    if next_t < now - 10 * dt:   # resynchronise, don't spiral
                        next_t = now + dt
                if expect is not None and next_t >= expect - guard:
                    self._prepare_if_needed()    # the last step before the SYNC
                continue
            if expect is not None and spin > 0.0 and expect - spin <= now <= expect + hold:
                continue                     # spin: the SYNC is due any moment
            if gc_every > 0 and now >= next_gc and (
                    expect is None or expect - guard - now > 0.5 * period):
                gc.collect(0)                # young objects only: ~10..100 us, in the slack
                self.stats.gc_runs += 1
                next_gc = now + gc_every
                continue
            wake = next_t
            if expect is not None and spin > 0.0 and now < expect - spin:
                wake = min(wake, expect - spin)
            wait(wake - wall())

    def _prepare_if_needed(self) -> None:
        c = ((self._pending_counter or 0) + 1) & 0xFF
        if (self._prepared is None or self._prepared[0] != c) and self._prep_refused != c:
            self._prepare(c)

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


_NOISE_DRAWS = 3 * N_JOINTS + 2 * 6 + 3 * 3


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def seconds_to_steps(seconds: float, rate_hz: float) -> int:
    return int(math.ceil(seconds * rate_hz))
