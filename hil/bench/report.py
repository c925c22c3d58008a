"""`hil bench report`: the benchmark part of docs/RESULTS.md, generated from `hil bench`
results files (any given, or found in a directory): per file its tables, its figure
(written under docs/figures/), the command that made it, the machine, the commit and the
date. The generated text sits between `BEGIN` and `END`; the hand-written rest of the file
stays as it is (markers missing: they are appended at the end).

Sections per results kind (`SECTIONS`): "push" (the envelope, the LIP bounds and the
IHMC levels), "ablation" (the ladder); any other kind of `hil bench` results file gets the
generic section (command, provenance, cells) until it registers its own:
`SECTIONS[kind] = fn(doc, name, figures, rel, draw) -> list of markdown lines` (figures:
the figures' directory, rel: the directory links are relative to, draw: write them).
A file without a stored command gets one rebuilt from its options and grid.
"""
from __future__ import annotations

import dataclasses

import json
import os
import shlex
import textwrap
from pathlib import Path
from typing import Callable

from hil.bench import results_file
from hil.bench.grid import DIRECTIONS, DOUBLE_PHASES, FORMS, SINGLE_PHASES

BEGIN = "<!-- hil bench report: begin -->"
END = "<!-- hil bench report: end -->"
KIND_ORDER = ("push", "ablation", "terrain")
FORM_TEXT = {"impulse": "impulse over 0.1 s", "velocity": "velocity change over 50 ms (IHMC's form)"}


class ReportError(ValueError):
    pass


# -- finding the results files ------------------------------------------------------------
def is_results(doc) -> bool:
    return isinstance(doc, dict) and doc.get("format") == results_file.FORMAT and isinstance(doc.get("kind"), str) \
        and isinstance(doc.get("cells"), dict)


def _read(p: Path):
    try:
        return json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ReportError(f"{p}: not a readable JSON file ({e})") from None


def find_results(paths: list[str | Path]) -> list[tuple[Path, dict]]:
    """The results files among `paths`: a file must be one; a directory gives the `hil bench`
    results files directly in it (other JSON files there are skipped). Ordered by kind
    (push, ablation, terrain, others), then name."""
    out: dict[Path, dict] = {}
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            for f in sorted(p.glob("*.json")):
                try:
                    doc = _read(f)
                except ReportError:
                    continue
                if is_results(doc):
                    out[f.resolve()] = doc
        elif p.is_file():
            doc = _read(p)
            if not is_results(doc):
                raise ReportError(f"{p}: not a `hil bench` results file (format {results_file.FORMAT})")
            out[p.resolve()] = doc
        else:
            raise ReportError(f"{p}: no such file or directory")
    if not out:
        raise ReportError(f"no `hil bench` results files in {', '.join(str(p) for p in paths)}")
    rank = {k: i for i, k in enumerate(KIND_ORDER)}
    return sorted(out.items(), key=lambda kv: (rank.get(kv[1]["kind"], len(rank)), kv[0].name))


# -- the command of a results file ----------------------------------------------------------
def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def rebuilt_command(doc: dict, name: str) -> str:
    """The command that measures `doc`'s grid with its options (for files that do not keep
    theirs): `hil bench KIND` with every option that differs from the default."""
    from hil.bench.push_cell import PushOptions
    kind = doc["kind"]
    words = ["hil", "bench", kind]
    keys = doc.get("grid") or list(doc["cells"])
    parts = [k.split("/") for k in keys]
    if kind == "ablation":
        from hil.bench.ablation import VARIANTS
        variants = tuple(dict.fromkeys(p[1] for p in parts if len(p) == 6))
        if variants and variants != VARIANTS:
            words += ["--variants", ",".join(variants)]
        parts = [p[1:] for p in parts]
    grid = [p for p in parts if len(p) == 5]
    opts = doc.get("options", {})
    base = dataclasses.asdict(PushOptions())     # with the options a file may leave out
    for k, v in opts.items():
        if k in base and v != base[k] and k != "cap_ns":
            words += ["--" + k.replace("_", "-"), _num(v)]
    if grid:
        dirs = tuple(dict.fromkeys(p[1] for p in grid))
        forms = tuple(dict.fromkeys(p[4] for p in grid))
        single = tuple(sorted({float(p[3]) for p in grid if p[2] == "single"}))
        double = tuple(sorted({float(p[3]) for p in grid if p[2] == "double"}))
        if set(dirs) != set(DIRECTIONS):
            words += ["--directions", ",".join(d for d in DIRECTIONS if d in dirs)]
        if set(forms) != set(FORMS):
            words += ["--forms", ",".join(f for f in FORMS if f in forms)]
        if single and single != SINGLE_PHASES:
            words += ["--single-phases", ",".join(_num(x) for x in single)]
        if double and double != DOUBLE_PHASES:
            words += ["--double-phases", ",".join(_num(x) for x in double)]
    return shlex.join(words + ["-o", name])


