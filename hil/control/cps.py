"""CP end-of-step controller (CPS), eq. 5 and 6: the COM pattern generator.

A LIP whose ZMP is chosen every tick by eq. 5 so that its CP reaches the current
segment's CP end-of-step xi_eos exactly at the segment end: dT is the remaining
time of the segment (reset to the full step time at each step start, because the
segment changes), clamped at dT_min where eq. 5's gain 1/(1 - e^{omega dT}) would
blow up: within dT_min of the end the ZMP computed on entering that window is held,
which still lands the CP exactly (eq. 4). The COM is propagated by eq. 6 under that
ZMP. Per axis, plain floats.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .lip import com_after, zmp_to_reach


@dataclass
class CpsOutput:
    com: tuple[float, float]
    com_vel: tuple[float, float]
    com_acc: tuple[float, float]
    cp: tuple[float, float]
    zmp: tuple[float, float]


class CapturePointEndOfStepController:
    def __init__(self, w: float, dt: float, dT_min: float, stand_dT: float = 0.5):
        if not dT_min > 0:
            raise ValueError(f"cp.dt_min must be > 0 s, got {dT_min}")
        self.w, self.dt, self.dT_min, self.stand_dT = w, dt, dT_min, stand_dT
        self.x = [0.0, 0.0]
        self.v = [0.0, 0.0]
        self._frozen = None

    def reset(self, com: tuple[float, float], com_vel: tuple[float, float] = (0.0, 0.0)) -> None:
        self.x = [com[0], com[1]]
        self.v = [com_vel[0], com_vel[1]]

    def cp(self) -> tuple[float, float]:
        w = self.w
        return (self.x[0] + self.v[0] / w, self.x[1] + self.v[1] / w)

    def step(self, xi_eos: tuple[float, float], t_remaining: float) -> CpsOutput:
        """One control period: eq. 5 for the ZMP, eq. 6 for the COM."""
        w, dt = self.w, self.dt
        xi = self.cp()
        if math.isinf(t_remaining):
            self._frozen = None
            p = (zmp_to_reach(xi_eos[0], xi[0], w, self.stand_dT), zmp_to_reach(xi_eos[1], xi[1], w, self.stand_dT))
        elif t_remaining > self.dT_min:
            self._frozen = None
            p = (zmp_to_reach(xi_eos[0], xi[0], w, t_remaining), zmp_to_reach(xi_eos[1], xi[1], w, t_remaining))
        elif self._frozen is not None and self._frozen[0] == xi_eos:
            # within dT_min of the end: hold the ZMP computed on entering this window
            # (eq. 5's gain would blow up; a held ZMP still lands the CP exactly, eq. 4)
            p = self._frozen[1]
        else:
            dT = max(t_remaining, 0.5 * self.dT_min)
            p = (zmp_to_reach(xi_eos[0], xi[0], w, dT), zmp_to_reach(xi_eos[1], xi[1], w, dT))
            self._frozen = (xi_eos, p)
        acc = (w * w * (self.x[0] - p[0]), w * w * (self.x[1] - p[1]))
        for a in (0, 1):
            self.x[a], self.v[a] = com_after(self.x[a], self.v[a], p[a], w, dt)
        return CpsOutput((self.x[0], self.x[1]), (self.v[0], self.v[1]), acc, self.cp(), p)
