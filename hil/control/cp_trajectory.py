"""The footstep plan's own CP trajectory as the reference: CPT without the CPS pattern
(`cps_pattern = false`, the "CPT only" rung of `hil bench ablation`).

The CPS (cps.py) is a LIP run online: every tick eq. 5 picks the ZMP that brings *its
own* CP to the segment's xi_eos, and eq. 6 moves its COM. Without it, what is left to
track is the plan itself: in a segment with constant ZMP p and CP end-of-step xi_eos
(footsteps.py's backward recursion) the CP of a LIP on the plan is, by eq. 4,
    xi_ref(t) = p + (xi_eos - p) e^{-omega (t_end - t)}
a closed form of the time left, with no state: a changed plan (a shifted touchdown,
an adjusted step) makes it jump instead of being re-planned from where the pattern is.
The COM reference follows that CP on the LIP's stable side, x' = omega (xi - x) (eq. 2),
held per tick (exact), so x'' = omega^2 (x - p) (eq. 1) with the plan's ZMP p.
Same outputs as the CPS (`CpsOutput`), so the rest of the controller is unchanged.
"""
from __future__ import annotations

import math

from .cps import CpsOutput


class PlannedCpTrajectory:
    def __init__(self, w: float, dt: float):
        self.w, self.dt = w, dt
        self.x = [0.0, 0.0]

    def reset(self, com: tuple[float, float], com_vel: tuple[float, float] = (0.0, 0.0)) -> None:
        """The COM reference starts at `com` (the velocity follows from the CP reference)."""
        self.x = [com[0], com[1]]

    def step(self, xi_eos: tuple[float, float], t_remaining: float, zmp: tuple[float, float]) -> CpsOutput:
        """One control period: eq. 4 for the CP `t_remaining` s before the segment's end
        under the segment's ZMP `zmp`; held at xi_eos (its own ZMP) when the segment never
        ends or is overdue. Then the COM after one period, as the CPS returns it."""
        w = self.w
        if math.isfinite(t_remaining) and t_remaining > 0.0:
            decay = math.exp(-w * t_remaining)
            p = (zmp[0], zmp[1])
            cp = (p[0] + (xi_eos[0] - p[0]) * decay, p[1] + (xi_eos[1] - p[1]) * decay)
        else:
            cp = p = (xi_eos[0], xi_eos[1])
        acc = (w * w * (self.x[0] - p[0]), w * w * (self.x[1] - p[1]))
        e = math.exp(-w * self.dt)
        self.x = [cp[0] + (self.x[0] - cp[0]) * e, cp[1] + (self.x[1] - cp[1]) * e]
        vel = (w * (cp[0] - self.x[0]), w * (cp[1] - self.x[1]))
        return CpsOutput((self.x[0], self.x[1]), vel, acc, cp, p)
