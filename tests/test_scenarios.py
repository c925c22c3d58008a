"""Direct-mode scenarios (seeded, deterministic, lock-step MuJoCo)."""
import dataclasses
import json
import subprocess
import sys

import pytest

from hil.controller_config import load_controller_params
from hil.scenarios import ScenarioOptions, run_push, run_stand, run_terrain, run_walk


def test_walk_in_place_survives_and_ends_standing():
    r = run_walk(8, 0.0, opts=ScenarioOptions(seed=0))
    assert r.survived, r.reason
    assert r.steps_completed == 8
    assert abs(r.distance_m) < 0.1
    assert r.max_cp_error_m < 0.05
    # the landings load one F/T sensor with more than the weight (issue 19's impact row;
    # docs/RESULTS.md has the figures)
    assert 1.2 < r.extra["peak_ft_normal_bw"] < 10.0


def test_walk_forward_travels_with_noise():
    r = run_walk(8, 0.2, opts=ScenarioOptions(seed=1, noise_scale=1.0))
    assert r.survived, r.reason
    assert r.distance_m > 0.9 * 8 * 0.2 - 0.2


def test_stand_push_ankle_strategy_without_stepping():
    r = run_stand(4.0, 10.0, "forward", opts=ScenarioOptions())
    assert r.survived, r.reason
    assert r.extra["stepped"] is False


def test_walk_is_deterministic():
    a = run_walk(4, 0.1, opts=ScenarioOptions(seed=3, noise_scale=1.0))
    b = run_walk(4, 0.1, opts=ScenarioOptions(seed=3, noise_scale=1.0))
    assert a.to_json() | {"wall_time_s": 0} == b.to_json() | {"wall_time_s": 0}


def test_a_huge_push_is_reported_as_a_fall():
    """The survived flag can be false: a 150 Ns push while standing cannot be caught by
    the ankles (the 0-step capture limit is about 20 Ns)."""
    r = run_stand(3.0, 150.0, "left", opts=ScenarioOptions())
    assert not r.survived
    assert r.fall_time_s is not None


