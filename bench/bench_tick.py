"""The cost model of one tick, in one process (not a test): ``ControllerProcess`` over
``RobotBus`` on python-can ``virtual`` against the CAN emulator and MuJoCo, lock-step
(the emulator answers inside the drain, so nothing waits on a second process), the
robot standing then walking in place. ``hil.tick_cost`` times every part of the tick;
the fake robot's own time is its own part and is not in the loop's busy time.

    python bench/bench_tick.py [--seconds 20] [--rate-hz 500] [--json]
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
from robot.options import ArgParser, float_arg, out_path_arg  # noqa: E402
from sim_target.can_emulator import CanEmulator, EmulatorConfig  # noqa: E402
from sim_target.lcm_sim_bridge import BridgedPlant  # noqa: E402
from sim_target.robot_sim import RobotSim  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, "config", "controller_process.toml")
SCRIPT = [{"command": "stand"}, {"command": "walk", "when_state": "stand", "for_s": 0.5}]


def build(rate_hz: float):
    L = load_process_config(CONFIG)
    cfg, params, buses = L.process, L.params, L.buses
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


def main(argv=None) -> int:
    ap = ArgParser(prog="bench_tick.py")
    ap.add_argument("--seconds", type=float_arg(1.0, 3600.0, "s"), default=20.0,
                    help="controller time walking in place")
    ap.add_argument("--rate-hz", type=float_arg(100.0, 2000.0, "Hz"), default=500.0)
    ap.add_argument("--cprofile", type=out_path_arg(), default=None,
                    help="also write a cProfile of the run here (pstats format)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    proc, emu, bus, emu_buses, lines = build(a.rate_hz)
    cost = TickCost(1.0 / a.rate_hz)
    cost.attach(proc)
    cost.wrap(bus, "_poll", "fake_robot")     # the emulator, called inside the drain
    prof = cProfile.Profile() if a.cprofile else None
    try:
        if prof:
            prof.enable()
        proc.run(max_ticks=int(a.seconds * a.rate_hz))
        if prof:
            prof.disable()
            prof.dump_stats(str(a.cprofile))
        cost.finish()
    finally:
        proc.close()
        bus.close()
        close_buses(emu_buses)
    walked = proc.sm.state in (State.WALK, State.STAND) and proc.ctrl.steps_completed > 0
    s = cost.summary()
    s.update({"state": proc.sm.state.value, "steps_completed": proc.ctrl.steps_completed,
              "fault_reason": proc.sm.fault_reason, "rate_hz": a.rate_hz})
    print(format_table(s))
    print(f"state {s['state']}, steps {s['steps_completed']}, walked: {walked}"
          + (f", fault: {s['fault_reason']}" if s["fault_reason"] else ""))
    if a.cprofile:
        print(f"cProfile written to {a.cprofile}: python -m pstats {a.cprofile}")
    if a.json:
        print(json.dumps(s))
    return 0 if walked else 1


if __name__ == "__main__":
    sys.exit(main())
