"""The fake robot's configuration (``config/sim_can.toml``), typed and strict, loaded by
``robot.config`` (``build`` / ``read_toml``) like every config file of the project::

    buses = "buses.toml"                 # relative to this file
    [plant]  name = "robot_sim" | "bridged_robot_sim", args = {...}
    [clock]  mode, control_rate_hz, physics_dt_s, sync_gather_ms,
             sync_guard_us, sync_hold_us, sync_spin_us, gc_every_s (real time)
    [noise]  seed, scale, and the figures of sim_target.sensor_model.NoiseParams
    [latency] [driver]                   # sim_target.emulator_config, sim_target.devices
    [faults] drop_fraction, [[faults.silence]], [[faults.delay]],
             [[faults.saturate]], [[faults.error_frames]]
    [run]    idle_timeout_s, duration_s, max_steps

Every table is a dataclass; a field a table leaves out takes the dataclass default
(a noise figure left out is 0: that channel exact). Every number has its limits and
unit in ``LIMITS`` (NaN and infinities refused), every string its choices in
``CHOICES``; unknown keys are refused. ``plant.args`` are checked against the chosen
plant's argument dataclass (``PLANTS``). The old ``factory = "module:callable"`` form
is accepted only for the project's plants (their ``PLANTS`` targets): nothing else is
ever imported. Every error is ``robot.config.ConfigError`` naming the file, the
field, the value and the limit.
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from drivers.bus_config import BusConfig, load_bus_config
from drivers.errors import ERROR_KINDS
from drivers.protocol import MOTOR_FB, MOTOR_STATUS
from robot.config import ConfigError, build, check_lcm_url, read_toml

from .devices import DriverSpec
from .emulator_config import EmulatorConfig, LatencySpec
from .faults import DeviceFault, ErrorFrameFault, FaultSpec, Window
from .sensor_model import EXACT, NoiseParams, SensorNoise

NOISE_SCALE_MAX = 10.0      # as direct mode's --noise-scale
SEED_MAX = 2 ** 63 - 1      # numpy's seeds are any non-negative integer; TOML's are int64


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
    # opt-in, for hil check-signs: "check-signs" plays sim_target.gantry_script while on the
    # gantry; gantry_miswire negates channels (robot.sign_check.MISWIRABLE) as miswired
    gantry_script: str = ""
    gantry_miswire: tuple[str, ...] = ()


@dataclass(frozen=True)
class ProjectPlant:
    target: str                   # module:callable, imported only when the plant is built
    args: type                    # dataclass of the arguments a config may give


PLANTS: dict[str, ProjectPlant] = {
    "robot_sim": ProjectPlant("sim_target.robot_sim:RobotSim", RobotSimArgs),
    "bridged_robot_sim": ProjectPlant("sim_target.lcm_sim_bridge:bridged_robot_sim",
                                      BridgedRobotSimArgs),
}
DEFAULT_PLANT = "robot_sim"
# the bridge publishes ground truth on this URL: like every project URL, ttl 0
PLANT_URL_MAX_TTL = 0


@dataclass(frozen=True)
class PlantTable:
    """[plant] without its ``args`` (whose fields depend on the plant)."""

    name: str = DEFAULT_PLANT
    factory: str = ""             # the old form: the ``PLANTS`` target of a project plant


# ------------------------------------------------------------------ tables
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
class NoiseRun:
    """[noise] besides the figures: the seed of every random stream of the fake robot
    (noise, F/T biases, frame drops) and the scale of the figures."""

    seed: int = 0
    scale: float = 1.0


@dataclass(frozen=True)
class WindowFault:
    device: str
    from_step: int = 0
    to_step: int | None = None


@dataclass(frozen=True)
class DelayFault:
    device: str
    ticks: int
    from_step: int = 0
    to_step: int | None = None


@dataclass(frozen=True)
class FaultsTable:
    """[faults] without its arrays of tables."""

    drop_fraction: float = 0.0


FAULT_LISTS = ("silence", "delay", "saturate", "error_frames")


@dataclass(frozen=True)
class SimCanConfig:
    buses: BusConfig
    emulator: EmulatorConfig
    plant: str = DEFAULT_PLANT
    plant_args: dict[str, Any] = field(default_factory=dict)
    run: RunSpec = RunSpec()
    source: str = "<dict>"


def _fb(frame, name: str) -> float:
    return next(f for f in frame.fields if f.name == name).maximum


# Every number of sim_can.toml: (lo, hi, unit). Noise figures are standard deviations.
LIMITS: dict[str, tuple] = {
    "clock.control_rate_hz": (1.0, 10000.0, "Hz"),
    "clock.physics_dt_s": (1e-5, 0.1, "s"),
    "clock.sync_gather_ms": (0.1, 10000.0, "ms"),
    "clock.sync_guard_us": (0.0, 100000.0, "us"),
    "clock.sync_hold_us": (0.0, 100000.0, "us"),
    "clock.sync_spin_us": (0.0, 100000.0, "us"),
    "clock.gc_every_s": (0.0, 3600.0, "s"),
    "noise.seed": (0, SEED_MAX, "(seed)"),
    "noise.scale": (0.0, NOISE_SCALE_MAX, "1 (times every figure)"),
    "noise.encoder_resolution_rad": (0.0, 0.1, "rad (0: exact, plus q_rad)"),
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
           "plant.name": tuple(PLANTS),
           "plant.args.gantry_script": ("", "check-signs"),
           "faults.error_frames.kind": ERROR_KINDS}
TOP_LEVEL = ("buses", "plant", "clock", "noise", "latency", "driver", "faults", "run")


# ------------------------------------------------------------------ parsing
def _table(data: dict, name: str, src: str) -> dict:
    d = data.get(name, {})
    if not isinstance(d, dict):
        raise ConfigError(f"{src}: [{name}] must be a table")
    return d


def _plant(d: dict, src: str) -> tuple[str, dict[str, Any]]:
    """(plant name, validated arguments) of the [plant] table."""
    args = d.get("args", {})
    if not isinstance(args, dict):
        raise ConfigError(f"{src}: plant.args must be a table")
    if "name" in d and "factory" in d:
        raise ConfigError(f"{src}: [plant]: give name or (the old) factory, not both")
    if "factory" in d:
        targets = {pl.target: n for n, pl in PLANTS.items()}
        name = targets.get(d["factory"]) if isinstance(d["factory"], str) else None
        if name is None:
            raise ConfigError(f"{src}: plant.factory = {d['factory']!r}: not one of the project's "
                              f"plants; use name = one of {' | '.join(PLANTS)}")
        d = {"name": name}
    table = build(PlantTable, {k: v for k, v in d.items() if k != "args"}, LIMITS, src,
                  "plant.", choices=CHOICES, defaults=True)
    return table.name, plant_args(table.name, args, src)


def plant_args(name: str, args: dict[str, Any], src: str) -> dict[str, Any]:
    """``args`` checked against plant ``name``'s argument table (types, limits, URL)."""
    built = build(PLANTS[name].args, args, LIMITS, src, "plant.args.", choices=CHOICES,
                  defaults=True)
    # a list stays a list (TOML's form): hil sim checks the arguments it was given again
    out = {k: list(v) if isinstance(v, tuple) else v
           for k, v in ((k, getattr(built, k)) for k in args)}
    if out.get("url"):
        check_lcm_url(out["url"], PLANT_URL_MAX_TTL, f"{src}: plant.args.url")
    _check_gantry_script(built, src)
    return out


