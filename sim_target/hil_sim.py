"""``hil sim --config FILE``: run the fake robot on the CAN buses.

Builds the plant named by ``plant.name`` (one of the project's own plants,
``sim_target.sim_config.PLANTS``; imported lazily), wraps it in ``CanEmulator`` and
serves the buses until stopped (SIGINT/SIGTERM), idle (lock-step: no frame for
``run.idle_timeout_s``), ``run.max_steps`` or ``run.duration_s`` (real time). Prints
``hil sim: ready`` once the buses are open (a launcher waits for that line before the
controller sends its first SYNC) and the emulator statistics as one JSON object on the
last line. The configuration and its limits: ``sim_target.sim_config``.

Options besides the config: ``--buses FILE`` replaces the config's ``buses`` (the
same robot on another bus layout, e.g. config/buses_fd_grouped.toml); ``--plant``,
``--max-steps``, ``--idle-timeout`` override the config's; ``--noise-scale X``
replaces the config's [noise] figures by direct mode's sensor model
(``sim_target.sensor_model.NoiseParams()``) times X, and ``--seed N`` the config's
``noise.seed``: with both, a CAN run has the sensor noise of
``hil scenario --noise-scale X --seed N`` in direct mode (the same random stream,
then the codec's quantisation and the configured latency).

Exit status: 0 clean stop (idle, max steps, duration, or SIGTERM: a requested stop),
1 error while running (the message names it), 2 bad arguments or configuration
(nothing started), 130 interrupted (SIGINT). 3 (FAULT) is not used: the fake robot
has no FAULT state of its own -- its drivers' latched faults are reported on the
bus, and the controller exits 3.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import traceback
from pathlib import Path
from typing import Any, Callable

from drivers.bus_config import load_bus_config
from robot.config import ConfigError
from robot.options import ArgParser, float_arg, int_arg, path_arg, text_arg
from robot.types import JointMode

from .can_emulator import CanEmulator
from .sim_config import (NOISE_SCALE_MAX, PLANTS, SimCanConfig, load_sim_config, plant_args,
                         resolve_plant, with_noise)

__all__ = ["main", "run", "EXIT_OK", "EXIT_ERROR", "EXIT_USAGE", "EXIT_INTERRUPTED",
           "ConfigError", "PLANTS", "load_sim_config", "resolve_plant", "plant_args"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
SEED_OPTION_MAX = 2 ** 32 - 1     # as direct mode's --seed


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
            max_steps = cfg.run.max_steps

            def stop() -> bool:
                return should_stop() or bool(max_steps) and emu.stats.steps >= max_steps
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
    ap.add_argument("--buses", type=path_arg("file"), default=None, metavar="FILE",
                    help="bus config of the fake robot (overrides the config's buses, e.g. "
                         "config/buses_fd_grouped.toml's grouped layout)")
    ap.add_argument("--plant", choices=sorted(PLANTS), default=None, help="override plant.name")
    ap.add_argument("--max-steps", type=int_arg(0, 10 ** 12, "steps"), default=None)
    ap.add_argument("--idle-timeout", type=float_arg(0.0, 1e6, "s"), default=None, metavar="S")
    ap.add_argument("--noise-scale", type=float_arg(0.0, NOISE_SCALE_MAX), default=None,
                    metavar="X", help="direct mode's sensor noise (sim_target.sensor_model."
                    "NoiseParams) times X instead of the config's [noise] figures (0 = ideal "
                    "sensors; default: the config's)")
    ap.add_argument("--seed", type=int_arg(0, SEED_OPTION_MAX), default=None, metavar="N",
                    help="seed of the noise, F/T biases and frame drops (default: noise.seed)")
    ap.add_argument("--gantry-script", choices=["check-signs"], default=None,
                    help="the fake robot hangs on its gantry and plays this scripted motion "
                         "(what an operator does by hand for hil check-signs); implies "
                         "--plant bridged_robot_sim")
    ap.add_argument("--gantry-miswire", type=text_arg(2000), default=None, metavar="CHANNELS",
                    help="with --gantry-script: invert these channels' readings, as on a "
                         "miswired robot (comma list, e.g. l_knee,ft_left.fx,imu.gyro_y)")
    stopping = {"signal": None}

    def on_signal(signum: int, frame: Any) -> None:
        stopping["signal"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        args = ap.parse_args(argv)
        try:
            buses = None
            if args.buses is not None:
                try:
                    buses = load_bus_config(args.buses)
                except ConfigError as exc:
                    raise ConfigError(f"--buses: {exc}") from None
            cfg = load_sim_config(args.config, buses)
            run_spec = cfg.run
            if args.max_steps is not None:
                run_spec = dataclasses.replace(run_spec, max_steps=args.max_steps)
            if args.idle_timeout is not None:
                run_spec = dataclasses.replace(run_spec, idle_timeout_s=args.idle_timeout)
            plant = args.plant or cfg.plant
            pargs, src = cfg.plant_args, cfg.source
            if args.gantry_miswire is not None and args.gantry_script is None:
                ap.error("--gantry-miswire: only with --gantry-script")
            if args.gantry_script is not None:
                if args.plant not in (None, "bridged_robot_sim"):
                    ap.error(f"--gantry-script: needs --plant bridged_robot_sim, got {args.plant}")
                pargs = dict(pargs) if plant == "bridged_robot_sim" else {}
                plant = "bridged_robot_sim"
                pargs.update(gantry=True, gantry_script=args.gantry_script)
                if args.gantry_miswire is not None:
                    pargs["gantry_miswire"] = [c.strip() for c in args.gantry_miswire.split(",")
                                               if c.strip()]
                src = "--gantry-script/--gantry-miswire"
            cfg = dataclasses.replace(cfg, run=run_spec, plant=plant,
                                      plant_args=plant_args(plant, pargs, src))
            cfg = with_noise(cfg, args.noise_scale, args.seed)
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
