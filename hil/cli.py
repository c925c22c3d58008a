"""`hil` command line: scenarios, identification, and the HIL processes and tools.

Bad arguments exit with status 2 and a message naming the option and its limit;
a scenario exits 0 whether or not the robot survived.
"""
from __future__ import annotations

import argparse
import json
import sys

from robot.options import IMAGE_SUFFIXES, ArgParser, float_arg, float_list_arg, int_arg, out_path_arg, path_arg

from .cli_vocabulary import add_push_options, version
# static bounds of the scenario options; the controller config's own limits (e.g.
# adjust.max_step_length) are checked again when the scenario starts
STEP_LENGTH_M = 0.6           # the largest adjust.max_step_length a config may have
IMPULSE = float_arg(0.0, 200.0, "Ns", lo_open=True)
PUSH_DURATION = float_arg(0.0, 1.0, "s", lo_open=True)


def _transport(p: argparse.ArgumentParser) -> None:
    p.add_argument("--transport", choices=["direct", "can"], default="direct",
                   help="direct: MuJoCo in-process; can: hil sim + hil controller as separate processes "
                        "over CAN and LCM in a private network namespace (lock-step)")


def _common(p: argparse.ArgumentParser) -> None:
    # None: 0 in direct mode; over CAN the fake robot's own noise (config/sim_can.toml)
    p.add_argument("--seed", type=int_arg(0, 2 ** 32 - 1), default=None,
                   help="seed of the sensor noise (default 0; over CAN: the fake robot's noise.seed)")
    p.add_argument("--payload-kg", type=float_arg(0.0, 40.0, "kg"), default=0.0,
                   help="extra mass on the upper body, unknown to the controller (0-40 kg)")
    p.add_argument("--noise-scale", type=float_arg(0.0, 10.0), default=None,
                   help="multiplies direct mode's sensor noise (0 = ideal sensors, at most 10; default "
                        "0; over CAN: the fake robot's configured noise)")
    from .bench_cli import latency_option
    latency_option(p)
    p.add_argument("--plot", metavar="FILE.png", type=out_path_arg(IMAGE_SUFFIXES))
    p.add_argument("--log", metavar="FILE.lcmlog", type=out_path_arg(".lcmlog"),
                   help="write the run as the HIL's LCM log (telemetry, ground truth, pushes), "
                        "for hil plot / hil export (direct mode)")
    p.add_argument("--config", metavar="CONTROLLER.toml", type=path_arg("file"),
                   help="controller configuration")
    p.add_argument("--json", action="store_true", help="last stdout line is one JSON object")


def _ablation(p: argparse.ArgumentParser) -> None:
    from .scenarios import ABLATIONS
    p.add_argument("--ablation", choices=ABLATIONS, default="none")


