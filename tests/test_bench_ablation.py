"""hil.bench.ablation without simulations: every variant is valid parameters that differ
from the shipped ones only where its rung says, the shipped rung is the shipped
controller exactly; the switches behind the rungs (the plan's CP trajectory, position
first, the touchdown travel rule); the ladder's rows and verdicts from a fake cell
function; the CLI's refusals (exit 2)."""
import dataclasses
import json
import math

import pytest

import hil.bench.ablation_sweep as sweep
from hil.bench import ablation_cli
from hil.bench.ablation import (FEATURES, SHIPPED, VARIANTS, AblationCell, ablation_grid, ladder, ladder_rows,
                                variant_params, verdict)
from hil.bench.bisection import find_largest
from hil.bench.grid import PushCell
from hil.bench.push_cell import PushOptions
from hil.control.cp_trajectory import PlannedCpTrajectory
from hil.control.cps import CapturePointEndOfStepController
from hil.control.step_adjustment import AdjustorLimits, StepAdjustor
from hil.controller_config import LIMITS
from tests.test_control_params import differences

# the parameter each switch names, and its value when off
SWITCHED = {"cps_pattern = false": ("cps_pattern", False), "use_step_position = false": ("use_step_position", False),
            "use_step_time = false": ("use_step_time", False), "liftoff_hold_max = 0": ("liftoff_hold_max", 0.0),
            "swing_roll_compensation = false": ("swing_roll_compensation", False),
            "max_late_touchdown = 0": ("max_late_touchdown", 0.0),
            "touchdown_travel_rule = false": ("touchdown_travel_rule", False),
            "cps_resync_error = 0": ("cps_resync_error", 0.0), "adjust.swing_speed = 0": ("adjust.swing_speed", 0.0),
            "adjust.position_first = true": ("adjust.position_first", True)}


def _get(p, dotted):
    for part in dotted.split("."):
        p = getattr(p, part)
    return p


def test_the_shipped_rung_is_the_shipped_controller_exactly(shipped_params):
    assert variant_params(shipped_params, SHIPPED) == shipped_params
    assert differences(variant_params(shipped_params, SHIPPED), shipped_params) == []


@pytest.mark.parametrize("name", VARIANTS)
def test_each_variant_differs_only_where_its_rung_says(shipped_params, name):
    v = {x.name: x for x in ladder()}[name]
    p = variant_params(shipped_params, name)
    changed = sorted(d.split(":")[0] for d in differences(shipped_params, p))
    assert changed == sorted(SWITCHED[s][0] for s in v.off)
    for s in v.off:
        field, value = SWITCHED[s]
        assert _get(p, field) == value and type(_get(p, field)) is type(_get(shipped_params, field))
        if field in LIMITS:       # a value the config loader accepts
            lo, hi, _ = LIMITS[field]
            assert lo <= value <= hi


def test_the_ladder_switches_one_feature_on_per_rung():
    rungs = ladder()
    assert [r.name for r in rungs][:2] == ["cpt-only", "+cps"] and rungs[-1].name == "position-first"
    assert len(rungs[0].off) == len(FEATURES) and rungs[-2].off == ()
    for prev, r in zip(rungs[:-2], rungs[1:-1]):
        assert r.compare_to == prev.name and set(prev.off) - set(r.off) == {prev.off[0]} and len(r.off) == len(prev.off) - 1
    assert rungs[-1].compare_to == SHIPPED


def test_an_unknown_variant_is_refused(shipped_params):
    with pytest.raises(ValueError, match="variant must be one of"):
        variant_params(shipped_params, "+magic")
    with pytest.raises(ValueError, match="variant must be one of"):
        AblationCell("+magic", PushCell("forward", "single", 0.5, "impulse"))


# -- the switches at the rules' sites ---------------------------------------------------
def test_the_plan_cp_trajectory_is_eq4_and_its_com_follows_the_cp():
    w, dt = 3.3, 0.002
    tr = PlannedCpTrajectory(w, dt)
    tr.reset((0.0, 0.0))
    p, xi_eos = (0.0, 0.08), (0.05, -0.02)
    out = tr.step(xi_eos, 0.3, p)
    for a in (0, 1):
        assert out.cp[a] == pytest.approx(p[a] + (xi_eos[a] - p[a]) * math.exp(-w * 0.3), abs=1e-12)
    assert out.zmp == p
    # COM velocity points at the CP (eq. 2); held at xi_eos when the segment never ends
    assert out.com_vel[0] == pytest.approx(w * (out.cp[0] - out.com[0]))
    stand = tr.step(xi_eos, math.inf, p)
    assert stand.cp == xi_eos and stand.zmp == xi_eos
    for _ in range(5000):
        last = tr.step(xi_eos, math.inf, p)
    assert last.com == pytest.approx(xi_eos, abs=1e-6)


