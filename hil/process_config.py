"""The controller process's configuration (``config/controller_process*.toml``):
typed sections, their limits, and the loader that also reads the control core's
parameters and the bus configuration it names."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robot.config import ConfigError, build, check_lcm_url, existing_file, read_toml
from hil.control.params import ControllerParams
from hil.safety import SafetySpec
from hil.state_machine import StateMachineSpec

CLOCKS = ("realtime", "lockstep")


@dataclass(frozen=True)
class LoopSpec:
    rate_hz: float = 500.0          # must equal the core's rate_hz (controller.toml)
    clock: str = "lockstep"         # realtime (absolute deadlines) | lockstep (no sleep)
    rx_deadline_ms: float = 0.0     # lock-step feedback drain deadline (0 = bus config's)
    realtime_rx_deadline_ms: float = 1.0  # real time: the drain's share of the period
    #                                       (0 = bus config's; capped at 90 % of the period)
    duration_s: float = 0.0         # shut down after this controller time (0 = never)


@dataclass(frozen=True)
class RealtimeSpec:
    enabled: bool = True            # apply the settings below in real-time mode
    fifo_priority: int = 80         # SCHED_FIFO priority of the loop thread (0 = keep)
    cpu: int = -1                   # pin the loop thread to this CPU (-1 = no pinning)
    helper_cpu: int = -1            # pin the process's other threads here (-1 = leave them)
    mlockall: bool = True
    timerslack_ns: int = 1          # prctl(PR_SET_TIMERSLACK)
    switch_interval_us: float = 200.0   # sys.setswitchinterval
    gc_freeze: bool = True          # gc.freeze() + gc.disable() after start-up
    gc_slack_us: float = 800.0      # gen-0 collection only with this much slack left
    gc_every_ticks: int = 500
    spin_us: float = 0.0            # busy-wait the last part of the sleep (0 = none)
    rx_spin_us: float = 0.0         # busy-poll the feedback drain this long (0 = select)
    cpu_latency_us: int = 0         # PM QoS CPU wake-up latency request held while the
    #                                 process runs (/dev/cpu_dma_latency; 0 = idle CPUs
    #                                 poll instead of halting; -1 = no request)


@dataclass(frozen=True)
class LcmSpec:
    url: str = ""                   # "" = $LCM_DEFAULT_URL or the project default
    telemetry_rate_hz: float = 100.0
    status_rate_hz: float = 10.0
    queue_size: int = 512           # publisher queue (full => sample dropped, counted)
    max_commands_per_tick: int = 16
    sim_commands: bool = True       # forward push to the fake robot (false on the robot)
    sim_ack_timeout_s: float = 1.0
    max_ttl: int = 0                # refuse to start on a URL whose ttl is above this (0: the
    #                                 messages never leave the host / namespace)
    hmac_key_file: str = ""         # operator commands must carry HMAC-SHA256 with this key
    #                                 ("" = no authentication; relative to this file)


@dataclass(frozen=True)
class OperatorSpec:
    """Who may command the robot (DESIGN §1, safety model)."""

    lease_timeout_s: float = 0.5    # a lease not renewed by a heartbeat for this long expires
    on_lease_loss: str = "stop"     # walking when the lease expires: "stop" (finish the step,
    #                                 stand) or "damping" (FAULT: safe commands at once)


LEASE_LOSS_ACTIONS = ("stop", "damping")


@dataclass(frozen=True)
class SensorsSpec:
    """What the robot's sensor path does to a sample before the loop reads it."""

    imu_latency_s: float = 0.0      # age of the IMU's orientation when the loop reads it; the
    #                                 loop carries it forward by the gyro over this age before the
    #                                 core (hil.control.imu_latency; 0 = taken as it is)


@dataclass(frozen=True)
class ProcessConfig:
    controller: str                 # control core parameters (path, relative to this file)
    buses: str                      # CAN bus configuration (path, relative to this file)
    loop: LoopSpec = field(default_factory=LoopSpec)
    realtime: RealtimeSpec = field(default_factory=RealtimeSpec)
    state_machine: StateMachineSpec = field(default_factory=StateMachineSpec)
    safety: SafetySpec = field(default_factory=SafetySpec)
    lcm: LcmSpec = field(default_factory=LcmSpec)
    operator: OperatorSpec = field(default_factory=OperatorSpec)
    sensors: SensorsSpec = field(default_factory=SensorsSpec)


