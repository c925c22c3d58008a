"""Lift-off hold (beyond the paper): keep double support one tick longer instead of
lifting a foot that carries the CP - a step-time adjustment of the *next* step (IV-C),
made before it starts.

After a large lateral catch the CP can end up over the foot that just landed, centimetres
inside its outer edge, while the plan lifts that very foot next: the remaining stance foot
is then far from the CP and the robot falls sideways. While the CP is inside the
double-support polygon (the ZMP can still bring it back) and farther from the next stance
foot than the reference CP is by more than `liftoff_hold_error`, lift-off waits - up to
`liftoff_hold_max` per step, after which the plan goes on. A CP outside the polygon (a
forward push) needs a step, not a wait, and is never held. Part of the step time
adjustor: off with it (--ablation no-step-time / no-adjustors).
"""
from __future__ import annotations

import math
from typing import Callable

from .estimator import Estimate
from .footsteps import FootstepPlan, Phase
from .frames import both_soles
from .params import ControllerParams
from .support_polygon import SupportPolygon


def holds_liftoff(p: ControllerParams, plan: FootstepPlan, k: int, t: float, dt: float, held: float,
                  est: Estimate, cp_ref, polygon: Callable[[list], SupportPolygon]) -> bool:
    """Whether the double support that ends step k (robot time `t`, period `dt`) lasts one
    tick longer: lift-off is due this tick, it has been held `held` s (< the maximum), the
    next segment is a step, the measured CP is inside the double-support polygon (built by
    `polygon` from the feet) and farther than `cp_ref` from the next stance foot by more
    than `liftoff_hold_error`."""
    if not p.use_step_time or p.liftoff_hold_max <= 0.0 or t + dt < plan.segments[k].t_end:
        return False
    if held >= p.liftoff_hold_max or k + 1 >= len(plan.segments):
        return False
    nxt = plan.segments[k + 1]
    if nxt.phase != Phase.STEP:
        return False
    c = est.feet[nxt.stance]
    cp = est.cp
    excess = math.hypot(cp[0] - c[0], cp[1] - c[1]) - math.hypot(cp_ref[0] - c[0], cp_ref[1] - c[1])
    if excess <= p.liftoff_hold_error:
        return False
    _, dP = polygon(both_soles(est)).project(cp)
    return dP[0] == 0.0 and dP[1] == 0.0