def build_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog="hil", description="Capture-point HIL walking controller")
    ap.add_argument("--version", action="version", version=version())
    sub = ap.add_subparsers(dest="cmd", required=True)

    sc = sub.add_parser("scenario", help="run a scenario (direct mode; walk and push also --transport can)"
                        ).add_subparsers(dest="scenario", required=True)
    s = sc.add_parser("stand")
    s.add_argument("--duration", type=float_arg(0.1, 600.0, "s"), default=10.0, help="how long to stand (s)")
    add_push_options(s, float_arg(0.0, 200.0, "Ns"), impulse_default=0.0, direction_default="forward",
                     duration_type=PUSH_DURATION, impulse_help="0 = no push")
    _common(s)
    w = sc.add_parser("walk")
    w.add_argument("--steps", type=int_arg(1, 1000), required=True)
    w.add_argument("--step-length", type=float_arg(-STEP_LENGTH_M, STEP_LENGTH_M, "m"), default=0.0)
    w.add_argument("--step-width", type=float_arg(0.1, 0.7, "m"), default=None)
    w.add_argument("--step-time", type=float_arg(0.2, 3.0, "s"), default=None)
    _transport(w)
    _common(w)
    pu = sc.add_parser("push")
    add_push_options(pu, IMPULSE, duration_type=PUSH_DURATION)
    pu.add_argument("--phase", type=float_arg(0.0, 1.0), default=0.5,
                    help="fraction of the single support at which the push starts")
    pu.add_argument("--inward", action="store_true")
    pu.add_argument("--steps", type=int_arg(6, 200), default=12)
    _ablation(pu)
    _transport(pu)
    _common(pu)
    te = sc.add_parser("terrain")
    te.add_argument("--block-height", type=float_arg(0.0, 0.1, "m", lo_open=True), required=True)
    te.add_argument("--steps", type=int_arg(1, 1000), required=True)
    te.add_argument("--step-length", type=float_arg(-STEP_LENGTH_M, STEP_LENGTH_M, "m"), default=0.15)
    _ablation(te)
    _common(te)
    # blind terrain (sim_target.terrain.blind_terrain): the controller is not told about it
    sd = sc.add_parser("step-down", help="walk straight ahead off an unexpected step-down")
    sd.add_argument("--height", type=float_arg(0.0, 0.3, "m", lo_open=True), required=True)
    ho = sc.add_parser("hole", help="walk straight ahead over an unexpected 10 cm gap")
    for p in (sd, ho):
        p.add_argument("--steps", type=int_arg(1, 1000), default=10)
        p.add_argument("--step-length", type=float_arg(0.0, STEP_LENGTH_M, "m"), default=0.15)
        _ablation(p)
        _common(p)

    idf = sub.add_parser("identify", help="system identification").add_subparsers(dest="what", required=True)
    cm = idf.add_parser("com-model", help="fit eq. 8 to a sinusoidal COM excitation")
    cm.add_argument("--amplitude", type=float_arg(0.001, 0.05, "m"), default=0.01)
    cm.add_argument("--freqs", type=float_list_arg(0.05, 10.0, "Hz", max_len=50),
                    default=[0.3, 0.5, 0.8, 1.0, 1.3, 1.7, 2.2, 3.0])
    cm.add_argument("--json", action="store_true")

    for name, helptext in (("bus-load", "CAN bus load per bus"), ("sim", "fake robot on the CAN bus"),
                           ("controller", "the fixed-rate controller process"), ("cmd", "one-shot operator command"),
                           ("console", "interactive operator console"), ("spy", "lcm-spy with the project types"),
                           ("log", "record an LCM log"), ("plot", "Fig. 8 plot from an LCM log"),
                           ("netns", "run a command in a private network namespace"),
                           ("run", "end-to-end HIL run: hil sim + hil controller over CAN and LCM"),
                           ("export", "tables (CSV, Parquet) of an LCM log, units in the header"),
                           ("buses", "each CAN bus's interface, devices and the command to record it"),
                           ("doctor", "preflight checks of the robot PC (PASS/FAIL with the fix)"),
                           ("device", "one device at a time: list, query, clear, mode off|damping, tare"),
                           ("check-signs", "confirm joint signs, F/T axes and the IMU frame on the "
                            "gantry (moved by hand)"),
                           ("bench", "push-recovery envelope vs the LIP capturability bound "
                            "(sweeps, local or Dask)")):
        pp = sub.add_parser(name, help=helptext, add_help=False)
        pp.add_argument("args", nargs=argparse.REMAINDER)
    return ap


PASSTHROUGH = ("bus-load", "sim", "controller", "cmd", "console", "spy", "log", "plot", "netns", "run",
               "export", "buses", "doctor", "device", "check-signs", "bench")
# subcommands whose module may be missing from an installation: (module, its main)
OPTIONAL = {"export": ("hil.export", "main"), "buses": ("hil.buses_cli", "main"),
            "doctor": ("hil.doctor", "main"), "device": ("hil.device_cli", "main"),
            "check-signs": ("hil.check_signs", "main"), "bench": ("hil.bench_cli", "main")}


