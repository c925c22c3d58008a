"""Footstep plan and CP end-of-step recursion."""

import pytest

from hil.control.footsteps import LEFT, RIGHT, FootstepPlan, GaitParams, Phase
from hil.control.lip import cp_after, omega

W = omega(0.9)
FEET = ((0.0, 0.1), (0.0, -0.1))


def plan(steps=6, L=0.2):
    return FootstepPlan.walk(W, GaitParams(), FEET, 0.0, steps, L, RIGHT)


def test_recursion_consistent_across_steps():
    """Holding each segment's nominal ZMP for its duration carries xi_eos,k-1 to xi_eos,k."""
    pl = plan()
    for k in range(1, len(pl.segments) - 1):
        s, prev = pl.segments[k], pl.segments[k - 1]
        T = s.t_end - s.t_start
        for a in (0, 1):
            assert cp_after(prev.xi_eos[a], s.zmp[a], W, T) == pytest.approx(s.xi_eos[a], abs=1e-12)


def test_walk_plan_layout():
    pl = plan(4, 0.2)
    phases = [s.phase for s in pl.segments]
    assert phases == [Phase.START] + [Phase.STEP] * 4 + [Phase.STOP, Phase.STAND]
    steps = [s for s in pl.segments if s.phase == Phase.STEP]
    assert steps[0].swing == RIGHT and steps[1].swing == LEFT
    assert steps[0].target == pytest.approx((0.2, -0.1))
    assert steps[1].target == pytest.approx((0.4, 0.1))
    # final ZMP between the last feet
    assert pl.segments[-1].zmp == pytest.approx((0.7, 0.0))


def test_adjust_step_translates_later_steps_and_times():
    pl = plan(4, 0.0)
    k = 2
    before = [(s.t_start, s.t_end, s.target) for s in pl.segments]
    pl.adjust_step(k, (0.0, 0.05), -0.1)
    s = pl.segments[k]
    assert s.target[1] == pytest.approx(before[k][2][1] + 0.05)
    assert s.t_end == pytest.approx(before[k][1] - 0.1)
    assert pl.segments[k + 1].t_start == pytest.approx(before[k + 1][0] - 0.1)
    assert pl.segments[k + 1].target[1] == pytest.approx(before[k + 1][2][1] + 0.05)
    # setting the same adjustment again changes nothing; setting zero undoes it
    pl.adjust_step(k, (0.0, 0.05), -0.1)
    assert pl.segments[k].t_end == pytest.approx(before[k][1] - 0.1)
    pl.adjust_step(k, (0.0, 0.0), 0.0)
    assert [(s.t_start, s.t_end) for s in pl.segments] == pytest.approx([(b[0], b[1]) for b in before])


def test_request_stop_ends_with_feet_together():
    pl = FootstepPlan.walk(W, GaitParams(), FEET, 0.0, 0, 0.1, RIGHT)
    assert pl.continuous
    pl.request_stop(2)
    assert pl.segments[-1].phase == Phase.STAND and pl.segments[-2].phase == Phase.STOP
    last = [s for s in pl.segments if s.phase == Phase.STEP][-1]
    stance = pl.feet_after(len(pl.segments) - 1)[last.stance]
    assert last.target[0] == pytest.approx(stance[0])


def _walk_on(retire: bool, steps: int = 300) -> FootstepPlan:
    """A plan walking on until stopped, driven as the controller drives it: each step
    extended, adjusted in time and place, landed a little off target; then stopped."""
    pl = FootstepPlan.walk(W, GaitParams(), FEET, 0.0, 0, 0.1, RIGHT)
    for k in range(1, steps):
        if retire:
            pl.retire_before(k)
        pl.extend_if_continuous(k)
        if pl.segments[k].phase == Phase.STEP:
            pl.adjust_step(k, (0.001 * (k % 7), -0.002 * (k % 3)), 0.01 * (k % 5 - 2))
            s = pl.segments[k]
            pl.rebase_after_landing(k, (s.target[0] + 0.004 * (k % 2), s.target[1] - 0.05 * (k % 11 == 0)))
    if retire:
        pl.retire_before(steps)
    pl.request_stop(steps)
    return pl


def test_a_long_walk_updates_only_the_live_segments_with_the_values_of_a_full_recursion():
    """A plan walking on until stopped grows a segment a step. With the history retired
    (the controller retires the segments before the current one every tick) the live
    segments hold exactly what a recursion over the whole plan gives, and no update reads
    the history: poisoned, it changes nothing live (so the work per update does not grow
    with the steps walked)."""
    full, live = _walk_on(retire=False), _walk_on(retire=True)
    k = live.live
    assert k == 300 and len(live.segments) == len(full.segments) > 300
    fields = ("phase", "t_start", "t_end", "zmp", "xi_eos", "target", "delta_xi", "delta_t")
    for a, b in zip(full.segments[k:], live.segments[k:]):
        assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]
    assert live.feet_after(len(live.segments) - 1) == full.feet_after(len(full.segments) - 1)
    live.segments[:k] = [_History() for _ in range(k)]
    before = [[getattr(s, f) for f in fields] for s in live.segments[k:]]
    live.recompute()
    live.adjust_step(k + 1, (0.0, 0.0), 0.0)
    live.rebase_after_landing(k + 1, live.segments[k + 1].target)
    assert [[getattr(s, f) for f in fields] for s in live.segments[k:]] == before
    assert live.feet_after(len(live.segments) - 1) == full.feet_after(len(full.segments) - 1)


class _History:
    """A retired segment that fails the test when anything reads or writes it."""

    def __getattr__(self, name):
        raise AssertionError(f"an update read the history ({name})")

    def __setattr__(self, name, value):
        raise AssertionError(f"an update wrote the history ({name})")


def test_retiring_keeps_the_history_readable_and_never_passes_the_last_segment():
    pl = plan(4, 0.2)
    ref = [pl.feet_after(i) for i in range(len(pl.segments))]
    pl.retire_before(3)
    assert [pl.feet_after(i) for i in range(len(pl.segments))] == ref
    pl.retire_before(1)                      # never backwards
    assert pl.live == 3
    pl.retire_before(10 ** 6)
    assert pl.live == len(pl.segments) - 1