def _check_gantry_script(built: Any, src: str) -> None:
    """The gantry script plays only on the gantry; miswired channels must exist."""
    if getattr(built, "gantry_script", "") and not built.gantry:
        raise ConfigError(f"{src}: plant.args.gantry_script = {built.gantry_script!r} needs "
                          "gantry = true (the script moves the robot only while it hangs)")
    wired = getattr(built, "gantry_miswire", ())
    if wired:
        from .gantry_script import check_miswire
        try:
            check_miswire(wired)
        except ValueError as e:
            raise ConfigError(f"{src}: plant.args.gantry_miswire: {e}") from None
        if len(set(wired)) != len(wired):
            raise ConfigError(f"{src}: plant.args.gantry_miswire: a channel is listed twice")


def noise_table(d: dict, src: str) -> SensorNoise:
    """The [noise] table: seed, scale and the figures (a figure not given is 0)."""
    run_keys = {f.name for f in dataclasses.fields(NoiseRun)}
    figures = {f.name for f in dataclasses.fields(NoiseParams)}
    unknown = sorted(set(d) - run_keys - figures)
    if unknown:
        raise ConfigError(f"{src}: unknown field(s) {', '.join('noise.' + u for u in unknown)}"
                          f" (allowed: {', '.join(sorted(run_keys | figures))})")
    run = build(NoiseRun, {k: v for k, v in d.items() if k in run_keys}, LIMITS, src,
                "noise.", defaults=True)
    given = {k: v for k, v in d.items() if k in figures}
    try:
        fig = build(NoiseParams, {**dataclasses.asdict(EXACT), **given}, LIMITS, src, "noise.")
    except ConfigError:
        raise
    except ValueError as e:        # NoiseParams' own check: q_rad with a quantised encoder
        raise ConfigError(f"{src}: noise: {e}") from None
    return SensorNoise(fig, run.scale, run.seed)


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


