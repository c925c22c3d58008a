"""COM input model (eq. 8, 9), ZMP distributor (eq. 10-12), support polygon, Kalman COM velocity, IK."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hil.control.com_input_model import ComInputModel
from hil.control.estimator import lip_matrices, steady_state_gain
from robot.kinematics import LegKinematics
from hil.control.lip import omega
from hil.control.support_polygon import SoleGeometry, SupportPolygon
from hil.control.zmp_distributor import distribute, distribution_ratio, to_foot_frame
from robot.config import ROOT

W = omega(0.9)


def test_eq9_matches_continuous_eq8():
    """Drive eq. 9 with U(t) from a known x_d; the continuous first-order model
    (c x_u' + k x_u = U) integrated by scipy gives the same x_u."""
    k, c, dt = 45.0, 1.4, 0.002
    xd = lambda t: 0.05 * math.sin(2 * math.pi * 0.8 * t)
    xdd = lambda t: 0.05 * 2 * math.pi * 0.8 * math.cos(2 * math.pi * 0.8 * t)
    xddd = lambda t: -0.05 * (2 * math.pi * 0.8) ** 2 * math.sin(2 * math.pi * 0.8 * t)
    U = lambda t: xddd(t) + c * xdd(t) + k * xd(t)
    m = ComInputModel(k, c, dt)
    m.reset((0.0, 0.0))
    ts = np.arange(1, 1001) * dt
    out = []
    for t in ts:
        # eq. 9 holds U over the period; sample it at the period's midpoint
        tm = t - dt / 2
        out.append(m.step((xd(tm), 0.0), (xdd(tm), 0.0), (xddd(tm), 0.0))[0])
    sol = solve_ivp(lambda t, x: [(U(t) - k * x[0]) / c], (0, ts[-1]), [0.0], t_eval=ts, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(np.array(out) - sol.y[0])) < 2e-4


@pytest.mark.parametrize("alpha_target", np.linspace(0.0, 1.0, 11))
def test_distributor_torques_reproduce_czmp_for_every_alpha(alpha_target):
    p_l, p_r = (0.0, 0.1, 0.08), (0.05, -0.1, 0.08)
    F_l, F_r = (3.0, -2.0, 350.0), (-1.0, 4.0, 430.0)
    P = (0.0 + alpha_target * 0.05, 0.1 - alpha_target * 0.2, 0.0)
    a = distribution_ratio(P, p_l, p_r)
    assert a == pytest.approx(alpha_target, abs=1e-9)
    t_l, t_r = distribute(P, p_l, F_l, p_r, F_r, a)
    # CoP of the resulting wrench: total torque about P must vanish (x, y)
    # moment about P of the ground forces at the ankles plus the ankle torques vanishes
    m = sum(np.cross(np.array(p) - np.array(P), F) for p, F in ((p_l, F_l), (p_r, F_r))) + np.array(t_l) + np.array(t_r)
    assert np.allclose(m[:2], 0.0, atol=1e-9)
    assert np.allclose(np.array(t_r), a * (np.array(t_l) + np.array(t_r)), atol=1e-9)


def test_distributor_single_support_maps_one_to_one():
    p_l, F_l = (0.0, 0.1, 0.08), (0.0, 0.0, 785.0)
    P = (0.03, 0.12, 0.0)
    t_l, t_r = distribute(P, p_l, F_l, (0.0, -0.1, 0.08), (0.0, 0.0, 0.0), 0.0)
    # CoP offset (0.03, 0.02) under 785 N
    assert t_l[0] == pytest.approx(0.02 * 785.0)
    assert t_l[1] == pytest.approx(-0.03 * 785.0)
    assert t_r == (0.0, 0.0, 0.0)


def test_to_foot_frame_rotation():
    c, s = math.cos(0.3), math.sin(0.3)
    R = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    v = to_foot_frame((1.0, 0.0, 0.0), R)
    assert v == pytest.approx((c, -s, 0.0))


def test_support_polygon_projection():
    sole = SoleGeometry()
    sp = SupportPolygon.from_feet([((0.0, 0.1), 0.0)], sole, 0.0)
    proj, dP = sp.project((0.0, 0.3))
    assert proj == pytest.approx((0.0, 0.17))
    assert dP == pytest.approx((0.0, -0.13))
    inside, d0 = sp.project((0.01, 0.1))
    assert d0 == (0.0, 0.0) and inside == (0.01, 0.1)
    dsp = SupportPolygon.from_feet([((0.0, 0.1), 0.0), ((0.0, -0.1), 0.0)], sole, 0.0)
    assert dsp.project((0.0, 0.0))[1] == (0.0, 0.0)
    assert len(dsp.vertices) == 4


def test_kalman_velocity_beats_finite_difference():
    rng = np.random.default_rng(3)
    dt = 0.002
    A, B = lip_matrices(W, dt)
    K = steady_state_gain(W, dt, 5.0, 0.003)
    x = np.array([0.0, 0.3])
    est = np.array([0.0, 0.0])
    prev_meas = 0.0
    err_kf, err_fd = [], []
    for i in range(3000):
        p = 0.08 * math.sin(2 * math.pi * 0.7 * i * dt)
        x = A @ x + B[:, 0] * p + np.array([0.0, rng.normal(0, 0.01)])
        z = x[0] + rng.normal(0, 0.003)
        pred = A @ est + B[:, 0] * p
        est = pred + K * (z - pred[0])
        fd = (z - prev_meas) / dt
        prev_meas = z
        if i > 200:
            err_kf.append(est[1] - x[1])
            err_fd.append(fd - x[1])
    rms = lambda e: math.sqrt(np.mean(np.square(e)))
    assert rms(err_kf) < 0.2 * rms(err_fd)


def test_ik_reaches_com_and_feet_targets():
    kin = LegKinematics(f"{ROOT}/robot/hubo.xml")
    q0 = np.zeros(12)
    q0[[3, 9]] = 0.6
    q0[[2, 8]] = q0[[4, 10]] = -0.3
    kin.ik_reset(q0, np.array([0.0, 0.0, 0.9]))
    com = np.array([0.02, 0.03, 0.88])
    feet = (np.array([0.05, 0.1, 0.0]), np.array([-0.08, -0.12, 0.03]))
    kin.ik(com, feet, iterations=20)
    assert kin.ik_error(com, feet) < 1e-3


def test_control_core_imports_no_io_libraries():
    """The core is pure: no python-can, lcm or mujoco (DESIGN §1)."""
    import subprocess
    import sys
    code = ("import sys, hil.control.controller, hil.control.step_adjustment, hil.control.estimator;"
            "bad = [m for m in ('mujoco', 'can', 'lcm', 'sim_target', 'drivers') if m in sys.modules];"
            "print(bad); sys.exit(1 if bad else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
