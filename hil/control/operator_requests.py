"""The operator's intent as requests to the footstep plan.

A walk is requested by the rising edge of `Gait.WALK` (a held WALK does not restart a
walk that ended) and starts when the plan stands; a stop is requested by `stop` and
finishes the current step and one more (`FootstepPlan.request_stop`) when walking, and is
dropped when the plan is standing or already stopping.
"""
from __future__ import annotations

import enum
from dataclasses import replace

from robot.types import Gait, OperatorIntent

from .footsteps import RIGHT, FootstepPlan, GaitParams, Phase


class Request(enum.Enum):
    NONE = 0
    WALK = 1        # replace the standing plan by a walk plan
    STOP = 2        # stop the walking plan


class OperatorRequests:
    def __init__(self):
        self.walk_requested = False     # a WALK edge not yet turned into a walk plan
        self.stop_requested = False     # a stop not yet applied to the plan
        self.prev_gait = Gait.STAND     # the gait of the last intent (edge detection)

    def update(self, intent: OperatorIntent, phase: Phase) -> Request:
        """The request this tick's `intent` makes of a plan now in `phase`."""
        if intent.gait == Gait.WALK and self.prev_gait != Gait.WALK:
            self.walk_requested = True
        self.prev_gait = intent.gait
        if intent.stop:
            self.stop_requested = True
        if self.walk_requested and phase == Phase.STAND:
            self.walk_requested = False
            self.stop_requested = False
            return Request.WALK
        if self.stop_requested and phase in (Phase.START, Phase.STEP):
            self.stop_requested = False
            return Request.STOP
        if self.stop_requested and phase in (Phase.STAND, Phase.STOP):
            self.stop_requested = False
        return Request.NONE


def walk_plan(w: float, gait: GaitParams, intent: OperatorIntent, feet, t: float) -> FootstepPlan:
    """The plan of the walk `intent` asks for, from the feet (xy, m) at robot time `t`;
    its step time and width override the configured ones when given."""
    gp = gait
    if intent.step_time is not None or intent.step_width is not None:
        gp = replace(gp, step_time=intent.step_time or gp.step_time,
                     step_width=intent.step_width or gp.step_width)
    first = RIGHT if intent.first_swing is None else intent.first_swing
    return FootstepPlan.walk(w, gp, feet, t, intent.steps, intent.step_length, first)