def _faults(d: dict, src: str, buses: BusConfig) -> FaultSpec:
    simple = build(FaultsTable, {k: v for k, v in d.items() if k not in FAULT_LISTS}, LIMITS,
                   src, "faults.", defaults=True)
    labels = {x.label for x in buses.devices}
    sensors = {x for x in labels if x.startswith("ft_") or x == "imu"}
    errs = d.get("error_frames", [])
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
    return FaultSpec(
        drop_fraction=simple.drop_fraction,
        silence=_device_faults(d.get("silence", []), src, "faults.silence", WindowFault, labels),
        delay=_device_faults(d.get("delay", []), src, "faults.delay", DelayFault, labels),
        saturate=_device_faults(d.get("saturate", []), src, "faults.saturate", WindowFault,
                                sensors),
        error_frames=tuple(error_frames))


def parse_sim_config(data: dict[str, Any], base_dir: Path, source: str = "<dict>",
                     buses: BusConfig | None = None) -> SimCanConfig:
    """The ``SimCanConfig`` of a parsed sim config; ``buses`` replaces its bus config
    (tests on virtual buses)."""
    src = source
    extra = sorted(set(data) - set(TOP_LEVEL))
    if extra:
        raise ConfigError(f"{src}: {extra[0]}: unknown field (allowed: {', '.join(sorted(TOP_LEVEL))})")
    if buses is None:
        if not isinstance(data.get("buses"), str) or not data["buses"]:
            raise ConfigError(f"{src}: buses: required path of the bus config (e.g. \"buses.toml\")")
        buses = load_bus_config(base_dir / data["buses"])
    plant, args = _plant(_table(data, "plant", src), src)
    clock = build(ClockSpec, _table(data, "clock", src), LIMITS, src, "clock.", choices=CHOICES,
                  defaults=True)
    c = dataclasses.asdict(clock)
    emu = EmulatorConfig(
        clock=c.pop("mode"), **c,
        noise=noise_table(_table(data, "noise", src), src),
        latency=build(LatencySpec, _table(data, "latency", src), LIMITS, src, "latency.",
                      defaults=True),
        driver=build(DriverSpec, _table(data, "driver", src), LIMITS, src, "driver.",
                     defaults=True),
        faults=_faults(_table(data, "faults", src), src, buses))
    run = build(RunSpec, _table(data, "run", src), LIMITS, src, "run.", defaults=True)
    return SimCanConfig(buses, emu, plant, args, run, src)


def load_sim_config(path: str | Path, buses: BusConfig | str | Path | None = None
                    ) -> SimCanConfig:
    """The sim config at ``path``; ``buses`` (a bus config or its file, e.g. ``hil sim
    --buses``) replaces the file's ``buses``."""
    path = Path(path)
    if buses is not None and not isinstance(buses, BusConfig):
        buses = load_bus_config(buses)
    return parse_sim_config(read_toml(path), path.parent, str(path), buses)


def with_noise(cfg: SimCanConfig, scale: float | None, seed: int | None) -> SimCanConfig:
    """``cfg`` with direct mode's sensor model: ``scale`` (not None) times the figures
    of ``NoiseParams()`` instead of the config's, and/or the seed ``seed``."""
    n = cfg.emulator.noise
    if scale is not None:
        n = SensorNoise(NoiseParams(), scale, n.seed)
    if seed is not None:
        n = dataclasses.replace(n, seed=seed)
    return dataclasses.replace(cfg, emulator=dataclasses.replace(cfg.emulator, noise=n))


def resolve_plant(name: str) -> Callable[..., Any]:
    """The factory of the project's plant ``name`` (imported here, not before)."""
    if name not in PLANTS:
        raise ConfigError(f"plant {name!r} must be one of {' | '.join(PLANTS)}")
    module, _, attr = PLANTS[name].target.partition(":")
    return getattr(importlib.import_module(module), attr)