@pytest.mark.parametrize("args, needle", [
    (["walk", "--steps", "0"], "--steps"),
    (["walk", "--steps", "4", "--step-length", "0.9"], "--step-length"),
    (["walk", "--steps", "4", "--step-time", "-1"], "--step-time"),
    (["walk", "--steps", "4", "--step-length", "nan"], "--step-length"),
    (["push", "--direction", "left", "--impulse", "0"], "--impulse"),
    (["push", "--direction", "left", "--impulse", "30", "--phase", "1.5"], "--phase"),
    (["push", "--direction", "up", "--impulse", "30"], "--direction"),
    (["push", "--direction", "left", "--impulse", "30", "--ablation", "magic"], "--ablation"),
    (["terrain", "--block-height", "0.5", "--steps", "4"], "--block-height"),
    (["walk", "--steps", "4", "--bogus"], "--bogus"),
])
def test_bad_arguments_exit_2_naming_the_option(args, needle):
    p = subprocess.run([sys.executable, "-m", "hil.cli", "scenario", *args], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert needle in p.stderr


def test_cli_json_last_line():
    p = subprocess.run([sys.executable, "-m", "hil.cli", "scenario", "walk", "--steps", "2", "--json"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    for k in ("scenario", "survived", "fall_time_s", "sim_time_s", "steps_completed", "distance_m",
              "max_cp_error_m", "wall_time_s"):
        assert k in d
    assert d["scenario"] == "walk" and d["survived"] is True


def test_paper_lateral_push_survives_with_adjustors_and_falls_without():
    ok = run_push("left", 30.0, opts=ScenarioOptions())
    assert ok.survived, ok.reason
    assert ok.extra["max_delta_xi_eos_m"][1] > 0.05        # the landing moved out (left)
    assert ok.extra["czmp_saturated_s"] > 0.0
    assert ok.extra["peak_ft_normal_bw"] > 1.2
    no = run_push("left", 30.0, opts=ScenarioOptions(ablation="no-adjustors"))
    assert not no.survived


def test_terrain_with_low_blocks_survives_deterministically():
    """Forward walking over seeded random blocks is deterministic (5-mm blocks: a
    short run; the 2-cm experiment is the test below)."""
    a = run_terrain(0.005, 10, 0.15, opts=ScenarioOptions(seed=2))
    assert a.survived, a.reason
    assert a.extra["blocks"] > 0 and a.distance_m > 1.0
    b = run_terrain(0.005, 10, 0.15, opts=ScenarioOptions(seed=2))
    assert a.to_json() | {"wall_time_s": 0} == b.to_json() | {"wall_time_s": 0}


def test_push_phase_is_a_fraction_of_the_real_single_support():
    # touchdown comes before the planned time (the foot meets the ground early): a push
    # late in single support must still be applied, in that single support
    r = run_push("forward", 15.0, phase=0.95, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason


def test_small_lateral_push_just_after_lift_off_survives():
    # a shortened step with a far lateral retarget right after lift-off must not fling
    # the swing foot up (docs/RESULTS.md: scenario regressions)
    r = run_push("left", 15.0, phase=0.05, opts=ScenarioOptions())
    assert r.survived, r.reason


def test_forward_push_of_30_ns_at_mid_single_support_survives():
    # the swing foot meets the ground before its command comes down: touchdown must not
    # wait for the command (docs/RESULTS.md: scenario regressions)
    r = run_push("forward", 30.0, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason


@pytest.mark.parametrize("seed", range(5))
def test_the_papers_terrain_experiment_survives_on_five_seeds(seed):
    """2-cm blocks, 20 steps of 0.15 m (section V, Fig. 9c) on the terrain bench's seeds
    0-4. Over many seeds the bench measures a survival rate, not every seed
    (`bench_push.py terrain`, docs/RESULTS.md)."""
    r = run_terrain(0.02, 20, 0.15, opts=ScenarioOptions(seed=seed))
    assert r.survived, r.reason
    assert r.steps_completed >= 20 and r.extra["blocks"] > 0


def test_forward_push_of_35_ns_survives_when_the_swing_foot_lands_early():
    # the swing foot is loaded before its command comes down: touchdown is taken from
    # the measured foot height too, not from the command alone
    r = run_push("forward", 35.0, phase=0.35, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason


def test_inward_push_of_20_ns_survives_with_a_short_last_swing():
    # stance foot on the push side: the swing foot may not cross, so the catch is the
    # next step; the step time adjustor may cut the remaining swing down to
    # adjust.min_remaining (docs/RESULTS.md: scenario regressions)
    r = run_push("right", 20.0, inward=True, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason


def test_inward_push_of_20_ns_needs_the_lift_off_hold():
    # pushed to the right while standing on the right foot: the catching step (the left
    # foot may not cross) leaves the CP over the right foot, and the plan lifts that foot
    # next; double support is held until the CP has come back towards the left foot
    # (liftoff_hold_max). Without the hold this push falls. (The same push to the left
    # has survived without the hold since the swing foot's roll lift.)
    r = run_push("right", 20.0, inward=True, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason
    assert r.extra["max_delta_t_s"] > 0.1          # the hold is counted in the step's delta_t
    p = load_controller_params()
    assert p.liftoff_hold_max > 0.0
    r0 = run_push("right", 20.0, inward=True,
                  opts=ScenarioOptions(params=dataclasses.replace(p, liftoff_hold_max=0.0)))
    assert r0.extra["pushed"] and not r0.survived


def test_forward_push_of_35_ns_at_mid_single_support_survives():
    # a catching step that meets the ground short of its retargeted point and carries
    # the body's weight has landed, however far from its target
    r = run_push("forward", 35.0, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason


def test_late_lateral_push_survives_by_swinging_on_after_an_early_touch():
    # an early touch beside the stance foot, far from the retargeted landing point, is
    # not the landing: the foot lifts again and travels on
    r = run_push("left", 30.0, phase=0.75, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason


def test_lateral_push_of_45_ns_at_mid_single_support_survives_and_needs_the_roll_lift():
    # the target beyond the paper: the push rolls the body about the stance
    # ankle and the swing leg with it; the swing foot's roll lift keeps it from meeting
    # the ground short of its retargeted landing point
    r = run_push("left", 45.0, opts=ScenarioOptions())
    assert r.extra["pushed"] and r.survived, r.reason
    assert r.extra["max_delta_xi_eos_m"][1] > 0.2            # caught by a wide step
    p = load_controller_params()
    assert p.swing_roll_compensation
    r0 = run_push("left", 45.0, opts=ScenarioOptions(params=dataclasses.replace(p, swing_roll_compensation=False)))
    assert r0.extra["pushed"] and not r0.survived
