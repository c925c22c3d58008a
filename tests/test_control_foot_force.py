"""Foot force difference control and the support height filter (the COM height over
the feet), hil/control/foot_force_control.py and support_height.py."""
import math

import numpy as np
import pytest

from hil.control.foot_force_control import FootForceDifferenceControl
from hil.control.params import ControllerParams
from hil.control.support_height import SupportHeightFilter, support_height

P = ControllerParams()
DT = P.dt


def fdc():
    return FootForceDifferenceControl(P.fdc_gain, P.fdc_time_constant, P.fdc_max, DT)


def test_a_split_as_asked_changes_nothing():
    c = fdc()
    assert c.update(True, 0.5, (400.0, 400.0)) == 0.0
    assert c.update(True, 0.25, (600.0, 200.0)) == 0.0          # F_L - F_R = (1 - 2 alpha) F
    assert c.update(True, 0.5, (-5.0, -5.0)) == 0.0             # tension is no load


def test_an_underloaded_left_foot_is_pushed_down():
    c = fdc()
    dz = c.update(True, 0.5, (300.0, 500.0))                    # the left foot carries 100 N too little
    assert dz == DT * P.fdc_gain * 200.0 * math.exp(-DT / P.fdc_time_constant)
    assert c.update(True, 0.5, (500.0, 300.0)) < dz             # and back


def test_in_single_support_the_offset_only_decays_and_it_is_bounded():
    c = fdc()
    for _ in range(20000):
        c.update(True, 0.0, (0.0, 800.0))                      # asks for all the load on the left
    assert c.dz == P.fdc_max
    before = c.dz
    assert c.update(False, 0.0, (0.0, 800.0)) == pytest.approx(before * math.exp(-DT / P.fdc_time_constant))
    c.reset()
    assert c.dz == 0.0


def test_support_height_is_the_load_weighted_feet_height():
    assert support_height(0.0, 0.02, 0.0) == 0.02
    assert support_height(1.0, 0.02, 0.0) == 0.0
    assert support_height(0.25, 0.04, 0.0) == pytest.approx(0.03)


def test_the_support_height_filter_follows_a_block_smoothly_without_overshoot():
    f = SupportHeightFilter(P.support_height_omega, DT)
    assert f.update(0.0) == 0.0                                 # the first sample as it is
    h = np.array([f.update(0.02) for _ in range(1000)])         # stepping onto a 2 cm block
    assert h[0] == pytest.approx((P.support_height_omega * DT) ** 2 * 0.02)   # no jump: the rate first
    assert np.all(np.diff(h) >= 0.0) and h.max() <= 0.02        # critically damped
    assert abs(h[-1] - 0.02) < 1e-4                             # there after 2 s
    v = np.diff(h) / DT
    assert np.abs(np.diff(v)).max() < 0.02 * P.support_height_omega ** 2 * DT * 1.01   # bounded acceleration
    f.reset()
    assert f.update(0.05) == 0.05 and f.rate == 0.0
