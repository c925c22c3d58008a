"""Swing-foot trajectory: lift, travel, land; retargeting; late touchdown."""
import math

import numpy as np

from hil.control.swing_trajectory import SwingTrajectory
from hil.control.touchdown import TouchdownBlend

DT = 0.002
H = 0.05


def _fly(sw, t0, T, target, ground=0.0, retarget=None, late_after=None, n=None):
    """Run the trajectory tick by tick; `retarget(t)` may return a new (target, T_end)."""
    t, t_td = t0, t0 + T
    out = []
    for i in range(n or int(round(T / DT))):
        if retarget is not None:
            r = retarget(t)
            if r is not None:
                target, t_td = r
        late = late_after is not None and t >= late_after
        out.append(sw.update(t, target, ground, t_td, DT, retargeted=0.0, late=late))
        t += DT
    return np.array(out)


def test_nominal_swing_lands_on_target_with_zero_velocity_and_clears_the_ground():
    sw = SwingTrajectory(H, landing_depth=0.01, lift_s=0.06)
    sw.start(0.0, (0.0, 0.1, 0.0), 0.6)
    p = _fly(sw, 0.0, 0.6, (0.3, 0.1))
    assert np.allclose(p[-1, :2], (0.3, 0.1), atol=1e-6)
    assert p[:, 2].max() == np.clip(p[:, 2].max(), H - 0.002, H + 0.002)
    assert abs(p[-1, 2] - (-0.01)) < 1e-6                   # reaches down below the ground
    v = np.diff(p, axis=0) / DT
    assert np.abs(v[-1]).max() < 0.05                      # lands softly
    # no velocity jumps: per-tick change of velocity bounded (smooth quintics)
    assert np.abs(np.diff(v, axis=0)).max() < 0.2
    # the foot rises before it travels (lift_s)
    assert np.abs(p[: int(0.05 / DT), 0]).max() < 1e-9


def test_retargeting_mid_swing_keeps_the_velocity_continuous():
    sw = SwingTrajectory(H, landing_depth=0.01)
    sw.start(0.0, (0.0, 0.1, 0.0), 0.6)
    p = _fly(sw, 0.0, 0.6, (0.2, 0.1), retarget=lambda t: ((0.2, 0.3), 0.6) if t >= 0.25 else None)
    assert np.allclose(p[-1, :2], (0.2, 0.3), atol=1e-6)
    v = np.diff(p, axis=0) / DT
    assert np.abs(np.diff(v, axis=0)).max() < 0.3


def test_late_touchdown_keeps_reaching_down_until_contact():
    sw = SwingTrajectory(H, landing_depth=0.01, late_descent_speed=0.1)
    sw.start(0.0, (0.0, 0.1, 0.0), 0.6)
    p = _fly(sw, 0.0, 0.6, (0.2, 0.1))
    z_end = p[-1, 2]
    # past the planned touchdown the caller holds the timeline (touchdown stays just
    # ahead of now) and says `late`: the foot must keep going down at the late speed
    t = 0.6
    zs = []
    for i in range(100):
        zs.append(sw.update(t, (0.2, 0.1), 0.0, t + DT, DT, late=True)[2])
        t += DT
    zs = np.array(zs)
    assert np.all(np.diff(zs) < 0) or zs[-1] == -0.06
    assert zs[49] == np.clip(zs[49], z_end - 0.1 * 0.1 - 1e-6, z_end - 0.1 * 0.1 + 1e-6)
    assert zs.min() >= -0.06 - 1e-12                         # bounded below the ground


def _blend_run(off, T=0.1, vz=0.15):
    """The landing foot's command from touchdown on (anchor at the origin), tick by tick."""
    blend = TouchdownBlend(0, 1.0, off)
    out = []
    anchor = (0.0, 0.0, 0.0)
    for i in range(int(round(1.0 / DT))):
        fc = blend.apply(1.0 + i * DT, [anchor, (0.0, -0.2, 0.0)], T, vz) if blend else None
        if fc is None:
            blend, fc = None, [anchor]
        out.append(fc[0])
    return np.array(out)


def test_touchdown_command_joins_the_anchor_smoothly():
    """At touchdown the command starts where the swing command was (no jump), ends on
    the anchor, and moves there with bounded rate: horizontally within
    touchdown_blend_s, vertically no faster than about touchdown_blend_vz."""
    off = (-0.02, 0.04, 0.05)           # an early, pushed landing: still 5 cm up
    p = _blend_run(off)
    assert np.allclose(p[0], off)
    assert np.allclose(p[int(0.1 / DT) + 1, :2], 0.0, atol=1e-9)       # xy joined after 0.1 s
    tz = 0.05 / 0.15
    assert p[int(0.9 * tz / DT), 2] > 0.0 and np.allclose(p[int(tz / DT) + 1:], 0.0, atol=1e-9)
    v = np.abs(np.diff(p, axis=0)) / DT
    assert v[:, 2].max() <= math.pi / 2 * 0.15 * 1.01                    # half-cosine peak rate
    assert v[:, 1].max() <= math.pi / 2 * 0.04 / 0.1 * 1.01


def test_a_far_retargeted_foot_is_over_its_landing_point_before_it_sets_down():
    """A push retargets the landing 0.25 m away mid-swing: with `arrive_lead_s` the
    horizontal motion ends that long before touchdown (the foot then only descends),
    still without velocity jumps; near targets keep the nominal timing."""
    lead = 0.05
    sw = SwingTrajectory(H, landing_depth=0.01, arrive_lead_s=lead)
    sw.start(0.0, (0.0, 0.1, 0.0), 0.6)
    t, target, out = 0.0, (0.0, 0.1), []
    for i in range(int(round(0.6 / DT))):
        if t >= 0.3:
            target = (0.0, 0.35)
        moved = abs(target[1] - 0.1)
        out.append(sw.update(t, target, 0.0, 0.6, DT, retargeted=moved))
        t += DT
    p = np.array(out)
    i_arrive = int(round((0.6 - lead) / DT))
    assert np.allclose(p[i_arrive:, :2], (0.0, 0.35), atol=1e-3)      # over the point ...
    assert p[i_arrive, 2] > 0.0                                       # ... while still in the air
    v = np.diff(p, axis=0) / DT
    assert np.abs(np.diff(v, axis=0)).max() < 1.0
    # a near target is not affected: it arrives at touchdown
    sw2 = SwingTrajectory(H, landing_depth=0.01, arrive_lead_s=lead)
    sw2.start(0.0, (0.0, 0.1, 0.0), 0.6)
    q = _fly(sw2, 0.0, 0.6, (0.2, 0.1))
    assert abs(q[i_arrive, 0] - 0.2) > 5e-4                          # quintic: 0.9 mm still to go
    assert abs(q[-1, 0] - 0.2) < 1e-6
