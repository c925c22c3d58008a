"""Lift-off hold (hil/control/liftoff_hold.py) on synthetic estimates."""
import dataclasses

from hil.control.footsteps import LEFT, RIGHT, FootstepPlan, Phase
from hil.control.liftoff_hold import holds_liftoff
from hil.control.lip import omega
from hil.control.params import ControllerParams
from hil.control.support_polygon import PolygonCache
from tests.test_control_touchdown import estimate

P = ControllerParams()
W = omega(P.com_height)
DT = P.dt


def plan():
    """Walking in place, right foot first: segment 1 is a step on the left foot, segment
    2 one on the right foot (the foot that landed in step 1)."""
    pl = FootstepPlan.walk(W, P.gait, ((0.0, 0.1), (0.0, -0.1)), 0.0, 4, 0.0, RIGHT)
    assert pl.segments[1].stance == LEFT and pl.segments[2].phase == Phase.STEP and pl.segments[2].stance == RIGHT
    return pl


def hold(cp, cp_ref=(0.0, -0.08), p=P, held=0.0, t_before_end=0.5 * DT):
    pl = plan()
    t = pl.segments[1].t_end - t_before_end
    return holds_liftoff(p, pl, 1, t, DT, held, estimate(cp=cp), cp_ref, PolygonCache(p.sole, p.polygon_margin).get)


def test_a_cp_over_the_foot_about_to_lift_holds_its_liftoff():
    # the next stance foot is the right one (y = -0.1); the CP is over the left one
    assert hold(cp=(0.0, 0.05))


def test_no_hold_near_the_reference_outside_the_polygon_or_before_liftoff_is_due():
    assert not hold(cp=(0.0, -0.07))                          # excess 0.01 m <= liftoff_hold_error
    assert not hold(cp=(0.3, 0.05))                           # outside the polygon: a step is needed
    assert not hold(cp=(0.0, 0.05), t_before_end=0.1)         # lift-off not due this tick


def test_the_hold_is_bounded_and_belongs_to_the_step_time_adjustor():
    assert hold(cp=(0.0, 0.05), held=P.liftoff_hold_max - DT)
    assert not hold(cp=(0.0, 0.05), held=P.liftoff_hold_max)
    assert not hold(cp=(0.0, 0.05), p=dataclasses.replace(P, use_step_time=False))
    assert not hold(cp=(0.0, 0.05), p=dataclasses.replace(P, liftoff_hold_max=0.0))


def test_no_hold_before_the_stop():
    pl = FootstepPlan.walk(W, P.gait, ((0.0, 0.1), (0.0, -0.1)), 0.0, 1, 0.0, RIGHT)
    assert pl.segments[2].phase == Phase.STOP
    t = pl.segments[1].t_end - 0.5 * DT
    assert not holds_liftoff(P, pl, 1, t, DT, 0.0, estimate(cp=(0.0, 0.05)), (0.0, -0.08),
                             PolygonCache(P.sole, P.polygon_margin).get)
