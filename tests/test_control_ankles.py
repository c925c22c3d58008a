"""Ankle commands (hil/control/ankle_control.py): distributor torques on the sole,
the swing foot held flat, landing orientation control (IV-A)."""
import math

import numpy as np
import pytest

from hil.control.ankle_control import ANKLE_JOINTS, AnkleControl, LandingOrientationControl
from hil.control.params import ControllerParams
from robot.types import N_JOINTS, JointCommands, SensorData, Wrench, ImuData

P = ControllerParams()
FLAT = np.eye(3).tolist()


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]


def sample(q=None):
    q = np.zeros(N_JOINTS) if q is None else q
    return SensorData(0.0, q, np.zeros(N_JOINTS), np.zeros(N_JOINTS), Wrench.zero(), Wrench.zero(),
                      ImuData(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3)))


def commands():
    z = np.zeros(N_JOINTS)
    return JointCommands(np.ones(N_JOINTS, int), z.copy(), np.full(N_JOINTS, 0.5), z.copy(), z.copy(), z.copy())


def test_a_flat_sole_keeps_the_whole_sole_a_tilted_one_the_contact_line():
    lo = LandingOrientationControl(P)
    hl, hw = P.sole.length / 2 - P.polygon_margin, P.sole.width / 2 - P.polygon_margin
    assert lo.sole_x == pytest.approx((P.sole.offset_x - hl, P.sole.offset_x + hl))
    assert lo.sole_y == pytest.approx((-hw, hw))
    assert lo.cop_ranges(0.9 * P.landing_tilt, -0.9 * P.landing_tilt) is None
    r = P.landing_cop_range
    sx, sy = lo.cop_ranges(0.0, 1.1 * P.landing_tilt)               # pitched: heel or toe strike
    assert sx == pytest.approx((P.sole.offset_x - r, P.sole.offset_x + r)) and sy == lo.sole_y
    sx, sy = lo.cop_ranges(-1.1 * P.landing_tilt, 0.0)              # rolled on an edge
    assert sx == lo.sole_x and sy == pytest.approx((-r, r))


def test_a_flat_stance_foot_gets_the_distributor_torque_as_joint_torques():
    cmd = commands()
    tau = AnkleControl(P).command(cmd, sample(), (FLAT, FLAT), ((10.0, -20.0, 0.0), (0.0, 0.0, 0.0)),
                                  ((0.0, 0.0, 800.0), (0.0, 0.0, 0.0)), -1)
    assert tau[:2] == pytest.approx([20.0, -10.0])                  # pitch = -tau_y, roll = -tau_x
    ip, ir = ANKLE_JOINTS[0]
    assert (cmd.tau_ff[ip], cmd.tau_ff[ir]) == pytest.approx((20.0, -10.0))
    assert cmd.kp[ip] == cmd.kp[ir] == 0.0 and cmd.qd_des[ip] == cmd.qd_des[ir] == 0.0
    # an unloaded foot gets no torque (its CoP is undefined)
    assert tau[2:] == [0.0, 0.0]


def test_torques_are_limited_to_the_sole_and_to_the_servo():
    cmd = commands()
    tau = AnkleControl(P).command(cmd, sample(), (FLAT, FLAT), ((0.0, -400.0, 0.0), (0.0, 0.0, 0.0)),
                                  ((0.0, 0.0, 800.0), (0.0, 0.0, 0.0)), -1)
    hl = P.sole.length / 2 - P.polygon_margin
    assert tau[0] == pytest.approx((P.sole.offset_x + hl) * 800.0)      # CoP at the toe (0.12 m)
    tau = AnkleControl(P).command(commands(), sample(), (FLAT, FLAT), ((0.0, -4000.0, 0.0), (0.0, 0.0, 0.0)),
                                  ((0.0, 0.0, 2000.0), (0.0, 0.0, 0.0)), -1)
    assert tau[0] == P.servo.ankle_pitch_limit


def test_a_rolled_stance_sole_keeps_its_cop_near_the_edge_and_is_pulled_flat():
    roll = 0.1
    R = rot_x(roll)
    tau_w = tuple(float(v) for v in np.array(R) @ (40.0, 0.0, 0.0))   # 40 N*m about the sole's x axis
    q = np.zeros(N_JOINTS)
    cmd = commands()
    tau = AnkleControl(P).command(cmd, sample(q), (R, FLAT), (tau_w, (0.0, 0.0, 0.0)),
                                  ((0.0, 0.0, 800.0), (0.0, 0.0, 0.0)), -1)
    assert tau[1] == pytest.approx(-P.landing_cop_range * 800.0)        # CoP 0.05 m -> 0.035 m
    ip, ir = ANKLE_JOINTS[0]
    assert cmd.kp[ir] == P.servo.landing_ankle_kp and cmd.kd[ip] == P.servo.landing_ankle_kd
    assert cmd.q_des[ir] == pytest.approx(-roll)
    flat = AnkleControl(P).command(commands(), sample(q), (FLAT, FLAT), ((40.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                                   ((0.0, 0.0, 800.0), (0.0, 0.0, 0.0)), -1)
    assert flat[1] == pytest.approx(-40.0)                               # flat: the whole sole


def test_the_swing_foot_is_held_flat_in_the_world_without_torque():
    q = np.zeros(N_JOINTS)
    ip, ir = ANKLE_JOINTS[1]
    q[ip], q[ir] = 0.2, -0.05
    cmd = commands()
    tau = AnkleControl(P).command(cmd, sample(q), (FLAT, rot_x(0.03)), ((0.0, 0.0, 0.0), (5.0, 5.0, 0.0)),
                                  ((0.0, 0.0, 800.0), (0.0, 0.0, 50.0)), 1)
    assert tau[2:] == [0.0, 0.0] and cmd.tau_ff[ip] == cmd.tau_ff[ir] == 0.0
    assert cmd.kp[ip] == P.servo.swing_ankle_kp and cmd.kd[ir] == P.servo.swing_ankle_kd
    assert cmd.q_des[ir] == pytest.approx(-0.05 - 0.03) and cmd.q_des[ip] == pytest.approx(0.2)
    assert cmd.qd_des[ip] == 0.5                                         # the IK's rate as damping reference
