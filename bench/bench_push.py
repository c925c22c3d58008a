"""Push-recovery figures (not a test): survival over evenly spaced phases of single
support, and the largest survived impulse per direction (and inward), in direct mode.

    python bench/bench_push.py phases [--impulse-lateral 30 --impulse-forward 20 --impulse-inward 20]
    python bench/bench_push.py max [--step 5]
    python bench/bench_push.py terrain [--height 0.02 --seeds 5]
    python bench/bench_push.py noise [--seeds 10]
`noise`: the mid-single-support pushes (30 Ns lateral, 20 Ns forward - the paper's -
35 Ns lateral, 30 Ns forward, 20 Ns inward) with sensor noise (`--noise-scale 1`) over
noise seeds 0..N-1: a survival *rate* per push. A single seeded run sits on one side of
a chaotic boundary (a few ms of touchdown timing decide some cases); the rate is the
figure to compare variants with, as is terrain over many seeds.
Prints one line per run and a summary; results relate to the LIP capturability bounds of
DESIGN §5 for this robot (omega = 3.30 1/s, m = 80 kg).
"""
from __future__ import annotations

import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from robot.options import ArgParser, float_arg, int_arg  # noqa: E402
from hil.scenarios import ScenarioOptions, run_push, run_terrain  # noqa: E402

PHASES = [0.05 + 0.1 * i for i in range(10)]


def _push(args):
    """(direction, impulse, phase, inward[, noise seed]): with a seed, sensor noise 1."""
    direction, impulse, phase, inward, *seed = args
    opts = ScenarioOptions(noise_scale=1.0, seed=seed[0]) if seed else ScenarioOptions()
    r = run_push(direction, impulse, phase=phase, inward=inward, opts=opts)
    return args, r.survived, r.reason


NOISY_PUSHES = [("left", 30.0, False), ("right", 30.0, False), ("forward", 20.0, False), ("left", 35.0, False),
                ("right", 35.0, False), ("forward", 30.0, False), ("left", 20.0, True), ("right", 20.0, True)]


def _terrain(args):
    h, seed = args
    r = run_terrain(h, 20, 0.15, opts=ScenarioOptions(seed=seed))
    return args, r.survived, r.reason, r.steps_completed


def main(argv=None) -> int:
    impulse = float_arg(0.0, 200.0, "Ns", lo_open=True)
    ap = ArgParser(prog="bench_push.py")
    ap.add_argument("what", choices=["phases", "max", "terrain", "noise"])
    ap.add_argument("--impulse-lateral", type=impulse, default=30.0)
    ap.add_argument("--impulse-forward", type=impulse, default=20.0)
    ap.add_argument("--impulse-inward", type=float_arg(0.0, 200.0, "Ns"), default=0.0,
                    help="also lateral inward pushes (both sides) of this impulse over the phases; 0 = not")
    ap.add_argument("--step", type=float_arg(0.5, 120.0, "Ns"), default=5.0,
                    help="impulse increment of `max` (up to 120 Ns)")
    ap.add_argument("--height", type=float_arg(0.0, 0.1, "m", lo_open=True), default=0.02)
    ap.add_argument("--seeds", type=int_arg(1, 10000), default=5)
    ap.add_argument("--jobs", type=int_arg(1, 256), default=2)
    a = ap.parse_args(argv)
    with ProcessPoolExecutor(a.jobs) as ex:
        if a.what == "phases":
            kinds = [(d, a.impulse_lateral if d in ("left", "right") else a.impulse_forward, False)
                     for d in ("left", "right", "forward")]
            if a.impulse_inward > 0:
                kinds += [(d, a.impulse_inward, True) for d in ("left", "right")]
            jobs = [(d, J, round(f, 2), inward) for d, J, inward in kinds for f in PHASES]
            res = list(ex.map(_push, jobs))
            for d, J, inward in kinds:
                rows = [r for r in res if r[0][0] == d and r[0][3] == inward]
                ok = sum(1 for r in rows if r[1])
                fails = [r[0][2] for r in rows if not r[1]]
                tag = f"{d}{' inward' if inward else ''}"
                print(f"{tag:15s} {J:.0f} Ns: survived {ok}/10 phases; failed at F = {fails}")
        elif a.what == "max":
            w, m = math.sqrt(9.81 / 0.90), 80.0
            for d, inward in (("left", False), ("right", False), ("forward", False), ("backward", False),
                              ("left", True), ("right", True)):
                best, J = 0.0, a.step
                while J <= 120:
                    (_, ok, why), = list(ex.map(_push, [(d, J, 0.5, inward)]))
                    if not ok:
                        break
                    best, J = J, J + a.step
                tag = f"{d}{' inward' if inward else ''}"
                print(f"{tag:16s} largest survived impulse {best:.0f} Ns at mid single support "
                      f"(CP jump {best / (m * w):.3f} m); first failure at {J:.0f} Ns")
        elif a.what == "noise":
            jobs = [(d, J, 0.5, inward, s) for d, J, inward in NOISY_PUSHES for s in range(a.seeds)]
            res = list(ex.map(_push, jobs))
            for d, J, inward in NOISY_PUSHES:
                ok = sum(1 for r in res if r[0][:4] == (d, J, 0.5, inward) and r[1])
                tag = f"{d}{' inward' if inward else ''}"
                print(f"{tag:15s} {J:.0f} Ns at mid single support, noise 1: survived {ok}/{a.seeds} noise seeds")
            print(f"survived {sum(1 for r in res if r[1])}/{len(res)} runs")
        else:
            res = list(ex.map(_terrain, [(a.height, s) for s in range(a.seeds)]))
            for (h, s), ok, why, steps in res:
                print(f"terrain {h:.3f} m seed {s}: {'survived' if ok else 'FELL: ' + why} ({steps} steps)")
            print(f"survived {sum(1 for r in res if r[1])}/{len(res)} seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
