"""``hil sim --config FILE``: run the fake robot on the CAN buses.

Builds the plant (default ``sim_target.robot_sim:RobotSim``, imported lazily), wraps
it in ``CanEmulator`` and serves the buses until stopped (SIGINT/SIGTERM), idle
(lock-step: no frame for ``run.idle_timeout_s``), ``run.max_steps`` or
``run.duration_s`` (real time). Prints ``hil sim: ready`` once the buses are open
(a launcher waits for that line before the controller sends its first SYNC) and the
emulator statistics as one JSON object on the last line.

Config (``config/sim_can.toml``)::

    buses = "buses.toml"                 # relative to this file
    [plant]  factory = "module:callable", args = {...}
    [clock]  mode, control_rate_hz, physics_dt_s, sync_gather_ms,
             sync_guard_us, sync_hold_us, sync_spin_us, gc_every_s (real time)
    [noise] [latency] [driver]           # see sim_target.can_emulator
    [faults] drop_fraction, [[faults.silence]], [[faults.delay]],
             [[faults.saturate]], [[faults.error_frames]]
    [run]    idle_timeout_s, duration_s, max_steps
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from drivers.bus_config import BusConfig, ConfigError, load_bus_config, read_toml

from .can_emulator import (CanEmulator, DeviceFault, DriverSpec, EmulatorConfig,
                           ErrorFrameFault, FaultSpec, LatencySpec, NoiseSpec, Window)

DEFAULT_PLANT = "sim_target.robot_sim:RobotSim"


@dataclass(frozen=True)
class RunSpec:
    idle_timeout_s: float = 10.0   # lock-step: stop after this long without frames (0 = never)
    duration_s: float = 0.0        # real time: stop after this long (0 = until a signal)
    max_steps: int = 0             # stop after this many SYNC steps (0 = no limit)


@dataclass(frozen=True)
class SimCanConfig:
    buses: BusConfig
    emulator: EmulatorConfig
    plant_factory: str = DEFAULT_PLANT
    plant_args: dict[str, Any] = field(default_factory=dict)
    run: RunSpec = RunSpec()
    source: str = "<dict>"


_LIMITS: dict[str, tuple[float, float]] = {
    "control_rate_hz": (1.0, 10000.0), "physics_dt_s": (1e-5, 0.1),
    "sync_gather_ms": (0.1, 10000.0), "seed": (0, 2 ** 63 - 1),
    "sync_guard_us": (0.0, 100000.0), "sync_hold_us": (0.0, 100000.0),
    "sync_spin_us": (0.0, 100000.0), "gc_every_s": (0.0, 3600.0),
    "motor_ticks": (0, 60), "ft_ticks": (0, 60), "imu_ticks": (0, 60),
    "drop_fraction": (0.0, 1.0), "temperature_c": (-40.0, 200.0),
    "bus_voltage_v": (0.0, 255.0), "torque_limit_nm": (0.0, 10000.0),
    "idle_timeout_s": (0.0, 1e6), "duration_s": (0.0, 1e6), "max_steps": (0, 10 ** 12),
    "from_step": (0, 10 ** 12), "to_step": (0, 10 ** 12), "ticks": (1, 60),
    "at_step": (1, 10 ** 12), "every_steps": (0, 10 ** 12), "count": (1, 100),
}
_NON_NEGATIVE = {"q_rad", "qd_rad_s", "tau_nm", "force_n", "torque_nm", "force_bias_n",
                 "torque_bias_nm", "quat_rad", "gyro_rad_s", "accel_m_s2"}


def _value(v: Any, typ: str, src: str, name: str) -> Any:
    key = name.rsplit(".", 1)[-1]
    if typ == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{src}: {name} = {v!r}: must be a string")
        return v
    if typ == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"{src}: {name} = {v!r}: must be true or false")
        return v
    integer = typ.startswith("int")
    if isinstance(v, bool) or not (isinstance(v, int) if integer else isinstance(v, (int, float))):
        raise ConfigError(f"{src}: {name} = {v!r}: must be {'an integer' if integer else 'a number'}")
    if key in _NON_NEGATIVE and v < 0:
        raise ConfigError(f"{src}: {name} = {v!r}: must be >= 0")
    if key in _LIMITS:
        lo, hi = _LIMITS[key]
        if not lo <= v <= hi:
            raise ConfigError(f"{src}: {name} = {v!r}: must be in {lo:g}..{hi:g}")
    return v


def _table(d: Any, cls: type, src: str, where: str, rename: dict[str, str] | None = None,
           skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Validated keyword arguments of dataclass ``cls`` from TOML table ``d``."""
    if not isinstance(d, dict):
        raise ConfigError(f"{src}: [{where}] must be a table")
    rename = rename or {}
    fields = {rename.get(f.name, f.name): f for f in dataclasses.fields(cls)
              if f.name not in skip}
    extra = sorted(set(d) - set(fields))
    if extra:
        raise ConfigError(f"{src}: {where}.{extra[0]}: unknown field "
                          f"(allowed: {', '.join(sorted(fields))})")
    out = {}
    for key, value in d.items():
        f = fields[key]
        typ = str(f.type).split("|")[0].strip()
        out[f.name] = _value(value, typ, src, f"{where}.{key}")
    return out


