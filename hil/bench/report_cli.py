"""`hil bench report`: regenerate the benchmark part of docs/RESULTS.md from results files.

    hil bench report [PATH ...] [--results-md docs/RESULTS.md] [--figures DIR] [--check]

PATH: `hil bench` results files, or directories holding them (default: the current
directory). The tables, the figures (under --figures, default figures/ next to the
results file), the commands, machine, commit and date go between the markers
`<!-- hil bench report: begin -->` / `<!-- hil bench report: end -->` (appended when
missing); the rest of the file is kept. `--check`: write nothing, exit 1 when the
generated part differs from what the file holds (or a figure is missing).
"""
from __future__ import annotations

import sys
from pathlib import Path


def _default_md() -> Path:
    return Path(__file__).resolve().parents[2] / "docs" / "RESULTS.md"


def _existing(s: str) -> str:
    """argparse type: a results file or a directory that exists."""
    import argparse
    if not s or not Path(s).exists():
        raise argparse.ArgumentTypeError(f"no such file or directory: {s!r}")
    return s


def _figures_dir(s: str) -> Path:
    """argparse type: a directory to write figures into: an existing directory, or a
    new one whose parent exists."""
    import argparse
    p = Path(s)
    if not s:
        raise argparse.ArgumentTypeError("must name a directory, got ''")
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"not a directory: {s!r}")
    if not p.exists() and not p.parent.is_dir():
        raise argparse.ArgumentTypeError(f"directory {str(p.parent)!r} does not exist (for {s!r})")
    return p


def add_parser(subparsers):
    from robot.options import out_path_arg
    p = subparsers.add_parser("report", help="regenerate the benchmark part of docs/RESULTS.md",
                              description="The tables and figures of `hil bench` results files, with the command "
                                          "that made each, the machine, the commit and the date, between the "
                                          "report's markers in docs/RESULTS.md (the hand-written rest is kept).")
    p.add_argument("paths", nargs="*", type=_existing, default=["."],
                   help="results files or directories holding them (default: .)")
    p.add_argument("--results-md", type=out_path_arg(".md"), default=None,
                   help="the markdown file to update (default: the repository's docs/RESULTS.md)")
    p.add_argument("--figures", type=_figures_dir, default=None, metavar="DIR",
                   help="where the figures go (default: figures/ next to --results-md)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if the generated part is out of date")
    p.set_defaults(what="report")
    return p


def run(a, ap) -> int:
    from hil.bench.report import ReportError, current, figure_paths, find_results, generate, splice
    md = Path(a.results_md) if a.results_md else _default_md()
    figures = Path(a.figures) if a.figures else md.parent / "figures"
    if figures.exists() and not figures.is_dir():
        ap.error(f"--figures: {figures} is not a directory")
    try:
        found = find_results(a.paths)
        old = md.read_text() if md.exists() else ""
        if a.check:
            stale = current(old) != generate(found, md, figures, draw=False)
            missing = [f for f in figure_paths(found, figures) if not f.exists()]
            for f in missing:
                print(f"hil bench report: missing figure {f}")
            print(f"hil bench report: {md} is {'out of date' if stale or missing else 'up to date'}")
            return 1 if stale or missing else 0
        text = generate(found, md, figures)
        new = splice(old, text)
    except ReportError as e:
        print(f"hil bench report: error: {e}", file=sys.stderr)
        return 2
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(new)
    print(f"hil bench report: {len(found)} results file(s) -> {md} ({'changed' if new != old else 'unchanged'}); "
          f"figures in {figures}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m hil.bench.report_cli ...` (the same as `hil bench report ...`)."""
    from robot.options import ArgParser
    ap = ArgParser(prog="hil bench", description="regenerate docs/RESULTS.md's benchmark part")
    sub = ap.add_subparsers(dest="what", required=True)
    add_parser(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    a = ap.parse_args(argv if argv[:1] == ["report"] else ["report", *argv])
    return run(a, ap)


if __name__ == "__main__":
    sys.exit(main())
