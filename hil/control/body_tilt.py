"""Body tilt for the swing leg: the IMU orientation through a complementary filter.

The swing foot's tilt compensation (controller `_swing_tilt_compensation`) multiplies
the body's orientation by the leg length (0.8 m): an orientation sample's noise of
2 mrad is 1.6 mm of swing foot target, and its tick-to-tick change becomes the
joints' velocity reference (0.8 m/s at 500 Hz). The orientation is therefore
propagated with the gyro over a tick and pulled towards the IMU's orientation with a
time constant `tau` (a first-order complementary filter on SO(3)):

    R_pred = R exp(omega dt),   R = R_pred exp((dt / tau) log(R_pred^T R_imu))

The gyro carries the fast part (a push tilts the body within ~0.1 s), the orientation
sample the slow part (no drift). pinocchio's exp3/log3 are the SO(3) maps.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin


class BodyTiltFilter:
    def __init__(self, tau: float, dt: float):
        if not (tau > 0.0 and dt > 0.0):
            raise ValueError(f"tilt filter: tau and dt must be > 0, got tau={tau}, dt={dt}")
        self.k = min(1.0, dt / tau)
        self.dt = dt
        self.R: np.ndarray | None = None

    def reset(self, R_imu: np.ndarray) -> None:
        self.R = np.array(R_imu, dtype=float)

    def update(self, R_imu: np.ndarray, gyro_body) -> np.ndarray:
        """One tick: the filtered pelvis orientation (world)."""
        if self.R is None:
            self.reset(R_imu)
            return self.R
        R_pred = self.R @ pin.exp3(np.asarray(gyro_body, dtype=float) * self.dt)
        err = pin.log3(R_pred.T @ R_imu)
        self.R = R_pred @ pin.exp3(self.k * err)
        return self.R
