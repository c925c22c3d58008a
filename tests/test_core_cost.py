"""The control core's cheaper per-tick forms compute the same floats as the forms they
replaced (bit for bit): pinocchio passes reused instead of repeated, ndarray.dot for `@`,
unrolled Kalman steps for Python's `sum`, rotations handed on as nested lists."""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import lapack

from hil.control.controller import WalkingController
from hil.control.estimator import Estimate, _kalman_step2, _kalman_step3, _quat_to_rows
from hil.controller_config import load_controller_params
from robot.kinematics import LegKinematics
from robot.types import Gait, OperatorIntent
from sim_target.robot_sim import RobotSim


@pytest.fixture(scope="module")
def params():
    return load_controller_params()


def _same(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


class _ReferenceKinematics:
    """The kinematics as they were before: every pinocchio pass of its own, `@`, np.clip."""

    def __init__(self, kin: LegKinematics):
        self.kin, self.m = kin, kin.model
        self.d, self.ik_d = kin.model.createData(), kin.model.createData()
        self.cols = np.r_[0:3, 6:18]
        self.q_ik = None

    def measure(self, q):
        m, d = self.m, self.d
        qq = pin.neutral(m)
        qq[7:] = q
        pin.forwardKinematics(m, d, qq)
        pin.updateFramePlacements(m, d)
        com = pin.centerOfMass(m, d, qq, False)
        fl, fr = d.oMf[self.kin.fid[0]], d.oMf[self.kin.fid[1]]
        return com.copy(), fl.translation.copy(), fr.translation.copy(), fl.rotation.copy(), fr.rotation.copy()

    def ik(self, com, feet, iterations=1, foot_rot=None):
        m, d, q = self.m, self.ik_d, self.q_ik
        J, e = np.empty((15, 15)), np.empty(15)
        for _ in range(iterations):
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            c = pin.centerOfMass(m, d, q, False)
            Jc = pin.jacobianCenterOfMass(m, d, q, False)
            J[0:3] = Jc[:, self.cols]
            e[0:3] = com - c
            for k in (0, 1):
                oMf = d.oMf[self.kin.fid[k]]
                Jf = pin.getFrameJacobian(m, d, self.kin.fid[k], pin.LOCAL_WORLD_ALIGNED)
                J[3 + 6 * k:9 + 6 * k] = Jf[:, self.cols]
                e[3 + 6 * k:6 + 6 * k] = feet[k] - oMf.translation
                Rd = np.eye(3) if foot_rot is None else foot_rot[k]
                e[6 + 6 * k:9 + 6 * k] = pin.log3(Rd @ oMf.rotation.T)
            _, _, dq, info = lapack.dgesv(J, e)
            assert info == 0
            q[:3] += dq[:3]
            q[7:] = np.clip(q[7:] + dq[3:], self.kin.q_lo, self.kin.q_hi)
        return q[7:].copy()


def test_measure_is_the_reference_forward_kinematics(params):
    kin = LegKinematics(params.robot_model)
    ref = _ReferenceKinematics(kin)
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(kin.q_lo, kin.q_hi)
        ks = kin.measure(q)
        com, pl, pr, Rl, Rr = ref.measure(q)
        assert _same(ks.com, com) and _same(ks.foot_pos[0], pl) and _same(ks.foot_pos[1], pr)
        assert _same(ks.foot_rot[0], Rl) and _same(ks.foot_rot[1], Rr)


@pytest.mark.parametrize("iterations, rotated", [(1, False), (3, False), (1, True)])
def test_ik_is_the_reference_newton_step(params, iterations, rotated):
    """A random walk of COM and feet targets from a standing pose: every returned joint
    vector and the pelvis position are the reference's, bit for bit."""
    kin = LegKinematics(params.robot_model)
    ref = _ReferenceKinematics(kin)
    rng = np.random.default_rng(1 + iterations)
    q0 = RobotSim(com_height=params.com_height).sensors(0.0).q       # the standing pose
    ks = kin.measure(q0)
    pelvis = -ks.foot_pos[0]
    kin.ik_reset(q0, pelvis)
    ref.q_ik = kin.q_ik.copy()
    com = pelvis + ks.com
    feet = [pelvis + ks.foot_pos[0], pelvis + ks.foot_pos[1]]
    for _ in range(150):
        com = com + rng.normal(0, 0.002, 3)
        feet = [f + rng.normal(0, 0.002, 3) for f in feet]
        rot = None
        if rotated:
            rot = tuple(pin.rpy.rpyToMatrix(*rng.normal(0, 0.02, 3)) for _ in (0, 1))
        a = kin.ik(com, (feet[0], feet[1]), iterations, rot)
        b = ref.ik(com, (feet[0], feet[1]), iterations, rot)
        assert _same(a, b)
        assert _same(kin.q_ik, ref.q_ik)


def test_dot_is_matmul_bit_for_bit():
    """The estimator's and the ankles' products use ndarray.dot for `@`: the same BLAS
    call, the same floats (for every operand form they use)."""
    rng = np.random.default_rng(2)
    for _ in range(5000):
        A, B, v = rng.standard_normal((3, 3)), rng.standard_normal((3, 3)), rng.standard_normal(3)
        assert _same(A.dot(B), A @ B)
        assert _same(A.dot(B.T), A @ B.T)
        assert _same(A.dot(v), A @ v)


def _kalman_reference(A, B, K, xs, u, z):
    n = len(xs)
    pred = [sum(A[i][j] * xs[j] for j in range(n)) + B[i] * u for i in range(n)]
    r = z - pred[0]
    return [pred[i] + K[i] * r for i in range(n)]


@pytest.mark.parametrize("n, step", [(2, _kalman_step2), (3, _kalman_step3)])
def test_unrolled_kalman_step_is_the_sum_form(n, step):
    rng = np.random.default_rng(3 + n)
    for _ in range(5000):
        A = rng.standard_normal((n, n)).tolist()
        B, K, xs = (rng.standard_normal(n).tolist() for _ in range(3))
        u, z = (float(v) for v in rng.standard_normal(2))
        assert step(A, B, K, xs, u, z) == _kalman_reference(A, B, K, xs, u, z)


def test_kalman_step_keeps_a_negative_zero_sum_positive():
    """Python's float `sum` starts at +0.0: so do the unrolled steps (-0.0 products)."""
    A = [[-0.0, -0.0], [-0.0, -0.0]]
    out = _kalman_step2(A, [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], 0.0, 0.0)
    ref = _kalman_reference(A, [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], 0.0, 0.0)
    assert [math.copysign(1.0, v) for v in out] == [math.copysign(1.0, v) for v in ref]


def test_quaternion_rows_are_the_array_form():
    rng = np.random.default_rng(6)
    for _ in range(1000):
        q = rng.standard_normal(4)
        rows = _quat_to_rows(q)
        assert rows == _quat_to_rows(tuple(q.tolist()))
        n = np.linalg.norm(q)
        w, x, y, z = q / n
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        assert np.allclose(rows, R, atol=1e-14)
        assert np.allclose(np.array(rows) @ np.array(rows).T, np.eye(3), atol=1e-12)


def test_estimate_rows_are_its_rotations(params):
    """The nested-list rotations an estimate hands on are its arrays' values; an estimate
    built without them (tests, tools) gets them from its arrays."""
    ctrl = WalkingController(params)
    sim = RobotSim(com_height=params.com_height)
    intent = OperatorIntent(Gait.WALK, 0, 0.0)
    t = 0.0
    for _ in range(300):
        cmd = ctrl.step(sim.sensors(t), intent)
        sim.set_commands(cmd)
        sim.advance(params.dt)
        t += params.dt
        est = ctrl._tick.est
        assert est.feet_rot_rows == (est.feet_rot[0].tolist(), est.feet_rot[1].tolist())
        assert est.pelvis_rot_rows == est.pelvis_rot.tolist()
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    e = Estimate(com=(0.0, 0.0, 0.9), com_vel=(0.0, 0.0), cp=(0.0, 0.0), zmp=(0.0, 0.0), fz=(400.0, 400.0),
                 contact=(True, True), ref_foot=0, feet=((0.0, 0.1, 0.0), (0.0, -0.1, 0.0)), feet_rot=(R, np.eye(3)),
                 pelvis_rot=R, com_kine=(0.0, 0.0, 0.9))
    assert e.feet_rot_rows == (R.tolist(), np.eye(3).tolist()) and e.pelvis_rot_rows == R.tolist()


def _contains_reference(poly, p):
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) < -1e-12:
            return False
    return True


