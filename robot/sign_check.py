"""The sign check's sequence: what ``hil check-signs`` asks the operator to do, one
motion at a time, and what the fake robot's gantry script (``sim_target.gantry_script``)
plays back in the same order. Both import it from here (sim_target may not import
hil), so the names, the order and the expected signs cannot drift apart.

A ``Motion`` is one thing the operator does (move a joint, press a foot, tilt the
robot); its ``checks`` are the table's rows it confirms: each names the channel that
must respond most (``channel``), its sign, and the channels the motion may move too
(``allowed``: a press under the toe loads Fz as well as My). Channels (``CHANNELS``):
the joint names (rad), ``ft_left.fx`` .. ``ft_right.mz`` (N, N*m, in the sensor's sole
frame), ``imu.rot_x`` .. ``imu.rot_z`` (the rotation from the motion's start, rad, in
the pelvis frame, from the quaternion), ``imu.gyro_x`` .. and ``imu.accel_x`` ...

Signs follow robot.types: a joint's positive direction is the right-hand rotation
about its axis; a foot wrench is the one the ground (here: the operator's hand)
exerts on the robot through the sole, so pressing up under a sole raises Fz and a
press at point p of the sole adds the torque p x f; the IMU reads the pelvis frame
(x forward, y left, z up), its accelerometer the specific force (+g up when still).

Standard library and numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot.types import JOINT_NAMES

GROUPS = ("joints", "ft", "imu")
FT_SIDES = ("ft_left", "ft_right")
FT_AXES = ("fx", "fy", "fz", "mx", "my", "mz")
IMU_CHANNELS = tuple(f"imu.{k}_{a}" for k in ("rot", "gyro", "accel") for a in "xyz")
FT_CHANNELS = tuple(f"{s}.{a}" for s in FT_SIDES for a in FT_AXES)
CHANNELS = JOINT_NAMES + FT_CHANNELS + IMU_CHANNELS
# the channels ``sim_target`` may emulate as wired with the wrong sign (gantry_miswire):
# a joint, an F/T axis, a gyro or accelerometer axis (a quaternion is one mounting,
# not an axis)
MISWIRABLE = JOINT_NAMES + FT_CHANNELS + tuple(c for c in IMU_CHANNELS if not c.startswith("imu.rot"))

# Detection thresholds: a channel "moved" when it left its baseline by this much; the
# prompts ask for twice as much, and the motion is over when every channel of the
# group is back within RETURN_FRACTION of it for RETURN_S.
THRESHOLD = {"joint": 0.05, "force": 20.0, "torque": 2.0, "rot": 0.05, "gyro": 0.1, "accel": 0.4}
UNIT = {"joint": "rad", "force": "N", "torque": "N*m", "rot": "rad", "gyro": "rad/s", "accel": "m/s^2"}
RETURN_FRACTION = 0.5
BASELINE_S = 0.05           # the baseline: the mean of this long before each motion
RETURN_S = 0.05             # back at rest for this long: the motion is over

# Where the presses go on the sole (m, sole frame, from the sole centre: the model's
# sole is 0.22 x 0.14 m, robot/hubo.xml) and how hard (N).
PRESS_N = 60.0
TOE_M = (0.09, 0.0, 0.0)
LEFT_EDGE_M = (0.0, 0.06, 0.0)
TILT_RAD = 0.1              # the IMU motions' tilt / turn


def kind(channel: str) -> str:
    """The unit class of a channel (a key of THRESHOLD)."""
    if channel in JOINT_NAMES:
        return "joint"
    if channel.startswith("ft_"):
        return "force" if channel.split(".")[1][0] == "f" else "torque"
    return channel.split(".")[1].split("_")[0]


def threshold(channel: str) -> float:
    return THRESHOLD[kind(channel)]


@dataclass(frozen=True)
class Check:
    row: str                      # the table's row (e.g. "l_knee", "ft_left.my", "imu.pitch.gyro")
    channel: str                  # must respond most among the motion's channels (less allowed)
    sign: int                     # +1 / -1: the sign of its peak
    allowed: tuple[str, ...] = ()


@dataclass(frozen=True)
class Motion:
    name: str                     # e.g. "l_knee", "ft_left.toe", "imu.nose_down"
    group: str                    # joints | ft | imu
    prompt: str                   # what to do (without the model-derived description)
    checks: tuple[Check, ...]
    # what the gantry script plays: a joint offset (rad), a press (force N, point m,
    # sole frame) on one sensor, or a body rotation (axis, rad)
    joint: str = ""
    amount: float = 0.0
    sensor: str = ""
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def channels(self) -> tuple[str, ...]:
        """Every channel the motion is watched on (the group's)."""
        return {"joints": JOINT_NAMES, "ft": FT_CHANNELS, "imu": IMU_CHANNELS}[self.group]


def _joint_motions() -> list[Motion]:
    amount = 2 * THRESHOLD["joint"]
    return [Motion(j, "joints", f"move {j} by hand in its positive direction by at least "
                   f"{amount:.2f} rad, then back", (Check(j, j, +1),), joint=j, amount=amount)
            for j in JOINT_NAMES]


def press_wrench(force, point) -> np.ndarray:
    """(fx, fy, fz, mx, my, mz) of ``force`` applied at ``point`` (sensor frame)."""
    f, p = np.asarray(force, float), np.asarray(point, float)
    return np.r_[f, np.cross(p, f)]


_PRESSES = (   # (name, prompt, force direction, point, checked axis)
    ("up", "press up under the sole centre", (0, 0, 1), (0, 0, 0), "fz"),
    ("forward", "push the foot forward (at the sole)", (1, 0, 0), (0, 0, 0), "fx"),
    ("left", "push the foot to the left (at the sole)", (0, 1, 0), (0, 0, 0), "fy"),
    ("toe", "press up under the toe", (0, 0, 1), TOE_M, "my"),
    ("left_edge", "press up under the left edge of the sole", (0, 0, 1), LEFT_EDGE_M, "mx"),
)


def _ft_motions() -> list[Motion]:
    out = []
    for side in FT_SIDES:
        own_torques = tuple(f"{side}.{a}" for a in ("mx", "my", "mz"))
        for name, text, d, point, axis in _PRESSES:
            force = tuple(PRESS_N * float(x) for x in d)
            w = press_wrench(force, point)
            sign = int(np.sign(w[FT_AXES.index(axis)]))
            # a force applied below/beside the sensor origin also makes torques; a
            # press off the centre also loads Fz
            allowed = own_torques if axis[0] == "f" else (f"{side}.fz",)
            allowed = tuple(c for c in allowed if c != f"{side}.{axis}")
            foot = "left" if side == "ft_left" else "right"
            out.append(Motion(f"{side}.{name}", "ft",
                              f"{foot} foot: {text} with about {PRESS_N:.0f} N, then let go",
                              (Check(f"{side}.{axis}", f"{side}.{axis}", sign, allowed),),
                              sensor=side, force=force, point=point))
    return out


_TILTS = (   # (name, prompt, body axis)
    ("nose_down", "tilt the robot nose down", (0, 1, 0)),
    ("left_up", "tilt the robot left side up", (1, 0, 0)),
    ("turn_left", "turn the robot to the left (about the vertical)", (0, 0, 1)),
)


def _imu_motions() -> list[Motion]:
    out = []
    g = np.array([0.0, 0.0, 9.81])
    for name, text, axis in _TILTS:
        a = np.asarray(axis, float)
        i = int(np.argmax(np.abs(a)))
        xyz = "xyz"[i]
        checks = [Check(f"imu.{name}.quat", f"imu.rot_{xyz}", +1),
                  Check(f"imu.{name}.gyro", f"imu.gyro_{xyz}", +1)]
        # the accelerometer's +g seen from a frame rotated by a small angle about a:
        # d(R^T g) = -a x g per radian
        dacc = -np.cross(a, g)
        if np.abs(dacc).max() > 1e-9:
            j = int(np.argmax(np.abs(dacc)))
            checks.append(Check(f"imu.{name}.accel", f"imu.accel_{'xyz'[j]}", int(np.sign(dacc[j]))))
        out.append(Motion(f"imu.{name}", "imu", f"{text} by at least {TILT_RAD:.2f} rad "
                          f"({np.degrees(TILT_RAD):.0f} deg), then back", tuple(checks),
                          axis=tuple(float(x) for x in a), amount=TILT_RAD))
    return out


SEQUENCE: tuple[Motion, ...] = tuple(_joint_motions() + _ft_motions() + _imu_motions())


def rows() -> tuple[str, ...]:
    return tuple(c.row for m in SEQUENCE for c in m.checks)


def select(groups: tuple[str, ...] = GROUPS, joints: tuple[str, ...] | None = None) -> tuple[Motion, ...]:
    """The motions of ``groups`` in sequence order (``joints``: only those joints)."""
    return tuple(m for m in SEQUENCE if m.group in groups
                 and (m.group != "joints" or joints is None or m.joint in joints))


# ------------------------------------------------------------------ quaternions
def quat_mul(a, b) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def quat_axis_angle(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, float)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * a / np.linalg.norm(a)]


def rotation_between(q0, q1) -> np.ndarray:
    """The rotation vector (rad, in q0's body frame) taking orientation q0 to q1 (wxyz)."""
    q0 = np.asarray(q0, float)
    d = quat_mul(np.r_[q0[0], -q0[1:]], np.asarray(q1, float))
    if d[0] < 0:
        d = -d
    s = np.linalg.norm(d[1:])
    if s < 1e-12:
        return 2 * d[1:]
    return 2 * np.arctan2(s, d[0]) * d[1:] / s
