"""hil.bench.terrain and `hil bench terrain` without simulations: a fake run function
(deterministic) for the sweep, its resume, rates with Wilson intervals, CSV, the curves,
the largest step-down, and the options refused (exit 2)."""
import csv
import json

import pytest

import hil.bench.terrain as terrain
from hil.bench import terrain_cli
from hil.bench.results_file import ResultsFileError
from hil.bench.terrain import TerrainOptions, TerrainRun, run_terrain_sweep, terrain_grid
from hil.bench.terrain_tables import largest_step_down, largest_step_down_any, wilson


def fake_run(run, o):
    """Survives blocks up to 3 cm and step-downs up to 5 cm; without adjustors the odd seeds fall
    on the 5 cm step-down; the hole only seed 0."""
    ok = {"blocks": run.height <= 0.03, "step-down": run.height <= 0.05, "hole": run.seed == 0}[run.kind]
    if run.variant == "no-adjustors" and run.kind == "step-down" and run.height >= 0.05 and run.seed % 2:
        ok = False
    return {"key": run.key, "run": {"variant": run.variant, "kind": run.kind, "height": run.height, "seed": run.seed},
            "survived": ok, "reason": "" if ok else "pelvis below 60 % of its nominal height",
            "fall_time_s": None if ok else 5.0, "steps_completed": 10, "distance_m": 1.4, "edge_x_m": 0.55,
            "wall_s": 0.0}


@pytest.fixture
def calls(monkeypatch):
    seen = []

    def fn(run, o):
        seen.append(run.key)
        return fake_run(run, o)
    monkeypatch.setattr(terrain, "run_terrain_cell", fn)
    return seen


def test_wilson_matches_scipy():
    from scipy.stats import binomtest
    for k, n in ((0, 2), (2, 2), (37, 50), (50, 50), (1, 7)):
        ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert wilson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)
    with pytest.raises(ValueError):
        wilson(3, 2)


def test_full_grid_shape():
    runs = terrain_grid(50)
    assert len(runs) == 50 * (5 + 3 + 1) * 2 == len({r.key for r in runs})
    assert {r.kind for r in runs} == {"blocks", "step-down", "hole"}
    assert sorted({r.height for r in runs if r.kind == "step-down"}) == [0.02, 0.05, 0.1]
    with pytest.raises(ValueError, match="variant"):
        TerrainRun("half", "blocks", 0.02, 0)


def test_sweep_rates_resume_and_table(tmp_path, calls):
    runs = terrain_grid(4, block_heights=(0.02, 0.04), step_downs=(0.02, 0.05, 0.10))
    out = tmp_path / "t.json"
    lines = []
    doc, rows = run_terrain_sweep(runs, TerrainOptions(), out, progress=False, echo=lines.append)
    assert len(calls) == len(runs) == 4 * 6 * 2
    by = {(r["variant"], r["kind"], r["height_m"]): r for r in rows}
    assert len(by) == 12 and len(lines) == 12                  # a summary line per table cell
    assert by[("adjustors", "blocks", 0.04)]["survived"] == 0
    nd = by[("no-adjustors", "step-down", 0.05)]
    assert (nd["survived"], nd["runs"], nd["rate"], nd["falls"]) == (2, 4, 0.5, "1 3")
    assert (nd["ci95_lo"], nd["ci95_hi"]) == pytest.approx(wilson(2, 4), abs=1e-4)
    assert any(x.startswith("no-adjustors step-down 5 cm  : 2/4 survived, rate 0.50 (95 % CI") for x in lines)
    assert largest_step_down(rows, "adjustors") == 0.05 and largest_step_down(rows, "no-adjustors") == 0.02
    assert largest_step_down_any(rows, "no-adjustors") == 0.05
    saved = json.loads(out.read_text())
    assert saved["kind"] == "terrain" and len(saved["cells"]) == len(runs)
    calls.clear()
    lines.clear()
    doc2, rows2 = run_terrain_sweep(runs, TerrainOptions(), out, progress=False, echo=lines.append)
    assert calls == [] and rows2 == rows and lines == [f"resuming {out}: {len(runs)} of {len(runs)} runs done"]
    with pytest.raises(ResultsFileError, match="other options"):
        run_terrain_sweep(runs, TerrainOptions(noise_scale=0.0), out, progress=False)


def test_cli_writes_json_csv_png_and_reports_the_largest_step_down(tmp_path, calls, capsys):
    out, tab, png = tmp_path / "r.json", tmp_path / "t.csv", tmp_path / "c.png"
    argv = ["terrain", "--seeds", "2", "--block-heights", "0.01,0.03", "--step-downs", "0.02,0.05,0.1", "--jobs",
            "1", "--no-progress", "-o", str(out), "--csv", str(tab), "--png", str(png)]
    assert terrain_cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "\nadjustors: largest step-down survived by every seed (and every smaller one): 5 cm; " \
           "by at least one seed: 5 cm" in text
    assert "no-adjustors: largest step-down survived by every seed (and every smaller one): 2 cm; " \
           "by at least one seed: 5 cm" in text
    rows = list(csv.DictReader(tab.open()))
    assert len(rows) == 2 * 6 and {r["kind"] for r in rows} == {"blocks", "step-down", "hole"}
    hole = [r for r in rows if r["kind"] == "hole"]
    assert all((r["survived"], r["runs"], r["rate"]) == ("1", "2", "0.5") for r in hole)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10000
    assert len(json.loads(out.read_text())["cells"]) == 24


@pytest.mark.parametrize("argv, msg", [
    (["--seeds", "0"], "--seeds"),
    (["--step-downs", "0.5"], "--step-downs"),
    (["--block-heights", "0.2"], "--block-heights"),
    (["--variants", "some"], "--variants"),
    (["--noise-scale", "-1"], "--noise-scale"),
    (["--cluster", "localhost:8786"], "--cluster"),
    (["--png", "x.txt"], "--png"),
])
def test_bad_options_exit_2(argv, msg, capsys, calls):
    with pytest.raises(SystemExit) as e:
        terrain_cli.main(["terrain", *argv])
    assert e.value.code == 2 and msg in capsys.readouterr().err and calls == []


def test_a_results_file_of_another_sweep_is_refused(tmp_path, calls, capsys):
    bad = tmp_path / "push.json"
    bad.write_text(json.dumps({"format": "hil-bench/1", "kind": "push", "options": {}, "cells": {}}))
    assert terrain_cli.main(["terrain", "--quick", "--no-progress", "-o", str(bad)]) == 2
    assert "not a `hil bench terrain` results file" in capsys.readouterr().err and calls == []
