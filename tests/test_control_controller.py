"""WalkingController on synthetic measurements (no physics): its phases' state
(StepState, the touchdown rules in place), telemetry from the tick, its attributes."""
import dataclasses
import math

import numpy as np
import pytest

from hil.control.controller import ControllerError, WalkingController
from hil.control.footsteps import LEFT, RIGHT, Phase
from hil.control.params import ControllerParams
from robot.types import JOINT_NAMES, Gait, ImuData, OperatorIntent, SensorData, Wrench

P = ControllerParams()
# without physics the measured CP stands still while the pattern walks: the adjustors
# would move the steps; these tests are about the step timeline they leave alone
FIXED = dataclasses.replace(P, use_step_time=False, use_step_position=False)
Q = np.zeros(len(JOINT_NAMES))
for _n, _v in (("hip_pitch", -0.3), ("knee", 0.6), ("ankle_pitch", -0.3)):
    for _s in "lr":
        Q[JOINT_NAMES.index(f"{_s}_{_n}")] = _v
WALK = OperatorIntent(Gait.WALK, 2, 0.0)


def sample(t, fz=(392.0, 392.0), q=Q):
    """Standing with bent knees, level, the feet carrying `fz` (N)."""
    return SensorData(t, q.copy(), np.zeros(len(q)), np.zeros(len(q)),
                      Wrench(np.array([0.0, 0.0, fz[0]]), np.zeros(3)),
                      Wrench(np.array([0.0, 0.0, fz[1]]), np.zeros(3)),
                      ImuData(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 9.81])))


@pytest.fixture(scope="module")
def kin():
    return WalkingController(P).kin


def run_to_swing(c):
    """Stand, ask for a walk (right foot first) and run to the first single support."""
    t = 0.0
    while True:
        c.step(sample(t), WALK)
        t += P.dt
        seg = c.plan.segments[c.k]
        if seg.phase == Phase.STEP:
            return t
        assert t < 2.0


def swing(c, t, fz_right_at):
    """Run the first step with the right foot's load `fz_right_at(elapsed)` until it
    lands (steps_completed 1); returns the landing time."""
    t0 = t
    while c.steps_completed == 0:
        c.step(sample(t, (784.0 - fz_right_at(t - t0), fz_right_at(t - t0))), WALK)
        t += P.dt
        assert t - t0 < 1.5
    return t - P.dt


def test_a_step_lands_at_its_contact(kin):
    c = WalkingController(FIXED, kin)
    t = run_to_swing(c)
    st = c.step_state
    assert st is not None and st.index == c.k == 1 and not st.touchdown
    assert c.telemetry.support == 1 and c.telemetry.step_index == 1       # left stance
    t_land = swing(c, t, lambda e: 400.0 if e >= 0.4 else 0.0)
    assert c.step_state.touchdown and c.step_state.late == 0.0
    assert t_land - t == pytest.approx(0.4, abs=1.5 * P.dt)
    tm = c.telemetry
    assert tm.steps_completed == 1 and tm.support == 0


def test_a_late_touchdown_waits_max_late_touchdown_then_lands(kin):
    c = WalkingController(FIXED, kin)
    t = run_to_swing(c)
    seg = c.plan.segments[1]
    td_planned = seg.t_end - P.gait.dsp_time
    t_land = swing(c, t, lambda e: 0.0)                                   # the foot never meets the ground
    assert t_land - td_planned == pytest.approx(P.max_late_touchdown, abs=2.5 * P.dt)
    assert c.step_state.late == pytest.approx(P.max_late_touchdown, abs=1.5 * P.dt)
    # the wait is counted in the step's delta_t (telemetry, JSON)
    assert c.telemetry.delta_t >= P.max_late_touchdown - 2.5 * P.dt


def test_a_contact_before_half_the_swing_is_not_touchdown(kin):
    c = WalkingController(FIXED, kin)
    t = run_to_swing(c)
    for i in range(int(0.2 / P.dt)):
        c.step(sample(t + i * P.dt, (392.0, 392.0)), WALK)       # loaded right away: a scuff
    assert c.steps_completed == 0 and not c.step_state.touchdown


def test_every_attribute_is_set_in_init_and_survives_a_step(kin):
    c = WalkingController(FIXED, kin)
    names = set(vars(c))
    t = run_to_swing(c)
    swing(c, t, lambda e: 400.0 if e >= 0.4 else 0.0)
    assert set(vars(c)) == names
    assert not hasattr(c, "_t") and not hasattr(c, "request_stop")


def test_the_controller_refuses_non_finite_measurements(kin):
    c = WalkingController(FIXED, kin)
    c.step(sample(0.0), OperatorIntent())
    q = Q.copy()
    q[3] = math.nan
    with pytest.raises(ControllerError, match="non-finite joint"):
        c.step(sample(P.dt, q=q), OperatorIntent())


def test_standing_telemetry_and_commands(kin):
    c = WalkingController(FIXED, kin)
    cmd = None
    for i in range(50):
        cmd = c.step(sample(i * P.dt), OperatorIntent())
    tm = c.telemetry
    assert tm.phase == int(Phase.STAND) and tm.support == 0 and not c.walking
    assert np.all(np.isfinite(cmd.q_des)) and np.all(np.isfinite(cmd.tau_ff))
    assert tm.foot_l_des[1] > 0.0 > tm.foot_r_des[1]
    assert tm.zmp_alpha == pytest.approx(0.5, abs=0.1)
    c.step(sample(50 * P.dt), WALK)
    assert c.walking and c.plan.segments[1].stance == LEFT and c.plan.segments[1].swing == RIGHT
