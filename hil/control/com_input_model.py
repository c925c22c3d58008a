"""Cartesian COM input model, eq. 8 and 9.

A spring-damper between the commanded COM input x_u and the real COM x_d (joint
deflection of the position-controlled robot), per unit mass:
    eq. 8   x''_d + (c/M) x'_d + (k/M) x_d = (c/M) x'_u + (k/M) x_u
With U the known left-hand side, x_u follows the first-order ODE
(c/M) x'_u + (k/M) x_u = U, integrated exactly over a period dt with U held (eq. 9):
    x_u(k) = x_u(k-1) e^{-(k/c) dt} + (U / k)(1 - e^{-(k/c) dt}).
k/M and c/M are identified on the robot (hil identify com-model).
"""
from __future__ import annotations

import math


class ComInputModel:
    def __init__(self, k_per_m: float, c_per_m: float, dt: float):
        if not k_per_m > 0:
            raise ValueError(f"com_model.k_per_m must be > 0 1/s^2, got {k_per_m}")
        if not c_per_m > 0:
            raise ValueError(f"com_model.c_per_m must be > 0 1/s, got {c_per_m}")
        self.k, self.c = k_per_m, c_per_m
        self.decay = math.exp(-k_per_m / c_per_m * dt)
        self.xu = [0.0, 0.0]

    def reset(self, x: tuple[float, float]) -> None:
        self.xu = [x[0], x[1]]

    def step(self, x: tuple[float, float], xd: tuple[float, float], xdd: tuple[float, float]) -> tuple[float, float]:
        k, c, e = self.k, self.c, self.decay
        for a in (0, 1):
            U = xdd[a] + c * xd[a] + k * x[a]
            self.xu[a] = self.xu[a] * e + U / k * (1.0 - e)
        return (self.xu[0], self.xu[1])
