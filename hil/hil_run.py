"""End-to-end HIL run: the fake robot and the controller as separate processes,
talking only CAN (udp_multicast, hop_limit 0) and LCM (udpm, ttl=0), inside a
private network namespace (``hil netns``; re-executed there automatically).

    hil run [--clock lockstep|realtime] [--steps N] [--impulse NS] [--direction left]
            [--push-when walk|stand] [--commands script|lcm] [--lcm-url URL]
            [--plot FILE.png] [--buses FILE] [--json]

Sequence: stand -> walk in place -> a lateral push (30 Ns by default) during a
swing of the pushed side, forwarded by the controller to the fake robot as a
``sim_command_t`` -> stop -> stand -> controller shutdown (stop cycles, damping).
Then: a summary (survived from the simulator's ground truth, steps, max
delta_xi_eos, loop timing; ``--json``: the scenario JSON's keys, hil.hil_run_result)
and a Fig. 8 plot from the LCM log recorded by ``lcm-logger`` during the run.

- ``--clock lockstep`` (default): the fake robot advances one control period per
  SYNC, the controller does not sleep: deterministic, faster than real time. The
  commands are a controller-side script (``hil controller --script``), fired at
  exact ticks. A refused ``hil cmd clear`` checks the live LCM command path.
- ``--clock realtime``: physics at wall-clock pace, the controller on absolute
  500 Hz deadlines (SCHED_FIFO etc. when permitted); the same sequence is sent live
  over LCM like an operator (``--commands lcm``, the default there).

``--buses FILE`` puts both processes on another bus config (e.g.
config/buses_fd_grouped.toml, the grouped CAN FD layout): its devices, layout, FD and
host settings on config/buses.toml's udp_multicast groups and ports
(``hil.hil_run_config.buses_on_udp_multicast``; the lock-step feedback deadline at
least buses.toml's, since the fake robot steps its physics before it replies).

Every wait is bounded (``--timeout`` overall); on any error or timeout every child
process group is killed. The children (fake robot, controller, lcm-logger) also die
with this process if it is killed outright (parent-death signal, ``hil.netns.
die_with_parent``: SIGTERM, so the controller still damps the motors and the
logger closes its file), and are reaped.

Exit status: 0 the run completed (survived or not, the controller ended cleanly or in
FAULT: see the summary), 1 the run failed (a process died, timeout), 2 bad arguments
(every option's range is in its error message), 126 no private namespace here,
130 interrupted (SIGINT / SIGTERM; the children were stopped).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence


from hil import netns
from hil.cli_vocabulary import add_push_options, renamed
from hil.hil_run_children import Child, RunError, child_env, spawn
from hil.hil_run_config import (UDP_BUSES, buses_on_udp_multicast, command_sequence, controller_argv,
                                fake_robot_argv, sim_config, write_toml)
from hil.hil_run_drive import check_lcm_path, drive_over_lcm, watch
from hil.hil_run_result import add_controller_summary, analyse_log, print_summary
from hil.operator_script import load_script
from lcmtypes import channels
from robot.config import ConfigError
from robot.options import (IMAGE_SUFFIXES, ArgParser, dir_arg, float_arg, int_arg, lcm_url_arg,
                           out_path_arg, path_arg)

__all__ = ["main", "run", "build_parser", "RunError", "analyse_log", "child_env", "sim_config"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
# the controller's own exit codes a completed run may end with: 0 clean stop, 3 it
# ended in FAULT (the robot fell: the summary says so), 130 stopped by our SIGINT
# (the lasting FAULT, or the shutdown in LCM mode)
CONTROLLER_DONE = (0, 3, 130)


def _run_url(s: str) -> str:
    """argparse type of ``--lcm-url``: a udpm URL with ttl 0 (the run's processes share it
    inside their private namespace; nothing leaves it)."""
    url = lcm_url_arg(0)(s)
    if not url.startswith("udpm://"):
        raise argparse.ArgumentTypeError(f"must be a udpm:// URL (ttl 0) the run's processes "
                                         f"share, got {s!r}")
    return url


def build_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog="hil run", description=__doc__.split("\n\n")[0])
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--commands", choices=("script", "lcm"), default=None,
                    help="controller-side script (default lockstep) or live LCM commands "
                    "(default realtime)")
    ap.add_argument("--steps", type=int_arg(1, 200), default=10, help="steps before stop (default 10)")
    ap.add_argument("--step-length", type=float_arg(-0.6, 0.6, "m"), default=0.0)
    ap.add_argument("--stand-s", type=float_arg(0.0, 600.0, "s"), default=1.0,
                    help="standing time before the walk and before the shutdown (s)")
    add_push_options(ap, float_arg(0.0, 200.0, "Ns"), impulse_default=30.0, direction_default="left",
                     duration_type=float_arg(0.0, 1.0, "s", lo_open=True), impulse_help="N*s (0 = no push)")
    ap.add_argument("--push-when", choices=("walk", "stand"), default="walk",
                    help="push during the walk (default) or standing after it")
    ap.add_argument("--push-after-steps", type=int_arg(0, 199), default=4,
                    help="steps walked before the push (< --steps)")
    ap.add_argument("--push-swing-delay", type=float_arg(0.0, 3.0, "s"), default=0.3,
                    help="s into the single support of the pushed side")
    ap.add_argument("--plot", type=out_path_arg(IMAGE_SUFFIXES, allow_empty=True),
                    default="hil_run_fig8.png", help="Fig. 8 output ('' = none)")
    ap.add_argument("--log", type=out_path_arg(), default=None,
                    help="LCM log file (default in the work dir)")
    ap.add_argument("--workdir", type=dir_arg(), default=None, help="keep configs and logs here")
    ap.add_argument("--lcm-url", type=_run_url, default=channels.DEFAULT_HIL_URL, metavar="URL",
                    help=f"LCM URL of the run (udpm, ttl 0; default {channels.DEFAULT_HIL_URL})")
    renamed(ap, "--lcm-port", "--lcm-url")
    ap.add_argument("--noise-scale", type=float_arg(0.0, 10.0), default=None, metavar="X",
                    help="the fake robot's sensor noise: direct mode's times X (0 = ideal sensors; "
                    "default: config/sim_can.toml's noise)")
    ap.add_argument("--seed", type=int_arg(0, 2 ** 32 - 1), default=None, metavar="N",
                    help="seed of the fake robot's noise (default: config/sim_can.toml's noise.seed)")
    ap.add_argument("--buses", type=path_arg("file"), default=None, metavar="FILE",
                    help="bus config of both processes (default config/buses.toml), e.g. "
                    "config/buses_fd_grouped.toml: its devices, layout and FD settings on the "
                    "run's udp_multicast groups")
    ap.add_argument("--telemetry-rate", type=float_arg(0.1, 2000.0, "Hz"), default=100.0)
    ap.add_argument("--no-rt", action="store_true", help="realtime: skip SCHED_FIFO etc.")
    ap.add_argument("--sim-cpu", type=int_arg(-1, 4095), default=0,
                    help="realtime: pin the fake robot (-1 = no)")
    ap.add_argument("--sim-fifo", type=int_arg(0, 99), default=70,
                    help="realtime: SCHED_FIFO priority of the fake robot (0 = no; the "
                    "controller runs at 80)")
    ap.add_argument("--timeout", type=float_arg(1.0, 3600.0, "s"), default=300.0,
                    help="overall bound (s)")
    ap.add_argument("--quiet", action="store_true", help="do not echo the children's lines")
    ap.add_argument("--json", action="store_true", help="last stdout line is one JSON object")
    return ap


def _check(ap: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """Checks across options (each option's own range is its argparse type); exit 2."""
    if a.impulse and a.push_when == "walk" and not a.push_after_steps < a.steps:
        ap.error(f"--push-after-steps: must be < --steps ({a.steps}), got {a.push_after_steps}")
    if a.buses is not None:
        try:                      # refused before the namespace, nothing started
            with tempfile.TemporaryDirectory(prefix="hil_run_buses_") as tmp:
                buses_on_udp_multicast(a.buses, Path(tmp) / "buses.toml")
        except ConfigError as e:
            ap.error(f"--buses: {e}")


def _layout(buses: Path | None) -> str:
    from drivers.bus_config import load_bus_config
    return load_bus_config(buses or UDP_BUSES).protocol.layout


class Interrupted(Exception):
    """SIGTERM while running: unwinds like Ctrl-C so every child is stopped and reaped."""


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    a = ap.parse_args(argv)
    _check(ap, a)
    if not netns.inside():
        # re-execute inside a private namespace (exec: signals and status pass through)
        return netns.exec_inside([sys.executable, "-m", "hil.hil_run", *argv], "hil run")

    def on_term(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        res = run(a)
    except RunError as e:
        print(f"hil run: error: {e}", file=sys.stderr)
        if a.json:
            print(json.dumps({"ok": False, "error": str(e)}))
        return EXIT_FAILED
    except (KeyboardInterrupt, Interrupted) as e:
        print(f"hil run: interrupted ({e or 'SIGINT'}); the children were stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, old)
    print_summary(res)
    if a.json:
        print(json.dumps(res, separators=(",", ":")))
    return EXIT_OK


def run(a: argparse.Namespace) -> dict:
    import lcm

    from hil.monitoring import LcmLogger
    t_start = time.monotonic()
    deadline = t_start + a.timeout

    def remaining(cap: float) -> float:
        rem = deadline - time.monotonic()
        if rem <= 0:
            raise RunError(f"overall timeout of {a.timeout:g} s reached")
        return min(cap, rem)

    commands = a.commands or ("script" if a.clock == "lockstep" else "lcm")
    work = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="hil_run_"))
    work.mkdir(parents=True, exist_ok=True)
    url = a.lcm_url
    log_path = Path(a.log) if a.log else work / "run.lcmlog"
    env = child_env(url)
    # ---- configs
    sim = sim_config(url, a.clock, idle_timeout_s=10.0)
    write_toml(work / "sim.toml", sim)
    script_path = write_toml(work / "script.toml", {"command": command_sequence(a)})
    entries = load_script(script_path)                       # validated before any start
    buses = None if a.buses is None else buses_on_udp_multicast(a.buses, work / "buses.toml")
    ctrl_argv = controller_argv(a, url, script_path if commands == "script" else None, buses)
    sim_argv = fake_robot_argv(a, work / "sim.toml", buses)

    children: list[Child] = []
    logger = LcmLogger(log_path, url)
    lc = lcm.LCM(url)
    echo = not a.quiet
    info: dict[str, Any] = {"clock": a.clock, "commands": commands, "workdir": str(work),
                            "log": str(log_path), "lcm_url": url,
                            "buses": str(a.buses or UDP_BUSES), "layout": _layout(buses)}
    try:
        # a stale file of the same name would confuse the logger's sync barrier (it
        # scans from the old size while lcm-logger truncates): remove it first
        log_path.unlink(missing_ok=True)
        logger.start()
        logger.sync(lc, remaining(10.0))
        rt = a.clock == "realtime"
        sim_c = spawn("sim", sim_argv, env, echo, a.sim_cpu if rt and a.sim_cpu >= 0 else None,
                       a.sim_fifo if rt and not a.no_rt else 0)
        children.append(sim_c)
        if sim_c.notes:
            info["sim_sched"] = sim_c.notes
            print(f"hil run: fake robot: {'; '.join(sim_c.notes)}", flush=True)
        sim_c.wait_line("hil sim: ready", remaining(60.0))
        ctl = spawn("controller", ctrl_argv, env, echo)
        children.append(ctl)
        ctl.wait_line("hil controller: ready", remaining(60.0))
        info["lcm_check"] = check_lcm_path(url, env, remaining)
        if commands == "lcm":
            drive_over_lcm(lc, entries, ctl, remaining, a)
        else:
            watch(lc, ctl, remaining)
        rc = ctl.proc.wait(remaining(30.0))
        ctl.stop()
        info["controller_rc"] = rc
        info["controller"] = ctl.last_json()
        if rc not in CONTROLLER_DONE or info["controller"] is None:
            raise RunError(f"controller exited with {rc}: {ctl.tail(12)}")
        sim_c.stop(signal.SIGTERM, remaining(20.0))
        info["sim"] = sim_c.last_json()
        info["sim_lines"] = [ln for ln in sim_c.lines if ln.startswith("hil sim:")][-10:]
        try:
            logger.sync(lc, remaining(5.0))
        except (TimeoutError, RuntimeError) as e:
            info["log_warning"] = f"final sync: {e}"
    finally:
        for c in children:
            if c.proc.poll() is None:
                c.kill()
            try:
                (work / f"{c.name}.out").write_text("\n".join(c.lines + ["--- stderr"] + c.err) + "\n")
            except OSError:
                pass
        logger.stop()
    info.update(analyse_log(log_path))
    add_controller_summary(info, a.steps)
    if a.plot:
        from hil.plot import plot_fig8, series_from_log
        s = series_from_log(log_path)
        title = (f"HIL {a.clock}: walk in place, {a.impulse:g} Ns {a.direction} push "
                 f"({'walking' if a.push_when == 'walk' else 'standing'}); "
                 f"survived={info['survived']}")
        info["plot"] = str(plot_fig8(s, a.plot, title=title))
    info["wall_time_s"] = round(time.monotonic() - t_start, 2)
    info["ok"] = True
    return info

if __name__ == "__main__":
    sys.exit(main())
