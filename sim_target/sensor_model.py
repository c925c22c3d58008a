"""Sensor noise and quantisation of the simulated robot (seeded).

Applied to the true MuJoCo sample by direct mode (and available to the CAN emulator):
joint encoders quantised, velocities/torques noisy, F/T and IMU Gaussian noise.
`scale` multiplies every noise figure (--noise-scale); scale 0 = ideal sensors.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from robot.types import ImuData, SensorData, Wrench


@dataclass(frozen=True)
class NoiseParams:
    encoder_resolution: float = 2 * np.pi / 2 ** 17   # rad
    joint_vel: float = 0.01       # rad/s
    joint_tau: float = 0.5        # N*m
    ft_force: float = 2.0         # N
    ft_torque: float = 0.2        # N*m
    imu_angle: float = 0.002      # rad
    imu_gyro: float = 0.005       # rad/s
    imu_accel: float = 0.05       # m/s^2

    def __post_init__(self) -> None:
        # a NaN or negative standard deviation makes every sample NaN (or numpy raises
        # at the first one): refuse it where the figures are made
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"NoiseParams.{f.name} must be a finite number >= 0, got {v!r}")
        if self.encoder_resolution <= 0:
            raise ValueError(f"NoiseParams.encoder_resolution must be > 0, got {self.encoder_resolution!r}")


class SensorModel:
    def __init__(self, params: NoiseParams, scale: float, seed: int):
        if isinstance(scale, bool) or not (scale >= 0 and np.isfinite(scale)):
            raise ValueError(f"noise scale must be a finite number >= 0, got {scale}")
        self.p, self.scale = params, float(scale)
        self.rng = np.random.default_rng(seed)

    def apply(self, s: SensorData) -> SensorData:
        if self.scale == 0.0:
            return s
        p, k, r = self.p, self.scale, self.rng
        res = p.encoder_resolution
        q = np.round(s.q / res) * res
        n = len(q)
        qd = s.qd + r.normal(0, p.joint_vel * k, n)
        tau = s.tau + r.normal(0, p.joint_tau * k, n)

        def wr(w: Wrench) -> Wrench:
            return Wrench(w.force + r.normal(0, p.ft_force * k, 3), w.torque + r.normal(0, p.ft_torque * k, 3))

        # small random rotation of the orientation
        d = r.normal(0, p.imu_angle * k, 3)
        qw = s.imu.quat_wxyz
        dq = np.array([1.0, d[0] / 2, d[1] / 2, d[2] / 2])
        quat = _qmul(qw, dq)
        quat /= np.linalg.norm(quat)
        imu = ImuData(quat, s.imu.gyro + r.normal(0, p.imu_gyro * k, 3), s.imu.accel + r.normal(0, p.imu_accel * k, 3))
        return SensorData(s.t, q, qd, tau, wr(s.ft_left), wr(s.ft_right), imu, s.fresh)


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
