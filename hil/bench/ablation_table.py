"""The ablation ladder as text, CSV and bars: one row per (variant, push form), per
direction the median over phases (Ns), its change against the row it is compared with
and the verdict ("does not help" where the median does not rise)."""
from __future__ import annotations

import csv
import textwrap
from pathlib import Path

from hil.bench.grid import DIRECTION_NOTE, DIRECTIONS, FORMS

COLUMNS = ("variant", "form", "direction", "median_ns", "phases", "compare_to", "delta_ns", "verdict", "label")
FORM_TEXT = {"impulse": "impulse over 0.1 s", "velocity": "velocity change over 50 ms"}


def _cell(r: dict, d: str) -> str:
    if d not in r["median_ns"]:
        return "-"
    m = f"{r['median_ns'][d]:g}"
    if r["delta_ns"] and d in r["delta_ns"]:
        m += f" ({r['delta_ns'][d]:+g})"
    return m


def ladder_lines(rows: list[dict]) -> list[str]:
    """The table per push form (plain text, fixed width)."""
    out = []
    dirs = [d for d in DIRECTIONS if any(d in r["median_ns"] for r in rows)]
    for form in FORMS:
        sel = [r for r in rows if r["form"] == form]
        if not sel:
            continue
        out.append(f"{FORM_TEXT[form]}: median over phases of the largest survived push, Ns "
                   f"(change against the row compared with)")
        out.append(f"{'variant':21s}" + "".join(f"{d:>14s}" for d in dirs) + "  verdict")
        for r in sel:
            out.append(f"{r['variant']:21s}" + "".join(f"{_cell(r, d):>14s}" for d in dirs) + f"  {r['verdict']}")
        out.append("")
    return out


def rung_lines(doc: dict) -> list[str]:
    """What each rung switches off and how, and what it is compared with."""
    out = []
    for v in doc["ladder"]:
        off = "; ".join(v["off"]) if v["off"] else "nothing (the shipped controller)"
        cmp = f", compared with {v['compare_to']}" if v["compare_to"] else ""
        what = "set" if v["name"] == "position-first" else "off"
        out.append(f"{v['name']:21s} {v['label']}{cmp}; {what}: {off}")
    return out


def ladder_text(doc: dict, rows: list[dict]) -> str:
    return "\n".join(["", "rungs (hil.bench.ablation):", *rung_lines(doc), "", *ladder_lines(rows)])


def csv_rows(rows: list[dict]) -> list[dict]:
    out = []
    for r in rows:
        for d in DIRECTIONS:
            if d in r["median_ns"]:
                delta = None if not r["delta_ns"] or d not in r["delta_ns"] else r["delta_ns"][d]
                out.append({"variant": r["variant"], "form": r["form"], "direction": d,
                            "median_ns": r["median_ns"][d], "phases": r["phases"][d], "compare_to": r["compare_to"],
                            "delta_ns": delta, "verdict": "" if delta is None else
                            ("helps" if delta > 0 else "does not help"), "label": r["label"]})
    return out


def write_csv(path: str | Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in csv_rows(rows):
            w.writerow({k: "" if r[k] is None else r[k] for k in COLUMNS})


def plot_ladder(rows: list[dict], path: str | Path, title: str = "") -> None:
    """Grouped bars: per direction one bar per variant, one panel per push form."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    forms = [f for f in FORMS if any(r["form"] == f for r in rows)]
    dirs = [d for d in DIRECTIONS if any(d in r["median_ns"] for r in rows)]
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    fig, axes = plt.subplots(len(forms), 1, figsize=(max(8.0, 0.35 * len(variants) * len(dirs) + 3.0),
                                                     3.0 * len(forms) + 1.6), squeeze=False, layout="constrained")
    cmap = plt.get_cmap("viridis", max(len(variants), 2))
    width = 0.8 / max(len(variants), 1)
    for ax, form in zip(axes[:, 0], forms):
        sel = {r["variant"]: r for r in rows if r["form"] == form}
        for i, v in enumerate(variants):
            r = sel.get(v)
            if r is None:
                continue
            xs = [j + (i - (len(variants) - 1) / 2) * width for j, d in enumerate(dirs) if d in r["median_ns"]]
            ys = [r["median_ns"][d] for d in dirs if d in r["median_ns"]]
            bars = ax.bar(xs, ys, width * 0.95, color=cmap(i), label=v)
            ax.bar_label(bars, fmt="%g", fontsize=6)
        ax.set_xticks(range(len(dirs)), dirs)
        ax.set_ylabel("median over phases (Ns)")
        ax.set_title(FORM_TEXT[form], fontsize=9)
    axes[0, 0].legend(fontsize=7, ncols=2, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle((textwrap.fill(title, 110) + "\n" if title else "") + textwrap.fill(DIRECTION_NOTE, 110), fontsize=8)
    fig.savefig(str(path), dpi=110)
    plt.close(fig)
