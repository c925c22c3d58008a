"""Linear inverted pendulum (LIP) and capture point (CP) dynamics, eq. 1-6.

Per horizontal axis, with COM x, ZMP p and omega = sqrt(g / z_c):
  eq. 1   x'' = omega^2 (x - p)
  eq. 2   xi = x + x' / omega                  (capture point)
  eq. 3   xi' = omega (xi - p)
  eq. 4   xi(t) = e^{omega t} xi_0 + (1 - e^{omega t}) p      (constant p)
  eq. 5   p = (xi_d - e^{omega dT} xi) / (1 - e^{omega dT})   (ZMP that brings xi to xi_d in dT)
  eq. 6   closed-form COM state after t under constant p.
All functions are scalar (one axis); the callers apply them per axis. Plain floats
keep the per-tick cost low (numpy's per-call overhead dominates on 2-vectors).
"""
from __future__ import annotations

import math

GRAVITY = 9.81


def omega(com_height: float) -> float:
    """Natural frequency sqrt(g / z_c) of eq. 1."""
    if not com_height > 0.0:
        raise ValueError(f"com_height must be > 0 m, got {com_height}")
    return math.sqrt(GRAVITY / com_height)


def capture_point(x: float, xd: float, w: float) -> float:
    """Eq. 2."""
    return x + xd / w


def cp_after(xi0: float, p: float, w: float, t: float) -> float:
    """Eq. 4: CP after time t under constant ZMP p."""
    e = math.exp(w * t)
    return e * xi0 + (1.0 - e) * p


def zmp_to_reach(xi_d: float, xi: float, w: float, dT: float) -> float:
    """Eq. 5: the constant ZMP that moves the CP from xi to xi_d in dT seconds."""
    e = math.exp(w * dT)
    return (xi_d - e * xi) / (1.0 - e)


def com_after(x0: float, xd0: float, p: float, w: float, t: float) -> tuple[float, float]:
    """Eq. 6: COM position and velocity after t under constant ZMP p."""
    ch = math.cosh(w * t)
    sh = math.sinh(w * t)
    x = ch * x0 + sh / w * xd0 + (1.0 - ch) * p
    xd = w * sh * x0 + ch * xd0 - w * sh * p
    return x, xd


def cp_error_decay_rate(w: float, dT: float) -> float:
    """Continuous-time decay rate of the CP error under the CPT law (eq. 5 with
    constant dT): e' = omega (xi - p) - ... gives e' = -lambda e with
    lambda = omega / (e^{omega dT} - 1)."""
    return w / (math.exp(w * dT) - 1.0)
