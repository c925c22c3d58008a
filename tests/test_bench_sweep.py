"""hil.bench.push_sweep and `hil bench push` without simulations: a fake cell function
(deterministic) for resume, the JSON and CSV shape, and the options refused (exit 2)."""
import csv
import json

import pytest

import hil.bench.push_sweep as sweep
from hil import bench_cli
from hil.bench.bisection import find_largest
from hil.bench.grid import PushCell, push_grid
from hil.bench.push_cell import PushOptions
from hil.bench.results_file import ResultsFileError

THRESHOLD = {"forward": 41.0, "backward": 37.0, "outward": 52.0, "inward": 13.0}


def fake_cell(cell, o):
    """What run_push_cell returns, from a threshold per direction (lower in double support)."""
    thr = THRESHOLD[cell.direction] - (5 if cell.support == "double" else 0)
    s = find_largest(lambda m: m <= thr, o.start_ns, o.resolution_ns, o.cap_ns)
    return {"key": cell.key, "cell": {"direction": cell.direction, "support": cell.support, "phase": cell.phase,
                                      "form": cell.form},
            "found_ns": s.found, "found_mps": round(s.found / 80.0, 4), "first_failure_ns": s.first_failure,
            "capped": s.capped, "trials": [[m, ok] for m, ok in s.trials],
            "runs": [{"impulse_ns": m, "seed": 0, "survived": ok} for m, ok in s.trials], "wall_s": 0.0}


@pytest.fixture
def calls(monkeypatch):
    seen = []

    def fn(cell, o):
        seen.append(cell.key)
        return fake_cell(cell, o)
    monkeypatch.setattr(sweep, "run_push_cell", fn)
    return seen


def test_full_grid_shape():
    cells = push_grid()
    assert len({c.key for c in cells}) == len(cells) == 4 * 11 * 2
    singles = sorted({c.phase for c in cells if c.support == "single"})
    assert len(singles) >= 10 and singles[0] == 0.05 and singles[-1] == 0.95
    assert any(c.support == "double" for c in cells)


def test_resume_runs_only_the_missing_cells(tmp_path, calls):
    out = tmp_path / "r.json"
    cells = push_grid(quick=True, directions=("forward", "inward"))
    o = PushOptions(seeds=1, resolution_ns=2.0)
    sweep.run_push_sweep(cells[:3], o, out, progress=False, echo=lambda s: None)
    assert calls == [c.key for c in cells[:3]]
    first = json.loads(out.read_text())
    assert set(first["cells"]) == {c.key for c in cells[:3]}
    calls.clear()
    lines = []
    doc, rows = sweep.run_push_sweep(cells, o, out, progress=False, echo=lines.append)
    assert calls == [c.key for c in cells[3:]]
    assert lines[0].startswith(f"resuming {out}: 3 of {len(cells)} cells done")
    assert [r["direction"] for r in rows] == [c.direction for c in cells]
    assert json.loads(out.read_text())["cells"] == doc["cells"]
    # the same again runs nothing
    calls.clear()
    sweep.run_push_sweep(cells, o, out, progress=False, echo=lambda s: None)
    assert calls == []


def test_other_options_are_refused(tmp_path, calls):
    out = tmp_path / "r.json"
    cells = push_grid(quick=True, directions=("forward",), forms=("impulse",))
    sweep.run_push_sweep(cells, PushOptions(seeds=1), out, progress=False, echo=lambda s: None)
    with pytest.raises(ResultsFileError, match="other options"):
        sweep.run_push_sweep(cells, PushOptions(seeds=2), out, progress=False, echo=lambda s: None)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ResultsFileError, match="not a readable"):
        sweep.run_push_sweep(cells, PushOptions(seeds=1), tmp_path / "bad.json", progress=False)


