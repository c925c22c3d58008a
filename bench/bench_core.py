"""Benchmark of the control core (not a test): per-tick compute time of
WalkingController.step over >= 10,000 ticks of walking in place with sensor noise, and
direct-mode speed (physics + core) as a multiple of real time.

    python bench/bench_core.py [--ticks N]
prints p50 / p99 / max in microseconds and the real-time factor; GC is frozen as in
the controller process.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hil.control.controller import WalkingController  # noqa: E402
from hil.control.types import Gait, OperatorIntent  # noqa: E402
from hil.controller_config import load_controller_params  # noqa: E402
from sim_target.robot_sim import RobotSim  # noqa: E402
from sim_target.sensor_model import NoiseParams, SensorModel  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=10000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    p = load_controller_params()
    sim = RobotSim(com_height=p.com_height)
    ctrl = WalkingController(p)
    noise = SensorModel(NoiseParams(), 1.0, 0)
    intent = OperatorIntent(Gait.WALK, 0, 0.0)   # walk in place until the end
    dt = p.dt
    core = np.empty(a.ticks)
    gc.collect()
    gc.freeze()
    gc.disable()
    t_wall0 = time.perf_counter()
    t = 0.0
    for i in range(a.ticks):
        s = noise.apply(sim.sensors(t))
        t0 = time.perf_counter()
        cmd = ctrl.step(s, intent)
        core[i] = time.perf_counter() - t0
        sim.set_commands(cmd)
        sim.advance(dt)
        t += dt
    wall = time.perf_counter() - t_wall0
    gc.enable()
    fallen = sim.ground_truth().fallen
    us = core * 1e6
    res = {"ticks": a.ticks, "core_p50_us": float(np.percentile(us, 50)), "core_p99_us": float(np.percentile(us, 99)),
           "core_max_us": float(us.max()), "direct_realtime_factor": (a.ticks * dt) / wall,
           "core_share_of_wall": float(core.sum() / wall), "fallen": bool(fallen), "load_avg": os.getloadavg()[0]}
    print(f"control core step: p50 {res['core_p50_us']:.0f} us, p99 {res['core_p99_us']:.0f} us, "
          f"max {res['core_max_us']:.0f} us over {a.ticks} ticks (walking in place, noise on)")
    print(f"direct mode: {res['direct_realtime_factor']:.2f}x real time "
          f"(core {100 * res['core_share_of_wall']:.0f} % of the wall time); robot fallen: {fallen}; "
          f"load average {res['load_avg']:.2f}")
    if a.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
