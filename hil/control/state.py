"""The walking controller's state between ticks, as dataclasses with their units.

World frame: origin under the pelvis at start-up, z up; robot time in s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Point = tuple[float, float]


@dataclass
class StepState:
    """The step (a STEP segment of the plan: single support, then double support after
    touchdown) the robot is in, with its plan as it was at its start (the adjustors'
    reference, eq. 13-19)."""

    index: int              # plan segment index k of the step
    t_end: float            # s, the step's end (touchdown + dsp_time) as planned at its start
    xi_eos: Point           # m, its CP end-of-step as planned at its start
    target: Point           # m, its landing point (swing sole centre) as planned at its start
    lift_z: float           # m, height of the swing sole at lift-off
    touchdown: bool = False  # the swing foot has landed (the step is in its double support)
    late: float = 0.0       # s, waited so far for a touchdown past its planned time
    hold: float = 0.0       # s, lift-off of the next step held so far (liftoff_hold.py)


@dataclass
class FeetCommand:
    """What the feet were commanded on the last tick (sole centres, world, m)."""

    target: list            # per foot (x, y, z): support anchor, swing trajectory, touchdown blend
    cmd: list[np.ndarray]   # per foot: `target` with the foot force difference offset (IK input)
    swing_lift: float = 0.0  # m, the swing foot's IK target raised by this for body roll (0 in DSP)
