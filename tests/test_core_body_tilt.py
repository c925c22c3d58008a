"""Body tilt for the swing leg: complementary filter and the swing-foot correction."""
import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from hil.control.body_tilt import BodyTiltFilter

DT = 0.002


def _angle(Ra, Rb) -> float:
    return float(np.linalg.norm(pin.log3(Ra.T @ Rb)))


def test_follows_a_rotation_the_gyro_and_the_imu_agree_on():
    f = BodyTiltFilter(0.05, DT)
    w = np.array([0.8, -0.3, 0.1])                 # rad/s, body frame
    R = np.eye(3)
    f.reset(R)
    for _ in range(500):
        R = R @ pin.exp3(w * DT)
        out = f.update(R, w)
    assert _angle(out, R) < 1e-9


def test_converges_to_the_imu_with_its_time_constant():
    tau = 0.05
    f = BodyTiltFilter(tau, DT)
    f.reset(pin.exp3(np.array([0.1, 0.0, 0.0])))   # 0.1 rad off
    n = int(round(3 * tau / DT))
    for _ in range(n):
        out = f.update(np.eye(3), np.zeros(3))
    # a first-order lag: (1 - dt/tau)^n of the offset left, ~e^-3 after 3 tau
    assert _angle(out, np.eye(3)) == pytest.approx(0.1 * (1 - DT / tau) ** n, rel=1e-6)


def test_attenuates_orientation_noise():
    """2 mrad white noise per sample (the simulated IMU's): the filtered orientation's
    scatter is about sqrt(dt / 2 tau) of it, and its tick-to-tick change far smaller."""
    rng = np.random.default_rng(3)
    f = BodyTiltFilter(0.05, DT)
    errs, steps, prev = [], [], None
    for i in range(3000):
        Rn = pin.exp3(rng.normal(0.0, 0.002, 3))
        out = f.update(Rn, rng.normal(0.0, 0.005, 3)).copy()
        if i > 200:
            errs.append(pin.log3(out))
            steps.append(_angle(prev, out))
        prev = out
    errs = np.array(errs)
    assert errs.std(axis=0).max() < 0.002 * 0.25
    assert np.mean(steps) < 0.002 * 0.1


def test_bad_time_constant_is_refused():
    with pytest.raises(ValueError, match="tau"):
        BodyTiltFilter(0.0, DT)


def test_swing_correction_puts_the_foot_where_asked_on_a_tilted_body():
    """The body turned rigidly by R about the stance ankle a carries the IK target
    x_ik to a + R (x_ik - a): the corrected target lands on the asked point."""
    from hil.control.controller import WalkingController
    from hil.controller_config import load_controller_params
    p = dataclasses.replace(load_controller_params(), swing_tilt_compensation=True)
    c = WalkingController(p)
    stance = (0.0, -0.09, 0.0)
    pos = np.array((0.05, 0.35, 0.03))
    a = np.array((stance[0], stance[1], stance[2] + p.ankle_height))
    for rpy in ((0.06, 0.0, 0.0), (0.0, -0.08, 0.0), (0.05, 0.04, 0.3)):
        R = pin.rpy.rpyToMatrix(*rpy)
        comp = np.array(c._swing_tilt_compensation(pos, R, stance))
        yaw = rpy[2]
        Rz = pin.rpy.rpyToMatrix(0.0, 0.0, yaw)
        Rt = R @ Rz.T                                  # the tilt, yaw removed
        assert a + Rt @ (pos + comp - a) == pytest.approx(pos, abs=1e-12)
    assert np.allclose(c._swing_tilt_compensation(pos, np.eye(3), stance), 0.0)
