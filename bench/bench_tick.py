"""The cost model of one tick, in one process (not a test): ``ControllerProcess`` over
``RobotBus`` on python-can ``virtual`` against the CAN emulator and MuJoCo, lock-step
(the emulator answers inside the drain, so nothing waits on a second process), the
robot standing then walking in place. ``hil.tick_cost`` times every part of the tick;
the fake robot's own time is its own part and is not in the loop's busy time.

    python bench/bench_tick.py [--seconds 20] [--rate-hz 500] [--json]
    python bench/bench_tick.py --buses config/buses_fd.toml \\
        --buses config/buses_fd_grouped.toml --rounds 3 --seconds 10   # layouts, alternating
    python bench/bench_tick.py --cprofile tick.prof [--seconds 60]   # + a cProfile of the run
    python -m pstats tick.prof                                       # (sort tottime, stats 30)

Prints the table of ``hil.tick_cost.format_table``: per part p50 / p99 / mean in
microseconds, the mean as a percentage of the period and as a multiple of the
reference workload measured in the same run. The same model in the real-time HIL
(two processes, CAN over UDP): ``hil controller --tick-cost`` (``bench/bench_hil.py
--tick-cost``).
"""
from __future__ import annotations

import cProfile
import dataclasses
import json
import os
import sys
import uuid

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import lcm  # noqa: E402

from drivers.factory import close_buses, open_buses  # noqa: E402
from drivers.robot_bus import RobotBus  # noqa: E402
from hil.controller_loop import ControllerProcess  # noqa: E402
from hil.operator_script import parse_script  # noqa: E402
from hil.process_config import load_process_config  # noqa: E402
from hil.robot_io import CanRobotIO  # noqa: E402
from hil.state_machine import State  # noqa: E402
from hil.tick_cost import TickCost, format_table  # noqa: E402
from drivers.bus_config import load_bus_config  # noqa: E402
from robot.options import ArgParser, float_arg, int_arg, out_path_arg, path_arg  # noqa: E402
from sim_target.can_emulator import CanEmulator, EmulatorConfig  # noqa: E402
from sim_target.lcm_sim_bridge import BridgedPlant  # noqa: E402
from sim_target.robot_sim import RobotSim  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, "config", "controller_process.toml")
SCRIPT = [{"command": "stand"}, {"command": "walk", "when_state": "stand", "for_s": 0.5}]


def build(rate_hz: float, buses_path: str | None = None):
    L = load_process_config(CONFIG)
    cfg, params, buses = L.process, L.params, L.buses
    if buses_path is not None:
        buses = load_bus_config(buses_path)
    if rate_hz != cfg.loop.rate_hz:
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, rate_hz=rate_hz))
        params = dataclasses.replace(params, rate_hz=rate_hz)
    vb = buses.as_virtual(f"bench-{uuid.uuid4().hex}")
    emu_buses = open_buses(vb)
    lc = lcm.LCM("memq://")
    plant = BridgedPlant(lambda: RobotSim(com_height=params.com_height), lc=lc, gt_rate_hz=20.0,
                         log=lambda s: None)
    emu = CanEmulator(plant, vb, EmulatorConfig(control_rate_hz=rate_hz), buses=emu_buses)
    bus = RobotBus(vb, poll=emu.poll)
    lines: list[str] = []
    proc = ControllerProcess(cfg, params, CanRobotIO(bus), lc, script=parse_script(
        {"command": SCRIPT}), out=lines.append, lease_clock=lambda: proc.t)
    return proc, emu, bus, emu_buses, lines


