"""ZMP distributor, eq. 10-12: ankle torques that realise the projected cZMP.

eq. 10  tau_total = -(p_R - P) x F_R - (p_L - P) x F_L      (ground-reaction torques
        about the ankles that put the combined CoP at P, for the measured forces)
eq. 11  tau_R = alpha tau_total, tau_L = (1 - alpha) tau_total, alpha = l / L from the
        projection of P onto the line between the feet (alpha = 1 on the right foot)
eq. 12  each torque expressed in its foot frame.
In single support alpha is 0 or 1: the cZMP maps one to one to the stance ankle.
The ankle joints then apply the opposite of that ground-reaction torque to the sole.
"""
from __future__ import annotations

import math

Vec3 = tuple[float, float, float]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def distribution_ratio(P: tuple[float, float], p_l: Vec3, p_r: Vec3) -> float:
    """alpha of eq. 11: relative position of P projected on the segment L -> R."""
    dx, dy = p_r[0] - p_l[0], p_r[1] - p_l[1]
    L2 = dx * dx + dy * dy
    if L2 < 1e-12:
        return 0.5
    a = ((P[0] - p_l[0]) * dx + (P[1] - p_l[1]) * dy) / L2
    return min(1.0, max(0.0, a))


def total_torque(P: Vec3, p_l: Vec3, F_l: Vec3, p_r: Vec3, F_r: Vec3) -> Vec3:
    """Eq. 10."""
    dl = (P[0] - p_l[0], P[1] - p_l[1], P[2] - p_l[2])
    dr = (P[0] - p_r[0], P[1] - p_r[1], P[2] - p_r[2])
    tl, tr = cross(dl, F_l), cross(dr, F_r)
    return (tl[0] + tr[0], tl[1] + tr[1], tl[2] + tr[2])


def distribute(P: Vec3, p_l: Vec3, F_l: Vec3, p_r: Vec3, F_r: Vec3, alpha: float) -> tuple[Vec3, Vec3]:
    """Eq. 10-11: (tau_L, tau_R) in the world frame."""
    t = total_torque(P, p_l, F_l, p_r, F_r)
    return ((1 - alpha) * t[0], (1 - alpha) * t[1], (1 - alpha) * t[2]), (alpha * t[0], alpha * t[1], alpha * t[2])


def to_foot_frame(tau: Vec3, R) -> Vec3:
    """Eq. 12: R is the foot's rotation (3x3, foot -> world, nested sequences)."""
    return (R[0][0] * tau[0] + R[1][0] * tau[1] + R[2][0] * tau[2],
            R[0][1] * tau[0] + R[1][1] * tau[1] + R[2][1] * tau[2],
            R[0][2] * tau[0] + R[1][2] * tau[1] + R[2][2] * tau[2])


def limit_to_sole(tau_f: Vec3, fz: float, sole_x: tuple[float, float], sole_y: tuple[float, float]) -> Vec3:
    """Clamp a foot-frame ground-reaction torque about the ankle so that the foot's
    own CoP (x = -tau_y / F_z, y = tau_x / F_z, relative to the ankle) stays on the sole."""
    if fz <= 1.0:
        return (0.0, 0.0, 0.0)
    cx = min(sole_x[1], max(sole_x[0], -tau_f[1] / fz))
    cy = min(sole_y[1], max(sole_y[0], tau_f[0] / fz))
    return (cy * fz, -cx * fz, tau_f[2])


def ankle_joint_torques(tau_f: Vec3, roll_angle: float) -> tuple[float, float]:
    """(pitch, roll) joint torques applying the opposite of the foot-frame ground torque
    to the sole. The roll axis is the sole's x axis; the pitch axis in the sole frame is
    R_x(roll)^T e_y = (0, cos r, -sin r)."""
    pitch = -(tau_f[1] * math.cos(roll_angle) - tau_f[2] * math.sin(roll_angle))
    roll = -tau_f[0]
    return pitch, roll
