"""Footstep plan and CP end-of-step recursion."""

import pytest

from hil.control.footsteps import LEFT, RIGHT, FootstepPlan, GaitParams, Phase
from hil.control.lip import cp_after, omega

W = omega(0.9)
FEET = ((0.0, 0.1), (0.0, -0.1))


def plan(steps=6, L=0.2):
    return FootstepPlan.walk(W, GaitParams(), FEET, 0.0, steps, L, RIGHT)


def test_recursion_consistent_across_steps():
    """Holding each segment's nominal ZMP for its duration carries xi_eos,k-1 to xi_eos,k."""
    pl = plan()
    for k in range(1, len(pl.segments) - 1):
        s, prev = pl.segments[k], pl.segments[k - 1]
        T = s.t_end - s.t_start
        for a in (0, 1):
            assert cp_after(prev.xi_eos[a], s.zmp[a], W, T) == pytest.approx(s.xi_eos[a], abs=1e-12)


def test_walk_plan_layout():
    pl = plan(4, 0.2)
    phases = [s.phase for s in pl.segments]
    assert phases == [Phase.START] + [Phase.STEP] * 4 + [Phase.STOP, Phase.STAND]
    steps = [s for s in pl.segments if s.phase == Phase.STEP]
    assert steps[0].swing == RIGHT and steps[1].swing == LEFT
    assert steps[0].target == pytest.approx((0.2, -0.1))
    assert steps[1].target == pytest.approx((0.4, 0.1))
    # final ZMP between the last feet
    assert pl.segments[-1].zmp == pytest.approx((0.7, 0.0))


def test_adjust_step_translates_later_steps_and_times():
    pl = plan(4, 0.0)
    k = 2
    before = [(s.t_start, s.t_end, s.target) for s in pl.segments]
    pl.adjust_step(k, (0.0, 0.05), -0.1)
    s = pl.segments[k]
    assert s.target[1] == pytest.approx(before[k][2][1] + 0.05)
    assert s.t_end == pytest.approx(before[k][1] - 0.1)
    assert pl.segments[k + 1].t_start == pytest.approx(before[k + 1][0] - 0.1)
    assert pl.segments[k + 1].target[1] == pytest.approx(before[k + 1][2][1] + 0.05)
    # setting the same adjustment again changes nothing; setting zero undoes it
    pl.adjust_step(k, (0.0, 0.05), -0.1)
    assert pl.segments[k].t_end == pytest.approx(before[k][1] - 0.1)
    pl.adjust_step(k, (0.0, 0.0), 0.0)
    assert [(s.t_start, s.t_end) for s in pl.segments] == pytest.approx([(b[0], b[1]) for b in before])


def test_request_stop_ends_with_feet_together():
    pl = FootstepPlan.walk(W, GaitParams(), FEET, 0.0, 0, 0.1, RIGHT)
    assert pl.continuous
    pl.request_stop(2)
    assert pl.segments[-1].phase == Phase.STAND and pl.segments[-2].phase == Phase.STOP
    last = [s for s in pl.segments if s.phase == Phase.STEP][-1]
    stance = pl.feet_after(len(pl.segments) - 1)[last.stance]
    assert last.target[0] == pytest.approx(stance[0])
