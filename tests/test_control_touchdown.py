"""Touchdown rules (hil/control/touchdown.py) on synthetic estimates: contact, the
travel rule, the late-touchdown wait, the touchdown blend."""
import math

import numpy as np
import pytest

from hil.control.estimator import Estimate
from hil.control.footsteps import LEFT, RIGHT, Phase, Segment
from hil.control.params import ControllerParams
from hil.control.touchdown import TouchdownBlend, lands_on_contact, late_touchdown, travelling

P = ControllerParams()
FEET = ((0.0, 0.1, 0.0), (0.0, -0.1, 0.0))


def estimate(feet=FEET, fz=(400.0, 400.0), contact=(True, True), cp=(0.0, 0.0), rot=(np.eye(3), np.eye(3))):
    """A synthetic state estimate: robot standing on `feet` (sole centres, world)."""
    return Estimate(com=(0.0, 0.0, 0.9), com_vel=(0.0, 0.0), cp=cp, zmp=(0.0, 0.0), fz=fz, contact=contact,
                    ref_foot=LEFT, feet=feet, feet_rot=rot, pelvis_rot=np.eye(3), com_kine=(0.0, 0.0, 0.9))


def right_swing(target=(0.0, -0.1)):
    """A step on the left foot, the right foot swinging to `target`."""
    return Segment(Phase.STEP, 0.0, 0.7, (0.0, 0.08), stance=LEFT, target=target, ssp_time=0.63)


def test_a_loaded_low_swing_foot_past_half_its_swing_has_landed():
    seg, est = right_swing(), estimate()
    assert lands_on_contact(P, seg, est, (0.0, -0.1, 0.0), 0.0, 0.4)
    assert not lands_on_contact(P, seg, est, (0.0, -0.1, 0.0), 0.0, 0.3)          # before half (0.315 s)
    assert not lands_on_contact(P, seg, estimate(contact=(True, False)), (0.0, -0.1, 0.0), 0.0, 0.4)


def test_low_is_commanded_or_measured():
    seg = right_swing()
    up = ((0.0, 0.1, 0.0), (0.0, -0.1, 0.03))           # measured 3 cm up (> half of 5 cm)
    assert lands_on_contact(P, seg, estimate(), (0.0, -0.1, 0.03), 0.0, 0.4)      # measured low
    assert lands_on_contact(P, seg, estimate(feet=up), (0.0, -0.1, 0.0), 0.0, 0.4)  # commanded low
    assert not lands_on_contact(P, seg, estimate(feet=up), (0.0, -0.1, 0.03), 0.0, 0.4)
    # relative to the lift-off height: a foot that lifted off a 3 cm block is low at 3 cm
    assert lands_on_contact(P, seg, estimate(feet=up), (0.0, -0.1, 0.03), 0.03, 0.4)


def test_a_contact_on_the_way_to_a_far_lateral_target_is_not_touchdown():
    seg = right_swing(target=(0.0, -0.3))                 # retargeted 20 cm out
    cmd = (0.0, -0.1, 0.0)
    assert travelling(P, seg, estimate(), cmd)
    assert not lands_on_contact(P, seg, estimate(), cmd, 0.0, 0.4)
    # ... unless the stance foot lost contact: the body is on the swing foot
    assert not travelling(P, seg, estimate(contact=(False, True)), cmd)
    assert lands_on_contact(P, seg, estimate(contact=(False, True)), cmd, 0.0, 0.4)
    # a near target (within landing_travel_m) is no travel
    assert not travelling(P, right_swing(target=(0.0, -0.1 - 0.9 * P.landing_travel_m)), estimate(), cmd)


def test_on_a_sagittal_way_a_loaded_foot_has_landed_a_light_one_travels():
    seg = right_swing(target=(0.2, -0.1))                 # retargeted 20 cm forward
    cmd = (0.0, -0.1, 0.0)
    light = estimate(fz=(700.0, 100.0))                   # 100 N < 0.3 x 800 N
    heavy = estimate(fz=(500.0, 300.0))
    assert travelling(P, seg, light, cmd) and not lands_on_contact(P, seg, light, cmd, 0.0, 0.4)
    assert not travelling(P, seg, heavy, cmd) and lands_on_contact(P, seg, heavy, cmd, 0.0, 0.4)


def test_a_late_touchdown_is_waited_for_at_most_max_late_touchdown():
    late, ticks, land = 0.0, 0, False
    while not land:
        late, land = late_touchdown(late, 0.002, P.max_late_touchdown)
        ticks += 1
    assert ticks in (75, 76) and late == pytest.approx(0.15, abs=0.0021)
    assert late_touchdown(0.0, 0.002, 0.15) == (0.002, False)
    assert late_touchdown(0.0, 0.002, 0.0)[1]                            # no wait at all


def test_the_blend_starts_at_the_command_with_its_roll_lift_and_ends_at_the_anchor():
    b = TouchdownBlend.at_touchdown(RIGHT, 2.0, (0.03, -0.12, 0.04), 0.01, (0.0, -0.1, 0.0))
    assert b.offset == pytest.approx((0.03, -0.02, 0.05))
    fc = [(0.0, 0.1, 0.0), (0.0, -0.1, 0.0)]
    start = b.apply(2.0, fc, 0.1, 0.15)
    assert start[0] == fc[0] and start[1] == pytest.approx((0.03, -0.12, 0.05))
    mid = b.apply(2.05, fc, 0.1, 0.15)                     # half-way horizontally: half the offset
    assert mid[1][:2] == pytest.approx((0.015, -0.11))
    assert mid[1][2] > 0.025                               # the vertical part is slower (0.05 m / 0.15 m/s)
    assert b.apply(2.0 + 0.05 / 0.15 + 0.002, fc, 0.1, 0.15) is None
    assert b.apply(2.0 + 0.1, fc, 0.1, 0.0) is None        # vz = 0: no vertical rate limit
    assert math.isclose(b.apply(2.0999, fc, 0.1, 0.0)[1][2], 0.0, abs_tol=1e-6)
