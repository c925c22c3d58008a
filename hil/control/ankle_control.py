"""The ankle joints' commands: the ZMP distributor's torques (eq. 10-12) on the support
feet, the swing foot held flat, and landing orientation control (IV-A).

The ankles are torque controlled (kp = kd = 0 from the servo gains): the world torque a
support foot gets from the distributor (eq. 11) is expressed in its frame (eq. 12),
clamped so that the foot's own CoP stays on its (margin-shrunk) sole, turned into pitch
and roll joint torques and clamped to the servo's torque limits. Two exceptions:
  - the swing foot is held flat in the world (IMU x kinematics), not relative to the
    shank: the body tilts about the torque-controlled stance ankle; a soft position servo
    (`swing_ankle_kp/kd`) targets the joint angles that cancel the sole's measured tilt,
    with the IK's ankle rate as damping reference (the rate that keeps the sole flat while
    the leg swings: a zero reference would brake the ankle against the leg's motion and
    tip the sole);
  - landing orientation control (`LandingOrientationControl`) on a tilted support sole.
"""
from __future__ import annotations

from robot.types import JOINT_NAMES, JointCommands, SensorData

from .estimator import Estimate
from .frames import tilt_of
from .params import ControllerParams
from .zmp_distributor import ankle_joint_torques, limit_to_sole, to_foot_frame

_IDX = {n: i for i, n in enumerate(JOINT_NAMES)}
ANKLE_JOINTS = ((_IDX["l_ankle_pitch"], _IDX["l_ankle_roll"]), (_IDX["r_ankle_pitch"], _IDX["r_ankle_roll"]))

Range = tuple[float, float]


def sole_cop_ranges(p: ControllerParams) -> tuple[Range, Range]:
    """(x, y) ranges (m, foot frame, about the ankle) of a foot's CoP: its sole shrunk by
    `polygon_margin` on every side."""
    hl, hw = p.sole.length / 2 - p.polygon_margin, p.sole.width / 2 - p.polygon_margin
    return (p.sole.offset_x - hl, p.sole.offset_x + hl), (-hw, hw)


def ankles_and_forces(est: Estimate, s: SensorData, feet_rot, offset_x: float, ankle_height: float
                      ) -> tuple[list, list]:
    """Per foot: the ankle's world position (the sole centre moved back by the sole's
    `offset_x` and up by `ankle_height`, in the sole's frame; `feet_rot` as nested lists)
    and the measured F/T force in the world (eq. 10's p and F)."""
    ox, ah = offset_x, ankle_height
    ankles, F = [], []
    for f in (0, 1):
        R = feet_rot[f]
        c = est.feet[f]
        ankles.append((c[0] - R[0][0] * ox + R[0][2] * ah,
                       c[1] - R[1][0] * ox + R[1][2] * ah,
                       c[2] - R[2][0] * ox + R[2][2] * ah))
        wr = s.ft_left if f == 0 else s.ft_right
        F.append(tuple(est.feet_rot[f].dot(wr.force).tolist()))     # .dot: `@` without its overhead
    return ankles, F


class LandingOrientationControl:
    """Landing orientation control (IV-A): a sole that is not flat (an edge, a block, a
    heel strike) touches only along a line; its CoP is kept near that line across it
    (`landing_cop_range`; along it the sole still supports: a sole rolled on a block's
    edge keeps its heel-to-toe range) and the sole is pulled gently towards flat in the
    world (`landing_ankle_kp/kd`), so the compliant ankle lets it settle instead of
    rolling it over its edge."""

    def __init__(self, p: ControllerParams):
        self.tilt = p.landing_tilt              # rad, a sole tilted more than this is "not flat"
        r, ox = p.landing_cop_range, p.sole.offset_x
        self.pitched_x = (ox - r, ox + r)       # m, CoP range along x of a pitched sole
        self.rolled_y = (-r, r)                 # m, ... along y of a rolled sole
        self.sole_x, self.sole_y = sole_cop_ranges(p)

    def cop_ranges(self, roll: float, pitch: float) -> tuple[Range, Range] | None:
        """The (x, y) CoP ranges of a support sole tilted by (`roll`, `pitch`) (rad, in the
        world); None when it is flat (the whole sole)."""
        pitched, rolled = abs(pitch) > self.tilt, abs(roll) > self.tilt
        if not (pitched or rolled):
            return None
        return (self.pitched_x if pitched else self.sole_x), (self.rolled_y if rolled else self.sole_y)


class AnkleControl:
    def __init__(self, p: ControllerParams):
        self.servo = p.servo
        self.limit = (p.servo.ankle_pitch_limit, p.servo.ankle_roll_limit)    # N*m
        self.landing = LandingOrientationControl(p)

    def command(self, cmd: JointCommands, s: SensorData, feet_rot, tau_w, F, swing: int) -> list[float]:
        """Write both ankles' commands into `cmd` (its hips and knees already set, the
        ankles' q_des / qd_des from the IK). `feet_rot`: the soles' world rotations
        (nested lists), `tau_w`: the distributor's world torques, `F`: the measured world
        forces per foot, `swing`: the swing foot (-1 in double support). Returns the
        torques (pitch, roll) x (left, right), N*m, 0 for the swing foot."""
        ankle_tau = [0.0] * 4
        for f in (0, 1):
            ip, ir = ANKLE_JOINTS[f]
            roll_w, pitch_w = tilt_of(feet_rot[f])
            if f == swing:
                self._hold_flat(cmd, s, ip, ir, roll_w, pitch_w, self.servo.swing_ankle_kp, self.servo.swing_ankle_kd)
                continue
            tf = to_foot_frame(tau_w[f], feet_rot[f])
            ranges = self.landing.cop_ranges(roll_w, pitch_w)
            if ranges is not None:
                tf = limit_to_sole(tf, F[f][2], ranges[0], ranges[1])
                self._hold_flat(cmd, s, ip, ir, roll_w, pitch_w, self.servo.landing_ankle_kp,
                                self.servo.landing_ankle_kd)
            else:
                tf = limit_to_sole(tf, F[f][2], self.landing.sole_x, self.landing.sole_y)
            tp, tr = ankle_joint_torques(tf, float(s.q[ir]))
            tp = min(self.limit[0], max(-self.limit[0], tp))
            tr = min(self.limit[1], max(-self.limit[1], tr))
            cmd.tau_ff[ip], cmd.tau_ff[ir] = tp, tr
            cmd.qd_des[ip] = cmd.qd_des[ir] = 0.0
            ankle_tau[2 * f], ankle_tau[2 * f + 1] = tp, tr
        return ankle_tau

    @staticmethod
    def _hold_flat(cmd: JointCommands, s: SensorData, ip: int, ir: int, roll_w: float, pitch_w: float,
                   kp: float, kd: float) -> None:
        """A soft servo of the ankle (pitch joint `ip`, roll joint `ir`) towards the joint
        angles that make its sole flat in the world."""
        cmd.kp[ip] = cmd.kp[ir] = kp
        cmd.kd[ip] = cmd.kd[ir] = kd
        cmd.q_des[ip] = float(s.q[ip]) - pitch_w
        cmd.q_des[ir] = float(s.q[ir]) - roll_w
