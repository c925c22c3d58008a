"""The push envelope as rows: one per cell, with the LIP bounds beside the found impulse
and their ratio, the IHMC level of the cell; CSV and the one-line summary per cell."""
from __future__ import annotations

import csv
from pathlib import Path

from hil.bench.grid import PushCell, ihmc_level_mps

COLUMNS = ("direction", "support", "phase", "form", "found_ns", "found_mps", "first_failure_ns", "capped",
           "runs", "bound0_ns", "bound1_ns", "bound2_ns", "boundN_ns", "ratio_1step", "ihmc_mps", "ihmc_ns")


def row(result: dict, bound: dict, mass_kg: float) -> dict:
    """One table row from a cell's result and its bounds (capturability.bounds_ns)."""
    c = result["cell"]
    dv = ihmc_level_mps(PushCell(**c))
    b1 = bound["1"]
    return {"direction": c["direction"], "support": c["support"], "phase": c["phase"], "form": c["form"],
            "found_ns": result["found_ns"], "found_mps": result["found_mps"],
            "first_failure_ns": result["first_failure_ns"], "capped": result["capped"], "runs": len(result["runs"]),
            "bound0_ns": round(bound["0"], 1), "bound1_ns": round(b1, 1), "bound2_ns": round(bound["2"], 1),
            "boundN_ns": round(bound["N"], 1), "ratio_1step": round(result["found_ns"] / b1, 3) if b1 > 0 else None,
            "ihmc_mps": dv, "ihmc_ns": None if dv is None else round(dv * mass_kg, 1)}


def summary_line(r: dict) -> str:
    ihmc = "" if r["ihmc_mps"] is None else f"; IHMC {r['ihmc_ns']:.0f} Ns ({r['ihmc_mps']:.1f} m/s)"
    found = f"{'>=' if r['capped'] else ''}{r['found_ns']:g}"
    ratio = "-" if r["ratio_1step"] is None else f"{r['ratio_1step']:.2f}"
    return (f"{r['direction']:8s} {r['support']:6s} {r['phase']:.2f} {r['form']:8s}: {found:>5s} Ns "
            f"({r['found_mps']:.2f} m/s); LIP 1-step {r['bound1_ns']:.0f} Ns, ratio {ratio}"
            f"{ihmc}; {r['runs']} runs")


def write_csv(path: str | Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if r[k] is None else r[k] for k in COLUMNS})