def _fb_torque() -> tuple[float, float]:
    from drivers.protocol import MOTOR_FB
    f = next(f for f in MOTOR_FB.fields if f.name == "torque")
    return f.scale, f.maximum


FB_TAU_STEP, FB_TAU_MAX = _fb_torque()    # N*m: the feedback frame's measured torque

# Every number of controller_process*.toml: (lo, hi, unit).
LIMITS = {
    "loop.rate_hz": (50.0, 2000.0, "Hz"),
    "loop.rx_deadline_ms": (0.0, 1000.0, "ms"),
    "loop.realtime_rx_deadline_ms": (0.0, 1000.0, "ms"),
    "loop.duration_s": (0.0, 1e7, "s"),
    "realtime.fifo_priority": (0, 99, "(SCHED_FIFO priority)"),
    "realtime.cpu": (-1, 4095, "(CPU number)"),
    "realtime.helper_cpu": (-1, 4095, "(CPU number)"),
    "realtime.timerslack_ns": (1, 10_000_000, "ns"),
    "realtime.switch_interval_us": (10.0, 100_000.0, "us"),
    "realtime.gc_slack_us": (0.0, 100_000.0, "us"),
    "realtime.gc_every_ticks": (1, 10_000_000, "ticks"),
    "realtime.spin_us": (0.0, 5000.0, "us"),
    "realtime.rx_spin_us": (0.0, 100_000.0, "us"),
    "realtime.cpu_latency_us": (-1, 100_000, "us"),
    "state_machine.stop_cycles": (1, 10000, "ticks"),
    "state_machine.init_timeout_s": (0.01, 600.0, "s"),
    "state_machine.init_fresh_ticks": (1, 10000, "ticks"),
    "state_machine.clear_grace_ticks": (0, 10000, "ticks"),
    "state_machine.shutdown_timeout_s": (0.0, 60.0, "s"),
    "safety.stale_ticks": (1, 10000, "ticks"),
    "safety.joint_margin_rad": (0.0, 1.0, "rad"),
    # a measured torque is at most what the feedback frame carries: a limit above it
    # could never be reached, one of 0 would fault at once
    "safety.torque_limit_nm": (FB_TAU_STEP, FB_TAU_MAX, "N*m"),
    "safety.torque_saturation_ticks": (1, 10_000_000, "ticks"),
    "safety.max_tilt_rad": (0.05, 3.1416, "rad"),
    "safety.cp_fall_factor": (1.0, 20.0, "x d_inf"),
    "safety.joint_jump_rad": (0.005, 1.0, "rad"),
    "lcm.telemetry_rate_hz": (0.1, 2000.0, "Hz"),
    "lcm.status_rate_hz": (0.1, 100.0, "Hz"),
    "lcm.queue_size": (1, 1_000_000, "messages"),
    "lcm.max_commands_per_tick": (1, 10000, "messages"),
    "lcm.sim_ack_timeout_s": (0.01, 60.0, "s"),
    "lcm.max_ttl": (0, 255, "hops"),
    "operator.lease_timeout_s": (0.05, 60.0, "s"),
    "sensors.imu_latency_s": (0.0, 0.05, "s"),
}
CHOICES = {"loop.clock": CLOCKS, "operator.on_lease_loss": LEASE_LOSS_ACTIONS}


@dataclass(frozen=True)
class LoadedConfig:
    process: ProcessConfig
    params: ControllerParams
    buses: Any                      # drivers.bus_config.BusConfig
    source: str


