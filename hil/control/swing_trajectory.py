"""Swing-foot trajectory: lift, travel, land; retargetable in flight.

Every tick the horizontal motion is re-planned as a quintic from the current commanded
position, velocity and acceleration to the (possibly adjusted) landing point with zero
velocity and acceleration at the (possibly adjusted) touchdown time, so retargeting never
jumps the velocity. The vertical motion rises to the clearance height and, in the last
`descent_fraction` of the swing, descends to `landing_depth` below the expected ground
(so a late touchdown keeps reaching down) — unless the landing point was retargeted by more
than `far_m` (`retargeted`, m) and the foot is still more than `far_m` away, when it stays up until `min_descent_s` before
touchdown; after the planned touchdown time it keeps descending slowly until contact. Within `freeze_s` of touchdown the plan is not changed.
A foot retargeted that far also ends its horizontal motion `arrive_lead_s` before touchdown
and sets down over the landing point: sweeping into it at touchdown, any early contact (a
body rolled by the push lowers the foot) landed it short of the catching step.
"""
from __future__ import annotations


def _quintic(p0: float, v0: float, a0: float, p1: float, T: float) -> tuple[float, ...]:
    """Coefficients c0..c5 of the quintic from (p0, v0, a0) to (p1, 0, 0) in time T."""
    T2, T3 = T * T, T * T * T
    d = p1 - p0
    c3 = (20 * d - (12 * v0) * T - (3 * a0) * T2) / (2 * T3)
    c4 = (-30 * d + (16 * v0) * T + (3 * a0) * T2) / (2 * T3 * T)
    c5 = (12 * d - (6 * v0) * T - a0 * T2) / (2 * T3 * T2)
    return (p0, v0, a0 / 2, c3, c4, c5)


def _eval(c: tuple[float, ...], t: float) -> tuple[float, float, float]:
    p = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    v = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
    a = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
    return p, v, a


class SwingTrajectory:
    def __init__(self, height: float, landing_depth: float = 0.01, descent_fraction: float = 0.45,
                 freeze_s: float = 0.02, late_descent_speed: float = 0.1, min_plan_time: float = 0.03,
                 far_m: float = 0.06, min_descent_s: float = 0.15, lift_s: float = 0.0, arrive_lead_s: float = 0.0):
        self.height, self.depth, self.frac = height, landing_depth, descent_fraction
        self.lead = arrive_lead_s
        self.far, self.min_descent = far_m, min_descent_s
        self.min_up = 0.08      # s, shortest horizon of the rise to the clearance height
        self.lift = lift_s
        self.freeze, self.late_speed, self.min_T = freeze_s, late_descent_speed, min_plan_time
        self.state = [[0.0, 0.0, 0.0] for _ in range(3)]  # per axis (p, v, a)
        self.t = 0.0
        self.duration = 0.0
        self.lift_z = 0.0
        self._coef = None
        self._t0 = 0.0
        self._T_xy = self._z_until = 0.0

    def start(self, t: float, pos: tuple[float, float, float], duration: float) -> None:
        self.state = [[pos[i], 0.0, 0.0] for i in range(3)]
        self.t, self.duration, self.lift_z = t, duration, pos[2]
        self._coef = None
        self._t0 = t
        self._T_xy = self._z_until = duration

    def update(self, t: float, target: tuple[float, float], ground_z: float, t_touchdown: float,
               dt: float, retargeted: float = 0.0, late: bool = False) -> tuple[float, float, float]:
        """Advance to time t + dt; returns the commanded foot position. ``late``: the
        planned touchdown has passed without contact (the caller holds the timeline, so
        ``t_touchdown`` stays just ahead of ``t``): reach down until contact."""
        rem = t_touchdown - t
        st = self.state
        if late or rem <= 0.0:
            # late touchdown: hold x, y and keep reaching down slowly
            for i in (0, 1):
                st[i] = [st[i][0], 0.0, 0.0]
            z = max(st[2][0] - self.late_speed * dt, ground_z - 0.06)
            st[2] = [z, -self.late_speed, 0.0]
            return (st[0][0], st[1][0], z)
        T = max(rem, self.min_T)
        T_xy = T
        if rem > self.freeze or self._coef is None:
            if t - self.t < self.lift:
                # the foot first rises clear of the ground (and of an obstacle's edge in
                # front of its toe) before it travels
                coef = [(st[0][0], 0.0, 0.0, 0.0, 0.0, 0.0), (st[1][0], 0.0, 0.0, 0.0, 0.0, 0.0)]
                T_xy = self.min_T
            else:
                if retargeted > self.far and rem > self.freeze + self.lead:
                    T_xy = max(T - self.lead, self.min_T)
                coef = [_quintic(st[0][0], st[0][1], st[0][2], target[0], T_xy),
                        _quintic(st[1][0], st[1][1], st[1][2], target[1], T_xy)]
            descent = self.frac * self.duration
            z_top = max(self.lift_z, ground_z) + self.height
            far = retargeted > self.far and abs(target[0] - st[0][0]) + abs(target[1] - st[1][0]) > self.far
            if rem > descent or (far and rem > self.min_descent):
                # stay up while the foot is still far from a (re)targeted landing point
                # (horizon: to the start of the descent; while held up for a far target,
                # to `min_descent` before touchdown, never shorter than `min_up`: a horizon
                # of a few ms re-planned every tick would fling the foot up)
                up = rem - descent if rem > descent else rem - self.min_descent
                up = max(up, self.min_up)
                coef.append(_quintic(st[2][0], st[2][1], st[2][2], z_top, up))
                self._z_until = up
            else:
                coef.append(_quintic(st[2][0], st[2][1], st[2][2], ground_z - self.depth, T))
                self._z_until = T
            self._coef, self._t0, self._T_xy = coef, t, T_xy
        tau = t + dt - self._t0
        out = []
        for i in range(3):
            c = self._coef[i]
            Tend = self._z_until if i == 2 else self._T_xy
            p, v, a = _eval(c, min(tau, Tend)) if tau < Tend else (_eval(c, Tend)[0], 0.0, 0.0)
            st[i] = [p, v, a]
            out.append(p)
        return (out[0], out[1], out[2])