def test_json_and_csv_shape(tmp_path, calls, capsys):
    out, tab, png = tmp_path / "r.json", tmp_path / "t.csv", tmp_path / "m.png"
    rc = bench_cli.main(["push", "--quick", "--directions", "forward,outward", "--jobs", "1", "--no-progress",
                         "-o", str(out), "--csv", str(tab), "--png", str(png)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "towards the swing foot's side" in text
    assert "forward  single 0.50 impulse :    40 Ns" in text     # quick: 4 Ns resolution, threshold 41
    doc = json.loads(out.read_text())
    assert doc["kind"] == "push" and doc["options"]["seeds"] == 1 and doc["options"]["resolution_ns"] == 4.0
    assert {"commit", "machine", "date"} <= set(doc["provenance"])
    assert len(doc["grid"]) == len(doc["cells"]) == 2 * 2 * 2
    assert set(doc["bounds_ns"]["forward/single/0.50"]) == {"0", "1", "2", "N", "n_max"}
    rows = list(csv.DictReader(tab.open()))
    assert len(rows) == 8
    assert set(rows[0]) == set(__import__("hil.bench.tables", fromlist=["COLUMNS"]).COLUMNS)
    r = next(r for r in rows if r["direction"] == "outward" and r["support"] == "double" and r["form"] == "velocity")
    assert float(r["found_ns"]) == 44 and r["ihmc_mps"] == "0.4"
    assert float(r["ratio_1step"]) == pytest.approx(44 / float(r["bound1_ns"]), abs=2e-3)
    assert png.stat().st_size > 10000


@pytest.mark.parametrize("argv, message", [
    (["push", "--transport", "can", "--latency-ticks", "1"], "--latency-ticks"),
    (["push", "--seeds", "3", "--noise-scale", "0"], "--seeds"),
    (["push", "--cluster", "localhost:8786"], "--cluster"),
    (["push", "--directions", "sideways"], "--directions"),
    (["push", "--payload-kg", "50"], "--payload-kg"),
    (["push", "--single-phases", "0.5,1.5"], "--single-phases"),
    (["push", "--rate-hz", "10"], "--rate-hz"),
    (["push", "--resolution-ns", "4", "--start-ns", "2"], "--start-ns"),
    (["push", "--jobs", "0"], "--jobs"),
    (["bogus"], "invalid choice"),
])
def test_bad_options_exit_2(argv, message, capsys, calls):
    with pytest.raises(SystemExit) as e:
        bench_cli.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert calls == []


def test_results_file_of_other_options_exit_2(tmp_path, calls, capsys):
    out = tmp_path / "r.json"
    base = ["push", "--quick", "--directions", "inward", "--forms", "impulse", "--jobs", "1", "--no-progress",
            "-o", str(out)]
    assert bench_cli.main(base) == 0
    assert bench_cli.main(base + ["--payload-kg", "5"]) == 2
    assert "other options" in capsys.readouterr().err


def test_cell_validation():
    with pytest.raises(ValueError, match="direction"):
        PushCell("up", "single", 0.5, "impulse")
    with pytest.raises(ValueError, match="form"):
        PushCell("forward", "single", 0.5, "kick")


def test_options_reach_the_cells(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(sweep, "run_push_cell", lambda c, o: seen.append(o) or fake_cell(c, o))
    argv = ["push", "--quick", "--directions", "forward", "--forms", "velocity", "--double-phases", "0.5,0.5",
            "--rate-hz", "250", "--payload-kg", "5", "--noise-scale", "0.5", "--seeds", "2", "--jobs", "1",
            "--no-progress", "-o", str(tmp_path / "r.json")]
    assert bench_cli.main(argv) == 0
    assert len(seen) == 2                       # mid single + mid double (given twice: one cell)
    o = seen[0]
    assert (o.rate_hz, o.payload_kg, o.noise_scale, o.seeds, o.resolution_ns, o.steps) == (250.0, 5.0, 0.5, 2, 4.0, 6)
    from hil.bench.push_cell import controller_params, total_mass
    assert controller_params(o).rate_hz == 250.0
    assert total_mass(o) == pytest.approx(total_mass(PushOptions()) + 5.0)


def test_results_file_gets_the_users_file_mode(tmp_path):
    import os
    import stat

    from hil.bench import results_file
    old = os.umask(0o022)
    try:
        results_file.save(tmp_path / "r.json", {"kind": "push", "cells": []})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "r.json").stat().st_mode) == 0o644
