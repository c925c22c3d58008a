"""`hil bench`: sweeps over the direct-mode scenarios, in parallel, resumable.

    hil bench push [--quick] [-o results.json] [--csv t.csv] [--png map.png] [--jobs N | --cluster tcp://HOST:8786]
    hil bench ablation [--quick] [--variants a,b] [-o ablation.json] [--csv ..] [--png ..]   # the ladder
    hil bench terrain [--quick] [--seeds N] [-o r.json] [--csv t.csv] [--png c.png] [--jobs N | --cluster ...]
    hil bench report RESULTS.json|DIR ... [--check]     # regenerate docs/RESULTS.md's benchmark part

`push`: for each direction (forward, backward, outward = towards the swing foot's side,
inward) and phase of the gait (single support 0.05..0.95, double support), the largest
survived push by bisection, as an impulse over 0.1 s and as a 50 ms velocity change,
beside the LIP capturability bounds of this robot (hil.bench.capturability).
--latency-ticks N delays every tick's commands by N control periods
(sim_target.direct.DirectLoop); --transport can runs every cell over the CAN path
(hil.can_loop.CanLoop: controller process, drivers and fake robot in one process).
"""
from __future__ import annotations

import os
import sys

from robot.options import IMAGE_SUFFIXES, ArgParser, float_arg, int_arg, out_path_arg

MAX_LATENCY_TICKS = 20     # 40 ms at 500 Hz: the option's range, far past a CAN or driver delay
QUICK = {"resolution_ns": 4.0, "seeds": 1, "steps": 6, "start_ns": 32.0}


def _csv_of(choices):
    def conv(s: str) -> tuple[str, ...]:
        import argparse
        items = tuple(x.strip() for x in s.split(",") if x.strip())
        bad = [x for x in items if x not in choices]
        if not items or bad:
            raise argparse.ArgumentTypeError(f"must be a comma list of {', '.join(choices)}, got {s!r}")
        return items
    conv.__name__ = "list"
    return conv


def _phases(s: str) -> tuple[float, ...]:
    import argparse
    conv = float_arg(0.0, 1.0)
    try:
        out = tuple(conv(x) for x in s.split(","))
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be a comma list of numbers in [0, 1], got {s!r}") from None
    return out


def _cluster(s: str) -> str:
    import argparse

    from hil.bench.executor import check_cluster_address
    try:
        return check_cluster_address(s)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--cluster ")) from None


def write_outputs(a, doc: dict, rows: list[dict], write_csv, plot, what: str) -> None:
    """--csv and --png of a finished sweep (each written only when asked for), the plot
    titled with the sweep and the commit its results file was made at."""
    if a.csv:
        write_csv(a.csv, rows)
        print(f"wrote {a.csv}")
    if a.png:
        plot(rows, a.png, title=f"hil bench {what}, commit {str(doc['provenance']['commit'])[:10]}")
        print(f"wrote {a.png}")


def latency_option(p) -> None:
    """--latency-ticks, for every sweep of direct-mode runs."""
    p.add_argument("--latency-ticks", type=int_arg(0, MAX_LATENCY_TICKS), default=0,
                   help="control-loop latency: each tick's commands act N control periods later "
                        "(default 0, as the lock-step CAN path)")


def transport_option(p) -> None:
    """--transport, for every sweep of scenario runs."""
    p.add_argument("--transport", choices=("direct", "can"), default="direct",
                   help="direct: the core beside MuJoCo (sim_target.direct); can: the whole host side "
                        "(controller process, safety, drivers, codec) against the fake robot over "
                        "python-can virtual, in one process, lock-step (hil.can_loop; about 3x slower)")


def transport_check(o, ap) -> None:
    if o.transport == "can" and o.latency_ticks:
        ap.error("--latency-ticks: direct mode only; over CAN the sensors' latency is "
                 f"config/sim_can.toml's [latency], got {o.latency_ticks} with --transport can")


