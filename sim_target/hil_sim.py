"""``hil sim --config FILE``: run the fake robot on the CAN buses.

Builds the plant named by ``plant.name`` (one of the project's own plants,
``PLANTS``; imported lazily), wraps it in ``CanEmulator`` and serves the buses until
stopped (SIGINT/SIGTERM), idle (lock-step: no frame for ``run.idle_timeout_s``),
``run.max_steps`` or ``run.duration_s`` (real time). Prints ``hil sim: ready`` once
the buses are open (a launcher waits for that line before the controller sends its
first SYNC) and the emulator statistics as one JSON object on the last line.

Config (``config/sim_can.toml``)::

    buses = "buses.toml"                 # relative to this file
    [plant]  name = "robot_sim" | "bridged_robot_sim", args = {...}
    [clock]  mode, control_rate_hz, physics_dt_s, sync_gather_ms,
             sync_guard_us, sync_hold_us, sync_spin_us, gc_every_s (real time)
    [noise] [latency] [driver]           # see sim_target.can_emulator
    [faults] drop_fraction, [[faults.silence]], [[faults.delay]],
             [[faults.saturate]], [[faults.error_frames]]
    [run]    idle_timeout_s, duration_s, max_steps

Every number has its limits and unit in ``LIMITS`` (NaN and infinities refused);
``plant.args`` are checked against the chosen plant's arguments (``PLANTS``).
A config error is a ``ConfigError`` naming the file, the field, the value and the
limit. The old ``factory = "module:callable"`` form is accepted only for the
project's plants (their ``PLANTS`` targets): nothing else is ever imported.

Exit status: 0 clean stop (idle, max steps, duration, or SIGTERM: a requested stop),
1 error while running (the message names it), 2 bad arguments or configuration
(nothing started), 130 interrupted (SIGINT). 3 (FAULT) is not used: the fake robot
has no FAULT state of its own -- its drivers' latched faults are reported on the
bus, and the controller exits 3.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import os
import signal
import sys
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from drivers.bus_config import BusConfig, ConfigError, build, load_bus_config, read_toml
from drivers.errors import ERROR_KINDS
from drivers.protocol import MOTOR_FB, MOTOR_STATUS
from robot.config import check_lcm_url
from robot.options import ArgParser, float_arg, int_arg, path_arg
from robot.types import JointMode

from .can_emulator import (CanEmulator, DeviceFault, DriverSpec, EmulatorConfig,
                           ErrorFrameFault, FaultSpec, LatencySpec, NoiseSpec, Window)

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# ------------------------------------------------------------------ plants
@dataclass(frozen=True)
class RobotSimArgs:
    """``sim_target.robot_sim.RobotSim`` arguments a config may set (the model file and
    terrain blocks are not among them). Only the arguments given are passed: these
    defaults are never used."""

    payload_kg: float = 0.0
    com_height: float = 0.90
    step_width: float = 0.2
    damping_kd: float = 5.0


@dataclass(frozen=True)
class BridgedRobotSimArgs(RobotSimArgs):
    """``sim_target.lcm_sim_bridge.bridged_robot_sim``: RobotSim with the LCM bridge."""

    url: str = ""                 # LCM URL of the bridge ("" = $LCM_DEFAULT_URL / default)
    gt_rate_hz: float = 20.0
    gantry: bool = True


@dataclass(frozen=True)
class Plant:
    target: str                   # module:callable, imported only when the plant is built
    args: type                    # dataclass of the arguments a config may give


PLANTS: dict[str, Plant] = {
    "robot_sim": Plant("sim_target.robot_sim:RobotSim", RobotSimArgs),
    "bridged_robot_sim": Plant("sim_target.lcm_sim_bridge:bridged_robot_sim",
                               BridgedRobotSimArgs),
}
DEFAULT_PLANT = "robot_sim"
# the bridge publishes ground truth on this URL: like every project URL, ttl 0
PLANT_URL_MAX_TTL = 0


def _fb(frame, name: str) -> float:
    return next(f for f in frame.fields if f.name == name).maximum


# ------------------------------------------------------------------ config
@dataclass(frozen=True)
class RunSpec:
    idle_timeout_s: float = 10.0   # lock-step: stop after this long without frames (0 = never)
    duration_s: float = 0.0        # real time: stop after this long (0 = until a signal)
    max_steps: int = 0             # stop after this many SYNC steps (0 = no limit)


@dataclass(frozen=True)
class ClockSpec:
    """[clock]: the scalar part of ``EmulatorConfig`` (``mode`` is its ``clock``)."""

    mode: str = EmulatorConfig.clock
    control_rate_hz: float = EmulatorConfig.control_rate_hz
    physics_dt_s: float = EmulatorConfig.physics_dt_s
    sync_gather_ms: float = EmulatorConfig.sync_gather_ms
    sync_guard_us: float = EmulatorConfig.sync_guard_us
    sync_hold_us: float = EmulatorConfig.sync_hold_us
    sync_spin_us: float = EmulatorConfig.sync_spin_us
    gc_every_s: float = EmulatorConfig.gc_every_s


@dataclass(frozen=True)
class _WindowFault:
    device: str
    from_step: int = 0
    to_step: int | None = None


@dataclass(frozen=True)
class _DelayFault:
    device: str
    ticks: int
    from_step: int = 0
    to_step: int | None = None


@dataclass(frozen=True)
class SimCanConfig:
    buses: BusConfig
    emulator: EmulatorConfig
    plant: str = DEFAULT_PLANT
    plant_args: dict[str, Any] = field(default_factory=dict)
    run: RunSpec = RunSpec()
    source: str = "<dict>"


# Every number of sim_can.toml: (lo, hi, unit). Noise figures are standard deviations.
LIMITS: dict[str, tuple] = {
    "clock.control_rate_hz": (1.0, 10000.0, "Hz"),
    "clock.physics_dt_s": (1e-5, 0.1, "s"),
    "clock.sync_gather_ms": (0.1, 10000.0, "ms"),
    "clock.sync_guard_us": (0.0, 100000.0, "us"),
    "clock.sync_hold_us": (0.0, 100000.0, "us"),
    "clock.sync_spin_us": (0.0, 100000.0, "us"),
    "clock.gc_every_s": (0.0, 3600.0, "s"),
    "noise.seed": (0, 2 ** 63 - 1, "(seed)"),
    "noise.q_rad": (0.0, 0.1, "rad"),
    "noise.qd_rad_s": (0.0, 10.0, "rad/s"),
    "noise.tau_nm": (0.0, 100.0, "N*m"),
    "noise.force_n": (0.0, 500.0, "N"),
    "noise.torque_nm": (0.0, 50.0, "N*m"),
    "noise.force_bias_n": (0.0, 1000.0, "N"),
    "noise.torque_bias_nm": (0.0, 100.0, "N*m"),
    "noise.quat_rad": (0.0, 0.5, "rad"),
    "noise.gyro_rad_s": (0.0, 5.0, "rad/s"),
    "noise.accel_m_s2": (0.0, 50.0, "m/s^2"),
    "latency.motor_ticks": (0, 60, "ticks"),
    "latency.ft_ticks": (0, 60, "ticks"),
    "latency.imu_ticks": (0, 60, "ticks"),
    # what the status frame can carry
    "driver.temperature_c": (-40.0, 200.0, "degC"),
    "driver.bus_voltage_v": (0.0, _fb(MOTOR_STATUS, "bus_voltage"), "V"),
    # the TORQUE_LIMITED threshold: a measured torque is at most the feedback frame's
    "driver.torque_limit_nm": (0.0, _fb(MOTOR_FB, "torque"), "N*m"),
    "faults.drop_fraction": (0.0, 1.0, "1 (fraction of the frames)"),
    "fault.from_step": (0, 10 ** 12, "steps"),
    "fault.to_step": (0, 10 ** 12, "steps"),
    "fault.ticks": (1, 60, "ticks"),
    "faults.error_frames.at_step": (1, 10 ** 12, "steps"),
    "faults.error_frames.every_steps": (0, 10 ** 12, "steps"),
    "faults.error_frames.count": (1, 100, "frames"),
    "run.idle_timeout_s": (0.0, 1e6, "s"),
    "run.duration_s": (0.0, 1e6, "s"),
    "run.max_steps": (0, 10 ** 12, "steps"),
    "plant.args.payload_kg": (0.0, 40.0, "kg"),
    "plant.args.com_height": (0.5, 1.2, "m"),
    "plant.args.step_width": (0.12, 0.45, "m"),
    "plant.args.damping_kd": (0.0, 100.0, "N*m*s/rad"),
    "plant.args.gt_rate_hz": (0.1, 1000.0, "Hz"),
}
CHOICES = {"clock.mode": ("lockstep", "realtime"),
           "faults.error_frames.kind": ERROR_KINDS}


def _plant(d: Any, src: str) -> tuple[str, dict[str, Any]]:
    """(plant name, validated arguments) of the [plant] table."""
    if not isinstance(d, dict):
        raise ConfigError(f"{src}: [plant] must be a table")
    extra = sorted(set(d) - {"name", "factory", "args"})
    if extra:
        raise ConfigError(f"{src}: plant.{extra[0]}: unknown field (allowed: name, args)")
    if "name" in d and "factory" in d:
        raise ConfigError(f"{src}: [plant]: give name or (the old) factory, not both")
    if "factory" in d:
        targets = {pl.target: n for n, pl in PLANTS.items()}
        name = targets.get(d["factory"]) if isinstance(d["factory"], str) else None
        if name is None:
            raise ConfigError(f"{src}: plant.factory = {d['factory']!r}: not one of the project's "
                              f"plants; use name = one of {' | '.join(PLANTS)}")
    else:
        name = d.get("name", DEFAULT_PLANT)
    if name not in PLANTS:
        raise ConfigError(f"{src}: plant.name = {name!r} must be one of {' | '.join(PLANTS)}")
    args = d.get("args", {})
    if not isinstance(args, dict):
        raise ConfigError(f"{src}: plant.args must be a table")
    return name, plant_args(name, args, src)


def plant_args(name: str, args: dict[str, Any], src: str) -> dict[str, Any]:
    """``args`` checked against plant ``name``'s argument table (types, limits, URL)."""
    built = build(PLANTS[name].args, args, LIMITS, src, "plant.args.", defaults=True)
    out = {k: getattr(built, k) for k in args}
    if out.get("url"):
        check_lcm_url(out["url"], PLANT_URL_MAX_TTL, f"{src}: plant.args.url")
    return out


