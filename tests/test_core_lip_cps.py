"""Closed-form checks of the LIP/CP equations, CPS and CPT (eq. 1-6)."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hil.control.cps import CapturePointEndOfStepController
from hil.control.cpt import CapturePointTracking
from hil.control.lip import com_after, cp_after, cp_error_decay_rate, omega, zmp_to_reach

W = omega(0.9)


def test_eq6_matches_numerical_integration_of_eq1():
    x0, v0, p, T = 0.03, -0.2, 0.08, 0.7
    sol = solve_ivp(lambda t, s: [s[1], W * W * (s[0] - p)], (0, T), [x0, v0], rtol=1e-11, atol=1e-12)
    x, v = com_after(x0, v0, p, W, T)
    assert x == pytest.approx(sol.y[0, -1], abs=1e-8)
    assert v == pytest.approx(sol.y[1, -1], abs=1e-8)


def test_eq4_and_eq5_are_inverse():
    xi0, xi_d, dT = 0.01, -0.07, 0.4
    p = zmp_to_reach(xi_d, xi0, W, dT)
    assert cp_after(xi0, p, W, dT) == pytest.approx(xi_d, abs=1e-12)


def test_cps_brings_lip_cp_to_xi_eos_at_end_of_step():
    dt = 0.002
    cps = CapturePointEndOfStepController(W, dt, dT_min=0.05)
    cps.reset((0.0, 0.02), (0.1, 0.0))
    xi_eos, T = (0.12, -0.065), 0.7
    n = int(round(T / dt))
    for i in range(n):
        out = cps.step(xi_eos, T - i * dt)
    # the clamp at dT_min leaves the last 50 ms open-loop-consistent: still < 1 mm
    assert math.hypot(out.cp[0] - xi_eos[0], out.cp[1] - xi_eos[1]) < 1e-3


def test_cps_dT_clamp_keeps_gain_finite():
    cps = CapturePointEndOfStepController(W, 0.002, dT_min=0.05)
    cps.reset((0.0, 0.0))
    out = cps.step((0.1, 0.0), 1e-9)
    assert all(math.isfinite(v) for v in out.zmp)


def test_cpt_error_decays_at_the_rate_eq5_predicts():
    """Closed loop: CP follows eq. 3 under the cZMP; the error to a constant reference
    decays exactly by exp(-lambda t) for the continuous law."""
    dT = 0.1
    cpt = CapturePointTracking(W, dT)
    lam = cp_error_decay_rate(W, dT)
    xi_ref = (0.05, -0.02)
    xi = [0.10, 0.03]
    e0 = np.array(xi) - xi_ref
    dt = 1e-4
    for _ in range(int(0.5 / dt)):
        p = cpt.czmp(xi_ref, tuple(xi))
        for a in (0, 1):
            # exact discretisation of eq. 3 over dt with p held
            xi[a] = cp_after(xi[a], p[a], W, dt)
    e = np.array(xi) - xi_ref
    # exact discrete factor of the sampled loop ...
    E, Ed = math.exp(W * dT), math.exp(W * dt)
    b = -E / (1 - E)
    factor = Ed + (1 - Ed) * b
    assert np.allclose(e, e0 * factor ** round(0.5 / dt), rtol=1e-9)
    # ... which is the continuous decay exp(-lambda dt) to first order in dt
    assert np.allclose(e, e0 * math.exp(-lam * 0.5), rtol=5e-3)
    assert lam == pytest.approx(8.4, abs=0.1)  # omega 3.30, dT_CPT 0.1 s
