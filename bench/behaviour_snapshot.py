"""Behaviour snapshot (not a test): the scenario JSON of a fixed set of runs, so that a
restructuring can show the controller unchanged bit for bit.

    python bench/behaviour_snapshot.py record -o before.json [--jobs 2] [--only PREFIX]
    python bench/behaviour_snapshot.py compare before.json after.json [--rename OLD=NEW ...]

The set: the README's direct-mode scenarios, the paper's pushes (30 Ns lateral both
sides, 20 Ns sagittal both ways), the 45 Ns pushes, terrain seeds 0-4 of 2-cm blocks,
the noise bench's pushes over noise seeds 0-9 (what `bench_push.py noise --seeds 10`
runs), and the lock-step HIL runs (`hil run`, a push over CAN). Every run is a `hil`
process with `--json`; its last line is kept minus the wall-clock keys and paths.
`compare` exits 1 and names every differing key; `--rename` maps a key renamed on
purpose (the CLI vocabulary).

The direct-mode runs are deterministic: compared bit for bit. The lock-step HIL runs
are not, on a loaded machine: a reply later than the bus's `rx_deadline_ms` is a missed
tick for the controller, and `hil run` sends its operator commands by wall clock, so
the tick they land on varies. Of those runs only the outcome is compared (`OUTCOME`),
unless `--strict`.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WALL_KEYS = {"wall_time_s", "wall_s", "loop", "elapsed_s", "log", "workdir"}
TIMING_DEPENDENT = ("hil-", "can-")      # run names whose figures depend on the machine's load
OUTCOME = ("survived", "fault_reason", "ok", "error")
NOISY_PUSHES = [("left", 30, False), ("right", 30, False), ("forward", 20, False), ("left", 35, False),
                ("right", 35, False), ("forward", 30, False), ("left", 20, True), ("right", 20, True)]


def runs() -> dict[str, list[str]]:
    r: dict[str, list[str]] = {
        "walk-40": ["scenario", "walk", "--steps", "40"],
        "walk-20-0.2": ["scenario", "walk", "--steps", "20", "--step-length", "0.2"],
        "walk-20-0.2-payload5": ["scenario", "walk", "--steps", "20", "--step-length", "0.2", "--payload-kg", "5"],
        "walk-20-0.2-noise1": ["scenario", "walk", "--steps", "20", "--step-length", "0.2", "--noise-scale", "1"],
        "stand-push10": ["scenario", "stand", "--duration", "10", "--impulse", "10",
                         "--direction", "forward"],
    }
    for d, j in (("left", 30), ("right", 30), ("forward", 20), ("backward", 20),
                 ("left", 45), ("right", 45), ("forward", 45)):
        r[f"push-{d}-{j}"] = ["scenario", "push", "--direction", d, "--impulse", str(j)]
    r["push-left-30-no-adjustors"] = ["scenario", "push", "--direction", "left", "--impulse", "30",
                                      "--ablation", "no-adjustors"]
    for s in range(5):
        r[f"terrain-0.02-seed{s}"] = ["scenario", "terrain", "--block-height", "0.02", "--steps", "20",
                                      "--step-length", "0.15", "--seed", str(s)]
    for d, j, inward in NOISY_PUSHES:
        for s in range(10):
            r[f"noise-{d}-{j}{'-inward' if inward else ''}-seed{s}"] = (
                ["scenario", "push", "--direction", d, "--impulse", str(j), "--noise-scale", "1", "--seed", str(s)]
                + (["--inward"] if inward else []))
    r["hil-run-lockstep"] = ["run", "--clock", "lockstep"]
    r["can-push-left-30"] = ["scenario", "push", "--transport", "can", "--direction", "left", "--impulse", "30"]
    return r


def _strip(v):
    """``v`` without the wall-clock keys and paths, at every depth."""
    if isinstance(v, dict):
        return {k: _strip(x) for k, x in v.items() if k not in WALL_KEYS}
    if isinstance(v, list):
        return [_strip(x) for x in v]
    return v


def _one(name: str, argv: list[str]) -> tuple[str, dict]:
    # this checkout's code first, whatever checkout the interpreter was installed from
    env = dict(os.environ, PYTHONPATH=ROOT)
    p = subprocess.run([sys.executable, "-m", "hil.cli"] + argv + ["--json"], capture_output=True, text=True,
                       cwd=ROOT, env=env, timeout=1800)
    try:
        d = json.loads(p.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        d = {"error": f"rc {p.returncode}: {(p.stderr or p.stdout).strip()[-400:]}"}
    return name, _strip(d)


def record(out: str, jobs: int, only: str | None) -> int:
    todo = {k: v for k, v in runs().items() if only is None or k.startswith(only)}
    res: dict[str, dict] = {}
    with ThreadPoolExecutor(jobs) as ex:
        for i, (name, d) in enumerate(ex.map(lambda kv: _one(*kv), todo.items()), 1):
            res[name] = d
            print(f"[{i}/{len(todo)}] {name}: survived={d.get('survived')} steps={d.get('steps_completed')}"
                  + (f" ERROR {d['error']}" if "error" in d else ""), flush=True)
    with open(out, "w") as f:
        json.dump(res, f, indent=1, sort_keys=True)
    print(f"wrote {len(res)} runs to {out}")
    return 1 if any("error" in d for d in res.values()) else 0


def compare(a_path: str, b_path: str, renames: list[str], strict: bool = False) -> int:
    ren = dict(r.split("=", 1) for r in renames)
    a, b = _strip(json.load(open(a_path))), _strip(json.load(open(b_path)))
    diffs = 0
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f"{name}: only in {'after' if name not in a else 'before'}")
            diffs += 1
            continue
        x = {ren.get(k, k): v for k, v in a[name].items()}
        y = b[name]
        if name.startswith(TIMING_DEPENDENT) and not strict:
            x = {k: v for k, v in x.items() if k in OUTCOME}
            y = {k: v for k, v in y.items() if k in OUTCOME}
        for k in sorted(set(x) | set(y)):
            if x.get(k, "<absent>") != y.get(k, "<absent>"):
                print(f"{name}.{k}: {x.get(k, '<absent>')!r} -> {y.get(k, '<absent>')!r}")
                diffs += 1
    print(f"{len(set(a) | set(b))} runs; {diffs} differences"
          + ("" if strict else f" (runs named {', '.join(p + '*' for p in TIMING_DEPENDENT)}: outcome only)"))
    return 1 if diffs else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="behaviour_snapshot.py")
    sub = ap.add_subparsers(dest="what", required=True)
    r = sub.add_parser("record")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--jobs", type=int, default=2)
    r.add_argument("--only", help="only the runs whose name starts with this")
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--rename", action="append", default=[], metavar="OLD=NEW")
    c.add_argument("--strict", action="store_true",
                   help="every key of every run (both files recorded on a quiet machine)")
    a = ap.parse_args(argv)
    if a.what == "record":
        return record(a.output, max(1, a.jobs), a.only)
    return compare(a.before, a.after, a.rename, a.strict)


if __name__ == "__main__":
    sys.exit(main())