def grid_options(p) -> None:
    """The options of `hil bench push`'s grid and runs (also `hil bench ablation`'s): the
    push, the replicas, the grid, where the cells run, the results file (not --csv/--png)."""
    from hil.bench.grid import DIRECTIONS, FORMS
    p.add_argument("--quick", action="store_true",
                   help=f"a coarse grid: mid single and mid double support, {QUICK['seeds']} seed, "
                        f"{QUICK['resolution_ns']:g} Ns resolution, {QUICK['steps']} steps, from {QUICK['start_ns']:g} Ns")
    p.add_argument("--payload-kg", type=float_arg(0.0, 40.0, "kg"), default=0.0)
    p.add_argument("--noise-scale", type=float_arg(0.0, 10.0), default=1.0,
                   help="sensor noise scale of every run (0 = none; then --seeds must be 1)")
    p.add_argument("--seeds", type=int_arg(1, 100), default=None,
                   help="replicas per magnitude over noise seeds 0..R-1, all must survive (default 3; quick 1)")
    p.add_argument("--rate-hz", type=float_arg(50.0, 2000.0, "Hz"), default=None,
                   help="control rate (default: config/controller.toml's rate_hz)")
    transport_option(p)
    latency_option(p)
    p.add_argument("--resolution-ns", type=float_arg(0.5, 20.0, "Ns"), default=None,
                   help="bisection resolution (default 1 Ns; quick 4)")
    p.add_argument("--start-ns", type=float_arg(1.0, 200.0, "Ns"), default=None,
                   help="first magnitude of each cell's bracket (default 16 Ns; quick 32)")
    p.add_argument("--steps", type=int_arg(6, 200), default=None, help="steps walked per run (default 12; quick 6)")
    p.add_argument("--directions", type=_csv_of(DIRECTIONS), default=DIRECTIONS)
    p.add_argument("--forms", type=_csv_of(tuple(FORMS)), default=tuple(FORMS),
                   help="impulse (over 0.1 s), velocity (velocity change over 50 ms)")
    p.add_argument("--single-phases", type=_phases, default=None,
                   help="fractions of single support (default 0.05..0.95 in 0.1; quick 0.5)")
    p.add_argument("--double-phases", type=_phases, default=None, help="fractions of double support (default 0.5)")
    p.add_argument("--jobs", type=int_arg(1, 256), default=os.cpu_count() or 1, help="local processes")
    p.add_argument("--cluster", type=_cluster, default=None,
                   help="run on a Dask distributed scheduler, tcp://HOST:PORT (instead of --jobs)")
    p.add_argument("-o", "--output", type=out_path_arg(".json"), default=None,
                   help="results JSON (resumable: cells in it are not run again)")


def build_parser() -> ArgParser:
    ap = ArgParser(prog="hil bench", description="Sweeps of direct-mode scenarios (see `hil bench push -h`).")
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("push", help="the push-recovery envelope against the LIP capturability bound",
                       description="The largest survived push per direction and gait phase (bisection), "
                                   "beside the LIP capturability bounds.")
    grid_options(p)
    p.add_argument("--csv", type=out_path_arg(".csv"), default=None, help="write the table as CSV")
    p.add_argument("--png", type=out_path_arg(IMAGE_SUFFIXES), default=None, help="write the heat map")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the per-cell lines stay)")
    from hil.bench import ablation_cli, report_cli, terrain_cli
    ablation_cli.add_parser(sub)
    terrain_cli.add_parser(sub)
    report_cli.add_parser(sub)
    return ap


def _cells(a):
    from hil.bench import grid
    single = a.single_phases or (grid.QUICK_SINGLE_PHASES if a.quick else grid.SINGLE_PHASES)
    double = a.double_phases or grid.DOUBLE_PHASES
    phases = [("single", f) for f in single] + [("double", f) for f in double]
    cells = [grid.PushCell(d, s, f, form) for d in a.directions for s, f in phases for form in a.forms]
    return list(dict.fromkeys(cells))    # a phase or direction given twice is one cell


