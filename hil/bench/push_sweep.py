"""`hil bench push` as a function: the bounds of every cell, the cells not yet in the
results file run through the executor with a progress bar, the file rewritten after
each, a summary line per finished cell; returns the results document and its rows."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from hil.bench import results_file
from hil.bench.capturability import bounds_ns, limits_from_params
from hil.bench.executor import run_resumable
from hil.bench.grid import DIRECTION_NOTE, PushCell
from hil.bench.push_cell import REPLICA_RULE, PushOptions, controller_params, run_push_cell, total_mass
from hil.bench.tables import row, summary_line

KIND = "push"
ROBUST_RULE = "a magnitude counts only if every smaller magnitude tested in the cell also survived"


def bound_key(cell: PushCell) -> str:
    return f"{cell.direction}/{cell.support}/{cell.phase:.2f}"


def new_document(cells: list[PushCell], o: PushOptions) -> dict:
    mass = total_mass(o)
    lim = limits_from_params(controller_params(o), mass)
    bounds = {bound_key(c): bounds_ns(lim, c.direction, c.support, c.phase) for c in cells}
    return {"format": results_file.FORMAT, "kind": KIND, "options": o.to_json(), "directions": DIRECTION_NOTE,
            "replica_rule": REPLICA_RULE, "robust_rule": ROBUST_RULE, "grid": [c.key for c in cells],
            "mass_kg": mass, "omega": lim.omega, "limits": dataclasses.asdict(lim), "bounds_ns": bounds,
            "provenance": results_file.provenance(), "cells": {}}


def rows_of(doc: dict, cells: list[PushCell]) -> list[dict]:
    return [row(doc["cells"][c.key], doc["bounds_ns"][bound_key(c)], doc["mass_kg"])
            for c in cells if c.key in doc["cells"]]


def run_push_sweep(cells: list[PushCell], o: PushOptions, out: str | Path | None = None, jobs: int = 1,
                   cluster=None, progress: bool = True, echo=print) -> tuple[dict, list[dict]]:
    doc = new_document(cells, o)
    if out is not None:
        doc["cells"] = results_file.load(out, KIND, doc["options"])
    run_resumable(run_push_cell, cells, o, doc, out, jobs=jobs, cluster=cluster, progress=progress, echo=echo,
                  line_of=lambda cell, res: summary_line(row(res, doc["bounds_ns"][bound_key(cell)],
                                                             doc["mass_kg"])))
    return doc, rows_of(doc, cells)
