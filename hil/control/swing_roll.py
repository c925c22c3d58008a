"""Swing-foot clearance under body roll.

The IK (kinematics.py) places both feet for an upright pelvis and the joints hold that
shape, except the stance ankle: it is torque-controlled (ZMP distributor, eq. 10-12), so
a lateral push rolls the whole body about it and the swing leg turns with the body. A
roll phi towards the swing side lowers the swing foot by about sin(phi) times its lateral
distance d from the stance foot (6 deg x 0.3 m = 3 cm): after an outward push the foot
met the ground short of its retargeted landing point (eq. 13-15).

`swing_lift` is the height the swing foot's IK target is raised by to cancel that drop.
It is restricted in three ways:
  - roll only: correcting the full tilt (pitch too) made forward pushes with sensor
    noise fall;
  - upwards only (clearance): a roll away from the swing foot raises it anyway; the
    target is never put lower than the trajectory plans, so a correction can never
    drive the foot into the ground early;
  - only the roll beyond `deadband`, set above the roll of walking in place (with sensor
    noise), so there the correction never acts.
The roll comes from `RollFilter`, not from the raw IMU sample: the sample's noise times
the lever, differentiated into the joints' velocity reference every tick, shook the
swing foot and faked touchdowns.
(The measurements behind these choices: docs/RESULTS.md, "swing roll".)
"""
from __future__ import annotations

import math

from .frames import yaw_of


class RollFilter:
    """Complementary filter of the pelvis roll: the gyro's roll rate carries the fast
    part (a push rolls the body within 0.1 s), the IMU orientation sample the slow part
    (no drift), blended with time constant `tau`:

        phi <- phi + rate dt,   phi <- phi + (dt / tau) (phi_imu - phi)
    """

    def __init__(self, tau: float, dt: float):
        if not (tau > 0.0 and dt > 0.0):
            raise ValueError(f"roll filter: tau and dt must be > 0, got tau={tau}, dt={dt}")
        self.k = min(1.0, dt / tau)
        self.dt = dt
        self.roll: float | None = None     # rad, None until the first sample

    def reset(self) -> None:
        """Forget the roll: the next sample initialises it."""
        self.roll = None

    def update(self, roll_imu: float, roll_rate: float) -> float:
        if self.roll is None:
            self.roll = float(roll_imu)
            return self.roll
        r = self.roll + float(roll_rate) * self.dt
        self.roll = r + self.k * (float(roll_imu) - r)
        return self.roll


def swing_lift(roll: float, yaw: float, swing_xy, stance_xy, deadband: float) -> float:
    """Height (m, >= 0) that cancels the swing foot's drop for a body `roll` (rad,
    positive = the right side down) about the stance foot: the part of the roll beyond
    `deadband` towards the swing side, times the swing foot's lateral distance from the
    stance foot in the heading frame (`yaw`)."""
    lateral = -math.sin(yaw) * (swing_xy[0] - stance_xy[0]) + math.cos(yaw) * (swing_xy[1] - stance_xy[1])
    excess = math.copysign(max(0.0, abs(roll) - deadband), roll)
    return max(0.0, -math.sin(excess) * lateral)


def ramped_swing_lift(roll: float, stance_rot, swing_xy, stance_xy, deadband: float, since_liftoff: float,
                      ramp_s: float) -> float:
    """`swing_lift` about the stance foot (rotation `stance_rot`, heading from it), faded
    in with a half-cosine over `ramp_s` (s) after lift-off (`since_liftoff`, s): in double
    support the feet stand where they are, and a body still rolled from a push would
    otherwise jerk the lifting leg by centimetres."""
    lift = swing_lift(roll, yaw_of(stance_rot), swing_xy, stance_xy, deadband)
    if since_liftoff < ramp_s:
        lift *= 0.5 * (1.0 - math.cos(math.pi * since_liftoff / ramp_s))
    return lift
