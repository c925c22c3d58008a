"""The fake robot's operator for ``hil check-signs``: while the robot hangs on the
gantry (no physics), the motions of ``robot.sign_check.SEQUENCE`` played on the
plant's time, in the routine's order, one at a time: a joint's position (and
velocity) offset, a press on one F/T sensor (the wrench of a force at a point of the
sole, added to that sensor's reading in its sole frame), a rotation of the floating
base (the IMU quaternion turned in the pelvis frame, the gyro reading the rate;
``BridgedPlant.sensors`` then computes the accelerometer's +g from that quaternion).

Each motion: REST_S at rest, RAMP_S out to its amount (a half cosine), HOLD_S held,
RAMP_S back. The first starts START_S after the first sample the script is asked
for; in lock-step the plant advances one control period per SYNC, so the run is
the same on every machine. ``miswire`` lists channels (``robot.sign_check.MISWIRABLE``)
read with the wrong sign, as on a robot whose driver direction or sensor mounting
is wrong: that channel's whole reading is negated, on and off the gantry.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from robot import sign_check as sc
from robot.types import JOINT_NAMES, SensorData

SCRIPTS = ("check-signs",)
START_S = 0.3
REST_S = 0.25               # longer than the routine's RETURN_S + BASELINE_S between motions
RAMP_S = 0.05
HOLD_S = 0.05
MOTION_S = REST_S + 2 * RAMP_S + HOLD_S


def profile(tau: float) -> tuple[float, float]:
    """(fraction of the amount, its rate 1/s) ``tau`` s into a motion."""
    t = tau - REST_S
    if t <= 0 or t >= 2 * RAMP_S + HOLD_S:
        return 0.0, 0.0
    w = math.pi / RAMP_S
    if t < RAMP_S:
        return 0.5 * (1 - math.cos(w * t)), 0.5 * w * math.sin(w * t)
    if t < RAMP_S + HOLD_S:
        return 1.0, 0.0
    t -= RAMP_S + HOLD_S
    return 0.5 * (1 + math.cos(w * t)), -0.5 * w * math.sin(w * t)


def check_miswire(names: Iterable[str]) -> tuple[str, ...]:
    """``names`` if every one is a channel that can be miswired, else ValueError."""
    names = tuple(names)
    bad = [n for n in names if n not in sc.MISWIRABLE]
    if bad:
        raise ValueError(f"{bad[0]!r} is not a channel: one of the joints, ft_left.fx .. "
                         "ft_right.mz, imu.gyro_x .. imu.accel_z")
    return names


class GantryScript:
    """``move(s, t)``: the scripted motion at plant time ``t`` added to ``s``;
    ``miswire(s)``: the miswired channels negated (both in place)."""

    def __init__(self, miswire: Iterable[str] = (), sole_offset: dict[str, np.ndarray] | None = None):
        self.motions = sc.SEQUENCE
        self.wired = check_miswire(miswire)
        # the sole centre seen from each F/T origin (sensor frame): the presses' lever
        self.sole_offset = sole_offset or {s: np.zeros(3) for s in sc.FT_SIDES}
        self.t0: float | None = None

    def active(self, t: float) -> tuple[sc.Motion | None, float, float]:
        """(the motion under way, its fraction, rate) at plant time ``t``."""
        if self.t0 is None:
            self.t0 = t + START_S
        k, tau = divmod(t - self.t0, MOTION_S)
        if k < 0 or k >= len(self.motions):
            return None, 0.0, 0.0
        f, rate = profile(tau)
        return self.motions[int(k)], f, rate

    def move(self, s: SensorData, t: float) -> None:
        m, f, rate = self.active(t)
        if m is None or (f == 0.0 and rate == 0.0):
            return
        if m.group == "joints":
            i = JOINT_NAMES.index(m.joint)
            s.q[i] += m.amount * f
            s.qd[i] += m.amount * rate
        elif m.group == "ft":
            w = f * sc.press_wrench(m.force, np.asarray(m.point) + self.sole_offset[m.sensor])
            ft = s.ft_left if m.sensor == "ft_left" else s.ft_right
            ft.force = np.asarray(ft.force, float) + w[:3]
            ft.torque = np.asarray(ft.torque, float) + w[3:]
        else:
            s.imu.quat_wxyz = sc.quat_mul(s.imu.quat_wxyz, sc.quat_axis_angle(m.axis, m.amount * f))
            s.imu.gyro = np.asarray(s.imu.gyro, float) + np.asarray(m.axis) * m.amount * rate

    def miswire(self, s: SensorData) -> None:
        for name in self.wired:
            if name in JOINT_NAMES:
                i = JOINT_NAMES.index(name)
                s.q[i], s.qd[i], s.tau[i] = -s.q[i], -s.qd[i], -s.tau[i]
            elif name.startswith("ft_"):
                side, axis = name.split(".")
                ft = s.ft_left if side == "ft_left" else s.ft_right
                k = sc.FT_AXES.index(axis)
                vec = ft.force if k < 3 else ft.torque
                vec[k % 3] = -vec[k % 3]
            else:
                kind, axis = name.split(".")[1].split("_")
                vec = s.imu.gyro if kind == "gyro" else s.imu.accel
                vec["xyz".index(axis)] = -vec["xyz".index(axis)]
