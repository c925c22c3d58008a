"""`hil bench terrain` as a function: success rates of walking over random blocks, an
unexpected step-down and a hole (sim_target.terrain: the geometry), with the controller's
adjustors and without them (ScenarioOptions ablation "no-adjustors"), over seeds.

A run is one (variant, kind, height, seed); a table cell is (variant, kind, height) over
every seed. Runs go through the push bench's executor and results file (resumable), with
a progress bar over runs and a summary line as each table cell completes.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

from hil.bench import results_file
from hil.bench.executor import run_resumable

KIND = "terrain"
KINDS = ("blocks", "step-down", "hole")
VARIANTS = {"adjustors": "none", "no-adjustors": "no-adjustors"}   # variant -> ScenarioOptions.ablation
BLOCK_HEIGHTS = (0.01, 0.02, 0.03, 0.04, 0.05)
STEP_DOWNS = (0.02, 0.05, 0.10)
QUICK = {"seeds": 2, "block_heights": (0.02,), "step_downs": (0.05,)}


@dataclass(frozen=True, order=True)
class TerrainRun:
    variant: str
    kind: str
    height: float     # m: block height, step-down height; the hole: its depth
    seed: int

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")

    @property
    def cell(self) -> str:
        return f"{self.variant}/{self.kind}/{self.height:.3f}"

    @property
    def key(self) -> str:
        return f"terrain/{self.cell}/{self.seed}"


@dataclass(frozen=True)
class TerrainOptions:
    noise_scale: float = 1.0
    payload_kg: float = 0.0
    block_steps: int = 20          # the paper's terrain walk: 20 steps of 0.15 m
    blind_steps: int = 10          # past the edge (0.50..0.65 m) and 0.8 m on
    step_length: float = 0.15
    latency_ticks: int = 0         # control-loop latency (sim_target.direct.DirectLoop)
    transport: str = "direct"      # direct | can (hil.can_loop.CanLoop)

    def to_json(self) -> dict:
        from hil.bench.push_cell import without_later_defaults
        return without_later_defaults(dataclasses.asdict(self))


def terrain_grid(seeds: int, variants=tuple(VARIANTS), block_heights=BLOCK_HEIGHTS, step_downs=STEP_DOWNS,
                 hole: bool = True) -> list[TerrainRun]:
    from hil.scenarios import blind_geometry
    kh = ([("blocks", h) for h in block_heights] + [("step-down", h) for h in step_downs]
          + ([("hole", blind_geometry()["hole_depth"])] if hole else []))
    runs = [TerrainRun(v, k, round(float(h), 4), s) for v in variants for k, h in kh for s in range(seeds)]
    return list(dict.fromkeys(runs))


def run_terrain_cell(run: TerrainRun, o: TerrainOptions) -> dict:
    """One run in a worker: its outcome (module-level: the executor pickles it)."""
    from hil.scenarios import ScenarioOptions, run_blind, run_terrain
    wall0 = time.time()
    opts = ScenarioOptions(seed=run.seed, payload_kg=o.payload_kg, noise_scale=o.noise_scale,
                           ablation=VARIANTS[run.variant], latency_ticks=o.latency_ticks, transport=o.transport)
    if run.kind == "blocks":
        r = run_terrain(run.height, o.block_steps, o.step_length, opts=opts)
    else:
        r = run_blind(run.kind, run.height, o.blind_steps, o.step_length, opts=opts)
    return {"key": run.key, "run": dataclasses.asdict(run), "survived": r.survived, "reason": r.reason,
            "fall_time_s": r.fall_time_s, "steps_completed": r.steps_completed,
            "distance_m": round(r.distance_m, 4), "edge_x_m": r.extra.get("edge_x_m"),
            "wall_s": round(time.time() - wall0, 2)}


def new_document(runs: list[TerrainRun], o: TerrainOptions) -> dict:
    from hil.scenarios import blind_geometry
    g = blind_geometry()
    geometry = {"edge_x_m": [g["edge_x_min"], g["edge_x_min"] + o.step_length], "hole_width_m": g["hole_width"],
                "hole_depth_m": g["hole_depth"], "note": "the edge from each seed; see sim_target/terrain.py"}
    return {"format": results_file.FORMAT, "kind": KIND, "options": o.to_json(), "variants": VARIANTS,
            "geometry": geometry, "grid": [r.key for r in runs], "provenance": results_file.provenance(),
            "cells": {}}


def run_terrain_sweep(runs: list[TerrainRun], o: TerrainOptions, out: str | Path | None = None, jobs: int = 1,
                      cluster=None, progress: bool = True, echo=print) -> tuple[dict, list[dict]]:
    from hil.bench.terrain_tables import rows_of, summary_line
    doc = new_document(runs, o)
    if out is not None:
        doc["cells"] = results_file.load(out, KIND, doc["options"])
    left: dict[str, int] = {}
    for r in runs:
        if r.key not in doc["cells"]:
            left[r.cell] = left.get(r.cell, 0) + 1

    def line_of(run, res) -> str | None:       # one line per table cell, when its seeds are done
        left[run.cell] -= 1
        if left[run.cell]:
            return None
        return summary_line(rows_of(doc, [r for r in runs if r.cell == run.cell])[0])
    run_resumable(run_terrain_cell, runs, o, doc, out, jobs=jobs, cluster=cluster, progress=progress,
                  echo=echo, unit="run", line_of=line_of)
    return doc, rows_of(doc, runs)
