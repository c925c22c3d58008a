"""`hil bench ablation` as a function: the ladder's cells not yet in the results file run
through the executor with a progress bar, the file rewritten after each (resumable, as
`hil bench push`), a summary line per finished cell; returns the document and its rows
(ablation.ladder_rows)."""
from __future__ import annotations

from pathlib import Path

from hil.bench import results_file
from hil.bench.ablation import KIND, POSITION_FIRST, AblationCell, ladder, ladder_rows, run_ablation_cell
from hil.bench.capturability import limits_from_params
from hil.bench.executor import run_resumable
from hil.bench.grid import DIRECTION_NOTE
from hil.bench.push_cell import REPLICA_RULE, PushOptions, controller_params, total_mass
from hil.bench.push_sweep import ROBUST_RULE

ROW_RULE = "each row: per direction the median over the grid's phases of the largest survived push"


def rungs(variants: set) -> list[dict]:
    """The ladder's rungs among `variants`, in ladder order, as the results file keeps them;
    each compared with the last rung before it that is measured (position-first: with the
    shipped controller)."""
    out: list[dict] = []
    for v in ladder():
        if v.name not in variants:
            continue
        cmp = v.compare_to
        if v.name != POSITION_FIRST.name and out:
            cmp = out[-1]["name"] if out[-1]["name"] != POSITION_FIRST.name else cmp   # the last rung measured
        out.append({"name": v.name, "label": v.label, "off": list(v.off), "compare_to": cmp})
    return out


def new_document(cells: list[AblationCell], o: PushOptions, command: str | None = None) -> dict:
    mass = total_mass(o)
    lim = limits_from_params(controller_params(o), mass)
    return {"format": results_file.FORMAT, "kind": KIND, "options": o.to_json(), "command": command,
            "directions": DIRECTION_NOTE, "replica_rule": REPLICA_RULE, "robust_rule": ROBUST_RULE,
            "row_rule": ROW_RULE, "ladder": rungs({c.variant for c in cells}), "grid": [c.key for c in cells], "mass_kg": mass,
            "omega": lim.omega, "provenance": results_file.provenance(), "cells": {}}


def summary_line(res: dict) -> str:
    c = res["cell"]
    found = f"{'>=' if res['capped'] else ''}{res['found_ns']:g}"
    return (f"{res['variant']:20s} {c['direction']:8s} {c['support']:6s} {c['phase']:.2f} {c['form']:8s}: "
            f"{found:>5s} Ns ({res['found_mps']:.2f} m/s); {len(res['runs'])} runs")


def run_ablation_sweep(cells: list[AblationCell], o: PushOptions, out: str | Path | None = None, jobs: int = 1,
                       cluster=None, progress: bool = True, echo=print,
                       command: str | None = None) -> tuple[dict, list[dict]]:
    doc = new_document(cells, o, command)
    if out is not None:
        # cells of the file this command does not ask for stay in it (another --variants)
        doc["cells"] = results_file.load(out, KIND, doc["options"])
        doc["grid"] += [k for k in doc["cells"] if k not in set(doc["grid"])]
        doc["ladder"] = rungs({r.get("variant") for r in doc["cells"].values()} | {c.variant for c in cells})
    run_resumable(run_ablation_cell, cells, o, doc, out, jobs=jobs, cluster=cluster, progress=progress,
                  echo=echo, line_of=lambda cell, res: summary_line(res))
    shown = dict(doc, cells={c.key: doc["cells"][c.key] for c in cells if c.key in doc["cells"]})
    return doc, ladder_rows(shown)
