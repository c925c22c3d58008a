"""CP tracking control (CPT), eq. 5 with a constant dT_CPT: the control ZMP (cZMP).

    P_cZMP = (xi_d - e^{omega dT_CPT} xi_m) / (1 - e^{omega dT_CPT})

xi_d is the CPS CP (the CPS runs dT_CPT ahead of the robot), xi_m the measured CP.
Under P_cZMP the CP error e = xi_m - xi_ref decays as e' = -lambda e with
lambda = omega / (e^{omega dT_CPT} - 1)  (lip.cp_error_decay_rate); for
omega = 3.3 1/s and dT_CPT = 0.1 s that is 8.4 1/s.
"""
from __future__ import annotations

import math


class CapturePointTracking:
    def __init__(self, w: float, dT_cpt: float):
        if not dT_cpt > 0:
            raise ValueError(f"cp.dt_cpt must be > 0 s, got {dT_cpt}")
        self.w, self.dT = w, dT_cpt
        e = math.exp(w * dT_cpt)
        self._a = 1.0 / (1.0 - e)
        self._b = -e / (1.0 - e)

    def czmp(self, xi_d: tuple[float, float], xi_m: tuple[float, float]) -> tuple[float, float]:
        a, b = self._a, self._b
        return (a * xi_d[0] + b * xi_m[0], a * xi_d[1] + b * xi_m[1])