def _optional_main(cmd: str):
    """The main of an optional subcommand's module; None if that module is missing (an
    import error inside the module is its own bug and propagates)."""
    import importlib
    module, name = OPTIONAL[cmd]
    try:
        return getattr(importlib.import_module(module), name)
    except ModuleNotFoundError as e:
        if e.name != module:
            raise
        return None


def _passthrough(cmd: str, args: list[str]) -> int:
    if cmd in OPTIONAL:
        main = _optional_main(cmd)
        if main is None:
            print(f"hil: error: hil {cmd} is not installed in this version", file=sys.stderr)
            return 2
    elif cmd == "bus-load":
        from drivers.bus_load import main
    elif cmd == "sim":
        from sim_target.hil_sim import main
    elif cmd == "controller":
        from hil.controller_process import main
    elif cmd == "cmd":
        from hil.operator_cmd import cmd_main as main
    elif cmd == "console":
        from hil.console import console_main as main
    elif cmd == "spy":
        from hil.monitoring import spy_main as main
    elif cmd == "log":
        from hil.monitoring import log_main as main
    elif cmd == "plot":
        from hil.plot import main
    elif cmd == "netns":
        from hil.netns import main
    elif cmd == "run":
        from hil.hil_run import main
    else:  # pragma: no cover
        raise SystemExit(f"unknown command {cmd}")
    return int(main(args) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in PASSTHROUGH:
        # these tools own their options (argparse.REMAINDER cannot pass a leading --opt)
        return _passthrough(argv[0], argv[1:])
    ap = build_parser()
    a = ap.parse_args(argv)
    if hasattr(a, "args"):
        return _passthrough(a.cmd, a.args)
    try:
        if a.cmd == "scenario":
            return _scenario(a)
        if a.cmd == "identify":
            from .identify import identify_com_model
            res = identify_com_model(a.amplitude, a.freqs)
            print(res.report())
            if a.json:
                print(json.dumps(res.to_json()))
            return 0
    except ValueError as e:
        print(f"hil: error: {e}", file=sys.stderr)
        return 2
    return 2


def _scenario_over_can(a) -> int:
    """Run a walk or push scenario end to end over CAN (hil.hil_run, lock-step) and
    report it in the scenario JSON format."""
    import subprocess
    from .controller_config import load_controller_params
    p = load_controller_params(a.config)
    unsupported = [o for o, v in (("--payload-kg", a.payload_kg), ("--config", a.config), ("--log", a.log),
                                   ("--step-width", getattr(a, "step_width", None)),
                                   ("--step-time", getattr(a, "step_time", None)), ("--inward", getattr(a, "inward", False)),
                                   ("--latency-ticks", a.latency_ticks)) if v]
    if getattr(a, "ablation", "none") != "none":
        unsupported.append("--ablation")
    if unsupported:
        print(f"hil: error: {', '.join(unsupported)} not available with --transport can "
              "(the fake robot's configuration is config/sim_can.toml)", file=sys.stderr)
        return 2
    argv = [sys.executable, "-m", "hil.hil_run", "--clock", "lockstep", "--json", "--quiet",
            "--plot", str(a.plot or "")]
    for opt, v in (("--noise-scale", a.noise_scale), ("--seed", a.seed)):
        if v is not None:
            argv += [opt, str(v)]
    if a.scenario == "walk":
        if not 1 <= a.steps <= 200:
            print(f"hil: error: --steps: must be in [1, 200] over CAN, got {a.steps}", file=sys.stderr)
            return 2
        argv += ["--steps", str(a.steps), "--step-length", str(a.step_length), "--impulse", "0"]
    else:
        from .scenarios import _check_push
        try:
            _check_push(a.impulse, a.direction, a.push_duration)
        except ValueError as e:
            print(f"hil: error: {e}", file=sys.stderr)
            return 2
        ssp = p.gait.step_time - p.gait.dsp_time
        argv += ["--steps", str(a.steps), "--impulse", str(a.impulse), "--direction", a.direction,
                 "--push-duration", str(a.push_duration), "--push-after-steps", "4",
                 "--push-swing-delay", f"{a.phase * ssp:.4f}"]
    import signal
    from .netns import die_with_parent
    # hil run stops its own children on SIGTERM: none outlives this process
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=900,
                          preexec_fn=die_with_parent(signal.SIGTERM))
    lines = proc.stdout.strip().splitlines()
    try:
        r = json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        print(proc.stdout + proc.stderr, file=sys.stderr)
        print("hil: error: the CAN run did not produce a result", file=sys.stderr)
        return 1
    if not r.get("ok", False):
        print(f"hil: error: CAN run failed: {r.get('error')}", file=sys.stderr)
        return 1
    d = {"scenario": a.scenario, "transport": "can", "survived": bool(r["survived"]),
         "fall_time_s": r.get("fall_time_s"), "sim_time_s": r.get("sim_time_s"),
         "steps_completed": r.get("steps_completed"), "distance_m": r.get("distance_m"),
         "max_cp_error_m": r.get("max_cp_error_m"), "wall_time_s": r.get("wall_time_s"),
         "max_delta_xi_eos_m": r.get("max_delta_xi_eos_m"), "fault_reason": r.get("fault_reason"),
         "loop": r.get("loop")}
    if a.scenario == "push":
        d.update({"impulse_ns": a.impulse, "direction": a.direction, "phase": a.phase, "inward": False,
                  "ablation": "none", "pushed": bool(r.get("sim_commands")),
                  "max_delta_t_s": r.get("max_delta_t_s"), "steps_to_recover": r.get("steps_to_recover"),
                  "czmp_saturated_s": r.get("czmp_saturated_s")})
    print(f"{a.scenario} over CAN: {'survived' if d['survived'] else 'FELL'}; steps {d['steps_completed']}, "
          f"max CP error {d['max_cp_error_m']} m, wall {d['wall_time_s']} s")
    if a.json:
        print(json.dumps(d))
    return 0


