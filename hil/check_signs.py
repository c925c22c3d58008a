"""``hil check-signs``: with the robot on a gantry, the operator moves one joint at a
time by hand, presses each foot's F/T sensor and tilts the robot; the routine
confirms each joint's sign, each F/T axis and the IMU frame against the model and
prints a table.

    hil check-signs [--config PROCESS.toml] [--port-base N] [--json]
                    [--only joints,ft,imu] [--joints l_knee,r_knee] [--timeout-s S]

The sequence is ``robot.sign_check.SEQUENCE`` (the fake robot's gantry script plays
the same one: ``sim_target.gantry_script``). Each prompt says what to do and, for a
joint, what its positive direction does to the foot, computed from the model
(``robot.kinematics`` on robot/hubo.xml). Nothing needs a key: the motion itself
advances the routine (``hil.check_signs_judge``: baseline, motion, return).

It opens the buses as ``hil device`` does, holding the buses' lock (exit 1 naming the
pid while ``hil controller`` holds it), and sends only SYNC and
``JointCommands.safe()``: every motor in DAMPING, never enabled. DAMPING rather
than OFF: it is the controller's own safe state and the drivers' watchdog state,
and a leg that slips out of the operator's hands swings down slowly instead of
falling free, while a hand still moves it easily.

Exit 0 if every row PASSes, 1 if any FAILs (or the buses cannot be used), 2 on bad
options or config.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from robot import sign_check as sc
from robot.config import ConfigError
from robot.options import ArgParser, float_arg, int_arg, path_arg
from robot.types import JOINT_NAMES, JointCommands

PROG = "hil check-signs"
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller_process.toml"
DEFAULT_TIMEOUT_S = 30.0
MIN_CM, MIN_DEG = 0.5, 1.0      # the description leaves out smaller displacements


def _names(allowed: tuple[str, ...], what: str) -> Callable[[str], list[str]]:
    def conv(s: str) -> list[str]:
        out = [x.strip() for x in s.split(",") if x.strip()]
        bad = [x for x in out if x not in allowed]
        if not out or bad:
            raise argparse.ArgumentTypeError(
                f"must be a comma list of {what} ({', '.join(allowed)}), got {s!r}")
        return out
    conv.__name__ = what
    return conv


def build_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog=PROG, description="confirm each joint's sign, each F/T axis and the IMU "
                   "frame against the model, the robot on a gantry, moved by hand")
    ap.add_argument("--config", type=path_arg("file"), default=DEFAULT_CONFIG,
                    help="process config (its bus config names the devices)")
    ap.add_argument("--port-base", type=int_arg(1024, 65000), default=None,
                    help="udp_multicast buses on ports BASE, BASE+1, ... (as hil controller's)")
    ap.add_argument("--json", action="store_true",
                    help="prompts to stderr; the last stdout line is one JSON object")
    ap.add_argument("--only", type=_names(sc.GROUPS, "groups"), action="append", default=None,
                    help="only these groups (repeatable or a comma list): joints, ft, imu")
    ap.add_argument("--joints", type=_names(JOINT_NAMES, "joints"), default=None,
                    help="only these joints (comma list), in the sequence's order")
    ap.add_argument("--timeout-s", type=float_arg(0.1, 3600.0, "s"), default=DEFAULT_TIMEOUT_S,
                    help=f"how long to wait for each motion (default {DEFAULT_TIMEOUT_S:g} s)")
    return ap


# ------------------------------------------------------------------ the model's words
def _along(v: float, pos: str, neg: str, unit: str, scale: float, minimum: float) -> str | None:
    x = v * scale
    if abs(x) < minimum:
        return None
    return f"{pos if x > 0 else neg} {abs(x):.0f} {unit}" if unit == "deg" else \
        f"{pos if x > 0 else neg} {abs(x):.1f} {unit}"


def joint_description(kin, q: np.ndarray, joint: str, dq: float) -> str:
    """What +``dq`` rad of ``joint`` does to its foot at pose ``q``: the sole centre's
    displacement and the sole's rotation in the pelvis frame (forward kinematics)."""
    import pinocchio as pin
    k = 0 if joint.startswith("l_") else 1
    i = JOINT_NAMES.index(joint)
    a = kin.measure(np.asarray(q, float))
    p0, r0 = a.foot_pos[k].copy(), a.foot_rot[k].copy()
    q1 = np.array(q, float)
    q1[i] += dq
    b = kin.measure(q1)
    d = b.foot_pos[k] - p0
    w = pin.log3(b.foot_rot[k] @ r0.T)        # pelvis frame
    moves = [m for m in (_along(d[0], "forward", "back", "cm", 100, MIN_CM),
                         _along(d[1], "left", "right", "cm", 100, MIN_CM),
                         _along(d[2], "up", "down", "cm", 100, MIN_CM)) if m]
    turns = [m for m in (_along(w[2], "the toes turn left", "the toes turn right", "deg",
                                np.degrees(1), MIN_DEG),
                         _along(w[1], "the toes go down", "the toes go up", "deg",
                                np.degrees(1), MIN_DEG),
                         _along(w[0], "the sole's left edge goes up", "the sole's left edge goes down",
                                "deg", np.degrees(1), MIN_DEG)) if m]
    foot = "left" if k == 0 else "right"
    parts = ([f"the {foot} foot moves " + " and ".join(moves)] if moves else []) + turns
    return "; ".join(parts) if parts else f"the {foot} foot does not move"