def command_of(doc: dict, name: str) -> str:
    if doc.get("command"):
        return doc["command"]
    if doc["kind"] == "terrain":
        from hil.bench.report_terrain import terrain_command
        return terrain_command(doc, name)
    return rebuilt_command(doc, name)


# -- sections -----------------------------------------------------------------------------
def provenance_lines(doc: dict, name: str) -> list[str]:
    pv = doc.get("provenance") or {}
    commit = pv.get("commit") or "unknown"
    dirty = " (with uncommitted changes)" if pv.get("dirty") else ""
    walls = [c.get("wall_s") for c in doc["cells"].values() if isinstance(c.get("wall_s"), (int, float))]
    wall = f"; the cells' run times add up to {sum(walls) / 60:.1f} min" if walls else ""
    return [f"Made by `{command_of(doc, name)}`", "",
            f"Commit `{commit[:12]}`{dirty}, {pv.get('date', 'date unknown')}, on {pv.get('machine', '?')} "
            f"({pv.get('platform', '?')}, {pv.get('cpus', '?')} CPUs, Python {pv.get('python', '?')}); "
            f"{len(doc['cells'])} cells{wall}.", ""]


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in rows), ""]


def _figure(fig: Path, rel: Path, alt: str) -> list[str]:
    return [f"![{alt}]({Path(os.path.relpath(Path(fig).resolve(), rel.resolve())).as_posix()})", ""]


def push_section(doc: dict, name: str, figures: Path, rel: Path, draw: bool = True) -> list[str]:
    from hil.bench.push_sweep import bound_key
    from hil.bench.tables import row
    cells = [v for v in doc["cells"].values()]
    rows = [row(c, doc["bounds_ns"][bound_key(_push_cell(c))], doc["mass_kg"]) for c in cells]
    cols = sorted({(r["support"], r["phase"]) for r in rows}, key=lambda c: (c[0] != "single", c[1]))
    colname = [f"{'SS' if s == 'single' else 'DS'} {f:.2f}" for s, f in cols]
    out = [f"### Push-recovery envelope (`{name}`)", "", *provenance_lines(doc, name),
           f"Total mass {doc['mass_kg']:.1f} kg, omega {doc['omega']:.3f} 1/s. {doc.get('directions', '')}. "
           f"Replicas: {doc.get('replica_rule', '')}; robust rule: {doc.get('robust_rule', '')}. Each cell: "
           "largest survived push in Ns / the LIP 1-step bound (ratio); `>=`: the cap survived.", ""]
    for form in FORMS:
        sel = {(r["direction"], r["support"], r["phase"]): r for r in rows if r["form"] == form}
        if not sel:
            continue
        body = [[d] + [_push_text(sel.get((d, s, f))) for s, f in cols] for d in DIRECTIONS
                if any((d, s, f) in sel for s, f in cols)]
        out += [f"#### {FORM_TEXT[form]}", "", *_table(["direction", *colname], body)]
    out += ["#### The LIP capturability bounds (Ns: 0-step / 1-step / 2-step / N-step)", ""]
    bnd = doc["bounds_ns"]
    body = [[d] + [_bound_text(bnd.get(f"{d}/{s}/{f:.2f}")) for s, f in cols] for d in DIRECTIONS
            if any(f"{d}/{s}/{f:.2f}" in bnd for s, f in cols)]
    out += _table(["direction", *colname], body)
    ihmc = [r for r in rows if r["ihmc_mps"] is not None]
    if ihmc:
        out += ["#### Beside the IHMC push-recovery tests' levels (at this mass)", ""]
        out += _table(["direction", "phase", "form", "found Ns", "found m/s", "IHMC m/s", "IHMC Ns"],
                      [[r["direction"], f"{'SS' if r['support'] == 'single' else 'DS'} {r['phase']:.2f}",
                        r["form"], _found(r), f"{r['found_mps']:.2f}", f"{r['ihmc_mps']:.1f}", f"{r['ihmc_ns']:.0f}"]
                       for r in sorted(ihmc, key=lambda r: (DIRECTIONS.index(r["direction"]), r["support"] != "single",
                                                            r["phase"], r["form"]))])
    fig = figures / f"{Path(name).stem}-envelope.png"
    if draw:
        from hil.bench.heatmap import plot_envelope
        plot_envelope(rows, fig, title=textwrap.fill(command_of(doc, name), 110))
    return out + _figure(fig, rel, "push envelope heat map")


def _push_cell(c: dict):
    from hil.bench.grid import PushCell
    return PushCell(**c["cell"])


def _found(r: dict) -> str:
    return f"{'>=' if r['capped'] else ''}{r['found_ns']:g}"