def _device_faults(lst: Any, src: str, where: str, cls: type,
                   labels: set[str]) -> tuple[DeviceFault, ...]:
    if not isinstance(lst, list):
        raise ConfigError(f"{src}: {where} must be an array of tables ([[{where}]])")
    out = []
    for i, d in enumerate(lst):
        w = f"{where}[{i}]"
        f = build(cls, d, LIMITS, src, w + ".", key="fault.", defaults=True)
        if f.device not in labels:
            raise ConfigError(f"{src}: {w}.device = {f.device!r} must be one of "
                              f"{', '.join(sorted(labels))}")
        if f.to_step is not None and f.to_step < f.from_step:
            raise ConfigError(f"{src}: {w}.to_step = {f.to_step} is before from_step = "
                              f"{f.from_step}")
        out.append(DeviceFault(f.device, Window(f.from_step, f.to_step), getattr(f, "ticks", 0)))
    return tuple(out)


def parse_sim_config(data: dict[str, Any], base_dir: Path, source: str = "<dict>",
                     buses: BusConfig | None = None) -> SimCanConfig:
    src = source
    allowed = {"buses", "plant", "clock", "noise", "latency", "driver", "faults", "run"}
    extra = sorted(set(data) - allowed)
    if extra:
        raise ConfigError(f"{src}: {extra[0]}: unknown field (allowed: {', '.join(sorted(allowed))})")
    if buses is None:
        if not isinstance(data.get("buses"), str) or not data["buses"]:
            raise ConfigError(f"{src}: buses: required path of the bus config (e.g. \"buses.toml\")")
        buses = load_bus_config(base_dir / data["buses"])
    plant, args = _plant(data.get("plant", {}), src)
    clock = build(ClockSpec, data.get("clock", {}), LIMITS, src, "clock.", choices=CHOICES,
                  defaults=True)
    faults_d = data.get("faults", {})
    if not isinstance(faults_d, dict):
        raise ConfigError(f"{src}: [faults] must be a table")
    lists = ("silence", "delay", "saturate", "error_frames")
    simple = build(FaultSpec, {k: v for k, v in faults_d.items() if k not in lists}, LIMITS, src,
                   "faults.", defaults=True)
    labels = {d.label for d in buses.devices}
    sensors = {x for x in labels if x.startswith("ft_") or x == "imu"}
    errs = faults_d.get("error_frames", [])
    if not isinstance(errs, list):
        raise ConfigError(f"{src}: faults.error_frames must be an array of tables")
    error_frames = []
    bus_names = [b.name for b in buses.buses]
    for i, e in enumerate(errs):
        w = f"faults.error_frames[{i}]"
        ef = build(ErrorFrameFault, e, LIMITS, src, w + ".", key="faults.error_frames.",
                   choices=CHOICES, defaults=True)
        if ef.bus not in bus_names:
            raise ConfigError(f"{src}: {w}.bus = {ef.bus!r} must be one of {', '.join(bus_names)}")
        error_frames.append(ef)
    faults = dataclasses.replace(
        simple,
        silence=_device_faults(faults_d.get("silence", []), src, "faults.silence", _WindowFault,
                               labels),
        delay=_device_faults(faults_d.get("delay", []), src, "faults.delay", _DelayFault, labels),
        saturate=_device_faults(faults_d.get("saturate", []), src, "faults.saturate",
                                _WindowFault, sensors),
        error_frames=tuple(error_frames))
    c = dataclasses.asdict(clock)
    emu = EmulatorConfig(
        clock=c.pop("mode"), **c,
        noise=build(NoiseSpec, data.get("noise", {}), LIMITS, src, "noise.", defaults=True),
        latency=build(LatencySpec, data.get("latency", {}), LIMITS, src, "latency.",
                      defaults=True),
        driver=build(DriverSpec, data.get("driver", {}), LIMITS, src, "driver.", defaults=True),
        faults=faults)
    run = build(RunSpec, data.get("run", {}), LIMITS, src, "run.", defaults=True)
    return SimCanConfig(buses, emu, plant, args, run, src)


