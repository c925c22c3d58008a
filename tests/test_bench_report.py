"""`hil bench report` from synthetic results files (no simulations): the generated part
between its markers, the hand-written rest kept, markers appended when missing, figures
written, the command rebuilt where a file has none, --check, and the refusals (exit 2)."""
import json

import pytest

from hil.bench import ablation_sweep, push_sweep, report, report_cli
from hil.bench.ablation import VARIANTS, ablation_grid
from hil.bench.grid import PushCell
from hil.bench.push_cell import PushOptions
from tests.test_bench_ablation import fake_cell as fake_ablation_cell
from tests.test_bench_sweep import fake_cell as fake_push_cell

HAND = "# Results\n\nHand-written text.\n\n## Later section\n\nMore hand text.\n"
O = PushOptions(resolution_ns=2.0, seeds=1, start_ns=16.0)
CELLS = [PushCell(d, s, f, "velocity") for d in ("forward", "outward") for s, f in (("single", 0.25), ("double", 0.5))]


def _push_doc():
    doc = push_sweep.new_document(CELLS, O)
    doc["cells"] = {c.key: fake_push_cell(c, O) for c in CELLS}
    return doc


def _ablation_doc():
    cells = ablation_grid(VARIANTS, CELLS[:2])
    doc = ablation_sweep.new_document(cells, O, command="hil bench ablation --seeds 1 -o ablation.json")
    doc["cells"] = {c.key: fake_ablation_cell(c, O) for c in cells}
    return doc


@pytest.fixture(scope="module")
def docs():
    return _push_doc(), _ablation_doc()


@pytest.fixture
def tree(tmp_path, docs):
    res = tmp_path / "results"
    res.mkdir()
    (res / "push.json").write_text(json.dumps(docs[0]))
    (res / "ablation.json").write_text(json.dumps(docs[1]))
    (res / "unrelated.json").write_text(json.dumps({"some": "other json"}))
    md = tmp_path / "docs" / "RESULTS.md"
    md.parent.mkdir()
    md.write_text(HAND)
    return res, md


def _run(*argv):
    return report_cli.main(["report", *map(str, argv)])


def test_markers_appended_hand_text_kept_figures_written(tree, capsys):
    res, md = tree
    assert _run(res, "--results-md", md) == 0
    text = md.read_text()
    assert text.startswith(HAND) and text.count(report.BEGIN) == 1 and text.rstrip().endswith(report.END)
    gen = report.current(text)
    assert "### Push-recovery envelope (`push.json`)" in gen and "### Ablation ladder (`ablation.json`)" in gen
    assert gen.index("Push-recovery") < gen.index("Ablation ladder")          # push first
    assert "unrelated" not in gen
    # the command: rebuilt for the push file (it keeps none), the stored one for the ablation file
    assert ("Made by `hil bench push --seeds 1 --resolution-ns 2 --directions forward,outward --forms velocity "
            "--single-phases 0.25 -o push.json`") in gen
    assert "Made by `hil bench ablation --seeds 1 -o ablation.json`" in gen
    assert "Commit `" in gen and " CPUs, Python " in gen
    assert "does not help" in gen and "`cps_pattern = false`" in gen
    assert "IHMC push-recovery tests' levels" in gen and "0-step / 1-step / 2-step / N-step" in gen
    assert "![push envelope heat map](figures/push-envelope.png)" in gen
    for f in ("push-envelope.png", "ablation-ladder.png"):
        assert (md.parent / "figures" / f).stat().st_size > 5000
    # again: the same file, and --check agrees
    assert _run(res, "--results-md", md) == 0 and md.read_text() == text
    assert _run(res, "--results-md", md, "--check") == 0
    assert "up to date" in capsys.readouterr().out


