"""`hil bench terrain` end to end in real simulations (slow): a tiny sweep (one seed, one
height per kind) through the CLI and its resume; the blind scenarios themselves are
deterministic and a step-down beyond the leg's reach is not survived."""
import csv
import json

import pytest

from hil.bench import terrain_cli
from hil.scenarios import ScenarioOptions, run_blind


@pytest.mark.timeout(900)   # real simulations on a shared 2-core machine
def test_tiny_terrain_sweep(tmp_path, capsys):
    out, tab = tmp_path / "r.json", tmp_path / "t.csv"
    argv = ["terrain", "--seeds", "1", "--block-heights", "0.01", "--step-downs", "0.02", "--variants", "adjustors",
            "--jobs", "2", "--no-progress", "-o", str(out), "--csv", str(tab)]
    assert terrain_cli.main(argv) == 0
    text = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert sorted(doc["cells"]) == ["terrain/adjustors/blocks/0.010/0", "terrain/adjustors/hole/0.200/0",
                                    "terrain/adjustors/step-down/0.020/0"]
    blind = doc["cells"]["terrain/adjustors/step-down/0.020/0"]
    assert 0.5 <= blind["edge_x_m"] < 0.65 and blind["distance_m"] > blind["edge_x_m"]
    rows = list(csv.DictReader(tab.open()))
    assert len(rows) == 3 and all(r["runs"] == "1" for r in rows)
    # 1 cm blocks and a 2 cm step-down are well inside what the controller walks over
    ok = {r["kind"]: r["survived"] for r in rows}
    assert ok["blocks"] == "1" and ok["step-down"] == "1"
    assert "largest step-down survived by every seed (and every smaller one): 2 cm; by at least one seed: 2 cm" in text
    assert terrain_cli.main(argv) == 0
    assert "3 of 3 runs done" in capsys.readouterr().out


@pytest.mark.timeout(600)
def test_blind_step_down_is_deterministic_and_a_deep_one_is_not_survived(tmp_path):
    a = run_blind("step-down", 0.25, opts=ScenarioOptions(seed=0))
    png = tmp_path / "sd.png"       # plotting (the whole run: no push) changes nothing
    b = run_blind("step-down", 0.25, opts=ScenarioOptions(seed=0, plot=str(png)))
    assert a.to_json() | {"wall_time_s": 0} == b.to_json() | {"wall_time_s": 0}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and b.trace
    assert not a.survived and a.fall_time_s is not None and a.reason
    assert a.extra["kind"] == "step-down" and a.extra["drop_m"] == 0.25
    assert a.distance_m > a.extra["edge_x_m"] - 0.2     # it fell at the edge, not before
