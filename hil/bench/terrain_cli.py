"""`hil bench terrain`: success rate vs height over seeds, with and without the adjustors.

    hil bench terrain [--quick] [--seeds N] [-o r.json] [--csv t.csv] [--png curves.png] [--jobs N | --cluster tcp://HOST:8786]

Kinds: random blocks (the paper's experiment, 20 steps of 0.15 m, the seed lays them out),
an unexpected step-down and a hole (10 steps of 0.15 m; the controller is not told;
geometry in sim_target/terrain.py, the edge's position from the seed). `add_parser` and
`run` are hil/bench_cli.py's subcommand; `main` runs it alone.
"""
from __future__ import annotations

import argparse
import os
import sys

from robot.options import IMAGE_SUFFIXES, ArgParser, float_arg, float_list_arg, int_arg, out_path_arg


def _cluster(s: str) -> str:
    from hil.bench.executor import check_cluster_address
    try:
        return check_cluster_address(s)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--cluster ")) from None


def _variants(s: str) -> tuple[str, ...]:
    from hil.bench.terrain import VARIANTS
    items = tuple(dict.fromkeys(x.strip() for x in s.split(",") if x.strip()))
    if not items or any(x not in VARIANTS for x in items):
        raise argparse.ArgumentTypeError(f"must be a comma list of {', '.join(VARIANTS)}, got {s!r}")
    return items


def add_parser(subparsers) -> ArgParser:
    from hil.bench.terrain import BLOCK_HEIGHTS, QUICK, STEP_DOWNS, VARIANTS
    from hil.scenarios import blind_geometry
    g = blind_geometry()
    cm = lambda hs: ", ".join(f"{100 * h:g}" for h in hs)   # noqa: E731
    p = subparsers.add_parser(
        "terrain", help="success rate over seeds on random blocks, a blind step-down and a hole",
        description="Success rate (Wilson 95 % interval) over seeds for random blocks, an unexpected "
                    f"step-down and a hole ({100 * g['hole_width']:g} cm wide, {100 * g['hole_depth']:g} cm deep), "
                    "with the step adjustors and without them (ablation no-adjustors).")
    p.add_argument("--quick", action="store_true",
                   help=f"{QUICK['seeds']} seeds, blocks {cm(QUICK['block_heights'])} cm, step-down "
                        f"{cm(QUICK['step_downs'])} cm, the hole")
    p.add_argument("--seeds", type=int_arg(1, 1000), default=None, help="seeds 0..N-1 per cell (default 50)")
    p.add_argument("--block-heights", type=float_list_arg(0.001, 0.1, "m", 20), default=None,
                   help=f"random block heights (default {cm(BLOCK_HEIGHTS)} cm)")
    p.add_argument("--step-downs", type=float_list_arg(0.001, g["max_drop"], "m", 20), default=None,
                   help=f"step-down heights (default {cm(STEP_DOWNS)} cm)")
    p.add_argument("--no-hole", action="store_true", help="leave the hole out")
    p.add_argument("--variants", type=_variants, default=tuple(VARIANTS),
                   help=f"comma list of {', '.join(VARIANTS)} (default both)")
    p.add_argument("--noise-scale", type=float_arg(0.0, 10.0), default=1.0, help="sensor noise scale (0 = none)")
    p.add_argument("--payload-kg", type=float_arg(0.0, 40.0, "kg"), default=0.0)
    from hil.bench_cli import latency_option, transport_option
    transport_option(p)
    latency_option(p)
    p.add_argument("--jobs", type=int_arg(1, 256), default=os.cpu_count() or 1, help="local processes")
    p.add_argument("--cluster", type=_cluster, default=None,
                   help="run on a Dask distributed scheduler, tcp://HOST:PORT (instead of --jobs)")
    p.add_argument("-o", "--output", type=out_path_arg(".json"), default=None,
                   help="results JSON (resumable: runs in it are not run again)")
    p.add_argument("--csv", type=out_path_arg(".csv"), default=None, help="write the table as CSV")
    p.add_argument("--png", type=out_path_arg(IMAGE_SUFFIXES), default=None, help="write the curves")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the per-cell lines stay)")
    return p


def _print_table(rows: list[dict]) -> None:
    from hil.bench.terrain_tables import label
    print(f"\n{'variant':12s} {'terrain':16s} {'survived':>9s} {'rate':>5s}  95 % CI (Wilson)  falls (seeds)")
    for r in rows:
        print(f"{r['variant']:12s} {label(r):16s} {r['survived']:>4d}/{r['runs']:<4d} {r['rate']:5.2f}  "
              f"{r['ci95_lo']:.2f}..{r['ci95_hi']:.2f}        {r['falls'] or '-'}")


def run(a, ap) -> int:
    from hil.bench.results_file import ResultsFileError
    from hil.bench.terrain import BLOCK_HEIGHTS, QUICK, STEP_DOWNS, TerrainOptions, run_terrain_sweep, terrain_grid
    from hil.bench.terrain_tables import largest_step_down, largest_step_down_any, plot_curves, write_csv
    if a.cluster:
        import importlib.util
        if importlib.util.find_spec("distributed") is None:    # checked before any run
            ap.error("--cluster: dask distributed is not installed "
                     "(pip install 'hubo-hil[cluster]', or dask[distributed])")
    seeds = a.seeds or (QUICK["seeds"] if a.quick else 50)
    blocks = a.block_heights or (QUICK["block_heights"] if a.quick else BLOCK_HEIGHTS)
    downs = a.step_downs or (QUICK["step_downs"] if a.quick else STEP_DOWNS)
    o = TerrainOptions(noise_scale=a.noise_scale, payload_kg=a.payload_kg, latency_ticks=a.latency_ticks,
                       transport=a.transport)
    from hil.bench_cli import transport_check
    transport_check(o, ap)
    runs = terrain_grid(seeds, a.variants, blocks, downs, hole=not a.no_hole)
    print(f"hil bench terrain: {len(runs)} runs ({seeds} seeds); options {o.to_json()}; "
          + (f"cluster {a.cluster}" if a.cluster else f"{a.jobs} local processes"))
    try:
        doc, rows = run_terrain_sweep(runs, o, a.output, jobs=a.jobs, cluster=a.cluster,
                                      progress=not a.no_progress)
    except ResultsFileError as e:
        print(f"hil bench: error: -o: {e}", file=sys.stderr)
        return 2
    _print_table(rows)
    cm = lambda h: "none" if h is None else f"{100 * h:g} cm"   # noqa: E731
    for v in a.variants:
        print(f"{v}: largest step-down survived by every seed (and every smaller one): "
              f"{cm(largest_step_down(rows, v))}; by at least one seed: {cm(largest_step_down_any(rows, v))}")
    from hil.bench_cli import write_outputs
    write_outputs(a, doc, rows, write_csv, plot_curves, f"terrain ({seeds} seeds)")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = ArgParser(prog="hil bench", description="hil bench terrain alone (see `hil bench terrain -h`).")
    sub = ap.add_subparsers(dest="what", required=True)
    p = add_parser(sub)
    a = ap.parse_args(argv)
    return run(a, p)


if __name__ == "__main__":
    sys.exit(main())
