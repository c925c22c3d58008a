"""One cell of `hil bench push`, run in a worker: the largest survived push by
bisection (bisection.find_largest), each magnitude tried over the noise seeds 0..R-1.

Replica rule: a magnitude survives only if every replica survives (the replicas after a
failure are not run: they cannot change that).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

from hil.bench.bisection import find_largest
from hil.bench.grid import FORMS, RUN_PUSH_ARGS, PushCell

REPLICA_RULE = "all replicas (noise seeds 0..R-1) must survive"


@dataclass(frozen=True)
class PushOptions:
    payload_kg: float = 0.0
    noise_scale: float = 1.0
    seeds: int = 3
    rate_hz: float | None = None    # None: config/controller.toml's
    resolution_ns: float = 1.0
    start_ns: float = 16.0
    cap_ns: float = 200.0           # run_push's largest impulse
    steps: int = 12                 # run_push's steps (4 of warm-up before the push)
    latency_ticks: int = 0          # control-loop latency (sim_target.direct.DirectLoop)
    transport: str = "direct"       # direct | can (hil.can_loop.CanLoop)

    def to_json(self) -> dict:
        return without_later_defaults(dataclasses.asdict(self))


# options added after results files existed, at their defaults: left out of the options a
# results file is matched on, so that the older files resume
LATER_DEFAULTS = {"latency_ticks": 0, "transport": "direct"}


def without_later_defaults(d: dict) -> dict:
    for k, v in LATER_DEFAULTS.items():
        if k in d and d[k] == v:
            del d[k]
    return d


class CellError(RuntimeError):
    """A cell could not be measured (its push was never applied)."""


def controller_params(o: PushOptions):
    from hil.controller_config import load_controller_params
    p = load_controller_params(None)
    return p if o.rate_hz is None else dataclasses.replace(p, rate_hz=o.rate_hz)


def total_mass(o: PushOptions) -> float:
    from hil.bench.capturability import model_mass
    return model_mass(controller_params(o).robot_model) + o.payload_kg


def run_push_cell(cell: PushCell, o: PushOptions) -> dict:
    return measure_cell(cell, o, controller_params(o), cell.key)


def measure_cell(cell: PushCell, o: PushOptions, params, key: str) -> dict:
    """The largest survived push of one cell with controller `params`: bracket and
    bisection over the noise seeds, every replica must survive."""
    from hil.scenarios import ScenarioOptions, run_push
    wall0 = time.time()
    direction, inward = RUN_PUSH_ARGS[cell.direction]
    runs: list[dict] = []

    def survives(impulse: float) -> bool:
        for seed in range(o.seeds):
            opts = ScenarioOptions(seed=seed, payload_kg=o.payload_kg, noise_scale=o.noise_scale, params=params,
                                   latency_ticks=o.latency_ticks, transport=o.transport)
            r = run_push(direction, impulse, push_duration=FORMS[cell.form], phase=cell.phase, inward=inward,
                         steps=o.steps, opts=opts, support=cell.support)
            if not r.extra["pushed"]:
                raise CellError(f"{key}: the push was never applied ({r.reason})")
            runs.append({"impulse_ns": impulse, "seed": seed, "survived": r.survived, "reason": r.reason,
                         "sim_time_s": r.sim_time_s, "steps_to_recover": r.extra["steps_to_recover"]})
            if not r.survived:
                return False
        return True

    s = find_largest(survives, o.start_ns, o.resolution_ns, o.cap_ns)
    mass = total_mass(o)
    return {"key": key, "cell": dataclasses.asdict(cell), "found_ns": s.found,
            "found_mps": round(s.found / mass, 4), "first_failure_ns": s.first_failure, "capped": s.capped,
            "trials": [[m, ok] for m, ok in s.trials], "runs": runs, "wall_s": round(time.time() - wall0, 2)}