def test_the_cps_is_the_default_pattern(shipped_params):
    from hil.control.controller import WalkingController
    assert isinstance(WalkingController(shipped_params).cps, CapturePointEndOfStepController)
    assert isinstance(WalkingController(variant_params(shipped_params, "cpt-only")).cps, PlannedCpTrajectory)


def _solve(adj):
    # a push to +y late in a left swing: the CP runs out beyond the cZMP's projection
    return adj.solve(xi=(0.0, 0.30), P=(0.0, 0.10), dP=(0.0, -0.05), xi_eos_plan=(0.0, 0.12), dT_plan=0.45,
                     dsp_time=0.07, ssp_elapsed=0.2, landing_plan=(0.0, 0.2), stance=(0.0, 0.0), swing_is_left=True)


def test_position_first_moves_the_landing_first_and_time_only_past_the_clamp():
    w = 3.3
    time_first = _solve(StepAdjustor(w, AdjustorLimits(swing_speed=0.0)))
    pos_first = _solve(StepAdjustor(w, AdjustorLimits(swing_speed=0.0, position_first=True)))
    # time first shortens the step; position first goes to the kinematic limit first
    assert time_first.delta_t < 0
    assert 0.2 + pos_first.delta_xi[1] == pytest.approx(0.45)           # max_step_width
    assert pos_first.delta_t < 0                                        # the rest by time
    # a small push that the landing absorbs: no time change at all
    small = StepAdjustor(w, AdjustorLimits(swing_speed=0.0, position_first=True)).solve(
        xi=(0.0, 0.16), P=(0.0, 0.10), dP=(0.0, -0.03), xi_eos_plan=(0.0, 0.12), dT_plan=0.3, dsp_time=0.07,
        ssp_elapsed=0.2, landing_plan=(0.0, 0.2), stance=(0.0, 0.0), swing_is_left=True)
    assert small.delta_t == 0.0 and small.delta_xi[1] > 0


def test_the_touchdown_travel_rule_switch(shipped_params):
    from types import SimpleNamespace

    from hil.control.footsteps import Phase, Segment
    from hil.control.touchdown import travelling
    seg = Segment(Phase.STEP, 0.0, 0.7, (0.0, 0.0), stance=1, target=(0.0, 0.45))
    est = SimpleNamespace(fz=(50.0, 700.0), contact=(True, True))
    assert travelling(shipped_params, seg, est, (0.0, 0.2, 0.0))
    off = dataclasses.replace(shipped_params, touchdown_travel_rule=False)
    assert not travelling(off, seg, est, (0.0, 0.2, 0.0))


# -- rows and verdicts -------------------------------------------------------------------
GAIN = {"cpt-only": 10, "+cps": 14, "+landing-position": 30, "+step-time": 30, "+liftoff-hold": 28}


def fake_cell(cell, o):
    thr = GAIN.get(cell.variant, 40) + (5 if cell.push.direction == "forward" else 0) \
        - (4 if cell.push.support == "double" else 0)
    s = find_largest(lambda m: m <= thr, o.start_ns, o.resolution_ns, o.cap_ns)
    return {"key": cell.key, "variant": cell.variant, "cell": dataclasses.asdict(cell.push), "found_ns": s.found,
            "found_mps": round(s.found / 80.0, 4), "first_failure_ns": s.first_failure, "capped": s.capped,
            "trials": [[m, ok] for m, ok in s.trials], "runs": [], "wall_s": 0.0}


@pytest.fixture
def calls(monkeypatch):
    seen = []

    def fn(cell, o):
        seen.append(cell.key)
        return fake_cell(cell, o)
    monkeypatch.setattr(sweep, "run_ablation_cell", fn)
    return seen


CELLS = [PushCell(d, s, 0.5, "impulse") for d in ("forward", "inward") for s in ("single", "double")]