def _scenario(a) -> int:
    if getattr(a, "transport", "direct") == "can":
        return _scenario_over_can(a)
    from . import scenarios as S
    opts = S.ScenarioOptions(seed=a.seed or 0, payload_kg=a.payload_kg, noise_scale=a.noise_scale or 0.0,
                             plot=a.plot, config=a.config, ablation=getattr(a, "ablation", "none"), log=a.log,
                             latency_ticks=a.latency_ticks)
    if a.scenario == "stand":
        res = S.run_stand(a.duration, a.impulse, a.direction, a.push_duration, opts)
    elif a.scenario == "walk":
        res = S.run_walk(a.steps, a.step_length, a.step_width, a.step_time, opts)
    elif a.scenario == "push":
        res = S.run_push(a.direction, a.impulse, a.push_duration, a.phase, a.inward, a.steps, opts)
    elif a.scenario in ("step-down", "hole"):
        res = S.run_blind(a.scenario, getattr(a, "height", 0.0), a.steps, a.step_length, opts)
    else:
        res = S.run_terrain(a.block_height, a.steps, a.step_length, opts)
    d = res.to_json()
    word = "survived" if res.survived else f"FELL ({res.reason})"
    print(f"{res.scenario}: {word}; steps {res.steps_completed}, distance {res.distance_m:.2f} m, "
          f"max CP error {res.max_cp_error_m:.3f} m, sim {res.sim_time_s:.1f} s in {res.wall_time_s:.1f} s wall")
    if a.plot:
        print(f"plot written to {a.plot}")
    if a.log:
        print(f"LCM log written to {a.log}")
    if a.json:
        print(json.dumps(d))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
