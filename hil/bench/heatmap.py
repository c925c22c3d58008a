"""The push envelope as a heat map: direction x phase, colour = largest survived
impulse (Ns), one panel per push form; each cell's text gives the impulse and its ratio
to the LIP 1-step bound, cells the IHMC tests cover are outlined with their level."""
from __future__ import annotations

import textwrap
from pathlib import Path

from hil.bench.grid import DIRECTION_NOTE, DIRECTIONS, FORMS


def _columns(rows: list[dict]) -> list[tuple[str, float]]:
    cols = {(r["support"], r["phase"]) for r in rows}
    return sorted(cols, key=lambda c: (c[0] != "single", c[1]))


def plot_envelope(rows: list[dict], path: str | Path, title: str = "") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Rectangle

    forms = [f for f in FORMS if any(r["form"] == f for r in rows)]
    cols = _columns(rows)
    dirs = [d for d in DIRECTIONS if any(r["direction"] == d for r in rows)]
    vmax = max([r["found_ns"] for r in rows] + [r["bound1_ns"] for r in rows] + [1.0])
    fig, axes = plt.subplots(len(forms), 1, figsize=(max(8.0, 1.1 * len(cols) + 3.0), 2.6 * len(forms) + 1.4),
                             squeeze=False, layout="constrained")
    im = None
    for ax, form in zip(axes[:, 0], forms):
        grid = np.full((len(dirs), len(cols)), np.nan)
        for r in rows:
            if r["form"] == form:
                i, j = dirs.index(r["direction"]), cols.index((r["support"], r["phase"]))
                grid[i, j] = r["found_ns"]
                ax.text(j, i - 0.18, f"{r['found_ns']:g}", ha="center", va="center", fontsize=9, weight="bold")
                ax.text(j, i + 0.12, f"/{r['bound1_ns']:.0f} LIP", ha="center", va="center", fontsize=6.5)
                if r["ihmc_ns"] is not None:
                    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=1.5, ec="black"))
                    ax.text(j, i + 0.34, f"IHMC {r['ihmc_ns']:.0f}", ha="center", va="center", fontsize=6.5)
        im = ax.imshow(grid, cmap="viridis", vmin=0, vmax=vmax, aspect="auto", alpha=0.8)
        ax.set_yticks(range(len(dirs)), dirs)
        ax.set_xticks(range(len(cols)), [f"{'SS' if s == 'single' else 'DS'} {f:.2f}" for s, f in cols],
                      fontsize=8)
        label = "impulse over 0.1 s" if form == "impulse" else "velocity change over 50 ms"
        ax.set_title(f"{label}: largest survived (Ns) / LIP 1-step bound (Ns)", fontsize=9)
    axes[-1, 0].set_xlabel("phase (SS: fraction of single support, DS: of double support)")
    fig.colorbar(im, ax=axes[:, 0].tolist(), label="largest survived impulse (Ns)", shrink=0.8)
    note = textwrap.fill(DIRECTION_NOTE + "; outlined: the IHMC tests' level (Ns at this mass)", 110)
    fig.suptitle((title + "\n" if title else "") + note, fontsize=8)
    fig.savefig(str(path), dpi=110)
    plt.close(fig)