def _options(a, ap: ArgParser):
    from hil.bench.push_cell import PushOptions
    base = PushOptions()
    pick = (lambda name: getattr(a, name) if getattr(a, name) is not None
            else (QUICK[name] if a.quick else getattr(base, name)))
    o = PushOptions(payload_kg=a.payload_kg, noise_scale=a.noise_scale, seeds=pick("seeds"), rate_hz=a.rate_hz,
                    resolution_ns=pick("resolution_ns"), start_ns=pick("start_ns"), steps=pick("steps"),
                    latency_ticks=a.latency_ticks, transport=a.transport)
    transport_check(o, ap)
    if o.seeds > 1 and o.noise_scale == 0.0:
        ap.error(f"--seeds: with --noise-scale 0 every seed is the same run; give --seeds 1, got {o.seeds}")
    if o.start_ns < o.resolution_ns:
        ap.error(f"--start-ns: must be >= --resolution-ns ({o.resolution_ns:g}), got {o.start_ns:g}")
    return o


def _print_table(rows: list[dict]) -> None:
    from hil.bench.grid import DIRECTIONS
    cols = sorted({(r["support"], r["phase"]) for r in rows}, key=lambda c: (c[0] != "single", c[1]))
    for form in ("impulse", "velocity"):
        sel = [r for r in rows if r["form"] == form]
        if not sel:
            continue
        print(f"\n{form}: found Ns (ratio to the LIP 1-step bound)")
        print(f"{'':9s}" + "".join(f"{('SS' if s == 'single' else 'DS') + f' {f:.2f}':>13s}" for s, f in cols))
        for d in DIRECTIONS:
            cells = {(r["support"], r["phase"]): r for r in sel if r["direction"] == d}
            if cells:
                print(f"{d:9s}" + "".join(f"{_cell_text(cells.get(c)):>13s}" for c in cols))


def _cell_text(r: dict | None) -> str:
    if r is None:
        return "-"
    ratio = "-" if r["ratio_1step"] is None else f"{r['ratio_1step']:.2f}"
    return f"{'>=' if r['capped'] else ''}{r['found_ns']:g} ({ratio})"


def _push(a, ap: ArgParser) -> int:
    from hil.bench.grid import DIRECTION_NOTE
    from hil.bench.push_cell import REPLICA_RULE, CellError
    from hil.bench.push_sweep import ROBUST_RULE, run_push_sweep
    from hil.bench.results_file import ResultsFileError
    if a.cluster:
        try:
            import distributed  # noqa: F401 - checked before any cell runs
        except ImportError:
            ap.error("--cluster: dask distributed is not installed "
                     "(pip install 'hubo-hil[cluster]', or dask[distributed])")
    cells, o = _cells(a), _options(a, ap)
    print(f"hil bench push: {len(cells)} cells; {DIRECTION_NOTE}")
    print(f"replicas: {REPLICA_RULE}; robust rule: {ROBUST_RULE}")
    print(f"options: {o.to_json()}; " + (f"cluster {a.cluster}" if a.cluster else f"{a.jobs} local processes"))
    try:
        doc, rows = run_push_sweep(cells, o, a.output, jobs=a.jobs, cluster=a.cluster, progress=not a.no_progress)
    except ResultsFileError as e:
        print(f"hil bench: error: -o: {e}", file=sys.stderr)
        return 2
    except CellError as e:
        print(f"hil bench: error: {e}", file=sys.stderr)
        return 1
    print(f"mass {doc['mass_kg']:.1f} kg, omega {doc['omega']:.3f} 1/s; "
          f"IHMC levels in Ns at this mass (m * dv)")
    _print_table(rows)
    from hil.bench.heatmap import plot_envelope
    from hil.bench.tables import write_csv
    write_outputs(a, doc, rows, write_csv, plot_envelope, "push")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    if a.what == "ablation":
        from hil.bench import ablation_cli
        return ablation_cli.run(a, ap)
    if a.what == "terrain":
        from hil.bench import terrain_cli
        return terrain_cli.run(a, ap)
    if a.what == "report":
        from hil.bench import report_cli
        return report_cli.run(a, ap)
    return _push(a, ap)


if __name__ == "__main__":
    sys.exit(main())
