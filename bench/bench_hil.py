"""Benchmark of the HIL process in real time (not a test): the controller process
(``hil controller --clock realtime``) and the fake robot (``hil sim``, MuJoCo behind
the CAN emulator, physics at wall-clock pace) as two processes over CAN-over-UDP
and LCM inside a private network namespace, the robot standing then walking in
place for the whole run.

    python bench/bench_hil.py [--duration 60] [--rates 250,333.333,750,1000] [--sweep-duration 15]
                              [--floor-duration 60]
    python bench/bench_hil.py --buses config/buses_fd_grouped.toml   # another bus config
    python bench/bench_hil.py --spy-log RUN.lcmlog       # only the decoded channel list

0. The machine floor: before anything else runs, a pure probe (no controller, no
   fake robot) -- one thread with the controller's real-time set-up (SCHED_FIFO
   priority, CPU, mlockall, timer slack, CPU latency request from
   ``config/controller_process.toml``), sleeping to absolute 2 ms deadlines for
   ``--floor-duration`` s, then to 1 ms deadlines as long: wake-up lateness p50 / p99 /
   p99.9 / max and the deadlines missed by more than one period (and by more than
   half of one). What the machine does to a thread that only sleeps is a floor for
   the loop's overruns: after the 500 Hz run the probe's wake-ups later than that
   run's slack (period - busy p50) are set against its overruns.

1. 500 Hz for ``--duration`` s: tick busy time (read .. LCM: the whole tick's work)
   and the core's compute time (estimate + control + safety), lateness after each
   absolute deadline (p50 / p99 / max), overruns (count and %), periods skipped, CAN
   frames per tick (both directions, counted by the fake robot), the real-time
   set-up of both processes (SCHED_FIFO, CPU pinning, mlockall: "not permitted"
   is reported, not hidden) and whether the robot walked the whole time. The
   overruns are counted as the controller counts them; next to them, for
   attribution only: how many fell in ticks whose loop thread was not run (woke
   > 500 us late after a sleep, or got > 300 us less CPU time than wall time), in
   which the fake robot's thread was not run within a period (its stall spans), and
   near a step of the VM's steal time (sampled every 5 ms); the load average at the
   start and the end, the CPU used by everything else.
2. The same, shorter, at each of ``--rates`` (the 500 Hz run counts as one): the
   control core's rate_hz, the loop's and the fake robot's are changed together
   (temporary copies of the configs; the repository's files are not touched);
   the highest rate with <= 0.1 % overruns and no fault is printed.
3. ``hil spy`` without a display: the run is recorded with ``lcm-logger`` and
   every channel of the log is decoded with the project's Java types (the jar
   ``hil spy`` puts on CLASSPATH) through lcm-spy's own type lookup
   (``lcm.spy.LCMTypeDatabase``, by fingerprint), as lcm-spy's channel table:
   channel, type, messages, rate, bandwidth, undecodable, and the last message's
   fields. The command is printed with the table.

The default run takes about 2 minutes. Every child has a timeout and is killed
(process group) on failure. The last line with ``--json`` is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(Path(__file__).resolve().parent))

from hil import netns  # noqa: E402
from robot.options import ArgParser, dir_arg, float_arg, float_list_arg, path_arg  # noqa: E402
from hil_bench_machine import (StealSampler, _cpu_now, _loadavg, _process_realtime,  # noqa: E402
                               _steal_now, attribute, describe_floor, floor_fraction_above,
                               floor_probe, run_floor)
from hil_bench_spy import spy_decode  # noqa: E402
from drivers.bus_config import BusConfig, load_bus_config  # noqa: E402
from hil.hil_run_config import UDP_BUSES, buses_on_udp_multicast  # noqa: E402
from robot.config import ConfigError  # noqa: E402

CONFIG = ROOT / "config"
LCM_PORT = 7741
MAX_OVERRUN_PCT = 0.1


# ====================================================================== configs
def _fmt_rate(rate: float) -> str:
    return f"{rate:g}"


def _table_with(d: dict, key: str, where: str) -> dict:
    """The one table of ``d`` (a loaded TOML file, top level or one level down) that
    holds ``key`` (RuntimeError naming ``where`` when none or several do)."""
    found = [t for t in (d, *(v for v in d.values() if isinstance(v, dict))) if key in t]
    if len(found) != 1:
        raise RuntimeError(f"{where}: {len(found)} tables hold '{key}' (expected one)")
    return found[0]


def write_configs(rate: float, work: Path, url: str, buses: Path = UDP_BUSES
                  ) -> tuple[Path, Path]:
    """(controller process config, sim config) for ``rate`` Hz in ``work``: copies
    of the repository's files with the rates changed (core, loop, fake robot), both
    processes on the bus config ``buses`` (udp_multicast: ``hil.hil_run_config.
    buses_on_udp_multicast``). Above
    500 Hz the real-time windows set for the 2 ms period shrink with the period
    (factor 500 / rate): the loop's pre-deadline spin, its receive deadline and
    drain spin, the fake robot's SYNC guard / hold / spin; the safety limits counted
    in ticks keep their time (stale_ticks: 20 ms, torque_saturation_ticks: 0.5 s)."""
    work.mkdir(parents=True, exist_ok=True)
    ctl_core = CONFIG / "controller.toml"
    with open(CONFIG / "controller_process.toml", "rb") as fh:
        proc = tomllib.load(fh)
    if abs(rate - 500.0) > 1e-9:
        with open(ctl_core, "rb") as fh:
            core = tomllib.load(fh)
        for d, where in ((core, "controller.toml"), (proc, "controller_process.toml")):
            t = _table_with(d, "rate_hz", where)
            if t["rate_hz"] != 500.0:
                raise RuntimeError(f"{where}: rate_hz = {t['rate_hz']}, expected 500.0 to change")
            t["rate_hz"] = float(rate)
        ctl_core = work / "controller.toml"
        ctl_core.write_text(tomli_w.dumps(core))
    f = min(1.0, 500.0 / rate)
    if f < 1.0:
        for key in ("spin_us", "realtime_rx_deadline_ms", "rx_spin_us"):
            t = _table_with(proc, key, "controller_process.toml")
            t[key] = round(float(t[key]) * f, 4)
        for key in ("stale_ticks", "torque_saturation_ticks"):   # same time, more ticks
            t = _table_with(proc, key, "controller_process.toml")
            t[key] = round(int(t[key]) / f)
    # relative paths of the repository's file, absolute from the work directory
    _table_with(proc, "controller", "controller_process.toml")["controller"] = str(ctl_core)
    _table_with(proc, "buses", "controller_process.toml")["buses"] = str(buses)
    proc_path = work / "controller_process.toml"
    proc_path.write_text(tomli_w.dumps(proc))
    with open(CONFIG / "sim_can.toml", "rb") as fh:
        sim = tomllib.load(fh)
    sim["buses"] = str(buses)
    sim["plant"] = {"factory": "sim_target.lcm_sim_bridge:bridged_robot_sim",
                    "args": {"url": url, "gt_rate_hz": 50.0, "gantry": True}}
    clock = sim.setdefault("clock", {})
    clock.update({"mode": "realtime", "control_rate_hz": float(rate)})
    for key in ("sync_guard_us", "sync_hold_us", "sync_spin_us"):
        if key in clock:
            clock[key] = round(float(clock[key]) * f, 1)
    sim.setdefault("run", {}).update({"idle_timeout_s": 0.0, "duration_s": 0.0, "max_steps": 0})
    sim_path = work / "sim.toml"
    sim_path.write_text(tomli_w.dumps(sim))
    (work / "script.toml").write_text(tomli_w.dumps({"command": [
        {"command": "stand"},
        {"command": "walk", "when_state": "stand", "for_s": 1.0, "steps": 0, "step_length": 0.0}]}))
    return proc_path, sim_path



# ====================================================================== one run
def run_once(rate: float, duration: float, work: Path, log: Path | None, quiet: bool,
             tick_cost: bool = False, buses: Path = UDP_BUSES) -> dict:
    """Both processes in real time at ``rate`` Hz for ``duration`` s of controller time,
    on the (udp_multicast) bus config ``buses``."""
    import lcm

    from hil.hil_run_children import spawn as _spawn
    from hil.monitoring import LcmLogger
    from lcmtypes import channels
    url = channels.udpm_url(LCM_PORT)
    proc_cfg, sim_cfg = write_configs(rate, work, url, buses)
    env = dict(os.environ, LCM_DEFAULT_URL=url, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    ctl_argv = [sys.executable, "-m", "hil.controller_process", "--config", str(proc_cfg),
                "--clock", "realtime", "--lcm-url", url, "--script", str(work / "script.toml"),
                "--duration", str(duration)] + (["--tick-cost"] if tick_cost else [])
    sim_argv = [sys.executable, "-m", "sim_target.hil_sim", "--config", str(sim_cfg)]
    children = []
    logger = None
    bus_cfg = load_bus_config(buses)
    out: dict = {"rate_hz": rate, "duration_s": duration, "layout": bus_cfg.protocol.layout,
                 "n_buses": len(bus_cfg.buses),
                 "nominal_frames_per_tick": list(nominal_frames(rate, bus_cfg))}
    t0 = time.monotonic()
    busy0, ours0 = _cpu_now()
    steal0 = _steal_now()
    sampler = StealSampler().start()
    out["loadavg_start"] = _loadavg()
    try:
        if log is not None:
            log.unlink(missing_ok=True)
            logger = LcmLogger(log, url)
            logger.start()
            logger.sync(lcm.LCM(url), 15.0)
        sim = _spawn("sim", sim_argv, env, False, cpu=0, fifo=70)
        children.append(sim)
        out["sim_sched"] = "; ".join(sim.notes)
        sim.wait_line("hil sim: ready", 60.0)
        ctl = _spawn("controller", ctl_argv, env, False)
        children.append(ctl)
        ctl.wait_line("hil controller: ready", 60.0)
        rt = ctl.wait_line("hil controller: real-time:", 30.0)
        out["controller_rt"] = rt.split("real-time: ", 1)[1]
        if not quiet:
            print(f"  {rate:g} Hz: running {duration:g} s (controller: {out['controller_rt']}; "
                  f"fake robot: {out['sim_sched']})", flush=True)
        rc = ctl.proc.wait(duration + 60.0)
        ctl.stop()
        summ = ctl.last_json()
        if rc not in (0, 3) or summ is None:        # 3: ended in FAULT, a result (reported)
            raise RuntimeError(f"controller exited with {rc}: {ctl.tail(12)}")
        sim.stop(signal.SIGTERM, 20.0)
        stats = sim.last_json() or {}
        if logger is not None:
            try:
                logger.sync(lcm.LCM(url), 5.0)
            except (TimeoutError, RuntimeError):
                pass
    finally:
        for c in children:
            if c.proc.poll() is None:
                c.kill()
            (work / f"{c.name}.out").write_text("\n".join(c.lines + ["--- stderr"] + c.err) + "\n")
        if logger is not None:
            logger.stop()
        sampler.stop()
    busy1, ours1 = _cpu_now()
    out["loadavg_end"] = _loadavg()
    out["steal_ms_per_cpu"] = [round(1e3 * (b - a)) for a, b in zip(steal0, _steal_now())]
    wall = time.monotonic() - t0
    out["cpu_ours"] = round((ours1 - ours0) / wall, 2)
    out["cpu_others"] = round(max(0.0, (busy1 - busy0) - (ours1 - ours0)) / wall, 2)
    lp = summ["loop"]
    steps = max(1, stats.get("steps", 0))
    walked = [t for t in summ["transitions"] if "-> WALK" in t]
    faulted = [t for t in summ["transitions"] if "-> FAULT" in t]
    out.update({
        "ticks": lp["ticks"], "busy_us": lp["busy_us"], "compute_us": lp["compute_us"],
        "lateness_us": lp["lateness_us"], "overruns": lp["overruns"],
        "overrun_pct": lp["overrun_pct"], "skipped_periods": lp["skipped_periods"],
        "late_wakeups": lp.get("late_wakeups", 0),
        "overruns_after_late_wakeup": lp.get("overruns_after_late_wakeup", 0),
        "attribution": attribute(lp.get("overrun_at_ns", []), stats.get("stall_spans", []),
                                 1.0 / rate, sampler),
        "sim_stalls": stats.get("stalls", 0), "sim_stall_ms": round(stats.get("stall_ms", 0.0), 1),
        "sim_stalls_preempted_in_guest": stats.get("stalls_preempted_in_guest", 0),
        "ticks_preempted_in_guest": lp.get("ticks_preempted_in_guest", 0),
        "descheduled_ticks": lp.get("descheduled_ticks", 0),
        "overruns_while_descheduled": lp.get("overruns_while_descheduled", 0),
        "overruns_thread_not_run": lp.get("overruns_thread_not_run", 0),
        "gc_runs": lp["gc_runs"], "slowest_ticks": lp["slowest_ticks"][:3],
        "final_state": summ["state"], "faults": summ["faults"],
        "fault_reason": summ["fault_reason"], "steps_completed": summ["steps_completed"],
        "walked": bool(walked), "transitions": summ["transitions"],
        "fault_at_s": float(faulted[0].split(" t=")[1].split("]")[0]) if faulted else None,
        "sim_steps": stats.get("steps", 0),
        "frames_host_to_robot_per_tick": round(stats.get("frames_in", 0) / steps, 2),
        "frames_robot_to_host_per_tick": round(stats.get("frames_sent", 0) / steps, 2),
        "sim_late_syncs": stats.get("late_syncs", 0),
        "sim_prepared_replies_pct": round(100.0 * stats.get("prepared_replies", 0) / steps, 1),
        "sim_physics_skipped_s": round(stats.get("physics_skipped_s", 0.0), 3),
        "wall_s": round(time.monotonic() - t0, 1)})
    if "tick_cost" in summ:
        out["tick_cost"] = summ["tick_cost"]
    out["sustained"] = bool(out["overrun_pct"] <= MAX_OVERRUN_PCT and out["faults"] == 0
                            and out["walked"])
    return out


def nominal_frames(rate: float, cfg: BusConfig) -> tuple[float, float]:
    """(host->robot, robot->host) frames per tick the protocol puts on the buses of
    ``cfg`` (``drivers.bus_load.tick_frames``, its layout's): per joint 6 SYNC + 12
    motor commands, 12 motor feedback + 2 x 2 F/T + 3 IMU; grouped 6 SYNC + 4
    BOARD_CMD, 4 BOARD_FB + 2 FT_WRENCH + 1 IMU_ALL; either plus the motors' status
    frames (mode requests only on a change: not counted)."""
    from drivers.bus_load import tick_frames
    host = robot = 0.0
    for b in cfg.buses:
        for kind, _dlc, n in tick_frames(b, rate, cfg.protocol.status_rate_hz,
                                         cfg.protocol.grouped):
            if kind in ("sync", "motor_cmd", "board_cmd"):
                host += n
            else:
                robot += n
    return host, robot


def describe(r: dict) -> list[str]:
    b, c, lt = r["busy_us"], r["compute_us"], r["lateness_us"]
    a = r["attribution"]
    fpt = r["frames_host_to_robot_per_tick"] + r["frames_robot_to_host_per_tick"]
    return [
        f"  rate {r['rate_hz']:g} Hz, {r['duration_s']:g} s, {r['ticks']} ticks "
        f"(period {1e6 / r['rate_hz']:.0f} us), {r['layout']} layout",
        f"    tick busy (read .. LCM)  p50 {b['p50']:7.0f}  p99 {b['p99']:7.0f}  max {b['max']:8.0f} us",
        f"    core compute             p50 {c['p50']:7.0f}  p99 {c['p99']:7.0f}  max {c['max']:8.0f} us",
        f"    lateness                 p50 {lt['p50']:7.0f}  p99 {lt['p99']:7.0f}  max {lt['max']:8.0f} us",
        f"    overruns {r['overruns']} ({r['overrun_pct']:.4f} %), periods skipped "
        f"{r['skipped_periods']}, gc runs {r['gc_runs']}",
        f"    of the overruns: {r['overruns_after_late_wakeup']} in ticks that slept and woke more "
        f"than 500 us late ({r['late_wakeups']} such wake-ups), "
        f"{r['overruns_while_descheduled']} in ticks whose thread got > 300 us less CPU time "
        f"than wall time ({r['descheduled_ticks']} such ticks): the controller's loop thread "
        f"(SCHED_FIFO, own CPU) was not run in {r['overruns_thread_not_run']};",
        f"    of the first {a['kept']}: {a['roots']} roots, {a['followons']} follow-ons (started "
        f"late because the tick before overran); roots with the controller thread not run "
        f"{a['roots_controller_not_run']}, with the fake robot's thread (SCHED_FIFO, own CPU) "
        f"not run within a period {a['roots_fake_robot_not_run']} ({r['sim_stalls']} stalls "
        f"> 300 us, {r['sim_stall_ms']} ms in all), either {a['roots_machine']}, plus "
        f"{a['followons_of_machine']} follow-ons of those: machine {a['kept'] - a['own']}, "
        f"both threads running {a['own']} ({100.0 * a['own'] / max(1, r['ticks']):.3f} % of the "
        f"ticks); near a step of the VM's steal time {a['near_steal']} "
        f"({'/'.join(str(x) for x in r['steal_ms_per_cpu'])} ms per CPU in the run); "
        f"preempted by the guest kernel itself (RT throttling, a higher priority): controller "
        f"{r['ticks_preempted_in_guest']} ticks, fake robot {r['sim_stalls_preempted_in_guest']} "
        f"of its stalls",
        f"    CAN frames per tick (received by the fake robot / sent by it, per SYNC step): "
        f"{r['frames_host_to_robot_per_tick']:.2f} host->robot + "
        f"{r['frames_robot_to_host_per_tick']:.2f} robot->host = {fpt:.2f} on {r['n_buses']} "
        f"buses (protocol, {r['layout']} layout: {r['nominal_frames_per_tick'][0]:.2f} + "
        f"{r['nominal_frames_per_tick'][1]:.2f})",
        f"    robot: {'walked' if r['walked'] else 'did NOT walk'}, {r['steps_completed']} steps, "
        f"final state {r['final_state']}, faults {r['faults']}"
        + (f": FAULT at t={r['fault_at_s']:.2f} s ({r['fault_reason']}); from then on the "
           "loop sent the safe state (no core compute)" if r["fault_reason"] else ""),
        f"    sustained (<= {MAX_OVERRUN_PCT} % overruns, no fault): "
        f"{'YES' if r['sustained'] else 'NO'}",
        f"    fake robot: {r['sim_prepared_replies_pct']:.1f} % of the SYNCs answered with the "
        f"prepared reply, physics not simulated after stalls {r['sim_physics_skipped_s']:.3f} s",
        f"    machine: this benchmark's processes used {r['cpu_ours']:.2f} CPUs, everything else "
        f"(other processes, interrupts) {r['cpu_others']:.2f} of {os.cpu_count()}; load average "
        f"{r['loadavg_start']} at the start, {r['loadavg_end']} at the end",
    ]


# ====================================================================== main
def _floor_duration(s: str) -> float:
    """0 (skip) or 1..3600 s."""
    v = float_arg(0.0, 3600.0, "s")(s)
    if 0.0 < v < 1.0:
        raise argparse.ArgumentTypeError(f"must be 0 (skip) or in [1.0, 3600.0] s, got {s!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog="python bench/bench_hil.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float_arg(1.0, 3600.0, "s"), default=60.0,
                    help="the 500 Hz run (s, default 60)")
    ap.add_argument("--rates", type=float_list_arg(50.0, 2000.0, "Hz", max_len=20),
                    default=[250.0, 333.333, 750.0, 1000.0],
                    help="other rates to try (Hz, comma-separated, the loop's 50..2000; 500 is "
                    "the main run)")
    ap.add_argument("--sweep-duration", type=float_arg(1.0, 3600.0, "s"), default=15.0,
                    help="s per other rate")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--floor-duration", type=_floor_duration, default=60.0,
                    help="s per machine-floor probe (2 ms, then 1 ms deadlines); 0 = skip")
    ap.add_argument("--floor-probe", default=None, help=argparse.SUPPRESS)   # internal
    ap.add_argument("--workdir", type=dir_arg(), default=None,
                    help="keep configs, logs and outputs here")
    ap.add_argument("--spy-log", type=path_arg("file"), default=None, metavar="LCMLOG",
                    help="only decode this log as lcm-spy would (no run)")
    ap.add_argument("--cache-dir", type=dir_arg(), default=None,
                    help="types jar cache (default ~/.cache)")
    ap.add_argument("--buses", type=path_arg("file"), default=None, metavar="FILE",
                    help="bus config of both processes (default config/buses.toml), e.g. "
                    "config/buses_fd_grouped.toml: its devices, layout and FD settings on "
                    "udp_multicast groups (hil.hil_run_config.buses_on_udp_multicast)")
    ap.add_argument("--tick-cost", action="store_true",
                    help="the 500 Hz run with hil controller --tick-cost: the table of the "
                         "tick's parts (hil.tick_cost)")
    ap.add_argument("--json", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    a = ap.parse_args(argv)
    if a.floor_probe:                       # the child of run_floor
        period_us, duration_s = (float(x) for x in a.floor_probe.split(","))
        print(json.dumps(floor_probe(period_us, duration_s), separators=(",", ":")))
        return 0
    if a.spy_log:
        cmd, table = spy_decode(Path(a.spy_log), a.cache_dir)
        print(f"hil spy, headless: {cmd}")
        print(table, end="")
        return 0
    rates = [] if a.no_sweep else a.rates
    try:                          # refused before the namespace and the work dir
        with tempfile.TemporaryDirectory(prefix="bench_hil_buses_") as tmp:
            buses_on_udp_multicast(a.buses or UDP_BUSES, Path(tmp) / "buses.toml")
    except ConfigError as e:
        ap.error(f"--buses: {e}")
    if not netns.inside():
        return netns.exec_inside([sys.executable, str(Path(__file__).resolve()), *argv], "bench_hil")
    work = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="bench_hil_"))
    work.mkdir(parents=True, exist_ok=True)
    buses = buses_on_udp_multicast(a.buses or UDP_BUSES, work / "buses.toml")
    layout = load_bus_config(buses).protocol.layout
    t0 = time.monotonic()
    print(f"bench_hil: controller + fake robot in real time, private network namespace, "
          f"{os.cpu_count()} CPUs; work dir {work}", flush=True)
    print(f"bench_hil: bus config {a.buses or UDP_BUSES} ({layout} layout"
          + (f", on udp_multicast: {buses}" if buses.parent == work.resolve() else "")
          + ")", flush=True)
    floors = []
    if a.floor_duration > 0:
        rt = _process_realtime()
        print(f"machine floor (no controller, no fake robot: one thread, SCHED_FIFO "
              f"{rt['fifo_priority']} on CPU {rt['cpu']}, mlockall, CPU latency request "
              f"{rt.get('cpu_latency_us', -1)} us, sleeping to absolute deadlines):", flush=True)
        for period_us in (2000.0, 1000.0):
            try:
                f = run_floor(period_us, a.floor_duration)
            except (RuntimeError, subprocess.TimeoutExpired, ValueError) as e:
                print(f"    {period_us / 1000:g} ms: probe failed: {e}", flush=True)
                continue
            floors.append(f)
            print(describe_floor(f), flush=True)
        if floors:
            print(f"    (real-time set-up of the probe: {'; '.join(floors[0]['setup'])})", flush=True)
    log = work / "run500.lcmlog"
    try:
        main_run = run_once(500.0, a.duration, work / "rate500", log, False, a.tick_cost, buses)
    except Exception as e:  # noqa: BLE001
        print(f"bench_hil: error: the 500 Hz run failed: {type(e).__name__}: {e} "
              f"(outputs in {work / 'rate500'})", file=sys.stderr)
        return 1
    print("\n".join(describe(main_run)), flush=True)
    if "tick_cost" in main_run:
        from hil.tick_cost import format_table
        print(format_table(main_run["tick_cost"]), flush=True)
    print(f"    real-time set-up: controller: {main_run['controller_rt']}; fake robot: "
          f"{main_run['sim_sched'] or 'default'}", flush=True)
    floor2 = next((f for f in floors if f["period_us"] == 2000.0), None)
    if floor2 is not None:
        slack = 2000.0 - main_run["busy_us"]["p50"]
        main_run["floor_pct_beyond_slack"] = round(floor_fraction_above(floor2, slack), 4)
        print(f"    machine floor for this loop: {main_run['floor_pct_beyond_slack']:.3f} % of the "
              f"probe's 2 ms wake-ups were later than this run's slack (2000 - busy p50 "
              f"{main_run['busy_us']['p50']:.0f} = {slack:.0f} us): the overruns the machine alone "
              f"would cause, against the loop's {main_run['overrun_pct']:.3f} %; missed by > 1 period: "
              f"{floor2['missed_pct']:.3f} %", flush=True)
    sweep = [main_run]
    for rate in rates:
        if abs(rate - 500.0) < 1e-9:
            continue
        try:
            r = run_once(rate, a.sweep_duration, work / f"rate{rate:g}", None, False,
                         buses=buses)
        except Exception as e:  # noqa: BLE001 - a rate the process cannot run at is a result
            r = {"rate_hz": rate, "sustained": False, "error": f"{type(e).__name__}: {e}"}
            print(f"  rate {rate:g} Hz: FAILED: {r['error']}", flush=True)
        else:
            print("\n".join(describe(r)), flush=True)
        sweep.append(r)
    sweep.sort(key=lambda r: r["rate_hz"])
    ok = [r["rate_hz"] for r in sweep if r.get("sustained")]
    print("\nrate sweep (overruns %, faults, sustained"
          + ("; machine floor: % of the probe's wake-ups later than the run's slack, "
             "period - busy p50, from the 2 ms probe up to 500 Hz, the 1 ms one above"
             if floors else "") + "):")
    by_period = {f["period_us"]: f for f in floors}
    for r in sweep:
        if "error" in r:
            print(f"  {r['rate_hz']:8.3f} Hz: run failed: {r['error']}")
            continue
        fl = by_period.get(2000.0 if r["rate_hz"] <= 500.0 else 1000.0)
        if fl is not None:
            r["floor_pct_beyond_slack"] = round(floor_fraction_above(
                fl, 1e6 / r["rate_hz"] - r["busy_us"]["p50"]), 4)
        floor_txt = (f", machine floor {r['floor_pct_beyond_slack']:.3f} %"
                     if "floor_pct_beyond_slack" in r else "")
        print(f"  {r['rate_hz']:8.3f} Hz: {r['overruns']:6d} overruns of {r['ticks']:6d} ticks "
              f"({r['overrun_pct']:.3f} %), busy p99 {r['busy_us']['p99']:.0f} us, lateness p99 "
              f"{r['lateness_us']['p99']:.0f} us, faults {r['faults']}, other load "
              f"{r['cpu_others']:.2f} CPUs, load average {r['loadavg_start']}{floor_txt}: "
              f"{'yes' if r['sustained'] else 'no'}")
    best = max(ok) if ok else None
    print(f"highest rate sustained with <= {MAX_OVERRUN_PCT} % overruns and no fault: "
          + (f"{best:g} Hz" if best else "none of the rates tried"))
    spy = None
    if shutil.which("java") and shutil.which("javac") and log.is_file():
        try:
            cmd, table = spy_decode(log, a.cache_dir)
            spy = {"command": cmd, "table": table}
            print(f"\nhil spy, headless (the 500 Hz run's LCM log decoded with the Java types):\n"
                  f"  {cmd}\n{table}", end="")
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            print(f"\nhil spy, headless: failed: {e}")
    else:
        print("\nhil spy, headless: skipped (no JDK, or no log)")
    print(f"bench_hil: done in {time.monotonic() - t0:.0f} s")
    if a.json:
        print(json.dumps({"buses": str(a.buses or UDP_BUSES), "layout": layout,
                          "main": main_run, "sweep": sweep, "highest_sustained_hz": best,
                          "spy": spy, "floor": [{k: v for k, v in f.items() if k != "hist"}
                                                for f in floors]}, separators=(",", ":")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
