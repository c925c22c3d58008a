"""hil.bench.bisection: bracket + bisection to the resolution, and the robust rule, on
fake (deterministic) survival functions."""
import pytest

from hil.bench.bisection import find_largest, robust_max


@pytest.mark.parametrize("threshold", [0.4, 1, 3, 16, 17, 45.2, 99.9, 127, 199])
def test_monotone_threshold_found_to_one_ns(threshold):
    s = find_largest(lambda m: m <= threshold, start=16, resolution=1, cap=200)
    want = float(int(threshold))
    assert s.found == want
    assert s.first_failure == want + 1
    assert not s.capped
    assert len(s.trials) == len({m for m, _ in s.trials})     # no magnitude run twice


def test_cap_survived_is_reported_as_capped():
    s = find_largest(lambda m: True, start=16, resolution=1, cap=200)
    assert s.capped and s.found == 200 and s.first_failure is None
    assert max(m for m, _ in s.trials) == 200


def test_resolution_grid():
    s = find_largest(lambda m: m <= 45.2, start=32, resolution=4, cap=200)
    assert all(m % 4 == 0 for m, _ in s.trials)
    assert s.found == 44 and s.first_failure == 48


def test_robust_rule_ignores_survivors_above_a_failure():
    # survives at 20 and 22..30 but not at 21: the envelope is 20, not 30
    trials = [(16, True), (32, False), (24, True), (28, True), (30, True), (20, True), (21, False)]
    assert robust_max(trials) == 20
    assert robust_max([(8, False), (4, True)]) == 4
    assert robust_max([(8, False)]) == 0
    assert robust_max([]) == 0


def test_search_with_a_hole_reports_the_robust_value():
    # fails only at 24 (a chaotic pocket) and above 30
    s = find_largest(lambda m: m <= 30 and m != 24, start=16, resolution=1, cap=200)
    assert (24, False) in s.trials
    assert s.found == 23
    assert s.found == robust_max(s.trials)


def test_bad_arguments():
    with pytest.raises(ValueError, match="resolution"):
        find_largest(lambda m: True, start=16, resolution=0, cap=200)
    with pytest.raises(ValueError, match="start"):
        find_largest(lambda m: True, start=300, resolution=1, cap=200)
