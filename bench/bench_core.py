"""Benchmark of the control core (not a test): per-tick compute time of
WalkingController.step over >= 10,000 ticks of walking in place with sensor noise, and
direct-mode speed (physics + core) as a multiple of real time. The same ticks are then
replayed through a fresh controller from the recorded samples and timed without physics in
between (the controller is deterministic, the commands are checked identical).

    python bench/bench_core.py [--ticks N] [--json] [--cprofile FILE] [--slow N]
prints p50 / p99 / max in microseconds and the real-time factor; GC is frozen as in
the controller process. `--cprofile FILE` profiles the replay (a second replay, after the
timed one: the profiler's overhead never enters the figures) and writes its pstats to
FILE, printing the top functions by own time; `--slow N` lists the N slowest replayed
ticks with the plan's phase and support at each (what the p99 ticks are).
"""
from __future__ import annotations

import cProfile
import gc
import json
import os
import pstats
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from robot.options import ArgParser, int_arg, out_path_arg  # noqa: E402
from hil.control.controller import WalkingController  # noqa: E402
from robot.types import Gait, OperatorIntent  # noqa: E402
from hil.controller_config import load_controller_params  # noqa: E402
from sim_target.robot_sim import RobotSim  # noqa: E402
from sim_target.sensor_model import NoiseParams, SensorModel  # noqa: E402


def main(argv=None) -> int:
    ap = ArgParser(prog="bench_core.py")
    ap.add_argument("--ticks", type=int_arg(100, 10_000_000, "ticks"), default=10000)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cprofile", type=out_path_arg(), default=None, metavar="FILE",
                    help="profile a second replay with cProfile, write its pstats to FILE")
    ap.add_argument("--slow", type=int_arg(0, 1000, "slow"), default=0, metavar="N",
                    help="list the N slowest replayed ticks")
    a = ap.parse_args(argv)
    p = load_controller_params()
    sim = RobotSim(com_height=p.com_height)
    ctrl = WalkingController(p)
    noise = SensorModel(NoiseParams(), 1.0, 0)
    intent = OperatorIntent(Gait.WALK, 0, 0.0)   # walk in place until the end
    dt = p.dt
    core = np.empty(a.ticks)
    samples = []
    last_cmd = None
    gc.collect()
    gc.freeze()
    gc.disable()
    t_wall0 = time.perf_counter()
    t = 0.0
    for i in range(a.ticks):
        s = noise.apply(sim.sensors(t))
        samples.append(s)
        t0 = time.perf_counter()
        cmd = ctrl.step(s, intent)
        core[i] = time.perf_counter() - t0
        last_cmd = cmd
        sim.set_commands(cmd)
        sim.advance(dt)
        t += dt
    wall = time.perf_counter() - t_wall0
    fallen = sim.ground_truth().fallen
    us = core * 1e6
    # Replay: a fresh controller fed the recorded samples computes exactly the same ticks
    # (it is a deterministic function of its inputs); timed without MuJoCo stepping in
    # between, which evicts the core's data from the caches - as on the robot PC, where
    # the process does CAN I/O, not physics.
    replay = np.empty(a.ticks)
    ctrl2 = WalkingController(p)
    where = []
    for i, s in enumerate(samples):
        t0 = time.perf_counter()
        cmd2 = ctrl2.step(s, intent)
        replay[i] = time.perf_counter() - t0
        if a.slow:
            where.append((ctrl2.k, ctrl2.plan.segments[ctrl2.k].phase, ctrl2.support))
    gc.enable()
    same = bool(np.array_equal(cmd2.q_des, last_cmd.q_des) and np.array_equal(cmd2.tau_ff, last_cmd.tau_ff))
    rus = replay * 1e6
    res = {"ticks": a.ticks, "core_p50_us": float(np.percentile(us, 50)), "core_p99_us": float(np.percentile(us, 99)),
           "core_max_us": float(us.max()), "direct_realtime_factor": (a.ticks * dt) / wall,
           "core_share_of_wall": float(core.sum() / wall), "fallen": bool(fallen), "load_avg": os.getloadavg()[0]}
    print(f"control core step: p50 {res['core_p50_us']:.0f} us, p99 {res['core_p99_us']:.0f} us, "
          f"max {res['core_max_us']:.0f} us over {a.ticks} ticks (walking in place, noise on)")
    res.update({"replay_p50_us": float(np.percentile(rus, 50)), "replay_p99_us": float(np.percentile(rus, 99)),
                "replay_max_us": float(rus.max()), "replay_identical": same})
    print(f"control core step, replayed samples (no physics in between; identical commands: {same}): "
          f"p50 {res['replay_p50_us']:.0f} us, p99 {res['replay_p99_us']:.0f} us, max {res['replay_max_us']:.0f} us")
    print(f"direct mode: {res['direct_realtime_factor']:.2f}x real time "
          f"(core {100 * res['core_share_of_wall']:.0f} % of the wall time); robot fallen: {fallen}; "
          f"load average {res['load_avg']:.2f}")
    if a.slow:
        _print_slow(rus, where, a.slow)
    if a.cprofile:
        _profile_replay(p, samples, intent, a.cprofile)
    if a.json:
        print(json.dumps(res))
    return 0


def _print_slow(rus: np.ndarray, where: list, n: int) -> None:
    """The `n` slowest replayed ticks: index, time, plan segment, its phase, support."""
    print(f"slowest {n} replayed ticks (tick: us, segment, phase, support):")
    for i in np.argsort(rus)[::-1][:n]:
        k, phase, support = where[i]
        print(f"  {i}: {rus[i]:.0f} us, segment {k}, phase {int(phase)}, support {support}")


def _profile_replay(p, samples: list, intent, path: str) -> None:
    """A fresh controller replays `samples` under cProfile; pstats to `path`."""
    ctrl = WalkingController(p)
    prof = cProfile.Profile()
    prof.enable()
    for s in samples:
        ctrl.step(s, intent)
    prof.disable()
    prof.dump_stats(path)
    print(f"cProfile of the replay written to {path} (top 25 by own time):")
    pstats.Stats(prof).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    sys.exit(main())
