"""Swing-foot clearance under body roll (hil/control/swing_roll.py)."""
import math

import numpy as np
import pytest

from hil.control.swing_roll import RollFilter, swing_lift

DT = 0.002


def test_a_roll_towards_the_swing_foot_raises_it_by_its_drop_beyond_the_deadband():
    # left swing foot 0.3 m left of the stance foot, body rolled 0.1 rad left side down
    lift = swing_lift(-0.1, 0.0, (0.0, 0.2), (0.0, -0.1), 0.03)
    assert lift == pytest.approx(math.sin(0.07) * 0.3)
    # mirrored: right swing foot, right side down
    assert swing_lift(0.1, 0.0, (0.0, -0.2), (0.0, 0.1), 0.03) == pytest.approx(lift)
    # lateral distance in the heading frame: the robot turned by 90 deg
    assert swing_lift(-0.1, math.pi / 2, (-0.3, 0.0), (0.0, 0.0), 0.03) == pytest.approx(lift)


def test_no_lift_for_a_roll_away_from_the_swing_foot_or_inside_the_deadband():
    assert swing_lift(0.1, 0.0, (0.0, 0.2), (0.0, -0.1), 0.03) == 0.0       # raises it anyway
    assert swing_lift(-0.029, 0.0, (0.0, 0.2), (0.0, -0.1), 0.03) == 0.0    # walking roll
    assert swing_lift(-0.1, 0.0, (0.0, -0.1), (0.0, -0.1), 0.03) == 0.0     # no lever


def test_roll_filter_follows_a_rolling_body_without_lag():
    f = RollFilter(0.05, DT)
    rate = 0.8                                    # rad/s, a push rolling the body
    out = [f.update(rate * i * DT, rate) for i in range(100)]
    assert out[-1] == pytest.approx(rate * 99 * DT, abs=1e-12)


def test_roll_filter_takes_the_orientation_for_the_slow_part_and_damps_its_noise():
    rng = np.random.default_rng(3)
    f = RollFilter(0.05, DT)
    f.update(0.0, 0.0)
    out = []
    for i in range(2000):
        # a gyro bias of 0.01 rad/s must not drift the roll; the sample has 2 mrad noise
        out.append(f.update(0.02 + rng.normal(0.0, 0.002), 0.01))
    out = np.array(out[500:])
    assert abs(out.mean() - 0.02) < 0.001                 # converged to the orientation
    assert out.std() < 0.3 * 0.002                        # noise reduced
    # the tick-to-tick change (what the IK turns into a velocity reference) is small
    assert np.abs(np.diff(out)).max() < 0.25 * 0.002


def test_roll_filter_rejects_a_bad_time_constant():
    with pytest.raises(ValueError, match="tau"):
        RollFilter(0.0, DT)


def test_the_roll_lift_fades_in_after_liftoff():
    from hil.control.swing_roll import ramped_swing_lift
    full = swing_lift(-0.1, 0.0, (0.0, 0.2), (0.0, -0.1), 0.03)
    rot = np.eye(3)
    args = (-0.1, rot, (0.0, 0.2), (0.0, -0.1), 0.03)
    assert ramped_swing_lift(*args, 0.0, 0.1) == 0.0
    assert ramped_swing_lift(*args, 0.05, 0.1) == pytest.approx(0.5 * full)
    assert ramped_swing_lift(*args, 0.1, 0.1) == full
    assert ramped_swing_lift(*args, 0.05, 0.0) == full          # no ramp
    turned = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])     # heading from the stance sole
    assert ramped_swing_lift(-0.1, turned, (-0.3, 0.0), (0.0, 0.0), 0.03, 0.2, 0.1) == pytest.approx(full)


def test_the_roll_filter_forgets_on_reset():
    f = RollFilter(0.05, DT)
    f.update(0.1, 0.0)
    f.update(0.1, 1.0)
    f.reset()
    assert f.update(-0.02, 5.0) == -0.02