def _device_faults(lst: Any, src: str, where: str, need_ticks: bool) -> tuple[DeviceFault, ...]:
    if not isinstance(lst, list):
        raise ConfigError(f"{src}: {where} must be an array of tables ([[{where}]])")
    out = []
    for i, d in enumerate(lst):
        w = f"{where}[{i}]"
        if not isinstance(d, dict) or not isinstance(d.get("device"), str):
            raise ConfigError(f"{src}: {w}.device: required string (joint, ft_left, ft_right, imu)")
        allowed = {"device", "from_step", "to_step"} | ({"ticks"} if need_ticks else set())
        extra = sorted(set(d) - allowed)
        if extra:
            raise ConfigError(f"{src}: {w}.{extra[0]}: unknown field (allowed: {', '.join(sorted(allowed))})")
        if need_ticks and "ticks" not in d:
            raise ConfigError(f"{src}: {w}.ticks: required (1..60)")
        win = Window(**{k: _value(d[k], "int", src, f"{w}.{k}") for k in ("from_step", "to_step")
                        if k in d})
        ticks = _value(d["ticks"], "int", src, f"{w}.ticks") if need_ticks else 0
        out.append(DeviceFault(d["device"], win, ticks))
    return tuple(out)


def parse_sim_config(data: dict[str, Any], base_dir: Path, source: str = "<dict>",
                     buses: BusConfig | None = None) -> SimCanConfig:
    src = source
    allowed = {"buses", "plant", "clock", "noise", "latency", "driver", "faults", "run"}
    extra = sorted(set(data) - allowed)
    if extra:
        raise ConfigError(f"{src}: {extra[0]}: unknown field (allowed: {', '.join(sorted(allowed))})")
    if buses is None:
        if not isinstance(data.get("buses"), str):
            raise ConfigError(f"{src}: buses: required path of the bus config (e.g. \"buses.toml\")")
        buses = load_bus_config(base_dir / data["buses"])
    plant = data.get("plant", {})
    if not isinstance(plant, dict) or set(plant) - {"factory", "args"}:
        raise ConfigError(f"{src}: [plant]: only factory = \"module:callable\" and args = {{...}}")
    factory = plant.get("factory", DEFAULT_PLANT)
    if not isinstance(factory, str) or ":" not in factory:
        raise ConfigError(f"{src}: plant.factory = {factory!r}: must be \"module:callable\"")
    args = plant.get("args", {})
    if not isinstance(args, dict):
        raise ConfigError(f"{src}: plant.args must be a table")
    clock = _table(data.get("clock", {}), EmulatorConfig, src, "clock", rename={"clock": "mode"},
                   skip=("noise", "latency", "faults", "driver"))
    if clock.get("clock", "lockstep") not in ("lockstep", "realtime"):
        raise ConfigError(f"{src}: clock.mode = {clock['clock']!r}: must be lockstep or realtime")
    faults_d = data.get("faults", {})
    if not isinstance(faults_d, dict):
        raise ConfigError(f"{src}: [faults] must be a table")
    simple = {k: v for k, v in faults_d.items()
              if k not in ("silence", "delay", "saturate", "error_frames")}
    faults_kw = _table(simple, FaultSpec, src, "faults",
                       skip=("silence", "delay", "saturate", "error_frames"))
    faults_kw["silence"] = _device_faults(faults_d.get("silence", []), src, "faults.silence", False)
    faults_kw["delay"] = _device_faults(faults_d.get("delay", []), src, "faults.delay", True)
    faults_kw["saturate"] = _device_faults(faults_d.get("saturate", []), src, "faults.saturate",
                                           False)
    errs = faults_d.get("error_frames", [])
    if not isinstance(errs, list):
        raise ConfigError(f"{src}: faults.error_frames must be an array of tables")
    faults_kw["error_frames"] = tuple(
        ErrorFrameFault(**_table(e, ErrorFrameFault, src, f"faults.error_frames[{i}]"))
        for i, e in enumerate(errs))
    emu = EmulatorConfig(
        **clock,
        noise=NoiseSpec(**_table(data.get("noise", {}), NoiseSpec, src, "noise")),
        latency=LatencySpec(**_table(data.get("latency", {}), LatencySpec, src, "latency")),
        driver=DriverSpec(**_table(data.get("driver", {}), DriverSpec, src, "driver")),
        faults=FaultSpec(**faults_kw))
    run = RunSpec(**_table(data.get("run", {}), RunSpec, src, "run"))
    return SimCanConfig(buses, emu, factory, dict(args), run, src)


