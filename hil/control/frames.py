"""Angles of sole and pelvis rotations, and the feet of the support polygon.

Rotations are 3x3 (nested sequences or arrays), body -> world, x-y-z fixed-axis angles.
"""
from __future__ import annotations

import math

from .estimator import Estimate


def yaw_of(R) -> float:
    """Heading (rad) of a rotation: the angle of its x axis in the world's x-y plane."""
    return math.atan2(R[1][0], R[0][0])


def tilt_of(R) -> tuple[float, float]:
    """(roll, pitch) (rad) of a sole or pelvis rotation (x-y-z fixed-axis angles)."""
    return math.atan2(R[2][1], R[2][2]), -math.asin(max(-1.0, min(1.0, R[2][0])))


def sole(est: Estimate, f: int) -> tuple:
    """A foot of the support polygon: (sole centre xy, yaw rounded to mrad)."""
    return est.feet[f][:2], round(yaw_of(est.feet_rot_rows[f]), 3)


def both_soles(est: Estimate) -> list:
    """The double-support polygon's feet."""
    return [sole(est, 0), sole(est, 1)]
