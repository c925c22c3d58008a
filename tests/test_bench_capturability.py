"""hil.bench.capturability against hand-derived values (Koolen et al. 2012 eq. 28,
DESIGN §5's worked example) and against the shipped configuration."""
import math

import pytest

from hil.bench.capturability import (CaptureLimits, bounds_m, bounds_ns, gait_cp_offset, limits_from_params,
                                     model_mass, step_sequence)
from hil.controller_config import load_controller_params


def simple(**kw) -> CaptureLimits:
    """DESIGN §5's case: z = 0.85 m, r = 0.07 m (sole 0.14 m, no margin), l = 0.4 m,
    dt = 0.3 s, m = 80 kg, no swing speed limit."""
    base = dict(com_height=0.85, mass_kg=80.0, sole_length=0.14, sole_width=0.14, polygon_margin=0.0,
                zmp_inward_offset=0.0, max_step_length=0.4, min_step_width=0.1, max_step_width=0.4,
                step_width=0.2, step_time=1.0, dsp_time=0.1, min_step_time=0.3, min_remaining=0.3,
                max_delay=0.2, swing_speed=0.0)
    base.update(kw)
    return CaptureLimits(**base)


def test_design_example_sagittal():
    lim = simple()
    w = math.sqrt(9.81 / 0.85)
    assert lim.omega == pytest.approx(w)
    b = bounds_ns(lim, "forward", "single", 0.1)
    mw = 80.0 * w
    # by hand: d0 = r; d1 = l e^{-w dt} + r; d_inf = r + l / (e^{w dt} - 1)
    assert b["0"] == pytest.approx(0.07 * mw)
    assert b["1"] == pytest.approx((0.4 * math.exp(-w * 0.3) + 0.07) * mw)
    assert b["N"] == pytest.approx((0.07 + 0.4 / (math.exp(w * 0.3) - 1)) * mw, abs=0.01)
    assert (round(b["0"]), round(b["1"]), round(b["N"])) == (19, 58, 80)     # DESIGN §5's figures
    d = bounds_m(lim, "backward", "single", 0.1, n_max=2)
    assert d[2] == pytest.approx(((0.4 * math.exp(-w * 0.3) + 0.07) - 0.07 + 0.4) * math.exp(-w * 0.3) + 0.07)


def test_late_phase_shortens_the_first_step():
    lim = simple()
    w = lim.omega
    # remaining swing (1 - 0.9) * (1.0 - 0.1) = 0.09 s < min_remaining: the step comes then
    b = bounds_ns(lim, "forward", "single", 0.9)
    assert b["1"] == pytest.approx((0.4 * math.exp(-w * 0.09) + 0.07) * 80 * w)
    assert b["1"] > bounds_ns(lim, "forward", "single", 0.1)["1"]


def test_swing_speed_makes_the_step_wait_for_the_foot():
    lim = simple(swing_speed=1.0)
    w = lim.omega
    seq = step_sequence(lim, "forward", "single", 0.1, 2)
    # (l, t_min, t_max): the travel 0.4 s is above the shortest 0.3 s; latest: remaining 0.81 s + max_delay
    assert seq[1][1:] == pytest.approx((0.4, 0.4, 0.9 * 0.9 + 0.2))
    assert seq[1][2] == pytest.approx(0.4)
    # step 2: the foot comes from 0.4 behind to 0.4 ahead: 0.8 s at 1 m/s, within 1.0 + 0.2 s
    assert seq[2][1] == pytest.approx(0.4) and seq[2][2] == pytest.approx(0.8)
    assert bounds_ns(lim, "forward", "single", 0.1)["1"] == pytest.approx((0.4 * math.exp(-w * 0.4) + 0.07) * 80 * w)