def load_sim_config(path: str | Path) -> SimCanConfig:
    path = Path(path)
    return parse_sim_config(read_toml(path), path.parent, str(path))


def resolve_factory(spec: str) -> Callable[..., Any]:
    module, _, name = spec.partition(":")
    try:
        obj = importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(f"plant.factory = {spec!r}: cannot import {module}: {exc}") from None
    for part in name.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(f"plant.factory = {spec!r}: {module} has no {name}") from None
    return obj


def run(cfg: SimCanConfig, should_stop: Callable[[], bool] = lambda: False,
        out=sys.stdout) -> dict[str, Any]:
    """Build plant + emulator, serve until done; returns the emulator statistics."""
    plant = resolve_factory(cfg.plant_factory)(**cfg.plant_args)
    emu = CanEmulator(plant, cfg.buses, cfg.emulator)
    try:
        print(f"hil sim: ready clock={cfg.emulator.clock} rate={cfg.emulator.control_rate_hz:g}Hz "
              f"buses={','.join(b.name for b in cfg.buses.buses)}", file=out, flush=True)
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
    return dataclasses.asdict(emu.stats)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil sim", description="fake robot on the CAN buses")
    ap.add_argument("--config", type=Path, default=Path(__file__).resolve().parents[1]
                    / "config" / "sim_can.toml")
    ap.add_argument("--plant", default=None, help="override plant.factory (module:callable)")
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--idle-timeout", type=float, default=None, metavar="S")
    args = ap.parse_args(argv)
    try:
        cfg = load_sim_config(args.config)
        run_spec = cfg.run
        if args.max_steps is not None:
            run_spec = dataclasses.replace(run_spec, max_steps=args.max_steps)
        if args.idle_timeout is not None:
            run_spec = dataclasses.replace(run_spec, idle_timeout_s=args.idle_timeout)
        cfg = dataclasses.replace(cfg, run=run_spec,
                                  plant_factory=args.plant or cfg.plant_factory)
        resolve_factory(cfg.plant_factory)
    except ConfigError as exc:
        print(f"hil sim: {exc}", file=sys.stderr)
        return 2
    stopping = {"flag": False}

    def on_signal(signum: int, frame: Any) -> None:
        stopping["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stats = run(cfg, lambda: stopping["flag"])
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(json.dumps(stats, separators=(",", ":")), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
