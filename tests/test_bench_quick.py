"""`hil bench push --quick`, end to end: the coarse grid in real simulations (slow), its
JSON, CSV and heat map, then a second call that resumes without running a cell."""
import csv
import json

import pytest

from hil import bench_cli
from hil.bench.bisection import robust_max
from hil.bench.grid import DIRECTIONS


@pytest.mark.timeout(900)   # real simulations on a shared 2-core machine
def test_quick_push_envelope(tmp_path, capsys):
    out, tab, png = tmp_path / "r.json", tmp_path / "t.csv", tmp_path / "m.png"
    argv = ["push", "--quick", "--jobs", "2", "--no-progress", "-o", str(out), "--csv", str(tab), "--png", str(png)]
    assert bench_cli.main(argv) == 0
    doc = json.loads(out.read_text())
    assert len(doc["cells"]) == len(doc["grid"]) == len(DIRECTIONS) * 2 * 2
    for c in doc["cells"].values():
        assert len(c["runs"]) >= 2 and c["first_failure_ns"] is not None
        assert c["found_ns"] == robust_max([tuple(t) for t in c["trials"]]) < c["first_failure_ns"]
        assert c["first_failure_ns"] - c["found_ns"] <= 4.0        # quick's resolution
    rows = list(csv.DictReader(tab.open()))
    assert {r["direction"] for r in rows} == set(DIRECTIONS) and {r["form"] for r in rows} == {"impulse", "velocity"}
    # sagittal pushes at mid single support are survived well above zero and below the LIP 1-step bound
    fwd = [r for r in rows if r["direction"] == "forward" and r["support"] == "single"]
    assert all(0 < float(r["found_ns"]) <= float(r["bound1_ns"]) for r in fwd)
    assert png.stat().st_size > 10000
    capsys.readouterr()
    assert bench_cli.main(argv) == 0
    assert "16 of 16 cells done" in capsys.readouterr().out
