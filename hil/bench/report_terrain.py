"""The terrain bench's part of `hil bench report`: the command that made the results file,
the success-rate table (Wilson 95 % intervals, the seeds that fell), the largest
step-down per variant and the curves."""
from __future__ import annotations

import shlex
from pathlib import Path


def runs_of(doc: dict, name: str = "terrain results") -> list:
    """The file's grid as TerrainRun values (its keys: terrain/VARIANT/KIND/HEIGHT/SEED)."""
    from hil.bench.report import ReportError
    from hil.bench.terrain import TerrainRun
    out = []
    for key in doc.get("grid") or list(doc["cells"]):
        try:
            head, variant, kind, height, seed = str(key).split("/")
            if head != "terrain":
                raise ValueError("not a terrain run")
            out.append(TerrainRun(variant, kind, float(height), int(seed)))
        except ValueError as e:
            raise ReportError(f"{name}: run key {key!r} is not terrain/VARIANT/KIND/HEIGHT_M/SEED ({e})") from None
    return out


def terrain_command(doc: dict, name: str) -> str:
    """`hil bench terrain` with every option that differs from its default, from the
    file's grid and options (files keep no command line of their own)."""
    from hil.bench.terrain import BLOCK_HEIGHTS, STEP_DOWNS, VARIANTS, TerrainOptions
    runs = runs_of(doc, name)
    words = ["hil", "bench", "terrain"]
    seeds = len({r.seed for r in runs})
    if seeds != 50:
        words += ["--seeds", str(seeds)]
    cm = lambda hs: ",".join(f"{h:g}" for h in hs)     # noqa: E731 - the option takes metres
    blocks = tuple(sorted({r.height for r in runs if r.kind == "blocks"}))
    downs = tuple(sorted({r.height for r in runs if r.kind == "step-down"}))
    if blocks != BLOCK_HEIGHTS:
        words += ["--block-heights", cm(blocks)]
    if downs != STEP_DOWNS:
        words += ["--step-downs", cm(downs)]
    if not any(r.kind == "hole" for r in runs):
        words.append("--no-hole")
    variants = tuple(dict.fromkeys(r.variant for r in runs))
    if set(variants) != set(VARIANTS):
        words += ["--variants", ",".join(variants)]
    base = TerrainOptions().to_json()
    for k, v in doc.get("options", {}).items():
        if k in ("noise_scale", "payload_kg", "latency_ticks", "transport") and v != base.get(k, 0):
            words += ["--" + k.replace("_", "-"), f"{v:g}" if isinstance(v, float) else str(v)]
    return shlex.join(words + ["-o", name])


def terrain_section(doc: dict, name: str, figures: Path, rel: Path, draw: bool = True) -> list[str]:
    from hil.bench.report import ReportError, _figure, _table, provenance_lines
    from hil.bench.terrain_tables import label, largest_step_down, largest_step_down_any, plot_curves, rows_of
    try:
        rows = rows_of(doc, runs_of(doc, name))
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, ReportError):
            raise
        raise ReportError(f"{name}: a terrain run's result lacks or mistypes a field ({e!r})") from None
    g = doc.get("geometry", {})
    o = doc.get("options", {})
    out = [f"### Terrain (`{name}`)", "", *provenance_lines(doc, name),
           f"Each run walks {o.get('block_steps', '?')} steps of {o.get('step_length', '?')} m over seeded "
           f"random blocks, or {o.get('blind_steps', '?')} steps blind over an unexpected step-down or a hole "
           f"({100 * g.get('hole_width_m', 0):g} cm wide, {100 * g.get('hole_depth_m', 0):g} cm deep; the edge "
           "placed by the seed); survived as everywhere in this project (no fall, every step, standing at the "
           "end). `adjustors`: the shipped controller; `no-adjustors`: without the step time and landing "
           "position adjustors.", ""]
    out += _table(["variant", "terrain", "survived", "rate", "95 % CI (Wilson)", "seeds that fell"],
                  [[r["variant"], label(r), f"{r['survived']}/{r['runs']}", f"{r['rate']:.2f}",
                    f"{r['ci95_lo']:.2f}..{r['ci95_hi']:.2f}", r["falls"] or "-"] for r in rows])
    cm = lambda h: "none" if h is None else f"{100 * h:g} cm"   # noqa: E731
    for v in dict.fromkeys(r["variant"] for r in rows):
        if any(r["variant"] == v and r["kind"] == "step-down" for r in rows):
            out += [f"- `{v}`: largest step-down survived by every seed (and every smaller one): "
                    f"{cm(largest_step_down(rows, v))}; by at least one seed: {cm(largest_step_down_any(rows, v))}."]
    out.append("")
    if not rows:
        return out
    fig = figures / f"{Path(name).stem}-curves.png"
    if draw:
        plot_curves(rows, fig, title=terrain_command(doc, name))
    return out + _figure(fig, rel, "terrain success rates")
