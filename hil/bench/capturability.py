"""The LIP capturability bounds of a push: the largest impulse after which the linear
inverted pendulum of this robot can still come to a stop in 0, 1, 2, ... N steps, given
the controller's own limits (Koolen, Boonstra, van der Kooij, Pratt et al., "Capturability-
based analysis and control of legged locomotion, Part 1", IJRR 2012).

Instantaneous capture point xi = x + xdot/omega, omega = sqrt(g / z_c) (eq. 1 of the seed
paper); with the CoP held at its reach r in the push direction the CP leaves it as
    xi(t) - r = (xi(0) - r) e^{omega t}                                   (Koolen eq. 12)
and a step of length l at time t is capturable in N-1 more steps if xi(t) - l <= d_{N-1}:
    d_0 = r,   d_N = (d_{N-1} - r + l) e^{-omega dt} + r                  (Koolen eq. 28)
(DESIGN §5), d_inf = r + l / (e^{omega dt} - 1) for equal steps. A push of impulse J moves
the CP by J / (m omega), so the bound in Ns is m omega d_N.

Here the steps differ (`step_sequence`), and the recursion runs backwards over them:
    D_N = r_N,   D_k = (D_{k+1} - r_k + l_{k+1}) e^{-omega t_{k+1}} + r_k
with r_k the stance foot's CoP reach, l_{k+1} the next landing point, t_{k+1} the time to
that touchdown, all along the push direction from the current stance foot:
- r: from the stance foot's single-support ZMP reference (the sole centre moved
  `zmp_inward_offset` towards the other foot) to the sole edge less `polygon_margin`;
- sagittal steps land at `max_step_length`; lateral ones at `max_step_width` when the
  stepping foot is on the push side of the stance foot, else at `-min_step_width` (the
  swing foot never crosses over): pushes towards the stance side ("inward") need two steps;
- step 1 of a push at fraction `phase` of single support: the remaining swing
  (1 - phase) * (step_time - dsp_time) can be cut to `min_remaining` by the step time
  adjustor (no further) and delayed by `max_delay`; in double support the whole swing is
  still to come: from the rest of the double support plus the shortest swing
  (min_step_time - dsp_time); later steps take at least `min_step_time`;
- each step's time is its earliest when that enlarges D_k, else its latest;
- `swing_speed` > 0 limits the reach: the stepping foot travels from where it is
  (walking in place: the swing foot at its nominal place, later ones from behind the new
  stance foot) at that speed, so a step waits until it gets there (or lands shorter at the
  latest time). The landing points are fixed first, the times then follow.
The push is taken as instantaneous; the bounds ignore angular momentum (no flywheel) and
the COM height's variation.

The gait's own CP (`gait_cp_offset`): walking in place, the CP is not at the stance
reference when the push comes but on its way to the next foot. Periodic LIP gait with the
ZMP at a = step_width/2 - zmp_inward_offset either side of the midline for one step time T
(double support taken as the instant of the switch): xi(t) - p = (xi(0) - p) e^{omega t}
(eq. 12) and xi(T) = -xi(0) (mirror) give xi(0) = -a tanh(omega T / 2) from the midline,
so at fraction `phase` of single support the CP is
    e = a (1 - tanh(omega T / 2)) e^{omega phase (T - dsp_time)}
from the stance reference towards the swing foot's side (in double support: e at phase 0
of the next single support). A push moves the CP from there: the bound in Ns is
m omega (d_N - e) outward, m omega (d_N + e) inward (never below 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.81
SAGITTAL = ("forward", "backward")
LATERAL = ("outward", "inward")      # towards the swing foot's side / towards the stance foot's side


@dataclass(frozen=True)
class CaptureLimits:
    com_height: float         # m, z_c
    mass_kg: float            # total (robot + payload)
    sole_length: float        # m
    sole_width: float         # m
    polygon_margin: float     # m
    zmp_inward_offset: float  # m
    max_step_length: float    # m
    min_step_width: float     # m
    max_step_width: float     # m
    step_width: float         # m, nominal
    step_time: float          # s, nominal (single + double support)
    dsp_time: float           # s
    min_step_time: float      # s
    min_remaining: float      # s
    max_delay: float          # s
    swing_speed: float        # m/s (0 = no reach limit)

    @property
    def omega(self) -> float:
        return math.sqrt(G / self.com_height)

    def to_ns(self, d: float) -> float:
        """CP distance (m) -> impulse (Ns): J = m omega d."""
        return self.mass_kg * self.omega * d


def limits_from_params(p, mass_kg: float) -> CaptureLimits:
    """From hil.control's ControllerParams and the model's total mass."""
    a, g = p.adjust, p.gait
    return CaptureLimits(p.com_height, mass_kg, p.sole.length, p.sole.width, p.polygon_margin,
                         g.zmp_inward_offset, a.max_step_length, a.min_step_width, a.max_step_width,
                         g.step_width, g.step_time, g.dsp_time, a.min_step_time, a.min_remaining,
                         a.max_delay, a.swing_speed)


def model_mass(model_path: str) -> float:
    """Total mass of the MJCF model (kg)."""
    import mujoco
    return float(mujoco.MjModel.from_xml_path(str(model_path)).body_mass.sum())


def _cop_reach(lim: CaptureLimits, direction: str, other_on_push_side: bool) -> float:
    if direction in SAGITTAL:
        return lim.sole_length / 2 - lim.polygon_margin
    edge = lim.sole_width / 2 - lim.polygon_margin
    # the reference sits zmp_inward_offset towards the other foot
    return edge - lim.zmp_inward_offset if other_on_push_side else edge + lim.zmp_inward_offset


def step_sequence(lim: CaptureLimits, direction: str, support: str, phase: float, n: int):
    """[(r_0, None, None, None), (r_1, l_1, t_min_1, t_max_1), ...]: stance CoP reach, then
    each step's landing point and its earliest and latest touchdown time along the push
    direction (see the module docstring)."""
    if direction not in SAGITTAL + LATERAL:
        raise ValueError(f"direction must be one of {', '.join(SAGITTAL + LATERAL)}, got {direction!r}")
    if support not in ("single", "double"):
        raise ValueError(f"support must be single or double, got {support!r}")
    lateral = direction in LATERAL
    # where the first stepping foot is, along the push direction, from the stance foot
    start = (lim.step_width if direction == "outward" else -lim.step_width) if lateral else 0.0
    seq = [(_cop_reach(lim, direction, start > 0), None, None, None)]
    ssp = lim.step_time - lim.dsp_time
    for k in range(1, n + 1):
        if k == 1 and support == "single":
            remaining = (1.0 - phase) * ssp
            t_lo, t_hi = min(remaining, lim.min_remaining), remaining + lim.max_delay
        elif k == 1:
            rest = (1.0 - phase) * lim.dsp_time
            t_lo, t_hi = rest + lim.min_step_time - lim.dsp_time, rest + ssp + lim.max_delay
        else:
            t_lo, t_hi = lim.min_step_time, lim.step_time + lim.max_delay
        if lateral:
            l_max = lim.max_step_width if start > 0 else -lim.min_step_width
        else:
            l_max = lim.max_step_length
        l, t_min = l_max, t_lo
        if lim.swing_speed > 0:
            travel = abs(l_max - start) / lim.swing_speed
            if travel > t_hi:   # lands short, at the latest time
                l, t_min = start + math.copysign(lim.swing_speed * t_hi, l_max - start), t_hi
            else:
                t_min = max(t_lo, travel)
        # the new stance foot is the one that stepped; the old one is l behind it
        seq.append((_cop_reach(lim, direction, -l > 0), l, t_min, t_hi))
        start = -l
    return seq


def bounds_m(lim: CaptureLimits, direction: str, support: str, phase: float, n_max: int = 10) -> list[float]:
    """d_0 .. d_{n_max} (m): the N-step capturable CP distance from the stance reference for
    a push at `phase` of `support` (Koolen eq. 28, stepwise)."""
    w = lim.omega
    out = []
    for n in range(n_max + 1):
        seq = step_sequence(lim, direction, support, phase, n)
        d = seq[n][0]
        for k in range(n, 0, -1):
            r_prev = seq[k - 1][0]
            _, l, t_min, t_max = seq[k]
            # the term shrinks with time when it is positive (step early), grows when negative (late)
            t = t_min if d - r_prev + l >= 0 else t_max
            d = (d - r_prev + l) * math.exp(-w * t) + r_prev
        out.append(max(d, seq[0][0]))   # not stepping is always allowed: never below d_0
    return out


def gait_cp_offset(lim: CaptureLimits, support: str, phase: float) -> float:
    """The walking gait's CP from the stance reference towards the swing foot's side (m),
    at the push (module docstring; periodic LIP, eq. 12)."""
    a = lim.step_width / 2 - lim.zmp_inward_offset
    w, T = lim.omega, lim.step_time
    t = phase * (T - lim.dsp_time) if support == "single" else 0.0
    return a * (1.0 - math.tanh(w * T / 2)) * math.exp(w * t)


def push_margin_m(lim: CaptureLimits, direction: str, support: str, phase: float, d: float) -> float:
    """How far a push may move the CP (m) when the N-step capturable distance is `d`."""
    if direction in SAGITTAL:
        return max(d, 0.0)
    e = gait_cp_offset(lim, support, phase)
    return max(d - e if direction == "outward" else d + e, 0.0)


def bounds_ns(lim: CaptureLimits, direction: str, support: str, phase: float, n_max: int = 10) -> dict:
    """{"0": J_0, "1": J_1, "2": J_2, "N": J_{n_max}} in Ns, from the gait's own CP."""
    d = bounds_m(lim, direction, support, phase, n_max)
    j = [lim.to_ns(push_margin_m(lim, direction, support, phase, x)) for x in d]
    return {"0": j[0], "1": max(j[:2]), "2": max(j[:3]), "N": max(j), "n_max": n_max}
