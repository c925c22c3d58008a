"""The terrain bench's table: one row per (variant, kind, height) with the success rate
over its seeds and the Wilson score 95 % interval; CSV, the summary line of a cell, the
largest step-down survived, and the curves (success rate vs height, one line per
variant; random blocks in one panel, the step-downs and the hole in the other)."""
from __future__ import annotations

import csv
import math
from pathlib import Path

COLUMNS = ("variant", "kind", "height_m", "runs", "survived", "rate", "ci95_lo", "ci95_hi", "falls")
Z95 = 1.959963984540054     # the standard normal's 97.5 % quantile


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k/n (n > 0)."""
    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"wilson: need 0 <= k <= n, n > 0, got k={k}, n={n}")
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def rows_of(doc: dict, runs: list) -> list[dict]:
    """One row per table cell that has at least one finished run, in the grid's order."""
    groups: dict[str, list[dict]] = {}
    for r in runs:
        res = doc["cells"].get(r.key)
        if res is not None:
            groups.setdefault(r.cell, []).append(res)
    rows = []
    for results in groups.values():
        run = results[0]["run"]
        n, k = len(results), sum(bool(x["survived"]) for x in results)
        lo, hi = wilson(k, n)
        falls = sorted(x["run"]["seed"] for x in results if not x["survived"])
        rows.append({"variant": run["variant"], "kind": run["kind"], "height_m": run["height"], "runs": n,
                     "survived": k, "rate": round(k / n, 4), "ci95_lo": round(lo, 4), "ci95_hi": round(hi, 4),
                     "falls": " ".join(map(str, falls))})
    return rows


def label(r: dict) -> str:
    if r["kind"] == "hole":
        return "hole"
    return f"{r['kind']} {100 * r['height_m']:g} cm"


def summary_line(r: dict) -> str:
    return (f"{r['variant']:12s} {label(r):16s}: {r['survived']}/{r['runs']} survived, rate {r['rate']:.2f} "
            f"(95 % CI {r['ci95_lo']:.2f}..{r['ci95_hi']:.2f})")


def largest_step_down(rows: list[dict], variant: str) -> float | None:
    """The largest step-down survived by every seed, each smaller one tested too (m), or None."""
    best = None
    for r in sorted((r for r in rows if r["variant"] == variant and r["kind"] == "step-down"),
                    key=lambda r: r["height_m"]):
        if r["survived"] < r["runs"]:
            break
        best = r["height_m"]
    return best


def largest_step_down_any(rows: list[dict], variant: str) -> float | None:
    """The largest step-down survived by at least one seed (m), or None."""
    ok = [r["height_m"] for r in rows if r["variant"] == variant and r["kind"] == "step-down" and r["survived"]]
    return max(ok, default=None)


def write_csv(path: str | Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})


def plot_curves(rows: list[dict], path: str | Path, title: str = "") -> None:
    """Success rate (Wilson 95 % bars) vs height, a line per variant: blocks | step-down + hole."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.6), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax_b, ax_s = fig.subplots(1, 2, sharey=True)
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    marks = dict(zip(variants, ("o", "s", "^", "D")))
    colors = {v: f"C{i}" for i, v in enumerate(variants)}
    dodge = {v: 0.06 * (i - (len(variants) - 1) / 2) for i, v in enumerate(variants)}   # cm: no line hides another
    for v in variants:
        for ax, kinds in ((ax_b, ("blocks",)), (ax_s, ("step-down",))):
            sel = sorted((r for r in rows if r["variant"] == v and r["kind"] in kinds), key=lambda r: r["height_m"])
            if sel:
                x = [100 * r["height_m"] + dodge[v] for r in sel]
                y = [r["rate"] for r in sel]
                err = [[r["rate"] - r["ci95_lo"] for r in sel], [r["ci95_hi"] - r["rate"] for r in sel]]
                ax.errorbar(x, y, yerr=err, marker=marks[v], color=colors[v], capsize=3, label=v)
        hole = [r for r in rows if r["variant"] == v and r["kind"] == "hole"]
        for r in hole:
            ax_s.errorbar([-1.0 + dodge[v]], [r["rate"]], yerr=[[r["rate"] - r["ci95_lo"]], [r["ci95_hi"] - r["rate"]]],
                          marker=marks[v], ls="none", capsize=3, color=colors[v])
    ax_b.set_title("random blocks (seeded layout)", fontsize=10)
    ax_b.set_xlabel("block height [cm]")
    bh = sorted({100 * r["height_m"] for r in rows if r["kind"] == "blocks"}) or [0.0]
    ax_b.set_xticks(bh)
    ax_b.set_xlim(bh[0] - 0.5, bh[-1] + 0.5)
    ax_b.set_ylabel("success rate (bars: Wilson 95 %)")
    has_hole = any(r["kind"] == "hole" for r in rows)
    ax_s.set_title("blind step-down" + ("; the hole at the left" if has_hole else ""), fontsize=10)
    ax_s.set_xlabel("step-down [cm]")
    if has_hole:
        ticks = sorted({100 * r["height_m"] for r in rows if r["kind"] == "step-down"})
        ax_s.set_xticks([-1.0, *ticks], ["hole", *[f"{t:g}" for t in ticks]])
        ax_s.set_xlim(-1.6, max(ticks, default=0.0) + 0.6)
    for ax in (ax_b, ax_s):
        ax.set_ylim(-0.05, 1.05)
        ax.grid(True, alpha=0.3)
    handles, labels = ax_b.get_legend_handles_labels()
    if not handles:
        handles, labels = ax_s.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", title="variant")
    fig.suptitle(title or "hil bench terrain: success rate vs height")
    fig.savefig(str(path))
