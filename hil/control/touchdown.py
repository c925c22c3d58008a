"""Touchdown rules (beyond the paper): when a swing foot has landed, and how its command
joins where it landed.

Touchdown comes from the F/T normal force (the estimator's contact flags), not the clock:
  - `lands_on_contact`: a swing foot in contact, past half its single support, and low
    (commanded *or* measured: a foot that meets the ground early - a block, a body pitched
    forward after a push - is loaded while its command is still centimetres up; waiting
    for the command to come down would keep the stiff leg pressing it into the ground) has
    landed, unless it is `travelling`;
  - `travelling`: a swing foot meeting the ground on its way to a far retargeted landing
    point has not landed: it lifts again and travels on (a late lateral push: the foot
    touched down short and the re-swing caught the push) - unless the body is on it: the
    stance foot has lost contact, or the foot carries `landing_travel_load` of the weight
    on a mostly sagittal way (a body pitched forward after a push falls onto it; a command
    that went on forward dragged the planted leg and launched the robot);
  - `late_touchdown`: past the planned touchdown the step waits for the contact, tick by
    tick, for at most `max_late_touchdown`, then lands anyway;
  - `TouchdownBlend`: the landing foot's command joins its anchor smoothly instead of in
    one tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .estimator import Estimate
from .footsteps import Segment
from .params import ControllerParams

Vec3 = tuple[float, float, float]


def travelling(p: ControllerParams, seg: Segment, est: Estimate, foot_cmd) -> bool:
    """The swing foot of `seg`, commanded at `foot_cmd` (x, y, z, m), is still on its way
    to a landing point more than `landing_travel_m` away while the stance foot carries the
    body (see the module docstring). Never with `touchdown_travel_rule` off (ablation)."""
    if not p.touchdown_travel_rule:
        return False
    sw = seg.swing
    dx, dy = seg.target[0] - foot_cmd[0], seg.target[1] - foot_cmd[1]
    fz0, fz1 = max(0.0, est.fz[0]), max(0.0, est.fz[1])
    light = est.fz[sw] < p.landing_travel_load * (fz0 + fz1)
    return est.contact[seg.stance] and math.hypot(dx, dy) > p.landing_travel_m \
        and (light or abs(dy) > abs(dx))


def lands_on_contact(p: ControllerParams, seg: Segment, est: Estimate, foot_cmd, lift_z: float,
                     elapsed: float) -> bool:
    """The swing foot of `seg` has landed: in contact, `elapsed` (s since the step's
    start) past half the single support, lower than half the clearance height above its
    lift-off height `lift_z` (m), commanded or measured, and not `travelling`."""
    sw = seg.swing
    low = min(foot_cmd[2], est.feet[sw][2]) < lift_z + 0.5 * p.swing_height
    return bool(est.contact[sw] and elapsed > 0.5 * seg.ssp_time and low
                and not travelling(p, seg, est, foot_cmd))


def late_touchdown(late: float, dt: float, max_late: float) -> tuple[float, bool]:
    """One more tick `dt` (s) of waiting for a touchdown `late` s past the plan: (the wait
    so far, whether the step lands now because it has waited `max_late`)."""
    late += dt
    return late, late >= max_late


@dataclass
class TouchdownBlend:
    """The landing foot's command joining its anchor (where it landed) after touchdown.

    At touchdown the swing command is wherever the trajectory was (centimetres from the
    anchor after an early or pushed landing: still above the ground, behind or beside the
    point). Switching it to the anchor in one tick would extend or shift the stiff, loaded
    leg by that much in one tick and kick the body. The offset command - anchor fades out
    with a half-cosine (continuous in value and rate at both ends): horizontally over
    `duration`, vertically over at least that and slowly enough that the loaded leg
    extends at no more than about `vz` (a foot that met the ground early otherwise still
    pushed the body off the ground)."""

    foot: int       # LEFT / RIGHT: the landing foot
    t0: float       # s, robot time of the touchdown
    offset: Vec3    # m, world: what the IK was given for that foot minus its anchor, at t0

    @staticmethod
    def at_touchdown(foot: int, t: float, cmd, lift: float, anchor) -> "TouchdownBlend":
        """From what the IK was given (the swing command `cmd` and its roll lift `lift`):
        neither jumps at touchdown."""
        return TouchdownBlend(foot, t, (cmd[0] - anchor[0], cmd[1] - anchor[1], cmd[2] + lift - anchor[2]))

    def apply(self, t: float, fc: list, duration: float, vz: float) -> list | None:
        """The feet commands `fc` (per foot, x y z) with the landing foot's offset faded
        to time `t`; None once the blend has ended (the anchors are the commands)."""
        off, T = self.offset, duration
        Tz = max(T, abs(off[2]) / vz) if vz > 0 else T
        tau = t - self.t0
        if tau >= max(T, Tz):
            return None
        w = 0.5 * (1.0 + math.cos(math.pi * min(tau, T) / T))
        wz = 0.5 * (1.0 + math.cos(math.pi * min(tau, Tz) / Tz))
        fc = list(fc)
        a = fc[self.foot]
        fc[self.foot] = (a[0] + w * off[0], a[1] + w * off[1], a[2] + wz * off[2])
        return fc