def test_the_part_between_the_markers_is_replaced_and_nothing_else(tree, docs):
    res, md = tree
    md.write_text("# Results\n\nbefore\n\n" + report.BEGIN + "\nold generated text\n" + report.END + "\n\nafter\n")
    assert _run(res / "push.json", "--results-md", md) == 0
    text = md.read_text()
    assert text.startswith("# Results\n\nbefore\n\n" + report.BEGIN + "\n## Benchmarks")
    assert text.endswith(report.END + "\n\nafter\n") and "old generated text" not in text
    assert "Ablation ladder" not in text          # only the file given


def test_check_finds_a_stale_part_and_a_missing_figure_and_writes_nothing(tree, docs, capsys):
    res, md = tree
    assert _run(res, "--results-md", md) == 0
    before = md.read_text()
    doc = json.loads((res / "push.json").read_text())
    first = next(iter(doc["cells"]))
    doc["cells"][first]["found_ns"] += 2.0
    (res / "push.json").write_text(json.dumps(doc))
    assert _run(res, "--results-md", md, "--check") == 1
    assert "out of date" in capsys.readouterr().out and md.read_text() == before
    assert _run(res, "--results-md", md) == 0
    assert _run(res, "--results-md", md, "--check") == 0
    (md.parent / "figures" / "ablation-ladder.png").unlink()
    assert _run(res, "--results-md", md, "--check") == 1
    assert "missing figure" in capsys.readouterr().out
    # no file yet: out of date
    assert _run(res, "--results-md", md.parent / "NEW.md", "--check") == 1
    assert not (md.parent / "NEW.md").exists()


def test_another_kind_gets_the_generic_section(tree, docs):
    res, md = tree
    other = dict(docs[0], kind="survey", command="hil bench survey -o survey.json",
                 cells={"survey/x": {"wall_s": 60.0}})
    (res / "survey.json").write_text(json.dumps(other))
    assert _run(res, "--results-md", md) == 0
    gen = report.current(md.read_text())
    assert "### `hil bench survey` (`survey.json`)" in gen and "Made by `hil bench survey -o survey.json`" in gen
    assert gen.index("Ablation ladder") < gen.index("hil bench survey")


def _terrain_doc(seeds=2, fall=((("no-adjustors", "step-down", 0.05), 1),)):
    from hil.bench.terrain import TerrainOptions, new_document, terrain_grid
    runs = terrain_grid(seeds, block_heights=(0.02,), step_downs=(0.02, 0.05))
    doc = new_document(runs, TerrainOptions())
    falls = {(c, s) for c, s in fall}
    doc["cells"] = {r.key: {"key": r.key, "run": {"variant": r.variant, "kind": r.kind, "height": r.height,
                                                  "seed": r.seed},
                            "survived": ((r.variant, r.kind, r.height), r.seed) not in falls, "wall_s": 2.0}
                    for r in runs}
    return doc


def test_terrain_section_table_step_downs_curves_and_command(tree, capsys):
    res, md = tree
    (res / "terrain.json").write_text(json.dumps(_terrain_doc()))
    assert _run(res, "--results-md", md) == 0
    gen = report.current(md.read_text())
    assert "### Terrain (`terrain.json`)" in gen
    assert ("Made by `hil bench terrain --seeds 2 --block-heights 0.02 --step-downs 0.02,0.05 -o terrain.json`"
            in gen)
    assert "| no-adjustors | step-down 5 cm | 1/2 | 0.50 |" in gen and "| 1 |" in gen
    assert "| adjustors | hole | 2/2 | 1.00 |" in gen
    assert "`adjustors`: largest step-down survived by every seed (and every smaller one): 5 cm" in gen
    assert "`no-adjustors`: largest step-down survived by every seed (and every smaller one): 2 cm; " \
           "by at least one seed: 5 cm" in gen
    assert (md.parent / "figures" / "terrain-curves.png").stat().st_size > 0
    assert _run(res, "--results-md", md, "--check") == 0


