"""``hil controller --config config/controller_process.toml``: the fixed-rate
controller process (DESIGN §1).

The process by concern:

* configuration: ``hil.process_config`` (typed, strict, limits with units) and the
  options below, which override it;
* the loop's state and its tick (read -> control -> write -> communicate):
  ``hil.controller_loop.ControllerProcess``; operator commands through the lease:
  ``hil.operator_commands``; pushes forwarded to the fake robot: ``hil.sim_push``;
* what starts the next tick, lock-step or absolute real-time deadlines:
  ``hil.loop_clock``; the timing statistics: ``hil.loop_timing``;
* real-time set-up (timer slack, affinity, mlockall, SCHED_FIFO, PM QoS CPU latency,
  GIL switch interval; one report line either way): ``hil.realtime``;
* this module: the command line, opening the buses and LCM, ``main``.

With ``lcm.hmac_key_file`` every command but an e-stop must carry the key's HMAC tag.
The LCM URL's ttl may not exceed ``lcm.max_ttl``. After the buses and the LCM
subscriptions exist, the process's sockets are confined (``robot.multicast``).

``--read-only`` (checking signs and sensors on a new robot): every device is read,
the estimator runs, telemetry and status are published, but the motors are never
enabled: only damping / stop commands go out, and stand, walk and push are refused
with "read-only mode" (e-stop and clear still act). A ``--script`` that would
enable (a stand, walk or push entry) is refused at start-up: exit 2.

SIGINT / SIGTERM => SHUTDOWN (``hil.controller_loop``), then exit. Exit codes: 0 clean
stop, 1 error (start-up or an exception in the loop: safe commands first, best
effort), 2 bad arguments or configuration, 3 the process ended in FAULT (the state
when the shutdown began), 130 interrupted (a KeyboardInterrupt that got past the
handler). The last stdout line is a JSON summary (with per-device health).

While it runs the process holds the buses' lock (``hil.device_lock``): a second
``hil controller`` on the same bus config exits 1 with "buses held by pid N".
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")   # tiny matrices: BLAS threads only add jitter

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Sequence  # noqa: E402

from robot.config import ConfigError, check_lcm_url, url_ttl  # noqa: E402
from hil.controller_loop import EXIT_ERROR, EXIT_USAGE, ControllerProcess  # noqa: E402
from hil.operator_script import ScriptEntry, ScriptError, load_script  # noqa: E402
from hil.process_config import (CLOCKS, LoadedConfig, ProcessConfig,  # noqa: E402
                                effective_rx_deadline_ms, load_process_config, read_hmac_key)
from lcmtypes import channels  # noqa: E402

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller_process.toml"


def build_parser() -> argparse.ArgumentParser:
    from robot.options import ArgParser, float_arg, int_arg, lcm_url_arg, path_arg
    ap = ArgParser(prog="hil controller", description="fixed-rate controller process "
                                 "over the CAN buses (read, estimate, control, safety, write, LCM); "
                                 "exit 0 clean stop, 1 error, 2 bad arguments/config, 3 ended in "
                                 "FAULT, 130 interrupted")
    ap.add_argument("--config", type=path_arg("file"), default=DEFAULT_CONFIG)
    ap.add_argument("--clock", choices=CLOCKS, default=None, help="override loop.clock")
    ap.add_argument("--buses", type=path_arg("file"), default=None,
                    help="override the bus config file")
    ap.add_argument("--port-base", type=int_arg(1024, 65000), default=None,
                    help="udp_multicast buses on ports BASE, BASE+1, ... (unique per run)")
    ap.add_argument("--lcm-url", type=lcm_url_arg(255), default=None,
                    help="override lcm.url (its ttl at most lcm.max_ttl)")
    ap.add_argument("--script", type=path_arg("file"), default=None,
                    help="TOML command script (see hil.operator_script)")
    ap.add_argument("--duration", type=float_arg(0.0, 1e7, "s"), default=None,
                    help="override loop.duration_s: how long to run, seconds of controller time")
    ap.add_argument("--max-ticks", type=int_arg(0, 10**12), default=0)
    ap.add_argument("--telemetry-rate", type=float_arg(0.1, 2000.0, "Hz"),
                    default=None, help="override lcm.telemetry_rate_hz")
    ap.add_argument("--no-rt", action="store_true", help="skip the real-time set-up")
    ap.add_argument("--read-only", action="store_true",
                    help="read every device, run the estimator, publish telemetry and status; "
                         "send only damping/stop commands, never enable")
    ap.add_argument("--tick-cost", action="store_true",
                    help="time every part of the tick (hil.tick_cost: two clock reads per "
                         "timed call) and add the table to the JSON summary as tick_cost")
    return ap


@dataclasses.dataclass(frozen=True)
class Setup:
    """Everything the options and the config files decide, validated."""

    loaded: LoadedConfig
    cfg: ProcessConfig            # with the options' overrides
    buses: Any                    # drivers.bus_config.BusConfig, with the effective host deadlines
    url: str
    hmac_key: bytes | None
    script: list[ScriptEntry] | None
    rx_deadline_ms: float
    read_only: bool = False       # --read-only: never enable (hil.state_machine)
    tick_cost: bool = False       # --tick-cost: the cost model of the tick (hil.tick_cost)


def _overridden(cfg: ProcessConfig, a: argparse.Namespace) -> ProcessConfig:
    """The process config with the command line's overrides."""
    lcm_spec = cfg.lcm
    if a.lcm_url is not None:
        lcm_spec = dataclasses.replace(lcm_spec, url=a.lcm_url)
    if a.telemetry_rate is not None:
        lcm_spec = dataclasses.replace(lcm_spec, telemetry_rate_hz=a.telemetry_rate)
    loop = cfg.loop
    if a.duration is not None:
        loop = dataclasses.replace(loop, duration_s=a.duration)
    rt = cfg.realtime
    if a.no_rt:
        rt = dataclasses.replace(rt, enabled=False)
    return dataclasses.replace(cfg, lcm=lcm_spec, loop=loop, realtime=rt)


