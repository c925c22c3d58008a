"""`hil bench ablation`: the ablation ladder on the push envelope's grid.

    hil bench ablation [--quick] [--variants cpt-only,+cps,...] [-o ablation.json] [--csv t.csv] [--png l.png]
                       [--jobs N | --cluster tcp://HOST:8786]

One row per controller variant (hil.bench.ablation: what each rung switches off and
how), each the median over the grid's phases per direction of the largest survived push;
the per-cell values are in the results file. Same grid and options as `hil bench push`.
"""
from __future__ import annotations

import shlex
import sys

# the options that change what is measured, in the order the command line gives them
_COMMAND_FLAGS = ("quick", "variants", "payload_kg", "noise_scale", "seeds", "rate_hz", "transport",
                  "latency_ticks", "resolution_ns", "start_ns", "steps", "directions", "forms", "single_phases", "double_phases")


def add_parser(subparsers):
    """`ablation` under `hil bench`'s subparsers, with `hil bench push`'s grid options."""
    from robot.options import IMAGE_SUFFIXES, out_path_arg

    from hil import bench_cli as b
    from hil.bench.ablation import VARIANTS
    p = subparsers.add_parser(
        "ablation", help="the ablation ladder: the envelope's median per direction for each controller variant",
        description="CPT only -> + CPS -> + landing position -> + step time -> + each rule beyond the paper, "
                    "and position-first against the paper's time-first priority; each row the median over "
                    "phases of `hil bench push`'s envelope, per direction. Rows are measured: a rung whose "
                    "median does not rise is reported as \"does not help\".")
    p.add_argument("--variants", type=b._csv_of(VARIANTS), default=VARIANTS,
                   help="the rungs to measure (default all): " + ", ".join(VARIANTS))
    b.grid_options(p)
    p.add_argument("--csv", type=out_path_arg(".csv"), default=None, help="write the ladder as CSV")
    p.add_argument("--png", type=out_path_arg(IMAGE_SUFFIXES), default=None, help="write the ladder as bars")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the per-cell lines stay)")
    p.set_defaults(what="ablation")
    return p


def command_of(a) -> str:
    """The command line that measures what `a` asks for (the results file keeps it)."""
    from hil.bench.ablation import VARIANTS
    from hil.bench.grid import DIRECTIONS, FORMS
    defaults = {"quick": False, "variants": VARIANTS, "payload_kg": 0.0, "noise_scale": 1.0, "transport": "direct",
                "latency_ticks": 0, "directions": DIRECTIONS, "forms": tuple(FORMS)}
    words = ["hil", "bench", "ablation"]
    for name in _COMMAND_FLAGS:
        v = getattr(a, name)
        if v is None or v == defaults.get(name, None):
            continue
        flag = "--" + name.replace("_", "-")
        if v is True:
            words.append(flag)
        else:
            words += [flag, ",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)
                      if isinstance(v, (tuple, list)) else (f"{v:g}" if isinstance(v, float) else str(v))]
    if a.output:
        words += ["-o", str(a.output)]
    return shlex.join(words)


def run(a, ap) -> int:
    from hil import bench_cli as b
    from hil.bench.ablation import ablation_grid
    from hil.bench.ablation_sweep import ROW_RULE, run_ablation_sweep
    from hil.bench.grid import DIRECTION_NOTE
    from hil.bench.push_cell import REPLICA_RULE, CellError
    from hil.bench.push_sweep import ROBUST_RULE
    from hil.bench.results_file import ResultsFileError
    if a.cluster:
        import importlib.util
        if importlib.util.find_spec("distributed") is None:     # checked before any cell runs
            ap.error("--cluster: dask distributed is not installed "
                     "(pip install 'hubo-hil[cluster]', or dask[distributed])")
    push_cells, o = b._cells(a), b._options(a, ap)
    cells = ablation_grid(a.variants, push_cells)
    print(f"hil bench ablation: {len(a.variants)} variants x {len(push_cells)} cells = {len(cells)}; "
          f"{DIRECTION_NOTE}")
    print(f"replicas: {REPLICA_RULE}; robust rule: {ROBUST_RULE}; {ROW_RULE}")
    print(f"options: {o.to_json()}; " + (f"cluster {a.cluster}" if a.cluster else f"{a.jobs} local processes"))
    try:
        doc, rows = run_ablation_sweep(cells, o, a.output, jobs=a.jobs, cluster=a.cluster,
                                       progress=not a.no_progress, command=command_of(a))
    except ResultsFileError as e:
        print(f"hil bench: error: -o: {e}", file=sys.stderr)
        return 2
    except CellError as e:
        print(f"hil bench: error: {e}", file=sys.stderr)
        return 1
    from hil.bench.ablation_table import ladder_text, plot_ladder, write_csv
    print(ladder_text(doc, rows))
    b.write_outputs(a, doc, rows, write_csv, plot_ladder, "ablation")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m hil.bench.ablation_cli ...` (the same as `hil bench ablation ...`)."""
    from robot.options import ArgParser
    ap = ArgParser(prog="hil bench", description="the ablation ladder (see `hil bench ablation -h`)")
    sub = ap.add_subparsers(dest="what", required=True)
    add_parser(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    a = ap.parse_args(argv if argv[:1] == ["ablation"] else ["ablation", *argv])
    return run(a, ap)


if __name__ == "__main__":
    sys.exit(main())
