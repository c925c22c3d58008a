"""Detection and judging of ``hil check-signs`` (plain data: testable on synthetic
samples).

``observe`` turns one ``SensorData`` into the channel vector of
``robot.sign_check.CHANNELS``. A ``Follower`` watches one motion, event-based: it
records a baseline (the mean of BASELINE_S), waits until some channel of the motion's
group leaves it by more than its threshold (or the timeout passes: no motion), follows
the motion, keeping the signed peak of every channel, until every channel of the
group is back near the baseline for RETURN_S (the peak of a channel is that of its
first excursion past its threshold: a rate swings both ways). ``judge`` then makes one table row per
check of the motion: the channel that moved most (each scaled by its threshold;
the IMU's compared with their own kind) must be the prompted one, and its peak must
have the expected sign.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot import sign_check as sc
from robot.types import JOINT_NAMES, SensorData

INDEX = {c: i for i, c in enumerate(sc.CHANNELS)}
SCALE = np.array([sc.threshold(c) for c in sc.CHANNELS])
_ROT = slice(INDEX["imu.rot_x"], INDEX["imu.rot_z"] + 1)


def observe(s: SensorData, quat_ref) -> np.ndarray:
    """The channels of ``s`` in ``CHANNELS`` order (the rotation from ``quat_ref``)."""
    return np.concatenate([np.asarray(s.q, float), s.ft_left.force, s.ft_left.torque,
                           s.ft_right.force, s.ft_right.torque,
                           sc.rotation_between(quat_ref, s.imu.quat_wxyz), s.imu.gyro, s.imu.accel])


@dataclass
class Record:
    """What was seen of one motion."""

    motion: sc.Motion
    baseline: np.ndarray | None = None
    peak: np.ndarray = field(default_factory=lambda: np.zeros(len(sc.CHANNELS)))  # signed, from the baseline
    moved: bool = False
    returned: bool = False
    ticks: int = 0                  # from the end of the baseline to the end


class Follower:
    """Feed it one sample per tick (``feed``) until it says the motion is over."""

    def __init__(self, motion: sc.Motion, rate_hz: float, timeout_s: float):
        self.rec = Record(motion)
        self.mask = np.array([c in motion.channels for c in sc.CHANNELS])
        self.n_base = max(1, round(sc.BASELINE_S * rate_hz))
        self.n_return = max(1, round(sc.RETURN_S * rate_hz))
        self.n_timeout = max(1, round(timeout_s * rate_hz))
        self._base: list[np.ndarray] = []
        self.quat_ref = None
        self._rest = 0

    @property
    def waiting(self) -> bool:
        """The baseline is taken and no motion seen yet (the prompt is due)."""
        return self.rec.baseline is not None and not self.rec.moved

    def feed(self, s: SensorData) -> bool:
        """True when the motion is over (returned, or the timeout passed)."""
        r = self.rec
        if self.quat_ref is None:
            self.quat_ref = np.asarray(s.imu.quat_wxyz, float).copy()
        x = observe(s, self.quat_ref)
        if r.baseline is None:
            self._base.append(x)
            if len(self._base) >= self.n_base:
                r.baseline = np.mean(self._base, axis=0)
            return False
        r.ticks += 1
        dev = np.where(self.mask, x - r.baseline, 0.0)
        scaled = np.abs(dev) / SCALE
        if not r.moved:
            if scaled.max() > 1.0:
                r.moved = True
            else:
                return r.ticks >= self.n_timeout
        # the signed peak of the first excursion past the threshold: a rate (the gyro)
        # swings both ways on the way out and back, and the way out is the sign
        locked = np.abs(r.peak) > SCALE
        bigger = (np.abs(dev) > np.abs(r.peak)) & (~locked | (np.sign(dev) == np.sign(r.peak)))
        r.peak = np.where(bigger, dev, r.peak)
        self._rest = self._rest + 1 if scaled.max() < sc.RETURN_FRACTION else 0
        if self._rest >= self.n_return:
            r.returned = True
            return True
        return r.ticks >= 2 * self.n_timeout


def competitors(motion: sc.Motion, check: sc.Check) -> tuple[str, ...]:
    """The channels the prompted one must beat: the group's but the allowed ones (the
    IMU's: the same kind, as a tilt moves quaternion, gyro and accelerometer alike)."""
    if motion.group == "imu":
        k = sc.kind(check.channel)
        return tuple(c for c in motion.channels if sc.kind(c) == k)
    return tuple(c for c in motion.channels if c not in check.allowed)