def prompts(motions: Sequence[sc.Motion], q: np.ndarray, kin=None) -> list[str]:
    """The prompt of each motion; a joint's with its model-derived description."""
    if kin is None and any(m.group == "joints" for m in motions):
        from robot import MODEL_PATH
        from robot.kinematics import LegKinematics
        kin = LegKinematics(MODEL_PATH)
    return [f"{m.prompt} ({joint_description(kin, q, m.joint, m.amount)})" if m.group == "joints"
            else m.prompt for m in motions]


# ------------------------------------------------------------------ the table
def table(rows: list[dict]) -> list[str]:
    head = f"{'row':<22} {'expected':<18} {'seen':<30} result  fix"
    out = [head, "-" * len(head)]
    for r in rows:
        out.append(f"{r['row']:<22} {r['expected']:<18} {r.get('seen', ''):<30} "
                   f"{r['result']:<7} {r['fix']}")
    n_fail = sum(r["result"] != "PASS" for r in rows)
    out.append(f"{len(rows) - n_fail}/{len(rows)} PASS" + (f", {n_fail} FAIL" if n_fail else ""))
    return out


# ------------------------------------------------------------------ the bus
def run_sequence(bus, motions: Sequence[sc.Motion], rate_hz: float, paced: bool,
                 timeout_s: float, say: Callable[[str], None]) -> list[dict]:
    """Every motion on ``bus``: SYNC, feedback, ``JointCommands.safe()`` each tick."""
    from hil.check_signs_judge import Follower, judge
    from hil.doctor_checks_devices import WARMUP_TICKS
    period = 1.0 / rate_hz
    safe = JointCommands.safe()                 # DAMPING, zero torque: never an enable
    t0 = time.monotonic()
    k = 0

    def tick():
        nonlocal k
        if paced:
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        s = bus.read(k * period)
        bus.write(safe)
        k += 1
        return s

    s = None
    for _ in range(WARMUP_TICKS):
        s = tick()
    texts = prompts(motions, s.q if s is not None else np.zeros(len(JOINT_NAMES)))
    rows: list[dict] = []
    for n, (m, text) in enumerate(zip(motions, texts), 1):
        f = Follower(m, rate_hz, timeout_s)
        prompted = False
        while True:
            done = f.feed(tick())
            if f.waiting and not prompted:
                say(f"[{n}/{len(motions)}] {text}")
                prompted = True
            if done:
                break
        r = judge(f.rec, timeout_s)
        say("    " + ", ".join(f"{x['row']}: {x['result']} ({x.get('seen', '')})" for x in r))
        rows += r
    return rows


def _on_bus(a: argparse.Namespace, loaded, motions) -> int:
    from hil.device_cli import BusUnavailable, held_bus
    say = (lambda t: print(t, file=sys.stderr, flush=True)) if a.json else \
        (lambda t: print(t, flush=True))
    try:
        with held_bus(loaded, a.port_base, PROG, "stop it first (the check moves the robot by "
                      "hand, with every motor in DAMPING)") as bus:
            rows = run_sequence(bus, motions, loaded.process.loop.rate_hz,
                                loaded.process.loop.clock == "realtime", a.timeout_s, say)
    except BusUnavailable as e:
        print(e, file=sys.stderr)
        return 1
    ok = all(r["result"] == "PASS" for r in rows)
    out = sys.stderr if a.json else sys.stdout
    print("\n".join(table(rows)), file=out)
    if a.json:
        print(json.dumps({"ok": ok, "rows": rows}))
    return 0 if ok else 1


def select(a: argparse.Namespace) -> tuple[sc.Motion, ...]:
    groups = tuple(g for lst in a.only for g in lst) if a.only else sc.GROUPS
    if a.joints and "joints" not in groups:
        raise ConfigError("--joints: the joints group is not selected (--only)")
    return sc.select(groups, tuple(a.joints) if a.joints else None)


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    from hil.process_config import load_process_config
    try:
        motions = select(a)
        loaded = load_process_config(a.config)
    except ConfigError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    return _on_bus(a, loaded, motions)


if __name__ == "__main__":   # run the importable module
    from hil.check_signs import main as _main
    sys.exit(_main())