def test_contains_is_the_edge_loop():
    """The per-tick inside test equals the indexed edge loop it replaced, on points
    around and exactly on the edges and corners of random double-support polygons."""
    from hil.control.support_polygon import SoleGeometry, SupportPolygon, contains
    rng = np.random.default_rng(7)
    sole = SoleGeometry()
    for _ in range(500):
        feet = [((float(rng.normal(0, 0.05)), float(rng.normal(0.1, 0.02))), float(rng.normal(0, 0.1))),
                ((float(rng.normal(0, 0.05)), float(rng.normal(-0.1, 0.02))), float(rng.normal(0, 0.1)))]
        poly = SupportPolygon.from_feet(feet[:int(rng.integers(1, 3))], sole, 0.01).vertices
        pts = [tuple(rng.normal(0, 0.15, 2).tolist()) for _ in range(20)] + list(poly)
        pts += [((a[0] + b[0]) / 2, (a[1] + b[1]) / 2) for a, b in zip(poly, poly[1:] + poly[:1])]
        for p in pts:
            assert contains(poly, p) == _contains_reference(poly, p)
    assert contains([], (0.0, 0.0)) and _contains_reference([], (0.0, 0.0))


@pytest.mark.parametrize("field", ["q", "qd", "quat"])
def test_non_finite_inputs_still_stop_the_core(params, field):
    """The cheaper finiteness checks still refuse a NaN joint measurement and a state
    estimate made non-finite (a NaN IMU quaternion)."""
    from hil.control.controller import ControllerError
    sim = RobotSim(com_height=params.com_height)
    ctrl = WalkingController(params)
    intent = OperatorIntent(Gait.STAND, 0, 0.0)
    ctrl.step(sim.sensors(0.0), intent)
    s = sim.sensors(params.dt)
    if field == "quat":
        s.imu.quat_wxyz = np.array([math.nan, 0.0, 0.0, 0.0])
        msg = "non-finite state"
    else:
        getattr(s, field)[3] = math.nan
        msg = "non-finite joint measurement"
    with pytest.raises(ControllerError, match=msg):
        ctrl.step(s, intent)
