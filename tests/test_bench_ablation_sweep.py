"""`hil bench ablation` in real simulations (slow): a tiny ladder (one cell, two rungs),
its shipped rung measured exactly as `hil bench push` measures the cell, and the
least controller (CPT only) walking and surviving a push."""
import json

import pytest

from hil.bench import ablation_cli
from hil.bench.ablation import SHIPPED
from hil.bench.grid import PushCell
from hil.bench.push_cell import PushOptions, run_push_cell


@pytest.mark.timeout(900)   # real simulations on a shared 2-core machine
def test_tiny_ladder(tmp_path, capsys):
    out = tmp_path / "a.json"
    argv = ["--variants", f"cpt-only,{SHIPPED}", "--directions", "forward", "--forms", "impulse",
            "--single-phases", "0.5", "--double-phases", "0.5", "--seeds", "1", "--resolution-ns", "8",
            "--start-ns", "32", "--steps", "6", "--jobs", "2", "--no-progress", "-o", str(out)]
    assert ablation_cli.main(argv) == 0
    doc = json.loads(out.read_text())
    single = {c["variant"]: c for c in doc["cells"].values() if c["cell"]["support"] == "single"}
    assert len(doc["cells"]) == 4 and set(single) == {"cpt-only", SHIPPED}
    # the shipped rung is `hil bench push`'s measurement of the same cell, run for run
    o = PushOptions(seeds=1, resolution_ns=8.0, start_ns=32.0, steps=6)
    ref = run_push_cell(PushCell("forward", "single", 0.5, "impulse"), o)
    got = single[SHIPPED]
    assert (got["found_ns"], got["trials"], got["runs"]) == (ref["found_ns"], ref["trials"], ref["runs"])
    # CPT only walks and survives a push (a measured row, not a ranking)
    assert single["cpt-only"]["found_ns"] > 0 and all(r["sim_time_s"] > 0 for r in single["cpt-only"]["runs"])
    text = capsys.readouterr().out
    assert "cpt-only" in text and "median over phases" in text
