"""Landing position adjustor (IV-B, eq. 13-15) and step time adjustor (IV-C, eq. 16-19).

eq. 13  xi_eos = e^{omega dT} xi + (1 - e^{omega dT}) P_cZMP
eq. 14  d xi_eos = (1 - e^{omega dT}) dP_cZMP
eq. 17  d xi_eos = (xi - P^proj) omega e^{omega dT} d(dT) + (1 - e^{omega dT}) dP_cZMP
eq. 18  d(dT) from eq. 17 with d xi_eos = 0 (no position change)

The functions below are the paper's partial derivatives. The adjustor that runs on the
robot (`StepAdjustor.solve`) solves eq. 13 itself instead of integrating the
derivatives (eq. 15, 19): while the cZMP is projected it asks "with the ZMP held at the
projected cZMP, where does the CP end this step?" and answers with
  1. the step time first (IV-D: the paper gives priority to keeping the position),
     the remaining time dT' minimising |xi_eos(dT') - xi_eos_plan| within the
     minimum-step-time and maximum-delay limits (the rule that a step whose remaining
     time is below the minimum cannot be shortened included);
  2. the landing position for what time could not absorb:
     Delta xi_eos = xi_eos(dT') - xi_eos_plan, clamped to the foot's kinematic range
     (with the no-leg-crossing limit).
Deviation from the paper, and why: eq. 15/19 integrate first-order increments with an
unstated time scale; their sum drifts from eq. 13 for the large projections of a strong
push, while the exact solve is the quantity the increments approximate (and reduces to
eq. 14/18 for small dP, which the tests check). The results are held while the cZMP
is inside the polygon (dP = 0 => no further change, as the integrals), reset at step start,
and frozen `freeze_s` before touchdown.
`adjust.position_first` (an ablation of that priority, `hil bench ablation`) swaps 1 and 2:
the landing position at the planned time first, the step time for what the clamp left.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

Point = tuple[float, float]


def xi_eos_from(xi: Point, P: Point, w: float, dT: float) -> Point:
    """Eq. 13."""
    e = math.exp(w * dT)
    return (e * xi[0] + (1 - e) * P[0], e * xi[1] + (1 - e) * P[1])


def d_xi_eos_position(dP: Point, w: float, dT: float) -> Point:
    """Eq. 14."""
    g = 1 - math.exp(w * dT)
    return (g * dP[0], g * dP[1])


def d_xi_eos_time(xi: Point, P: Point, w: float, dT: float, d_dT: float) -> Point:
    """First term of eq. 17: d xi_eos / d(dT) * d(dT)."""
    g = w * math.exp(w * dT) * d_dT
    return ((xi[0] - P[0]) * g, (xi[1] - P[1]) * g)


def d_dT_for(xi: Point, P: Point, dP: Point, w: float, dT: float) -> float:
    """Eq. 18: the change of dT that keeps xi_eos (eq. 17 = 0) for a projection dP."""
    e = math.exp(w * dT)
    a = (xi[0] - P[0], xi[1] - P[1])
    n2 = a[0] * a[0] + a[1] * a[1]
    if n2 < 1e-12:
        return 0.0
    return -(1 - e) / (w * e) * (a[0] * dP[0] + a[1] * dP[1]) / n2


@dataclass(frozen=True)
class AdjustorLimits:
    min_step_time: float = 0.4        # s, single + double support of one step
    min_remaining: float = 0.18       # s, swing time a step needs to land anywhere
    max_delay: float = 0.3            # s, longest lengthening of a step
    max_step_length: float = 0.35     # m, |landing x - stance x|
    min_step_width: float = 0.16      # m, |landing y - stance y| (no leg crossing)
    max_step_width: float = 0.45      # m
    deadband: float = 0.02            # m, |dP_cZMP| below which nothing changes
    cp_error_threshold: float = 0.05  # m, |xi_m - xi_ref| below which nothing changes
    freeze_s: float = 0.02            # s before touchdown
    swing_speed: float = 1.0          # m/s, mean horizontal speed the swing foot can still make
    divergent_only: bool = True       # act only on a projection against the CP's divergence
    position_first: bool = False      # ablation: landing position first, step time for the rest


@dataclass
class Adjustment:
    delta_t: float      # s, change of the step end (eq. 19)
    delta_xi: Point     # m, change of the landing point / CP end-of-step (eq. 15)


class StepAdjustor:
    def __init__(self, w: float, limits: AdjustorLimits, use_time: bool = True, use_position: bool = True):
        self.w, self.lim = w, limits
        self.use_time, self.use_position = use_time, use_position

    def clamp_landing(self, target: Point, stance: Point, swing_is_left: bool) -> Point:
        lim = self.lim
        dx = min(lim.max_step_length, max(-lim.max_step_length, target[0] - stance[0]))
        dy = target[1] - stance[1]
        if swing_is_left:
            dy = min(lim.max_step_width, max(lim.min_step_width, dy))
        else:
            dy = max(-lim.max_step_width, min(-lim.min_step_width, dy))
        return (stance[0] + dx, stance[1] + dy)

    def solve(self, xi: Point, P: Point, dP: Point, xi_eos_plan: Point, dT_plan: float,
              dsp_time: float, ssp_elapsed: float, landing_plan: Point, stance: Point,
              swing_is_left: bool, swing_pos: Point | None = None, dT_now: float | None = None) -> Adjustment | None:
        """`dT_plan`: remaining time to the (unadjusted) end of the step, DSP included.
        `dT_now`: remaining time to the step's end as adjusted so far (None: unadjusted);
        the minimum remaining time never moves that end later (see below).
        `swing_pos`: where the swing foot is now; with it the step time is also chosen so
        that the swing foot can still reach the landing point (see `_reachable_time`).
        Returns None when nothing is to change (dP inside the deadband)."""
        if math.hypot(dP[0], dP[1]) <= self.lim.deadband:
            return None
        w, lim = self.w, self.lim
        a = (xi[0] - P[0], xi[1] - P[1])
        if lim.divergent_only and a[0] * dP[0] + a[1] * dP[1] >= 0.0:
            # The projection only limits how fast the ZMP can *accelerate* a lagging CP
            # towards its reference (eq. 18 would lengthen the step, d(dT) ~ +(xi-P).dP);
            # CPT catches the CP up within the step. Only a projection against the
            # direction the CP diverges in (a push: (xi - P).dP < 0) moves the step.
            return None
        if lim.position_first:
            return self._position_first(xi, P, xi_eos_plan, dT_plan, dsp_time, ssp_elapsed, landing_plan, stance,
                                        swing_is_left, dT_now)
        b = (xi_eos_plan[0] - P[0], xi_eos_plan[1] - P[1])
        dT = dT_plan
        if self.use_time:
            r_lo, r_plan, r_hi = self._time_range(dT_plan, dsp_time, ssp_elapsed, dT_now)
            r = self._best_time(a, b, r_lo, r_plan, r_hi, dsp_time)
            if swing_pos is not None and self.use_position:
                r = self._reachable_time(r, r_lo, r_hi, xi, P, xi_eos_plan, dsp_time, landing_plan, stance,
                                         swing_is_left, swing_pos)
            dT = r + dsp_time
        d_xi = (0.0, 0.0)
        if self.use_position:
            pred = xi_eos_from(xi, P, w, dT)
            want = (landing_plan[0] + pred[0] - xi_eos_plan[0], landing_plan[1] + pred[1] - xi_eos_plan[1])
            got = self.clamp_landing(want, stance, swing_is_left)
            d_xi = (got[0] - landing_plan[0], got[1] - landing_plan[1])
        return Adjustment(dT - dT_plan, d_xi)

    def _time_range(self, dT_plan: float, dsp_time: float, ssp_elapsed: float,
                    dT_now: float | None) -> tuple[float, float, float]:
        """(shortest, planned, longest) remaining single support the step time may take."""
        lim = self.lim
        r_plan = dT_plan - dsp_time                    # remaining single support
        r_lo = max(lim.min_step_time - dsp_time - ssp_elapsed, lim.min_remaining)
        r_lo = min(r_lo, r_plan)                        # a short remainder is never shortened
        if dT_now is not None:
            # ... nor is one the adjustor already shortened lengthened by the minimum:
            # `min_remaining` counted from every tick anew moved the touchdown of a
            # shortened step later by a tick every tick while an outward push's CP ran
            # away (docs/RESULTS.md, "step time adjustor")
            r_lo = min(r_lo, dT_now - dsp_time)
        return r_lo, r_plan, r_plan + lim.max_delay

    def _best_time(self, a: Point, b: Point, r_lo: float, r_plan: float, r_hi: float, dsp_time: float) -> float:
        """The remaining single support in [r_lo, r_hi] minimising |e^{w dT} a - b|
        (eq. 13 with the ZMP at the projected cZMP: a = xi - P, b = the wanted xi_eos - P)."""
        w = self.w
        n2 = a[0] * a[0] + a[1] * a[1]
        ab = a[0] * b[0] + a[1] * b[1]
        if n2 > 1e-12 and ab > 0:
            r = math.log(ab / n2) / w - dsp_time       # minimiser of |e^{w dT} a - b|
        else:
            r = r_lo if ab <= 0 else r_plan
        return min(r_hi, max(r_lo, r))

    def _position_first(self, xi, P, xi_eos_plan, dT_plan, dsp_time, ssp_elapsed, landing_plan, stance,
                        swing_is_left, dT_now) -> Adjustment:
        """The other priority of IV-D (adjust.position_first, an ablation): the landing
        position first (eq. 13 at the planned time, clamped to the foot's range), the step
        time only for what the clamp left: the remaining time whose xi_eos (eq. 13) is
        nearest the planned one moved by the landing change. No swing-reach rule (that
        refines the time-first choice)."""
        d_xi, rest = (0.0, 0.0), True
        if self.use_position:
            pred = xi_eos_from(xi, P, self.w, dT_plan)
            want = (landing_plan[0] + pred[0] - xi_eos_plan[0], landing_plan[1] + pred[1] - xi_eos_plan[1])
            got = self.clamp_landing(want, stance, swing_is_left)
            d_xi, rest = (got[0] - landing_plan[0], got[1] - landing_plan[1]), got != want
        dT = dT_plan
        if self.use_time and rest:
            a = (xi[0] - P[0], xi[1] - P[1])
            b = (xi_eos_plan[0] + d_xi[0] - P[0], xi_eos_plan[1] + d_xi[1] - P[1])
            r_lo, r_plan, r_hi = self._time_range(dT_plan, dsp_time, ssp_elapsed, dT_now)
            dT = self._best_time(a, b, r_lo, r_plan, r_hi, dsp_time) + dsp_time
        return Adjustment(dT - dT_plan, d_xi)

    def _landing_for(self, r: float, xi, P, xi_eos_plan, dsp_time, landing_plan, stance, swing_is_left) -> Point:
        pred = xi_eos_from(xi, P, self.w, r + dsp_time)
        want = (landing_plan[0] + pred[0] - xi_eos_plan[0], landing_plan[1] + pred[1] - xi_eos_plan[1])
        return self.clamp_landing(want, stance, swing_is_left)

    def _reachable_time(self, r0, r_lo, r_hi, xi, P, xi_eos_plan, dsp_time, landing_plan, stance,
                        swing_is_left, swing_pos) -> float:
        """Deviation from IV-D, and why: time first (r0) assumes the swing foot can land
        anywhere in time. Late in a swing it cannot; then the earliest remaining time at
        which the needed landing point is within reach (distance <= swing_speed * r) is
        taken, or, if none is, the one that leaves the least out of reach - usually a
        later touchdown, giving the foot the time to get there."""
        def shortfall(r):
            L = self._landing_for(r, xi, P, xi_eos_plan, dsp_time, landing_plan, stance, swing_is_left)
            return math.hypot(L[0] - swing_pos[0], L[1] - swing_pos[1]) - self.lim.swing_speed * r
        if shortfall(r0) <= 0.0:
            return r0
        best_r, best = r0, shortfall(r0)
        n = 15
        for i in range(n + 1):
            r = r_lo + (r_hi - r_lo) * i / n
            sf = shortfall(r)
            if sf <= 0.0 and (best > 0.0 or r < best_r):
                if best > 0.0 or abs(r - r0) < abs(best_r - r0):
                    best_r, best = r, sf
            elif best > 0.0 and sf < best:
                best_r, best = r, sf
        return best_r
