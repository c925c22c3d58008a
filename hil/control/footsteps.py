"""Footstep plan and the CP end-of-step of every phase by backward recursion (ref. [2]).

The plan is a timeline of segments in robot time:
  START  double support; the CP moves over the first stance foot;
  STEP   single support (swing) followed by `dsp_time` of double support after touchdown;
  STOP   double support; the CP comes to rest between the feet, then STAND.
Each segment has a constant nominal ZMP p_k (the stance sole centre shifted inward by
`zmp_inward_offset`; the feet centre for START/STOP) and a CP end-of-step xi_eos,k:
  xi_eos,last = p_last;   xi_eos,k = p_{k+1} + (xi_eos,k+1 - p_{k+1}) e^{-omega T_{k+1}}   (eq. 4 backwards)
so that a LIP following the plan ends every segment exactly at xi_eos,k.

Landing adjustments (eq. 15) and step-time adjustments (eq. 19) of the current step are
applied with `adjust_step`: the landing point and everything after it are translated by
the landing change, later segments are shifted in time by the time change, and the
recursion is redone — the following steps stay consistent with the changed one.

The segments before the current one are history (`retire_before`): nothing reads or
changes them again, so every update starts at the first live segment. A plan walking on
until stopped grows by one segment a step; without this the recursion, the final feet
and the rest ZMP would cost in proportion to the steps walked since the plan began.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

LEFT, RIGHT = 0, 1
Point = tuple[float, float]


class Phase(enum.IntEnum):
    STAND = 0
    START = 1
    STEP = 2
    STOP = 3


@dataclass
class Segment:
    phase: Phase
    t_start: float
    t_end: float
    zmp: Point
    stance: int = -1                 # LEFT/RIGHT during STEP, -1 in double support
    target: Point = (0.0, 0.0)       # landing sole centre of the swing foot (STEP)
    xi_eos: Point = (0.0, 0.0)
    ssp_time: float = 0.0            # planned single-support duration (STEP)
    # adjustments currently applied to this step (relative to its plan at step start)
    delta_xi: Point = (0.0, 0.0)
    delta_t: float = 0.0

    @property
    def swing(self) -> int:
        return 1 - self.stance if self.stance >= 0 else -1


@dataclass(frozen=True)
class GaitParams:
    step_time: float = 0.7        # s, single + double support of one step
    dsp_time: float = 0.07        # s, double support after touchdown
    start_time: float = 0.8       # s
    stop_time: float = 1.0        # s
    step_width: float = 0.2       # m
    zmp_inward_offset: float = 0.02  # m


@dataclass
class FootstepPlan:
    w: float
    params: GaitParams
    segments: list[Segment] = field(default_factory=list)
    continuous: bool = False
    step_length: float = 0.0
    feet0: tuple[Point, Point] = ((0.0, 0.0), (0.0, 0.0))  # foot positions before segment 0
    live: int = 0                       # first segment still read or changed (retire_before)
    feet_live: tuple[Point, Point] | None = None   # foot positions before segment `live` (None: feet0)

    def retire_before(self, k: int) -> None:
        """Segments before k are history: their landings are folded into the feet
        before the first live segment, and no update visits them again."""
        if k <= self.live:
            return
        k = min(k, len(self.segments) - 1)
        self.feet_live = tuple(self.feet_after(k - 1))
        self.live = k

    # -- construction -----------------------------------------------------------------
    @staticmethod
    def stand(w: float, params: GaitParams, feet: tuple[Point, Point], t0: float) -> "FootstepPlan":
        c = _mid(feet[LEFT], feet[RIGHT])
        plan = FootstepPlan(w, params, feet0=feet)
        plan.segments = [Segment(Phase.STAND, t0, math.inf, c, xi_eos=c)]
        return plan

    @staticmethod
    def walk(w: float, params: GaitParams, feet: tuple[Point, Point], t0: float, steps: int,
             step_length: float, first_swing: int = RIGHT) -> "FootstepPlan":
        """`steps` > 0 steps of `step_length` (each landing `step_length` ahead of the
        stance foot), or walking on until stopped when `steps` == 0."""
        plan = FootstepPlan(w, params, continuous=(steps == 0), step_length=step_length, feet0=feet)
        stance = 1 - first_swing
        p0 = plan._stance_zmp(feet[stance], stance)
        plan.segments.append(Segment(Phase.START, t0, t0 + params.start_time, p0))
        pos = [feet[LEFT], feet[RIGHT]]
        n = steps if steps > 0 else 6
        for _ in range(n):
            plan._append_step(pos, stance)
            stance = 1 - stance
        if steps > 0:
            plan._append_stop(pos)
        plan.recompute()
        return plan

    def _stance_zmp(self, foot: Point, side: int) -> Point:
        off = self.params.zmp_inward_offset
        return (foot[0], foot[1] - off if side == LEFT else foot[1] + off)

    def _append_step(self, pos: list[Point], stance: int) -> None:
        """Append one STEP on `stance`; `pos` (current foot positions) is updated."""
        prm = self.params
        t = self.segments[-1].t_end
        swing = 1 - stance
        sgn = 1.0 if swing == LEFT else -1.0
        target = (pos[stance][0] + self.step_length, pos[stance][1] + sgn * prm.step_width)
        self.segments.append(Segment(Phase.STEP, t, t + prm.step_time, self._stance_zmp(pos[stance], stance),
                                     stance=stance, target=target, ssp_time=prm.step_time - prm.dsp_time))
        pos[swing] = target

    def _append_stop(self, pos: list[Point]) -> None:
        t = self.segments[-1].t_end
        c = _mid(pos[LEFT], pos[RIGHT])
        self.segments.append(Segment(Phase.STOP, t, t + self.params.stop_time, c))
        self.segments.append(Segment(Phase.STAND, t + self.params.stop_time, math.inf, c))

    def feet_after(self, k: int) -> list[Point]:
        """Planned foot positions after segment k."""
        base = self.feet0 if self.feet_live is None or k < self.live else self.feet_live
        pos = [base[LEFT], base[RIGHT]]
        first = 0 if base is self.feet0 else self.live
        for s in self.segments[first:k + 1]:
            if s.phase == Phase.STEP:
                pos[s.swing] = s.target
        return pos

    # -- queries ----------------------------------------------------------------------
    def index_at(self, t: float, hint: int = 0) -> int:
        segs = self.segments
        i = min(max(hint, 0), len(segs) - 1)
        while i > 0 and t < segs[i].t_start:
            i -= 1
        while i < len(segs) - 1 and t >= segs[i].t_end:
            i += 1
        return i

    # -- updates ----------------------------------------------------------------------
    def recompute(self) -> None:
        """Backward recursion of the CP end-of-step over the live segments."""
        segs = self.segments
        nxt = segs[-1].zmp
        segs[-1].xi_eos = nxt
        for k in range(len(segs) - 2, self.live - 1, -1):
            s1 = segs[k + 1]
            T = s1.t_end - s1.t_start
            if math.isinf(T) or s1.phase == Phase.STAND:
                segs[k].xi_eos = s1.zmp
            else:
                e = math.exp(-self.w * T)
                p = s1.zmp
                segs[k].xi_eos = (p[0] + (s1.xi_eos[0] - p[0]) * e, p[1] + (s1.xi_eos[1] - p[1]) * e)

    def extend_if_continuous(self, k: int) -> None:
        """Keep at least 5 planned steps ahead when walking until stopped."""
        if not self.continuous:
            return
        if len(self.segments) - 1 - k >= 5:
            return
        pos = self.feet_after(len(self.segments) - 1)
        stance = 1 - self.segments[-1].stance
        while len(self.segments) - 1 - k < 8:
            self._append_step(pos, stance)
            stance = 1 - stance
        self.recompute()

    def request_stop(self, k: int) -> None:
        """Finish the current segment k and one more step, then STOP and STAND."""
        segs = self.segments
        last = k + 1
        # keep the current step and the one after it (the swing foot must land and
        # the other foot come alongside); drop the rest
        keep = min(len(segs), last + 1)
        del segs[keep:]
        while segs and segs[-1].phase in (Phase.STOP, Phase.STAND):
            segs.pop()
        if not segs:
            return
        self.continuous = False
        pos = self.feet_after(len(segs) - 1)
        if segs[-1].phase == Phase.STEP:
            # make the last kept step land beside the stance foot (no stride)
            last_seg = segs[-1]
            st = pos[last_seg.stance]
            sgn = 1.0 if last_seg.swing == LEFT else -1.0
            last_seg.target = (st[0], st[1] + sgn * self.params.step_width)
            pos[last_seg.swing] = last_seg.target
        self._append_stop(pos)
        self.recompute()

    def shift_time_from(self, k: int, dt: float) -> None:
        """Shift the end of segment k and all later segments by dt."""
        segs = self.segments
        segs[k].t_end += dt
        for s in segs[k + 1:]:
            s.t_start += dt
            s.t_end += dt

    def translate_from(self, k: int, d: Point) -> None:
        """Translate the landing of step k and every later segment by d."""
        segs = self.segments
        s = segs[k]
        s.target = (s.target[0] + d[0], s.target[1] + d[1])
        for s in segs[k + 1:]:
            if s.phase == Phase.STEP:
                s.zmp = (s.zmp[0] + d[0], s.zmp[1] + d[1])
                s.target = (s.target[0] + d[0], s.target[1] + d[1])
        self._refresh_rest_zmp()

    def adjust_step(self, k: int, delta_xi: Point, delta_t: float) -> None:
        """Set the adjustments of step k to (delta_xi, delta_t) (eq. 15, 19), relative
        to its plan at step start."""
        s = self.segments[k]
        dd = (delta_xi[0] - s.delta_xi[0], delta_xi[1] - s.delta_xi[1])
        dt = delta_t - s.delta_t
        if dd != (0.0, 0.0):
            self.translate_from(k, dd)
            s.delta_xi = delta_xi
        if dt != 0.0:
            self.shift_time_from(k, dt)
            s.delta_t = delta_t
        if dd != (0.0, 0.0) or dt != 0.0:
            self.recompute()

    def rebase_after_landing(self, k: int, landed: Point, replan_error: float = 0.03) -> None:
        """The swing foot of step k landed at `landed` (not exactly at its target)."""
        s = self.segments[k]
        err = (landed[0] - s.target[0], landed[1] - s.target[1])
        s.target = landed
        if math.hypot(err[0], err[1]) > replan_error:
            # far from the target (an adjustment the swing could not finish, an obstacle):
            # re-plan the following steps from where the foot is
            for s2 in self.segments[k + 1:]:
                if s2.phase == Phase.STEP:
                    s2.zmp = (s2.zmp[0] + err[0], s2.zmp[1] + err[1])
                    s2.target = (s2.target[0] + err[0], s2.target[1] + err[1])
        elif k + 1 < len(self.segments) and self.segments[k + 1].phase == Phase.STEP:
            # the next step stands on the landed foot: its ZMP moves with the small landing
            # error; later landing targets stay where planned (errors do not accumulate)
            s2 = self.segments[k + 1]
            s2.zmp = (s2.zmp[0] + err[0], s2.zmp[1] + err[1])
        self._refresh_rest_zmp()
        self.recompute()

    def _refresh_rest_zmp(self) -> None:
        """STOP/STAND ZMP = centre of the final feet."""
        segs = self.segments
        if segs[-1].phase != Phase.STAND:
            return
        pos = self.feet_after(len(segs) - 1)
        c = _mid(pos[LEFT], pos[RIGHT])
        for s in segs[self.live:]:
            if s.phase in (Phase.STOP, Phase.STAND):
                s.zmp = c


def _mid(a: Point, b: Point) -> Point:
    return ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