def load_sim_config(path: str | Path) -> SimCanConfig:
    path = Path(path)
    return parse_sim_config(read_toml(path), path.parent, str(path))


def resolve_plant(name: str) -> Callable[..., Any]:
    """The factory of the project's plant ``name`` (imported here, not before)."""
    if name not in PLANTS:
        raise ConfigError(f"plant {name!r} must be one of {' | '.join(PLANTS)}")
    module, _, attr = PLANTS[name].target.partition(":")
    return getattr(importlib.import_module(module), attr)


def run(cfg: SimCanConfig, should_stop: Callable[[], bool] = lambda: False,
        out=None, factory: Callable[..., Any] | None = None) -> dict[str, Any]:
    """Build plant + emulator, serve until done; returns the emulator statistics.
    ``factory`` (in-process callers only, e.g. tests with a stand-in plant) replaces
    the configured plant's. ``out``: where the "ready" line goes (default stdout)."""
    out = out or sys.stdout
    plant = (factory or resolve_plant(cfg.plant))(**cfg.plant_args)
    emu = CanEmulator(plant, cfg.buses, cfg.emulator)
    if isinstance(getattr(plant, "on_reset", None), list):
        plant.on_reset.append(emu.plant_reset)   # a sim reset: the drivers see their joints jump
    from robot.multicast import confine_process_sockets
    # the buses and the plant's LCM exist now; the fake robot is local to its host (ttl 0,
    # hop limit 0): nothing may come in from another interface
    confined = confine_process_sockets(loopback_only=True)
    try:
        print(f"hil sim: ready clock={cfg.emulator.clock} rate={cfg.emulator.control_rate_hz:g}Hz "
              f"buses={','.join(b.name for b in cfg.buses.buses)} "
              f"multicast_all=off({confined} sockets)", file=out, flush=True)
        if cfg.emulator.clock == "lockstep":
            emu.run_lockstep(should_stop, cfg.run.idle_timeout_s, cfg.run.max_steps)
        else:
            stop = should_stop
            if cfg.run.max_steps:
                def stop() -> bool:  # noqa: E306
                    return should_stop() or emu.stats.steps >= cfg.run.max_steps
            emu.run_realtime(stop, cfg.run.duration_s)
    finally:
        emu.close()
    stats = dataclasses.asdict(emu.stats)
    # the emulated drivers as they ended (mode, latched fault): what the robot did
    stats["drivers"] = {name: {"mode": JointMode(m.mode).name, "fault": m.fault.name}
                        for name, m in emu.motors.items()}
    return stats


