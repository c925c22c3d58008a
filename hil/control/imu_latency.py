"""An IMU sample carried forward over its own age.

A sample that is `latency` old when the core reads it shows the pelvis where it was,
not where it is. The orientation is the one the core must not take late: eq. 20 turns
the kinematic COM by it about the reference sole (or the ZMP), so a lag of a few
milliseconds in a fast roll after a push becomes a COM and CP error of the order of a
centimetre. Carried forward by the kinematics of a rotation, q' = 1/2 q (x) (0, w),
with the sample's own body rate w held over the age:

    q(t) = q(t - tau) (x) exp(tau w / 2)

(exact for a constant rate; the rate itself is left as sampled: extrapolating it from
two samples would differentiate the gyro's noise).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from robot.types import ImuData, SensorData


def carry_forward(imu: ImuData, latency_s: float) -> ImuData:
    """`imu`'s orientation `latency_s` later at its body rate; `imu` itself for 0."""
    if latency_s <= 0.0:
        return imu
    gx, gy, gz = (float(v) for v in imu.gyro)
    rate = math.sqrt(gx * gx + gy * gy + gz * gz)
    if rate == 0.0 or not math.isfinite(rate):
        return imu
    half = 0.5 * rate * latency_s
    c, k = math.cos(half), math.sin(half) / rate
    bw, bx, by, bz = c, gx * k, gy * k, gz * k
    aw, ax, ay, az = (float(v) for v in imu.quat_wxyz)
    q = np.array((aw * bw - ax * bx - ay * by - az * bz,
                  aw * bx + ax * bw + ay * bz - az * by,
                  aw * by - ax * bz + ay * bw + az * bx,
                  aw * bz + ax * by - ay * bx + az * bw))
    return ImuData(q, imu.gyro, imu.accel)


def with_imu_carried_forward(s: SensorData, latency_s: float) -> SensorData:
    """`s` with its IMU carried forward (`s` itself for 0)."""
    if latency_s <= 0.0:
        return s
    return dataclasses.replace(s, imu=carry_forward(s.imu, latency_s))