def test_rows_are_medians_over_phases_with_verdicts(calls, tmp_path):
    o = PushOptions(resolution_ns=1.0, seeds=1, start_ns=16.0)
    cells = ablation_grid(VARIANTS, CELLS)
    doc, rows = sweep.run_ablation_sweep(cells, o, tmp_path / "a.json", progress=False, echo=lambda s: None)
    assert len(calls) == len(cells) == len(VARIANTS) * 4
    r = {x["variant"]: x for x in rows}
    # median over the two phases: (thr + thr - 4) / 2
    assert r["cpt-only"]["median_ns"] == {"forward": 13.0, "inward": 8.0} and r["cpt-only"]["verdict"] == ""
    assert r["+cps"]["delta_ns"] == {"forward": 4.0, "inward": 4.0} and r["+cps"]["verdict"].startswith("helps")
    assert r["+step-time"]["verdict"] == "does not help"        # equal: does not rise
    assert r["+liftoff-hold"]["verdict"] == "does not help"     # lower
    assert r["position-first"]["compare_to"] == SHIPPED
    saved = json.loads((tmp_path / "a.json").read_text())
    assert saved["command"] is None and len(saved["cells"]) == len(cells) and saved["kind"] == "ablation"
    # resumable: nothing runs again
    calls.clear()
    sweep.run_ablation_sweep(cells, o, tmp_path / "a.json", progress=False, echo=lambda s: None)
    assert calls == []


def test_a_subset_of_rungs_compares_with_the_last_measured_one(calls, tmp_path):
    o = PushOptions(resolution_ns=1.0, seeds=1, start_ns=16.0)
    cells = ablation_grid(("cpt-only", "+step-time", SHIPPED), CELLS[:1])
    doc, rows = sweep.run_ablation_sweep(cells, o, None, progress=False, echo=lambda s: None)
    assert [(x["variant"], x["compare_to"]) for x in rows] == [("cpt-only", None), ("+step-time", "cpt-only"),
                                                                (SHIPPED, "+step-time")]
    assert rows == ladder_rows(doc)


def test_verdict():
    assert verdict(None) == "" and verdict({"forward": 0.0}) == "does not help"
    assert verdict({"forward": -1.0, "inward": 2.0}) == "helps: inward"


def test_cli_table_csv_png(calls, tmp_path, capsys):
    out, tab, png = tmp_path / "a.json", tmp_path / "a.csv", tmp_path / "a.png"
    argv = ["--quick", "--directions", "forward", "--forms", "impulse", "--variants", "cpt-only,+cps",
            "--no-progress", "--jobs", "1", "-o", str(out), "--csv", str(tab), "--png", str(png)]
    assert ablation_cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "cps_pattern = false" in text and "+cps" in text and "helps: forward" in text
    doc = json.loads(out.read_text())
    assert doc["command"] == ("hil bench ablation --quick --variants cpt-only,+cps --directions forward "
                              f"--forms impulse -o {out}")
    assert tab.read_text().splitlines()[0].startswith("variant,form,direction,median_ns")
    assert png.stat().st_size > 5000


@pytest.mark.parametrize("argv, msg", [
    (["--variants", "+magic"], "--variants"),
    (["--variants", ""], "--variants"),
    (["--directions", "up"], "--directions"),
    (["--single-phases", "1.5"], "--single-phases"),
    (["--seeds", "0"], "--seeds"),
    (["--noise-scale", "0", "--seeds", "2"], "--seeds"),
    (["--start-ns", "1", "--resolution-ns", "4"], "--start-ns"),
    (["--transport", "can", "--latency-ticks", "1"], "--latency-ticks"),
    (["--cluster", "localhost:8786"], "--cluster"),
    (["-o", "x.txt"], "-o"),
])
def test_bad_options_exit_2(calls, argv, msg, capsys):
    with pytest.raises(SystemExit) as e:
        ablation_cli.main(argv)
    assert e.value.code == 2 and msg in capsys.readouterr().err
    assert calls == []


def test_a_results_file_of_other_options_is_refused(calls, tmp_path, capsys):
    out = tmp_path / "a.json"
    base = ["--quick", "--directions", "forward", "--forms", "impulse", "--variants", "cpt-only", "--no-progress",
            "--jobs", "1", "-o", str(out)]
    assert ablation_cli.main(base) == 0
    assert ablation_cli.main(base + ["--payload-kg", "5"]) == 2
    assert "other options" in capsys.readouterr().err