def run_once(rate_hz: float, seconds: float, buses_path: str | None = None,
             cprofile=None) -> dict:
    """One lock-step run; the tick-cost summary (with state, steps and the buses)."""
    proc, emu, bus, emu_buses, lines = build(rate_hz, buses_path)
    cost = TickCost(1.0 / rate_hz)
    cost.attach(proc)
    cost.wrap(bus, "_poll", "fake_robot")     # the emulator, called inside the drain
    prof = cProfile.Profile() if cprofile else None
    try:
        if prof:
            prof.enable()
        proc.run(max_ticks=int(seconds * rate_hz))
        if prof:
            prof.disable()
            prof.dump_stats(str(cprofile))
        cost.finish()
    finally:
        proc.close()
        bus.close()
        close_buses(emu_buses)
    s = cost.summary()
    s.update({"state": proc.sm.state.value, "steps_completed": proc.ctrl.steps_completed,
              "fault_reason": proc.sm.fault_reason, "rate_hz": rate_hz,
              "buses": buses_path or "(controller_process.toml's)",
              "walked": proc.sm.state in (State.WALK, State.STAND)
              and proc.ctrl.steps_completed > 0})
    return s


def _report(s: dict) -> None:
    print(f"== buses {s['buses']}")
    print(format_table(s))
    print(f"state {s['state']}, steps {s['steps_completed']}, walked: {s['walked']}"
          + (f", fault: {s['fault_reason']}" if s["fault_reason"] else ""))


def _comparison(runs: dict[str, list[dict]], key: str = "mean_us") -> str:
    """Per part, the mean over the rounds of each buses file's ``key`` (mean us, or
    mean per reference workload: the machine's speed of the moment divided out), and
    each file's ratio to the first file's (the runs alternate, so the ratios share
    the machine)."""
    names = list(runs)
    mean = {n: {k: sum(r["parts"][k][key] or 0.0 for r in rs) / len(rs)
                for k in rs[0]["parts"]} for n, rs in runs.items()}
    lines = [f"{key} per tick over {len(runs[names[0]])} alternating rounds "
             f"(ratio to {names[0]})"]
    lines.append(f"{'part':16s}" + "".join(f" {os.path.basename(n)[:24]:>24s}" for n in names))
    for k in mean[names[0]]:
        base = mean[names[0]][k]
        cells = "".join(f" {mean[n][k]:12.4g} ({mean[n][k] / base if base else 0:5.2f}x)    "
                        for n in names)
        lines.append(f"{k:16s}{cells}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = ArgParser(prog="bench_tick.py")
    ap.add_argument("--seconds", type=float_arg(1.0, 3600.0, "s"), default=20.0,
                    help="controller time walking in place")
    ap.add_argument("--rate-hz", type=float_arg(100.0, 2000.0, "Hz"), default=500.0)
    ap.add_argument("--buses", type=path_arg("file"), action="append", default=None,
                    metavar="FILE", help="bus config instead of controller_process.toml's; "
                    "repeat it to compare layouts (the runs alternate, --rounds times)")
    ap.add_argument("--rounds", type=int_arg(1, 100), default=1,
                    help="with several --buses: alternate the runs this many rounds")
    ap.add_argument("--cprofile", type=out_path_arg(), default=None,
                    help="also write a cProfile of the run here (pstats format)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    paths = [str(b) for b in a.buses] if a.buses else [None]
    runs: dict = {p: [] for p in paths}
    for r in range(a.rounds):
        for path in paths if r % 2 == 0 else paths[::-1]:     # A B, B A, ...: no order bias
            runs[path].append(run_once(a.rate_hz, a.seconds, path,
                                       a.cprofile if len(paths) == 1 else None))
    for path in paths:
        _report(runs[path][-1])
    if a.cprofile and len(paths) == 1:
        print(f"cProfile written to {a.cprofile}: python -m pstats {a.cprofile}")
    if len(paths) > 1:
        print(_comparison({str(p): r for p, r in runs.items()}))
        print(_comparison({str(p): r for p, r in runs.items()}, "mean_per_reference"))
    if a.json:
        print(json.dumps({str(p): r for p, r in runs.items()} if len(paths) > 1
                         else runs[paths[0]][-1]))
    return 0 if all(r["walked"] for rs in runs.values() for r in rs) else 1


if __name__ == "__main__":
    sys.exit(main())
