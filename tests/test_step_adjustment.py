"""Landing position and step time adjustors (eq. 13-19)."""

import numpy as np
import pytest

from hil.control.footsteps import RIGHT, FootstepPlan, GaitParams
from hil.control.lip import omega
from hil.control.step_adjustment import (AdjustorLimits, StepAdjustor, d_dT_for, d_xi_eos_position,
                                         d_xi_eos_time, xi_eos_from)

W = omega(0.9)


def test_eq14_is_the_derivative_of_eq13_in_P():
    xi, P, dT, h = (0.05, 0.12), (0.02, 0.07), 0.35, 1e-6
    for a in (0, 1):
        dP = [0.0, 0.0]
        dP[a] = h
        P2 = (P[0] + dP[0], P[1] + dP[1])
        fd = (np.array(xi_eos_from(xi, P2, W, dT)) - xi_eos_from(xi, P, W, dT)) / h
        assert fd == pytest.approx(np.array(d_xi_eos_position(tuple(dP), W, dT)) / h, rel=1e-6)


def test_eq17_time_term_is_the_derivative_of_eq13_in_dT():
    xi, P, dT, h = (0.05, 0.12), (0.02, 0.07), 0.35, 1e-7
    fd = (np.array(xi_eos_from(xi, P, W, dT + h)) - xi_eos_from(xi, P, W, dT)) / h
    assert fd == pytest.approx(np.array(d_xi_eos_time(xi, P, W, dT, 1.0)), rel=1e-5)


def test_eq18_keeps_xi_eos_to_first_order():
    xi, P, dT = (0.06, 0.10), (0.03, 0.06), 0.4
    dP = (1e-5, 2e-5)
    d_dT = d_dT_for(xi, P, dP, W, dT)
    total = np.array(d_xi_eos_time(xi, P, W, dT, d_dT)) + d_xi_eos_position(dP, W, dT)
    # the component along (xi - P) vanishes (eq. 18 solves the projected eq. 17)
    a = np.array(xi) - P
    assert abs(total @ a) / np.linalg.norm(a) < 1e-12


LIM = AdjustorLimits()          # the shipped limits (tests/test_control_params.py)


def adj(**kw):
    return StepAdjustor(W, LIM, **kw)


def solve(ad, xi, P, dP, rem=0.5, elapsed=0.1, stance=(0.0, -0.1), landing=(0.0, 0.1), eos=(0.0, 0.065)):
    return ad.solve(xi, P, dP, eos, rem, 0.1, elapsed, landing, stance, True)


def test_no_projection_no_adjustment():
    assert solve(adj(), (0.0, 0.2), (0.0, -0.03), (0.0, 0.0)) is None
    assert solve(adj(), (0.0, 0.2), (0.0, -0.03), (0.0, -0.9 * LIM.deadband)) is None   # inside the deadband
    assert solve(adj(), (0.0, 0.2), (0.0, -0.03), (0.0, -1.1 * LIM.deadband)) is not None


def test_outward_push_moves_landing_out_and_never_below_min_step_time():
    ad = adj()
    r = solve(ad, (0.0, 0.10), (0.0, -0.03), (0.0, -0.2), rem=0.5, elapsed=0.1)
    assert r is not None
    assert r.delta_xi[1] > 0.0                        # step further left (the push side)
    total_step = 0.1 + (0.5 + r.delta_t) + 0.0        # elapsed + remaining (DSP included)
    assert total_step >= LIM.min_step_time - 1e-9
    assert r.delta_t <= LIM.max_delay + 1e-12


def test_short_remainder_is_never_shortened():
    r = solve(adj(), (0.0, 0.10), (0.0, -0.03), (0.0, -0.2), rem=0.1 + 0.15, elapsed=0.45)
    assert r.delta_t >= 0.0


def test_clamps_hold_no_leg_crossing_and_max_width():
    ad = adj()
    huge = solve(ad, (0.0, 0.6), (0.0, -0.03), (0.0, -1.0))
    assert 0.1 + huge.delta_xi[1] == pytest.approx(-0.1 + LIM.max_step_width)
    inward = ad.clamp_landing((0.0, -0.2), (0.0, -0.1), True)     # left foot would cross the right
    assert inward[1] == pytest.approx(-0.1 + LIM.min_step_width)
    fwd = ad.clamp_landing((1.0, 0.1), (0.0, -0.1), True)
    assert fwd[0] == pytest.approx(LIM.max_step_length)


def test_position_only_and_time_only():
    t_only = solve(adj(use_position=False), (0.0, 0.10), (0.0, -0.03), (0.0, -0.2))
    assert t_only.delta_xi == (0.0, 0.0) and t_only.delta_t != 0.0
    p_only = solve(adj(use_time=False), (0.0, 0.10), (0.0, -0.03), (0.0, -0.2))
    assert p_only.delta_t == 0.0 and p_only.delta_xi[1] > 0


def test_adjustments_reset_at_step_start():
    """Each step carries its own adjustment relative to its plan at step start."""
    pl = FootstepPlan.walk(W, GaitParams(), ((0.0, 0.1), (0.0, -0.1)), 0.0, 6, 0.0, RIGHT)
    pl.adjust_step(2, (0.0, 0.08), -0.1)
    assert pl.segments[2].delta_xi == (0.0, 0.08) and pl.segments[2].delta_t == -0.1
    assert pl.segments[3].delta_xi == (0.0, 0.0) and pl.segments[3].delta_t == 0.0


def test_late_in_the_swing_the_step_is_lengthened_until_the_foot_can_reach():
    """Time first would land at the planned time, but the swing foot cannot travel the
    needed distance in the short remainder: the step is lengthened instead."""
    ad = adj()
    args = dict(rem=0.1 + 0.12, elapsed=0.48)
    free = solve(ad, (0.0, 0.10), (0.0, -0.03), (0.0, -0.2), **args)
    lim = ad.solve((0.0, 0.10), (0.0, -0.03), (0.0, -0.2), (0.0, 0.065), 0.22, 0.1, 0.48, (0.0, 0.1),
                   (0.0, -0.1), True, swing_pos=(0.0, 0.1))
    assert lim.delta_t > free.delta_t
    assert lim.delta_t <= LIM.max_delay + 1e-12


def test_the_minimum_remaining_time_never_moves_a_shortened_touchdown_later():
    """A push shortens the step; re-solved every tick while the push's CP runs away, the
    touchdown must stay where it was set (`min_remaining` counted from each tick anew
    used to move it later by a tick every tick)."""
    ad = adj()
    dsp, t_end0, elapsed0 = 0.1, 0.6, 0.2          # unadjusted step end, time into the step
    t_end = t_end0
    ends = []
    for i in range(60):
        t = elapsed0 + i * 0.002
        r = ad.solve((0.0, 0.15), (0.0, -0.03), (0.0, -0.2), (0.0, 0.065), t_end0 - t, dsp, t, (0.0, 0.1),
                     (0.0, -0.1), True, dT_now=t_end - t)
        t_end = t_end0 + r.delta_t
        ends.append(t_end)
    assert ends[0] < t_end0                         # shortened
    assert max(ends) - min(ends) < 1e-9             # and kept
    # without dT_now the old rule creeps (what the test guards against)
    creep = [t_end0 + ad.solve((0.0, 0.15), (0.0, -0.03), (0.0, -0.2), (0.0, 0.065), t_end0 - t, dsp, t,
                               (0.0, 0.1), (0.0, -0.1), True).delta_t
             for t in (0.2, 0.22, 0.24)]
    assert creep[2] > creep[0]