def check_read_only_script(script: Sequence[ScriptEntry], source: str, flag: str) -> None:
    """Read-only mode with a script that would enable: a ScriptError naming the entry."""
    from hil.state_machine import ENABLING_COMMANDS
    enabling = {k.value for k in ENABLING_COMMANDS}
    for i, e in enumerate(script):
        if e.command in enabling:
            raise ScriptError(f"{source}: command[{i}].command = {e.command!r}: refused in "
                              f"read-only mode ({flag}): a read-only script may not "
                              f"use {', '.join(sorted(enabling))}")


def configure(a: argparse.Namespace) -> Setup:
    """Load and check everything; ConfigError / ScriptError / ValueError name the field."""
    loaded = load_process_config(a.config, clock=a.clock,
                                 buses=None if a.buses is None else str(a.buses))
    cfg = _overridden(loaded.process, a)
    url = check_lcm_url(channels.resolve_url(cfg.lcm.url or None), cfg.lcm.max_ttl,
                        "--lcm-url" if a.lcm_url is not None else "lcm.url")
    hmac_key = (read_hmac_key(cfg.lcm.hmac_key_file, "lcm.hmac_key_file")
                if cfg.lcm.hmac_key_file else None)
    script = load_script(a.script) if a.script else None
    read_only = a.read_only or cfg.state_machine.read_only
    if script and read_only:
        check_read_only_script(script, str(a.script),
                               "--read-only" if a.read_only else "state_machine.read_only")
    buses = loaded.buses
    if a.port_base is not None:
        buses = buses.with_ports(a.port_base)
    deadline = effective_rx_deadline_ms(cfg, buses.host.rx_deadline_ms)
    host = dataclasses.replace(buses.host, rx_deadline_ms=deadline)
    if cfg.loop.clock == "realtime" and cfg.realtime.enabled:
        host = dataclasses.replace(host, rx_spin_ms=cfg.realtime.rx_spin_us * 1e-3)
    buses = dataclasses.replace(buses, host=host)
    return Setup(loaded, cfg, buses, url, hmac_key, script, deadline, read_only, a.tick_cost)


def say(line: str) -> None:
    """stdout, which may be closed under us (a killed `hil run`): the shutdown and
    its stop cycles must go on without it."""
    try:
        print(line, flush=True)
    except (BrokenPipeError, ValueError):
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass


def _announce(proc: ControllerProcess, st: Setup, confined: int) -> None:
    cfg, script = st.cfg, st.script
    say(f"hil controller: ready clock={proc.clock} rate={cfg.loop.rate_hz:g}Hz "
        f"buses={','.join(b.name for b in st.buses.buses)} rx_deadline={st.rx_deadline_ms:g}ms "
        f"lcm={st.url} d_inf={proc.safety.d_inf:.3f}m cp_fall={proc.safety.cp_limit:.3f}m "
        f"lease_timeout={cfg.operator.lease_timeout_s:g}s "
        f"auth={'hmac-sha256' if st.hmac_key else 'off'} multicast_all=off({confined} sockets)"
        + (f" script={len(script)} entries" if script else "")
        + (" READ-ONLY (never enables)" if proc.read_only else ""))
    if proc.clock == "lockstep":
        say("hil controller: real-time set-up skipped (lock-step clock)")
    elif not cfg.realtime.enabled:
        say("hil controller: real-time set-up skipped (--no-rt / realtime.enabled = false)")


def _serve(st: Setup, robot, max_ticks: int) -> tuple[int, ControllerProcess | None]:
    """Open LCM, run the loop to its end; (exit code, the process if it was made)."""
    import lcm

    from robot.multicast import confine_process_sockets
    proc = None
    try:
        try:
            lc, estop_lc = lcm.LCM(st.url), lcm.LCM(st.url)
        except (RuntimeError, OSError) as e:
            print(f"hil controller: error: cannot open LCM on {st.url!r}: {e}", file=sys.stderr)
            return EXIT_ERROR, None
        proc = ControllerProcess(st.cfg, st.loaded.params, robot, lc, script=st.script, out=say,
                                 hmac_key=st.hmac_key, estop_lc=estop_lc,
                                 read_only=st.read_only)
        # after the subscriptions and the buses exist; a ttl-0 URL: nothing may come in
        # from another interface either
        confined = confine_process_sockets(loopback_only=url_ttl(st.url) == 0)
        _announce(proc, st, confined)
        if st.tick_cost:
            from hil.tick_cost import TickCost
            proc.tick_cost = TickCost(proc.dt).attach(proc)

        def on_signal(signum, frame):
            proc.request_shutdown(f"signal {signal.Signals(signum).name}")

        for sg in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sg, on_signal)
        rc = proc.run(max_ticks, rt_report=lambda r: say("hil controller: real-time: " + "; ".join(r)))
    finally:
        if proc is not None:
            proc.close()
        robot.close()
    return rc, proc


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        st = configure(a)
    except (ConfigError, ScriptError, ValueError) as e:
        print(f"hil controller: error: {e}", file=sys.stderr)
        return EXIT_USAGE

    from hil import device_lock
    try:
        # held for the whole life of the process (the kernel drops it at exit):
        # hil device refuses to talk on these buses meanwhile
        lock = device_lock.acquire(st.loaded.buses.source, a.port_base)
    except device_lock.BusesHeld as e:
        print(f"hil controller: error: {e}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as e:
        print(f"hil controller: error: cannot take the buses' lock: {e}", file=sys.stderr)
        return EXIT_ERROR
    try:
        return _run_locked(st, a.max_ticks)
    finally:
        device_lock.release(lock)


def _run_locked(st: Setup, max_ticks: int) -> int:
    import can

    from drivers.robot_bus import RobotBus
    from hil.robot_io import CanRobotIO
    try:
        bus = RobotBus(st.buses)
    except (can.CanError, OSError) as e:
        print(f"hil controller: error: {e}", file=sys.stderr)
        return EXIT_ERROR
    rc, proc = _serve(st, CanRobotIO(bus), max_ticks)
    if proc is None:
        return rc
    summary = proc.summary()
    cost = getattr(proc, "tick_cost", None)
    if cost is not None:
        from hil.tick_cost import format_table
        cost.finish()
        summary["tick_cost"] = cost.summary()
        say(format_table(summary["tick_cost"]))
    say(json.dumps(summary, separators=(",", ":")))
    return rc


if __name__ == "__main__":   # run the importable module (typed config needs its globals)
    from hil.controller_process import main as _main
    sys.exit(_main())
