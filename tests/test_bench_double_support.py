"""run_push(support="double"): the push comes in the double support before the chosen
swing leg lifts off; the single-support default is unchanged (bench/behaviour_snapshot)."""
import pytest

from hil.scenarios import ScenarioOptions, run_push
from robot.types import SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT


def test_push_in_double_support_before_the_swing_side_lifts_off():
    r = run_push("left", 10.0, push_duration=0.05, phase=0.5, support="double", opts=ScenarioOptions(record=True))
    assert r.extra["pushed"] and r.extra["support"] == "double"
    t_push = r.push_times[0]
    before = [tm for tm in r.trace if tm.t <= t_push]
    after = [tm for tm in r.trace if tm.t > t_push]
    assert before[-1].support == SUPPORT_DOUBLE
    # a push to the left, outward: between the right foot's swing (left stance) and the left foot's
    assert next(tm for tm in reversed(before) if tm.support != SUPPORT_DOUBLE).support == SUPPORT_LEFT
    assert next(tm for tm in after if tm.support != SUPPORT_DOUBLE).support == SUPPORT_RIGHT
    assert r.survived


def test_bad_support_refused():
    with pytest.raises(ValueError, match="support must be one of"):
        run_push("left", 10.0, support="triple")