def load_process_config(path: str | Path, *, clock: str | None = None,
                        buses: str | None = None) -> LoadedConfig:
    """Load and validate the process config, the core's parameters and the bus
    config it names. ``ConfigError`` names the file, the field and its limit."""
    from drivers.bus_config import load_bus_config
    from hil.controller_config import load_controller_params
    path = Path(path)
    src = str(path)
    data = read_toml(path)
    cfg: ProcessConfig = build(ProcessConfig, data, LIMITS, src, choices=CHOICES)
    if clock is not None:
        if clock not in CLOCKS:
            raise ConfigError(f"clock = {clock!r} must be one of {' | '.join(CLOCKS)}")
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, clock=clock))
    if len(cfg.safety.torque_limit_nm) != 12:
        raise ConfigError(f"{src}: safety.torque_limit_nm must have 12 values (JOINT_NAMES "
                          f"order), got {len(cfg.safety.torque_limit_nm)}")
    if cfg.lcm.url:
        check_lcm_url(cfg.lcm.url, cfg.lcm.max_ttl, f"{src}: lcm.url")
    base = path.parent
    params = load_controller_params(str(existing_file(_rel(base, cfg.controller),
                                                      f"{src}: controller")))
    if abs(params.rate_hz - cfg.loop.rate_hz) > 1e-9:
        raise ConfigError(f"{src}: loop.rate_hz = {cfg.loop.rate_hz:g} differs from rate_hz = "
                          f"{params.rate_hz:g} of {cfg.controller} (the core's dt)")
    _check_ankle_torques(params, cfg.safety, src)
    bus_path = buses if buses is not None else existing_file(_rel(base, cfg.buses),
                                                            f"{src}: buses")
    bus_cfg = load_bus_config(bus_path)
    if cfg.lcm.max_ttl > 0 and not cfg.lcm.hmac_key_file:
        raise ConfigError(f"{src}: lcm.max_ttl = {cfg.lcm.max_ttl} lets operator commands in "
                          "from beyond this host: lcm.hmac_key_file is required with it")
    if cfg.lcm.hmac_key_file:
        # the key is read when the controller starts (hil controller: a missing or short
        # key is an error there); a config names it wherever the robot keeps it
        key = _rel(base, cfg.lcm.hmac_key_file)
        cfg = dataclasses.replace(cfg, lcm=dataclasses.replace(cfg.lcm, hmac_key_file=str(key)))
    return LoadedConfig(cfg, params, bus_cfg, src)


HMAC_KEY_MIN_BYTES = 16


def read_hmac_key(path: str | Path, what: str) -> bytes:
    """The operator key (the file's bytes, surrounding whitespace stripped); ConfigError
    naming ``what`` if it is missing, unreadable or shorter than HMAC_KEY_MIN_BYTES."""
    try:
        key = Path(path).read_bytes().strip()
    except OSError as e:
        raise ConfigError(f"{what} = {str(path)!r}: cannot read the key: {e.strerror}") from None
    if len(key) < HMAC_KEY_MIN_BYTES:
        raise ConfigError(f"{what} = {str(path)!r}: the key has {len(key)} bytes, at least "
                          f"{HMAC_KEY_MIN_BYTES} are required")
    return key


def _check_ankle_torques(params: ControllerParams, safety: SafetySpec, src: str) -> None:
    """The core's ankle torque clamp may not exceed the safety's limit of that joint:
    the core would command torques the safety counts as saturation (and FAULTs on)."""
    from robot.types import JOINT_NAMES
    for joint, clamp, field_name in (("ankle_pitch", params.servo.ankle_pitch_limit, "ankle_pitch_limit"),
                                     ("ankle_roll", params.servo.ankle_roll_limit, "ankle_roll_limit")):
        for side in ("l", "r"):
            lim = safety.torque_limit_nm[JOINT_NAMES.index(f"{side}_{joint}")]
            if clamp > lim:
                raise ConfigError(f"{src}: servo.{field_name} = {clamp:g} N*m of the controller "
                                  f"config is above safety.torque_limit_nm[{side}_{joint}] = "
                                  f"{lim:g} N*m")


def _rel(base: Path, p: str) -> Path:
    q = Path(p)
    return q if q.is_absolute() else base / q


def effective_rx_deadline_ms(cfg: ProcessConfig, bus_deadline_ms: float) -> float:
    if cfg.loop.clock == "realtime":
        d = cfg.loop.realtime_rx_deadline_ms or bus_deadline_ms
        return min(d, 0.9e3 / cfg.loop.rate_hz)
    return cfg.loop.rx_deadline_ms or bus_deadline_ms