@pytest.mark.parametrize("bad", ["terrain/adjustors/blocks/x/0", "push/a/b/c/d", "terrain/nope/blocks/0.02/0"])
def test_terrain_file_with_bad_keys_refused(tree, capsys, bad):
    res, md = tree
    doc = _terrain_doc()
    doc["grid"].append(bad)
    (res / "terrain.json").write_text(json.dumps(doc))
    before = md.read_text()
    assert _run(res, "--results-md", md) == 2
    err = capsys.readouterr().err
    assert "terrain.json" in err and repr(bad) in err
    assert md.read_text() == before


def test_terrain_file_with_a_malformed_result_refused(tree, capsys):
    res, md = tree
    doc = _terrain_doc()
    del doc["cells"][doc["grid"][0]]["survived"]
    (res / "terrain.json").write_text(json.dumps(doc))
    assert _run(res, "--results-md", md) == 2
    assert "terrain.json" in capsys.readouterr().err


def test_rebuilt_command_of_a_default_grid(docs):
    from hil.bench.grid import push_grid
    doc = dict(docs[0], options=PushOptions().to_json(), grid=[c.key for c in push_grid()])
    assert report.rebuilt_command(doc, "push.json") == "hil bench push -o push.json"
    abl = dict(docs[1], options=PushOptions().to_json(), command=None)
    cmd = report.rebuilt_command(abl, "a.json")
    assert cmd.startswith("hil bench ablation --directions forward --forms velocity --single-phases 0.25 ")
    assert "--variants" not in cmd and cmd.endswith("-o a.json")


@pytest.mark.parametrize("make, argv, msg", [
    (None, ["nowhere"], "no such file or directory"),
    ("empty", ["{d}"], "no `hil bench` results files"),
    ("other", ["{d}/unrelated.json"], "not a `hil bench` results file"),
    ("broken", ["{d}/broken.json"], "not a readable JSON file"),
    ("onemarker", ["{d}/push.json"], "markers"),
])
def test_bad_inputs_exit_2(tmp_path, docs, make, argv, msg, capsys):
    """(a path that does not exist is refused by the parser: SystemExit(2))"""
    d = tmp_path / "in"
    d.mkdir()
    md = tmp_path / "R.md"
    if make == "other":
        (d / "unrelated.json").write_text("{}")
    elif make == "broken":
        (d / "broken.json").write_text("{not json")
    elif make == "onemarker":
        (d / "push.json").write_text(json.dumps(docs[0]))
        md.write_text("text\n" + report.BEGIN + "\nno end marker\n")
    before = md.read_text() if md.exists() else None
    args = [a.format(d=d) for a in argv] if make else [str(tmp_path / a) for a in argv]
    try:
        rc = _run(*args, "--results-md", md)
    except SystemExit as e:
        rc = e.code
    assert rc == 2
    assert msg in capsys.readouterr().err
    assert (md.read_text() if md.exists() else None) == before


@pytest.mark.parametrize("argv, msg", [(["--results-md", "x.txt"], "--results-md"), (["--bogus"], "unrecognized")])
def test_bad_options_exit_2(argv, msg, capsys):
    with pytest.raises(SystemExit) as e:
        _run(*argv)
    assert e.value.code == 2 and msg in capsys.readouterr().err


def test_figures_must_be_a_directory(tree, capsys):
    res, md = tree
    f = md.parent / "afile"
    f.write_text("")
    with pytest.raises(SystemExit) as e:
        _run(res, "--results-md", md, "--figures", f)
    assert e.value.code == 2 and "--figures" in capsys.readouterr().err


def test_splice_keeps_everything_outside_the_markers():
    gen = "generated\n"
    assert report.splice("", gen) == report.BEGIN + "\n" + gen + report.END + "\n"
    assert report.splice("a\n", gen).startswith("a\n\n" + report.BEGIN)
    twice = report.splice(report.splice("x\n\ny\n", gen), "other\n")
    assert twice == "x\n\ny\n\n" + report.BEGIN + "\nother\n" + report.END + "\n"
