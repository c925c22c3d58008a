"""Swing-foot clearance under body roll.

The IK (kinematics.py) places both feet for an upright pelvis and the joints hold that
shape, except the stance ankle: it is torque-controlled (ZMP distributor, eq. 10-12), so
a lateral push rolls the whole body about it and the swing leg turns with the body. A
roll phi towards the swing side lowers the swing foot by about sin(phi) times its lateral
distance d from the stance foot (6 deg x 0.3 m = 3 cm). After a 40 Ns outward push at
mid single support the foot met the ground 9 cm short of its retargeted landing point
(eq. 13-15) and the robot fell sideways.

`swing_lift` is the height the swing foot's IK target is raised by to cancel that drop.
It is restricted in three ways:
  - roll only: an earlier version that corrected the full tilt (pitch too, in x, y and
    z, without a deadband) made 30 Ns forward pushes fall with sensor noise (0/10);
  - upwards only (clearance): a roll away from the swing foot raises it anyway; the
    target is never put lower than the trajectory plans, so a correction can never
    drive the foot into the ground early (a choice: lowering it as well measured the
    same on 30 inward pushes, 30/30);
  - only the roll beyond `deadband`: walking in place rolls the body by 0.017 rad at
    most (with sensor noise), so there the correction never acts; on 2-cm blocks
    (rolls up to ~0.04 rad) it acts by millimetres.
The roll comes from `RollFilter`, not from the raw IMU sample: 2 mrad of sample noise
times 0.3 m, differentiated into the joints' velocity reference every 2 ms, shook the
swing foot (+-150 N on its F/T sensor) and faked touchdowns.
"""
from __future__ import annotations

import math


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
        self.roll: float | None = None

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