def _device(channel: str) -> str:
    return channel if channel in JOINT_NAMES else channel.split(".")[0]


def _fix_swapped(motion: sc.Motion, want: str, got: str) -> str:
    if motion.group == "joints":
        return (f"the node map: {got} answered for {want}; check the node ids of {want} and "
                f"{got} in the bus config (hil device list) against the drivers and the wiring")
    if motion.group == "ft":
        if _device(want) != _device(got):
            return (f"the F/T sensors are swapped ({_device(got)} answered for {_device(want)}): "
                    "their node ids in the bus config or their cables")
        return (f"{_device(want)}'s axes are not the sole frame's (robot/hubo.xml: x forward, "
                "y left, z up): rotate the sensor's mounting or set its board's axis mapping")
    return ("the IMU's axes are not the pelvis frame's (x forward, y left, z up): fix its "
            "mounting or its board's axis mapping")


def _fix_inverted(motion: sc.Motion, channel: str) -> str:
    if motion.group == "joints":
        return (f"reverse {channel}'s direction on its motor driver (the board's direction "
                "setting) or fix the encoder's mounting; the project has no per-joint sign "
                "in its config")
    if motion.group == "ft":
        return (f"{channel} reads inverted: fix the sensor's mounting (its frame must be the "
                "sole frame of robot/hubo.xml) or its board's axis setting; the project has "
                "no per-axis sign in its config")
    return (f"{channel} reads inverted: fix the IMU's mounting (its frame must be the pelvis "
            "frame) or its board's axis setting; the project has no IMU sign in its config")


def row(motion: sc.Motion, check: sc.Check, rec: Record, timeout_s: float) -> dict:
    """One row of the table: the check's verdict and, on FAIL, the fix."""
    unit = sc.UNIT[sc.kind(check.channel)]
    out = {"row": check.row, "motion": motion.name,
           "expected": f"{check.channel} {'+' if check.sign > 0 else '-'}",
           "unit": unit, "peak": None, "top": None, "result": "FAIL", "fix": ""}
    if not rec.moved:
        out["fix"] = (f"no motion seen in {timeout_s:g} s: move it further (twice the threshold, "
                      f"{sc.threshold(check.channel):g} {unit}) or check that "
                      f"{_device(check.channel)} answers (hil device query "
                      f"{_device(check.channel)})")
        out["seen"] = "no motion seen"
        return out
    peak = float(rec.peak[INDEX[check.channel]])
    comp = competitors(motion, check)
    top = max(comp, key=lambda c: abs(rec.peak[INDEX[c]]) / SCALE[INDEX[c]])
    out.update(peak=peak, top=top, seen=f"{peak:+.3f} {unit}")
    if top != check.channel:
        tpeak = float(rec.peak[INDEX[top]])
        out["seen"] = f"{top} {tpeak:+.3f} {sc.UNIT[sc.kind(top)]}"
        out["fix"] = f"moved {check.channel} but {top} responded: " + _fix_swapped(motion, check.channel, top)
    elif abs(peak) < sc.threshold(check.channel):
        out["fix"] = (f"{check.channel} moved only {abs(peak):.3f} {unit} (threshold "
                      f"{sc.threshold(check.channel):g}): repeat with a larger motion")
    elif np.sign(peak) != check.sign:
        out["fix"] = "sign inverted: " + _fix_inverted(motion, check.channel)
    else:
        out["result"] = "PASS"
    return out


def judge(rec: Record, timeout_s: float) -> list[dict]:
    return [row(rec.motion, c, rec, timeout_s) for c in rec.motion.checks]
