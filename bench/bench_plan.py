"""The footstep plan's cost per update against the steps walked (not a test).

A plan walking on until stopped (`walk` with steps 0) grows by one segment a step. Each
update (the CP end-of-step recursion, a step adjustment, the final feet) should cost
the same after an hour of walking as after a minute; this prints the time per call at
growing plan sizes, the plan driven as the controller drives it (the history retired).

    python bench/bench_plan.py [--sizes 13,100,1000,5000] [--calls 2000]
"""
from __future__ import annotations

import os
import sys
import timeit

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hil.control.footsteps import FootstepPlan  # noqa: E402
from hil.control.lip import omega  # noqa: E402
from hil.controller_config import load_controller_params  # noqa: E402
from robot.options import ArgParser, int_arg  # noqa: E402


def _sizes(s: str) -> list[int]:
    import argparse
    try:
        v = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"a comma list of integers, got {s!r}") from None
    if not v or any(not 10 <= x <= 100000 for x in v):
        raise argparse.ArgumentTypeError(f"sizes must be in [10, 100000], got {s!r}")
    return v


def main(argv=None) -> int:
    ap = ArgParser(description="the footstep plan's cost per update against the steps walked")
    ap.add_argument("--sizes", type=_sizes, default=[13, 100, 1000, 5000], help="plan sizes (segments)")
    ap.add_argument("--calls", type=int_arg(10, 1000000), default=2000)
    a = ap.parse_args(argv)
    p = load_controller_params(None)
    w = omega(p.com_height)
    retire = getattr(FootstepPlan, "retire_before", None)
    print(f"history retired: {'yes' if retire else 'no (this tree has no FootstepPlan.retire_before)'}")
    for size in a.sizes:
        plan = FootstepPlan.walk(w, p.gait, ((0.0, 0.1), (0.0, -0.1)), 0.0, 0, 0.0)
        k = 0
        while len(plan.segments) < size:
            k = len(plan.segments) - 3
            if retire:
                plan.retire_before(k)     # as the controller does every tick
            plan.extend_if_continuous(k)
        k = len(plan.segments) - 6
        if retire:
            plan.retire_before(k)
        n = a.calls
        rec = timeit.timeit(plan.recompute, number=n) / n * 1e6
        adj = timeit.timeit(lambda: (plan.adjust_step(k, (0.001, 0.0), 0.0), plan.adjust_step(k, (0.0, 0.0), 0.0)),
                            number=n // 2) / n * 1e6
        feet = timeit.timeit(lambda: plan.feet_after(len(plan.segments) - 1), number=n) / n * 1e6
        print(f"{len(plan.segments):6d} segments: recompute {rec:8.1f} us, adjust_step {adj:8.1f} us, "
              f"feet_after {feet:7.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