def main(argv: list[str] | None = None) -> int:
    ap = ArgParser(prog="hil sim", description="fake robot on the CAN buses (exit status: 0 "
                   "stopped, 1 error, 2 bad arguments or config, 130 interrupted)")
    ap.add_argument("--config", type=path_arg("file"), default=Path(__file__).resolve().parents[1]
                    / "config" / "sim_can.toml")
    ap.add_argument("--plant", choices=sorted(PLANTS), default=None, help="override plant.name")
    ap.add_argument("--max-steps", type=int_arg(0, 10 ** 12, "steps"), default=None)
    ap.add_argument("--idle-timeout", type=float_arg(0.0, 1e6, "s"), default=None, metavar="S")
    stopping = {"signal": None}

    def on_signal(signum: int, frame: Any) -> None:
        stopping["signal"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        args = ap.parse_args(argv)
        try:
            cfg = load_sim_config(args.config)
            run_spec = cfg.run
            if args.max_steps is not None:
                run_spec = dataclasses.replace(run_spec, max_steps=args.max_steps)
            if args.idle_timeout is not None:
                run_spec = dataclasses.replace(run_spec, idle_timeout_s=args.idle_timeout)
            plant = args.plant or cfg.plant
            cfg = dataclasses.replace(cfg, run=run_spec, plant=plant,
                                      plant_args=plant_args(plant, cfg.plant_args, cfg.source))
        except ConfigError as exc:
            print(f"hil sim: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        try:
            stats = run(cfg, lambda: stopping["signal"] is not None)
        except Exception as exc:  # noqa: BLE001 - reported, status 1 (the buses are closed)
            where = traceback.extract_tb(exc.__traceback__)[-1]
            print(f"hil sim: error: {type(exc).__name__}: {exc} (at "
                  f"{os.path.basename(where.filename)}:{where.lineno})", file=sys.stderr)
            return EXIT_ERROR
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    try:
        print(json.dumps(stats, separators=(",", ":")), flush=True)
    except BrokenPipeError:
        # whoever read our output is gone (a killed launcher): the stop itself was clean
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return EXIT_INTERRUPTED if stopping["signal"] == signal.SIGINT else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