def _push_text(r: dict | None) -> str:
    if r is None:
        return "-"
    ratio = "-" if r["ratio_1step"] is None else f"{r['ratio_1step']:.2f}"
    return f"{_found(r)} / {r['bound1_ns']:.0f} ({ratio})"


def _bound_text(b: dict | None) -> str:
    return "-" if b is None else f"{b['0']:.0f} / {b['1']:.0f} / {b['2']:.0f} / {b['N']:.0f}"


def ablation_section(doc: dict, name: str, figures: Path, rel: Path, draw: bool = True) -> list[str]:
    from hil.bench.ablation import ladder_rows
    rows = ladder_rows(doc)
    out = [f"### Ablation ladder (`{name}`)", "", *provenance_lines(doc, name),
           f"{doc.get('row_rule', '')}; each rung compared with the one before it (position-first: with the "
           "shipped controller); \"does not help\": the median did not rise. What each rung switches off "
           "(hil/bench/ablation.py):", ""]
    out += _table(["rung", "what", "switched off / set"],
                  [[f"`{v['name']}`", v["label"], "; ".join(f"`{x}`" for x in v["off"]) or "nothing (shipped)"]
                   for v in doc["ladder"]])
    for form in FORMS:
        sel = [r for r in rows if r["form"] == form]
        if not sel:
            continue
        dirs = [d for d in DIRECTIONS if any(d in r["median_ns"] for r in sel)]
        body = [[f"`{r['variant']}`"] + [_ladder_text(r, d) for d in dirs] + [r["verdict"]] for r in sel]
        out += [f"#### {FORM_TEXT[form]}: median over phases (Ns, change)", "",
                *_table(["rung", *dirs, "verdict"], body)]
    if not rows:
        return out
    fig = figures / f"{Path(name).stem}-ladder.png"
    if draw:
        from hil.bench.ablation_table import plot_ladder
        plot_ladder(rows, fig, title=command_of(doc, name))
    return out + _figure(fig, rel, "ablation ladder")


def _ladder_text(r: dict, d: str) -> str:
    if d not in r["median_ns"]:
        return "-"
    delta = r["delta_ns"].get(d) if r["delta_ns"] else None
    return f"{r['median_ns'][d]:g}" + ("" if delta is None else f" ({delta:+g})")


def generic_section(doc: dict, name: str, figures: Path, rel: Path, draw: bool = True) -> list[str]:
    return [f"### `hil bench {doc['kind']}` (`{name}`)", "", *provenance_lines(doc, name)]


def terrain_section(doc: dict, name: str, figures: Path, rel: Path, draw: bool = True) -> list[str]:
    from hil.bench.report_terrain import terrain_section as section
    return section(doc, name, figures, rel, draw)


SECTIONS: dict[str, Callable] = {"push": push_section, "ablation": ablation_section, "terrain": terrain_section}


# -- the generated part and RESULTS.md ------------------------------------------------------
def generate(found: list[tuple[Path, dict]], md_path: Path, figures: Path, draw: bool = True) -> str:
    """The text between the markers (markers excluded). Figures are written to `figures`
    (`draw` False: not written, the links the same) and linked relative to `md_path`."""
    rel = md_path.parent
    lines = ["## Benchmarks (`hil bench`)", "",
             "Generated by `hil bench report` from the results files below; do not edit between the markers.",
             ""]
    if draw:
        figures.mkdir(parents=True, exist_ok=True)
    for path, doc in found:
        fn = SECTIONS.get(doc["kind"], generic_section)
        lines += fn(doc, path.name, figures, rel, draw)
    return "\n".join(lines).rstrip() + "\n"


def splice(md: str, generated: str) -> str:
    """`md` with the text between the markers replaced (markers appended when missing)."""
    b, e = md.find(BEGIN), md.find(END)
    if b >= 0 and e > b:
        return md[:b + len(BEGIN)] + "\n" + generated + md[e:]
    if b >= 0 or e >= 0:
        raise ReportError(f"the markers {BEGIN} / {END} must both be there, in that order")
    sep = "" if not md or md.endswith("\n\n") else ("\n" if md.endswith("\n") else "\n\n")
    return md + sep + BEGIN + "\n" + generated + END + "\n"


def current(md: str) -> str | None:
    """The generated part now in `md` (None without the markers)."""
    b, e = md.find(BEGIN), md.find(END)
    return md[b + len(BEGIN) + 1:e] if 0 <= b < e else None


def figure_paths(found: list[tuple[Path, dict]], figures: Path) -> list[Path]:
    """The figures `generate` writes for `found`."""
    out = []
    for path, doc in found:
        if doc["kind"] == "push":
            out.append(figures / f"{path.stem}-envelope.png")
        elif doc["kind"] == "ablation" and doc["cells"]:
            out.append(figures / f"{path.stem}-ladder.png")
        elif doc["kind"] == "terrain" and doc["cells"]:
            out.append(figures / f"{path.stem}-curves.png")
    return out
