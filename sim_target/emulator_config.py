"""Configuration and statistics of the fake robot on CAN (``CanEmulator``): the
clock, the sensor model, the devices' latency and driver figures, the fault injection;
every number's limits and unit are in ``sim_target.sim_config.LIMITS``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .devices import DriverSpec
from .faults import FaultSpec
from .sensor_model import SensorNoise


@dataclass(frozen=True)
class LatencySpec:
    """Sample age in ticks when a device replies to a SYNC."""

    motor_ticks: int = 0
    ft_ticks: int = 0
    imu_ticks: int = 0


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
    noise: SensorNoise = SensorNoise()   # exact sensors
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
    physics_skipped_s: float = 0.0   # realtime: wall time the process lost (> MAX_LAG_S behind)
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