def test_lateral_reach_and_inward_needs_two_steps():
    lim = simple(zmp_inward_offset=0.02)
    w = lim.omega
    # outward: the stance CoP reaches its inner edge (0.07 - 0.02), the swing foot lands at 0.4
    d = bounds_m(lim, "outward", "single", 0.1, n_max=1)
    assert d[0] == pytest.approx(0.05)
    assert d[1] == pytest.approx((0.09 - 0.05 + 0.4) * math.exp(-w * 0.3) + 0.05)
    # the push moves the CP from where the gait has it: e towards the swing side
    e = gait_cp_offset(lim, "single", 0.1)
    b = bounds_ns(lim, "outward", "single", 0.1)
    assert b["0"] == pytest.approx((d[0] - e) * 80 * w) and b["1"] == pytest.approx((d[1] - e) * 80 * w)
    assert bounds_ns(lim, "inward", "single", 0.1)["0"] == pytest.approx((0.09 + e) * 80 * w)
    # inward: the outer edge (0.07 + 0.02); the swing foot cannot cross (lands at -0.1): no gain in one step
    bi = bounds_m(lim, "inward", "single", 0.1, n_max=2)
    assert bi[0] == pytest.approx(0.09)
    assert bi[1] == pytest.approx(0.09)
    # two steps: the swing foot lands at -0.1 (new stance: inner edge 0.05 towards the old one),
    # then the old stance steps out to 0.4 (its CoP at the outer edge, 0.09)
    d1 = (0.09 - 0.05 + 0.4) * math.exp(-w * 0.3) + 0.05
    assert d1 - 0.09 - 0.1 > 0          # so the first step is taken at its earliest, 0.3 s
    want = (d1 - 0.09 - 0.1) * math.exp(-w * 0.3) + 0.09
    assert bi[2] == pytest.approx(want)
    assert bi[2] > bi[0]


def test_gait_cp_offset_periodic_lip():
    lim = simple(zmp_inward_offset=0.02)           # ZMP 0.08 either side of the midline, T = 1 s
    w = lim.omega
    b = 0.08 * math.tanh(w * 1.0 / 2)               # xi(0) = -b: xi(T) - p = (xi(0) - p) e^{wT}, xi(T) = b
    assert (b + 0.08) == pytest.approx((-b + 0.08) * math.exp(w * 1.0))
    assert gait_cp_offset(lim, "single", 0.0) == pytest.approx(0.08 - b)
    assert gait_cp_offset(lim, "double", 0.5) == pytest.approx(0.08 - b)
    assert gait_cp_offset(lim, "single", 0.5) == pytest.approx((0.08 - b) * math.exp(w * 0.5 * 0.9))
    # sagittal bounds do not see it
    assert bounds_ns(lim, "forward", "single", 0.5)["0"] == pytest.approx(0.07 * 80 * w)


def test_double_support_waits_for_the_whole_swing():
    lim = simple()
    seq = step_sequence(lim, "forward", "double", 0.5, 1)
    # rest of the double support 0.05 s + the shortest swing 0.3 - 0.1 s
    assert seq[1][2] == pytest.approx(0.05 + 0.2)


def test_bad_direction():
    with pytest.raises(ValueError, match="direction"):
        bounds_ns(simple(), "sideways", "single", 0.5)


def test_from_the_shipped_config():
    p = load_controller_params(None)
    m = model_mass(p.robot_model)
    assert 60.0 < m < 120.0
    lim = limits_from_params(p, m)
    assert (lim.com_height, lim.max_step_length, lim.max_step_width, lim.min_remaining) == (
        p.com_height, p.adjust.max_step_length, p.adjust.max_step_width, p.adjust.min_remaining)
    for d in ("forward", "backward", "outward", "inward"):
        b = bounds_ns(lim, d, "single", 0.5)
        assert 0 <= b["0"] <= b["1"] <= b["2"] <= b["N"] < 200 and b["1"] > 0
    # a push towards the swing side can be caught by that swing foot: more than the CoP alone
    assert bounds_ns(lim, "outward", "single", 0.5)["1"] > 2 * bounds_ns(lim, "outward", "single", 0.5)["0"]
    # ... and the later it comes, the farther the gait's CP has gone that way already
    assert bounds_ns(lim, "outward", "single", 0.95)["1"] < bounds_ns(lim, "outward", "single", 0.05)["1"]
    assert bounds_ns(lim, "inward", "single", 0.95)["0"] > bounds_ns(lim, "inward", "single", 0.05)["0"]
