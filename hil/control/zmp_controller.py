"""ZMP controller, eq. 7: desired COM acceleration from the measured ZMP and the
projected cZMP,

    x''_d = k_f F_z / z_c (P_m - P_cZMP^proj).

Normalised here so k_f is dimensionless: F_z / z_c is written m g / z_c * (F_z / m g)
= m omega^2 (F_z / m g), and the mass is dropped (acceleration, not force):
x''_d = k_f omega^2 (F_z / m g) (P_m - P_cZMP). With F_z = m g, k_f = 1 would cancel
the whole ZMP error in one LIP time constant; 0.3 is used.
"""
from __future__ import annotations

from .lip import GRAVITY


class ZmpController:
    def __init__(self, w: float, kf: float, mass: float):
        if not 0 <= kf <= 2:
            raise ValueError(f"zmp.kf must be in [0, 2], got {kf}")
        self.k = kf * w * w / (mass * GRAVITY)

    def com_acc(self, zmp_m: tuple[float, float], czmp: tuple[float, float], fz: float) -> tuple[float, float]:
        g = self.k * fz
        return (g * (zmp_m[0] - czmp[0]), g * (zmp_m[1] - czmp[1]))
