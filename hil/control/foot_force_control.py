"""Foot force difference control (beyond the paper's eq. 10-12, after Kajita et al.'s
foot force control): in double support the stiff position-controlled legs share the
load by millimetres of height error, not by the COM position; the feet heights are
adjusted so that the measured normal forces split as the ZMP distributor's alpha
(eq. 11) asks:

    F_L,des - F_R,des = (1 - 2 alpha) (F_L + F_R)
    dz <- (dz + dt K (dF_des - dF)) e^{-dt / T},   |dz| <= dz_max

The left foot's command is lowered by dz/2 and the right one's raised by dz/2 (dz > 0
pushes the left foot into the ground: more load on it). In single support dz only
decays (the leak), so it never jumps at lift-off.
"""
from __future__ import annotations

import math


class FootForceDifferenceControl:
    def __init__(self, gain: float, time_constant: float, limit: float, dt: float):
        self.gain = gain            # m/(N*s), K
        self.limit = limit          # m, dz_max
        self.dt = dt                # s, control period
        self.leak = math.exp(-dt / time_constant)   # per tick, T = time_constant (s)
        self.dz = 0.0               # m, left-minus-right height offset of the feet commands

    def reset(self) -> None:
        self.dz = 0.0

    def update(self, double_support: bool, alpha: float, fz) -> float:
        """One tick: `alpha` the distributor's ratio (0 = all on the left foot), `fz` the
        measured normal forces (N, left, right). Returns dz (m)."""
        if double_support:
            ftot = max(0.0, fz[0]) + max(0.0, fz[1])
            dF_des = (1.0 - 2.0 * alpha) * ftot
            dF = max(0.0, fz[0]) - max(0.0, fz[1])
            self.dz += self.dt * self.gain * (dF_des - dF)
        self.dz *= self.leak
        self.dz = min(self.limit, max(-self.limit, self.dz))
        return self.dz
